"""A fake humidifier microcontroller: a separate process on one end of a pty pair.

It speaks docs/humidifier_protocol.md with its own, independent parser (it does not import wiper_sim), keeps its
own watchdog, and reports the disc state to a JSON state file (written atomically) so tests can observe the
"hardware" from outside. It mirrors docs/firmware/humidifier/humidifier.ino.

The process holds the pty *master* (the wire end); the host opens the pty *slave* path with pyserial exactly as it
opens /dev/ttyACM0 on the robot (pyserial needs a tty path and termios, which only the slave has).

Run directly: python fake_humidifier_mcu.py --fd <master fd> --state <file> [--wdt-ms 1000] [--no-intensity]
Use from tests through `FakeMcu` (a context manager that makes the pty, starts the process and cleans up).
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import select
import signal
import subprocess
import sys
import time
import tty
from pathlib import Path

NAME = "wiper-humidifier"
VERSION = 1
MAX_LINE = 64
WDT_MIN, WDT_MAX = 100, 10000


class CommandError(Exception):
    """A command the firmware answers with ERR <code> <text>."""

    def __init__(self, code: int, text: str):
        super().__init__(f"ERR {code} {text}")
        self.code = code
        self.text = text


def _uint(word: str, lo: int, hi: int, what: str) -> int:
    if not word or len(word) > 6 or not all("0" <= c <= "9" for c in word) or (len(word) > 1 and word[0] == "0"):
        raise CommandError(2, f"{what} must be an integer")
    value = int(word)
    if not lo <= value <= hi:
        raise CommandError(2, f"{what} {value} outside {lo}..{hi}")
    return value


def parse_command(line: bytes) -> tuple[str, int | None]:
    """(verb, argument) of one host line without its newline; raises CommandError (never anything else)."""
    if len(line) > MAX_LINE:
        raise CommandError(3, "line too long")
    if line.endswith(b"\r"):
        line = line[:-1]
    if any(b < 0x20 or b > 0x7E for b in line):
        raise CommandError(4, "bad character")
    words = line.decode("ascii").split(" ")
    verb, args = words[0], words[1:]
    if verb in ("PING", "OFF", "STATUS", "KA"):
        if args:
            raise CommandError(2, f"{verb} takes no argument")
        return verb, None
    if verb == "ON":
        if len(args) > 1:
            raise CommandError(2, "ON takes at most one argument")
        return verb, _uint(args[0], 0, 100, "intensity") if args else 100
    if verb == "WDT":
        if len(args) != 1:
            raise CommandError(2, "WDT needs one argument")
        return verb, _uint(args[0], WDT_MIN, WDT_MAX, "watchdog ms")
    raise CommandError(1, "unknown command")


class Firmware:
    """The firmware's state machine, independent of the transport (time in seconds, monotonic)."""

    def __init__(self, wdt_ms: int = 1000, pwm: bool = True):
        self.on = False
        self.intensity = 0
        self.wdt_ms = wdt_ms
        self.trips = 0
        self.pwm = pwm
        self.last_command = time.monotonic()
        self.received = 0
        self.last_trip_silence_ms = None  # how long the host had been silent when the watchdog last tripped

    def handle(self, line: bytes, now: float) -> bytes:
        self.received += 1
        try:
            verb, arg = parse_command(line)
        except CommandError as exc:
            return f"ERR {exc.code} {exc.text}\n".encode()
        self.last_command = now  # every valid command feeds the watchdog
        if verb == "PING":
            return f"HELLO {NAME} {VERSION}\n".encode()
        if verb == "ON":
            if arg == 0:
                self.on, self.intensity = False, 0
                return b"OK ON 0\n"
            if not self.pwm and arg != 100:
                return b"ERR 5 no intensity control\n"
            self.on, self.intensity = True, arg
            return f"OK ON {arg}\n".encode()
        if verb == "OFF":
            self.on, self.intensity = False, 0
            return b"OK OFF\n"
        if verb == "KA":
            return b"OK KA\n"
        if verb == "WDT":
            self.wdt_ms = arg
            return f"OK WDT {arg}\n".encode()
        state = "ON" if self.on else "OFF"
        return f"OK STATUS {state} {self.intensity} {self.wdt_ms} {self.trips}\n".encode()

    def tick(self, now: float) -> bytes:
        if self.on and (now - self.last_command) * 1000.0 > self.wdt_ms:
            self.on, self.intensity = False, 0
            self.trips += 1
            self.last_trip_silence_ms = (now - self.last_command) * 1000.0
            return b"EVT WATCHDOG OFF\n"
        return b""


def _write_state(path: Path, fw: Firmware, hung_up: bool) -> None:
    state = {"disc_on": fw.on, "intensity": fw.intensity, "wdt_ms": fw.wdt_ms, "trips": fw.trips,
             "last_trip_silence_ms": fw.last_trip_silence_ms,
             "received": fw.received, "host_connected": not hung_up, "pid": os.getpid(), "t": time.monotonic()}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, path)


def serve(fd: int, state_path: Path, wdt_ms: int, pwm: bool, max_runtime_s: float) -> None:
    fw = Firmware(wdt_ms, pwm)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    buffer = b""
    overflow = False
    hung_up = True
    last_state = None
    started = time.monotonic()
    try:
        os.write(fd, f"HELLO {NAME} {VERSION}\n".encode())  # boot banner
    except OSError:
        pass
    while not stop and time.monotonic() - started < max_runtime_s:
        now = time.monotonic()
        out = fw.tick(now)
        readable, _, _ = select.select([fd], [], [], 0.01)
        if readable:
            try:
                chunk = os.read(fd, 256)
                hung_up = False
            except OSError as exc:
                if exc.errno != errno.EIO:
                    raise
                chunk = b""
                hung_up = True  # nobody holds the slave open: the cable is out
                time.sleep(0.01)
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                if overflow:
                    overflow = False
                    out += b"ERR 3 line too long\n"
                    continue
                out += fw.handle(line, time.monotonic())
            if len(buffer) > MAX_LINE:
                buffer, overflow = b"", True
        snapshot = (fw.on, fw.intensity, fw.wdt_ms, fw.trips, fw.received, hung_up)
        if snapshot != last_state:  # the state is on file before the host reads the answer
            _write_state(state_path, fw, hung_up)
            last_state = snapshot
        if out:
            try:
                os.write(fd, out)
            except OSError:
                pass
    fw.on = False
    _write_state(state_path, fw, True)


class FakeMcu:
    """A pty pair with the fake firmware as a child process on the master; the host opens `.port`.

    `.port` is a symlink in `workdir` to the pty slave (like a udev /dev/serial/by-id link), so a restarted
    fake (`restart()`) appears at the same path.
    """

    def __init__(self, workdir: Path, wdt_ms: int = 1000, pwm: bool = True, max_runtime_s: float = 60.0):
        self.workdir = Path(workdir)
        self.wdt_ms = wdt_ms
        self.pwm = pwm
        self.max_runtime_s = max_runtime_s
        self.port = str(self.workdir / "ttyHUMIDIFIER")
        self.state_path = self.workdir / "mcu_state.json"
        self.proc: subprocess.Popen | None = None
        self.slave_path = ""

    def start(self) -> FakeMcu:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo or line editing before the host configures the port
        self.slave_path = os.ttyname(slave)
        if self.state_path.exists():
            self.state_path.unlink()
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--fd", str(master), "--state", str(self.state_path),
             "--wdt-ms", str(self.wdt_ms), "--max-runtime-s", str(self.max_runtime_s)]
            + ([] if self.pwm else ["--no-intensity"]),
            pass_fds=(master,),
        )
        os.close(master)  # only the child holds the wire end: killing it pulls the cable
        os.close(slave)
        link = Path(self.port)
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(self.slave_path)
        deadline = time.monotonic() + 5.0
        while not self.state_path.exists():
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError(f"fake humidifier MCU did not start (rc={self.proc.poll()})")
            time.sleep(0.01)
        return self

    def state(self) -> dict:
        for _ in range(50):
            try:
                return json.loads(self.state_path.read_text())
            except (FileNotFoundError, json.JSONDecodeError):
                time.sleep(0.005)
        raise RuntimeError(f"cannot read fake MCU state {self.state_path}")

    def wait_for(self, predicate, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.state()
            if predicate(state):
                return state
            if time.monotonic() > deadline:
                raise AssertionError(f"fake MCU state did not reach the condition within {timeout_s} s: {state}")
            time.sleep(0.01)

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)

    def restart(self) -> FakeMcu:
        self.kill()
        return self.start()

    def __enter__(self) -> FakeMcu:
        return self.start()

    def __exit__(self, *exc) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.kill()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fd", type=int, required=True, help="pty master file descriptor (inherited)")
    parser.add_argument("--state", type=Path, required=True, help="JSON state file")
    parser.add_argument("--wdt-ms", type=int, default=1000)
    parser.add_argument("--no-intensity", action="store_true", help="no PWM: only ON 100")
    parser.add_argument("--max-runtime-s", type=float, default=60.0, help="exit after this long (test hygiene)")
    args = parser.parse_args(argv)
    serve(args.fd, args.state, args.wdt_ms, not args.no_intensity, args.max_runtime_s)


if __name__ == "__main__":
    main()
