"""The ultrasonic humidifier behind a microcontroller on a serial port (docs/humidifier_protocol.md).

`SerialHumidifier` implements `wiper_sim.robot.interfaces.Humidifier` over pyserial. The port is opened with
`serial.serial_for_url`, so a device path (`/dev/ttyACM0`, a pty slave, a udev symlink) and pyserial URLs
(`loop://`, `socket://...`) all work.

Safety, in layers:
- the microcontroller switches the disc off by itself when no command arrives within its watchdog time
  (`WDT <ms>`, default 1000 ms), so a host that dies, hangs or loses the cable leaves the disc off;
- while the disc is on, a background thread sends `KA` every `keepalive_s` (well inside the watchdog time);
- the host switches the disc off on every exit path it controls: `off()`, `close()`, leaving a `with` block
  (also on an exception), interpreter exit (atexit via `weakref.finalize`) and garbage collection.

A lost port is reported with `HumidifierPortLost` naming the port; before that the link is reopened with
exponential backoff a bounded number of times (`reconnect_attempts`).
"""

from __future__ import annotations

import logging
import re
import threading
import time
import weakref
from dataclasses import dataclass

LOGGER = logging.getLogger(__name__)

PROTOCOL_NAME = "wiper-humidifier"
PROTOCOL_VERSION = 1
MAX_LINE_BYTES = 64
WATCHDOG_MS_RANGE = (100, 10000)

# ERR codes (docs/humidifier_protocol.md)
ERR_UNKNOWN_COMMAND = 1
ERR_BAD_ARGUMENT = 2
ERR_LINE_TOO_LONG = 3
ERR_BAD_CHARACTER = 4
ERR_NOT_SUPPORTED = 5

_PRINTABLE = re.compile(rb"^[\x20-\x7e]*$")
_INT = re.compile(r"^(0|[1-9][0-9]{0,5})$")


class HumidifierError(RuntimeError):
    """Base class of every humidifier error; the message names the port."""


class HumidifierProtocolError(HumidifierError):
    """A line from the device (or to it) that does not follow the protocol."""


class HumidifierDeviceError(HumidifierError):
    """The device answered `ERR <code> <text>`."""

    def __init__(self, message: str, code: int, text: str):
        super().__init__(message)
        self.code = code
        self.text = text


class HumidifierTimeoutError(HumidifierError, TimeoutError):
    """No answer within the timeout."""


class HumidifierPortLost(HumidifierError, ConnectionError):
    """The serial port went away and could not be reopened within the bounded retries."""


@dataclass(frozen=True)
class Response:
    """One parsed line from the device.

    kind: "OK", "ERR", "HELLO" or "EVT". For OK, `verb` is the answered command (PING is answered by HELLO);
    `args` the remaining words. For ERR, `code` and `text`. For HELLO, `version`.
    """

    kind: str
    verb: str = ""
    args: tuple[str, ...] = ()
    code: int = 0
    text: str = ""
    version: int = 0


@dataclass(frozen=True)
class HumidifierStatus:
    """What `STATUS` reports: disc state, intensity 0-100 %, watchdog time and how often it fired."""

    on: bool
    intensity_pct: int
    watchdog_ms: int
    watchdog_trips: int


def _int_field(word: str, what: str, line: bytes, lo: int, hi: int) -> int:
    if not _INT.match(word):
        raise HumidifierProtocolError(f"{what} must be an integer, got {word!r} in {line!r}")
    value = int(word)
    if not lo <= value <= hi:
        raise HumidifierProtocolError(f"{what} {value} outside [{lo}, {hi}] in {line!r}")
    return value


def _clean_line(line: bytes) -> str:
    if not isinstance(line, (bytes, bytearray)):
        raise HumidifierProtocolError(f"a protocol line must be bytes, got {type(line).__name__}")
    line = bytes(line)
    if line.endswith(b"\n"):
        line = line[:-1]
    if line.endswith(b"\r"):
        line = line[:-1]
    if len(line) > MAX_LINE_BYTES:
        raise HumidifierProtocolError(f"line longer than {MAX_LINE_BYTES} bytes: {line[:80]!r}...")
    if not line:
        raise HumidifierProtocolError("empty line")
    if not _PRINTABLE.match(line):
        raise HumidifierProtocolError(f"non-printable or non-ASCII bytes in line {line!r}")
    if line != line.strip() or b"  " in line:
        raise HumidifierProtocolError(f"words must be separated by single spaces, no padding: {line!r}")
    return line.decode("ascii")


def parse_response(line: bytes) -> Response:
    """Parse one line the device sent (with or without its trailing \\n); strict.

    Raises HumidifierProtocolError for anything that is not exactly one of:
    `HELLO wiper-humidifier <version>`, `OK ON <0-100>`, `OK OFF`, `OK KA`, `OK WDT <ms>`,
    `OK STATUS <ON|OFF> <0-100> <ms> <trips>`, `ERR <code> <text>`, `EVT WATCHDOG OFF`.
    """
    raw = bytes(line) if isinstance(line, (bytes, bytearray)) else line
    text = _clean_line(raw)
    words = text.split(" ")
    kind = words[0]
    if kind == "HELLO":
        if len(words) != 3 or words[1] != PROTOCOL_NAME:
            raise HumidifierProtocolError(f"expected 'HELLO {PROTOCOL_NAME} <version>', got {raw!r}")
        version = _int_field(words[2], "protocol version", raw, 1, 999)
        return Response("HELLO", version=version)
    if kind == "ERR":
        if len(words) < 3:
            raise HumidifierProtocolError(f"expected 'ERR <code> <text>', got {raw!r}")
        code = _int_field(words[1], "error code", raw, 1, 99)
        return Response("ERR", code=code, text=" ".join(words[2:]))
    if kind == "EVT":
        if words[1:] != ["WATCHDOG", "OFF"]:
            raise HumidifierProtocolError(f"unknown event {raw!r}")
        return Response("EVT", verb="WATCHDOG", args=("OFF",))
    if kind != "OK":
        raise HumidifierProtocolError(f"a response starts with OK, ERR, HELLO or EVT, got {raw!r}")
    if len(words) < 2:
        raise HumidifierProtocolError(f"'OK' without the answered command in {raw!r}")
    verb, args = words[1], tuple(words[2:])
    if verb in ("OFF", "KA"):
        if args:
            raise HumidifierProtocolError(f"'OK {verb}' takes no arguments, got {raw!r}")
    elif verb == "ON":
        if len(args) != 1:
            raise HumidifierProtocolError(f"expected 'OK ON <intensity>', got {raw!r}")
        _int_field(args[0], "intensity", raw, 0, 100)
    elif verb == "WDT":
        if len(args) != 1:
            raise HumidifierProtocolError(f"expected 'OK WDT <ms>', got {raw!r}")
        _int_field(args[0], "watchdog ms", raw, *WATCHDOG_MS_RANGE)
    elif verb == "STATUS":
        if len(args) != 4 or args[0] not in ("ON", "OFF"):
            raise HumidifierProtocolError(f"expected 'OK STATUS <ON|OFF> <intensity> <ms> <trips>', got {raw!r}")
        _int_field(args[1], "intensity", raw, 0, 100)
        _int_field(args[2], "watchdog ms", raw, *WATCHDOG_MS_RANGE)
        _int_field(args[3], "watchdog trips", raw, 0, 999999)
    else:
        raise HumidifierProtocolError(f"'OK' answers an unknown command {verb!r} in {raw!r}")
    return Response("OK", verb=verb, args=args)


def format_command(verb: str, *args: int) -> bytes:
    """One command line, validated before it goes out."""
    if verb not in ("PING", "ON", "OFF", "STATUS", "KA", "WDT"):
        raise HumidifierProtocolError(f"unknown command {verb!r}")
    line = " ".join([verb, *(str(int(a)) for a in args)]) + "\n"
    return line.encode("ascii")


class _Link:
    """The open port and everything the keep-alive thread and the finaliser need (no reference to the owner)."""

    def __init__(self, port_url: str, baudrate: int, timeout_s: float):
        self.port_url = port_url
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.lock = threading.RLock()
        self.port = None
        self.buffer = b""
        self.disc_on = False
        self.watchdog_events = 0

    # -- raw I/O --------------------------------------------------------------------------------------------
    def open(self) -> None:
        import serial  # pyserial, from the `hardware` extra

        self.close_port()
        try:
            self.port = serial.serial_for_url(self.port_url, baudrate=self.baudrate, timeout=0.02, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HumidifierPortLost(f"humidifier port {self.port_url!r} cannot be opened: {exc}") from exc
        self.buffer = b""
        try:
            self.port.reset_input_buffer()
        except Exception:  # noqa: BLE001 - not every URL handler supports it
            pass

    def close_port(self) -> None:
        port, self.port = self.port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001
                pass

    def write_line(self, data: bytes) -> None:
        if self.port is None:
            raise HumidifierPortLost(f"humidifier port {self.port_url!r} is not open")
        try:
            self.port.write(data)
            self.port.flush()
        except Exception as exc:  # serial.SerialException, OSError
            raise HumidifierPortLost(f"humidifier port {self.port_url!r} lost while writing {data!r}: {exc}") from exc

    def read_line(self, deadline: float, command: bytes) -> bytes:
        while True:
            newline = self.buffer.find(b"\n")
            if newline >= 0:
                line, self.buffer = self.buffer[: newline + 1], self.buffer[newline + 1 :]
                return line
            if len(self.buffer) > 4 * MAX_LINE_BYTES:
                junk, self.buffer = self.buffer, b""
                raise HumidifierProtocolError(
                    f"humidifier on {self.port_url!r} sent {len(junk)} bytes without a newline: {junk[:40]!r}..."
                )
            if time.monotonic() > deadline:
                raise HumidifierTimeoutError(
                    f"humidifier on {self.port_url!r}: no answer to {command.strip()!r} within {self.timeout_s} s"
                )
            if self.port is None:
                raise HumidifierPortLost(f"humidifier port {self.port_url!r} is not open")
            try:
                chunk = self.port.read(max(1, self.port.in_waiting))
            except Exception as exc:  # serial.SerialException, OSError
                raise HumidifierPortLost(f"humidifier port {self.port_url!r} lost while reading: {exc}") from exc
            self.buffer += chunk

    def transact(self, data: bytes) -> Response:
        """Send one command and return its answer; skips unsolicited EVT/HELLO lines."""
        with self.lock:
            self.write_line(data)
            deadline = time.monotonic() + self.timeout_s
            while True:
                line = self.read_line(deadline, data)
                try:
                    response = parse_response(line)
                except HumidifierProtocolError as exc:
                    raise HumidifierProtocolError(
                        f"humidifier on {self.port_url!r} answered {data.strip()!r} with garbage: {exc}"
                    ) from exc
                if response.kind == "EVT":
                    LOGGER.warning("humidifier on %s: watchdog switched the disc off", self.port_url)
                    self.watchdog_events += 1
                    self.disc_on = False
                    continue
                if response.kind == "HELLO" and not data.startswith(b"PING"):
                    continue  # the device rebooted; the next answer is ours
                return response

    def safe_off(self) -> None:
        """Best effort OFF for exit paths: never raises."""
        with self.lock:
            try:
                if self.port is not None:
                    self.transact(format_command("OFF"))
            except Exception as exc:  # noqa: BLE001 - the device watchdog covers what this cannot
                LOGGER.warning("humidifier on %s: OFF on exit failed (%s); the device watchdog will switch off",
                               self.port_url, exc)
            self.disc_on = False


def _finalise(link: _Link, stop: threading.Event) -> None:
    stop.set()
    link.safe_off()
    link.close_port()


def _keepalive_loop(link_ref, stop: threading.Event, period_s: float, errors: list) -> None:
    while not stop.wait(period_s):
        link = link_ref()
        if link is None:
            return
        if not link.disc_on:
            continue
        try:
            response = link.transact(format_command("KA"))
            if response.kind != "OK" or response.verb != "KA":
                raise HumidifierProtocolError(f"humidifier on {link.port_url!r}: KA answered with {response}")
        except Exception as exc:  # noqa: BLE001 - handed to the trial thread on its next call
            errors.append(exc)
            LOGGER.error("humidifier keep-alive on %s failed: %s", link.port_url, exc)
            return
        finally:
            del link


class SerialHumidifier:
    """Humidifier over the line protocol of docs/humidifier_protocol.md.

    Args:
        port_url: device path or pyserial URL (`/dev/ttyACM0`, a pty slave path, `loop://`).
        baudrate: 115200 as in the firmware.
        timeout_s: how long to wait for each answer.
        keepalive_s: period of the keep-alives while on; must be well below the watchdog time.
        watchdog_ms: the device watchdog time sent with `WDT` on connect.
        reconnect_attempts: how many times a lost port is reopened (backoff doubling from `reconnect_backoff_s`).
    """

    def __init__(
        self,
        port_url: str,
        baudrate: int = 115200,
        timeout_s: float = 0.5,
        keepalive_s: float = 0.25,
        watchdog_ms: int = 1000,
        reconnect_attempts: int = 3,
        reconnect_backoff_s: float = 0.1,
    ):
        lo, hi = WATCHDOG_MS_RANGE
        if not lo <= int(watchdog_ms) <= hi:
            raise ValueError(f"watchdog_ms {watchdog_ms} outside [{lo}, {hi}] ms")
        if not 0.0 < keepalive_s < watchdog_ms / 1000.0 / 2.0:
            raise ValueError(f"keepalive_s {keepalive_s} must be in (0, watchdog/2 = {watchdog_ms / 2000.0}) s")
        if timeout_s <= 0 or reconnect_attempts < 0:
            raise ValueError(f"timeout_s {timeout_s} must be > 0 and reconnect_attempts {reconnect_attempts} >= 0")
        self.port_url = port_url
        self.keepalive_s = float(keepalive_s)
        self.watchdog_ms = int(watchdog_ms)
        self.reconnect_attempts = int(reconnect_attempts)
        self.reconnect_backoff_s = float(reconnect_backoff_s)
        self.protocol_version = 0
        self._link = _Link(port_url, baudrate, timeout_s)
        self._stop = threading.Event()
        self._keepalive_errors: list = []
        self._keepalive_thread: threading.Thread | None = None
        self._closed = False
        # Switch off at interpreter exit and on garbage collection, without keeping `self` alive.
        self._finalizer = weakref.finalize(self, _finalise, self._link, self._stop)
        self._connect()

    # -- connection ------------------------------------------------------------------------------------------
    def _connect(self) -> None:
        link = self._link
        link.open()
        try:
            hello = link.transact(format_command("PING"))
            if hello.kind != "HELLO":
                raise HumidifierProtocolError(f"humidifier on {self.port_url!r}: PING answered with {hello}, "
                                              f"expected 'HELLO {PROTOCOL_NAME} {PROTOCOL_VERSION}'")
            if hello.version != PROTOCOL_VERSION:
                raise HumidifierProtocolError(
                    f"humidifier on {self.port_url!r} speaks protocol version {hello.version}, "
                    f"this host speaks {PROTOCOL_VERSION}"
                )
            self.protocol_version = hello.version
            self._expect(link.transact(format_command("WDT", self.watchdog_ms)), "WDT")
            self._expect(link.transact(format_command("OFF")), "OFF")
            link.disc_on = False
        except Exception:
            link.close_port()
            raise

    def _expect(self, response: Response, verb: str) -> Response:
        if response.kind == "ERR":
            raise HumidifierDeviceError(
                f"humidifier on {self.port_url!r} refused {verb}: ERR {response.code} {response.text}",
                response.code, response.text,
            )
        if response.kind != "OK" or response.verb != verb:
            raise HumidifierProtocolError(f"humidifier on {self.port_url!r}: {verb} answered with {response}")
        return response

    def _command(self, verb: str, *args: int) -> Response:
        """Send a command; on a lost port reopen with backoff (bounded) and resend once per attempt."""
        if self._closed:
            raise HumidifierError(f"humidifier on {self.port_url!r} is closed")
        self._raise_keepalive_error()
        delay = self.reconnect_backoff_s
        last: Exception | None = None
        for attempt in range(self.reconnect_attempts + 1):
            try:
                if attempt > 0:
                    self._connect()
                return self._expect(self._link.transact(format_command(verb, *args)), verb)
            except HumidifierPortLost as exc:
                last = exc
                self._link.close_port()
                self._link.disc_on = False
                if attempt < self.reconnect_attempts:
                    LOGGER.warning("humidifier on %s lost (%s); reconnect %d/%d in %.2f s", self.port_url, exc,
                                   attempt + 1, self.reconnect_attempts, delay)
                    time.sleep(delay)
                    delay *= 2.0
        raise HumidifierPortLost(
            f"humidifier port {self.port_url!r} lost and not back after {self.reconnect_attempts} reconnect "
            f"attempts: {last}"
        ) from last

    def _raise_keepalive_error(self) -> None:
        if self._keepalive_errors:
            exc = self._keepalive_errors.pop(0)
            self._link.disc_on = False
            raise HumidifierPortLost(f"humidifier on {self.port_url!r}: keep-alive failed: {exc}") from exc

    def _start_keepalive(self) -> None:
        if self._keepalive_thread is not None and self._keepalive_thread.is_alive():
            return
        self._stop = threading.Event()
        self._finalizer.detach()
        self._finalizer = weakref.finalize(self, _finalise, self._link, self._stop)
        self._keepalive_thread = threading.Thread(
            target=_keepalive_loop,
            args=(weakref.ref(self._link), self._stop, self.keepalive_s, self._keepalive_errors),
            name=f"humidifier-keepalive-{self.port_url}",
            daemon=True,
        )
        self._keepalive_thread.start()

    def _stop_keepalive(self) -> None:
        self._stop.set()
        thread = self._keepalive_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=self._link.timeout_s + self.keepalive_s + 1.0)
        self._keepalive_thread = None

    # -- Humidifier protocol ---------------------------------------------------------------------------------
    def on(self, intensity: float = 1.0) -> None:
        """Start misting at `intensity` in (0, 1] (sent as 1-100 %); keep-alives run while on."""
        intensity = float(intensity)
        if not 0.0 < intensity <= 1.0:
            raise ValueError(f"humidifier intensity {intensity} outside (0, 1]")
        pct = max(1, min(100, int(round(100.0 * intensity))))
        try:
            response = self._command("ON", pct)
            if int(response.args[0]) != pct:
                raise HumidifierProtocolError(
                    f"humidifier on {self.port_url!r} confirmed intensity {response.args[0]} for ON {pct}")
            self._link.disc_on = True
            self._start_keepalive()
        except BaseException:
            self._link.safe_off()
            raise

    def off(self) -> None:
        """Stop misting. Raises if the device could not confirm (it then switches off by its watchdog)."""
        self._stop_keepalive()
        self._link.disc_on = False
        self._keepalive_errors.clear()
        if self._closed:
            return
        self._command("OFF")

    @property
    def is_on(self) -> bool:
        """The host's view: on after a confirmed ON until OFF, a watchdog event or a failed keep-alive."""
        return self._link.disc_on and not self._keepalive_errors

    def status(self) -> HumidifierStatus:
        """Ask the device (`STATUS`)."""
        r = self._command("STATUS")
        return HumidifierStatus(r.args[0] == "ON", int(r.args[1]), int(r.args[2]), int(r.args[3]))

    def ping(self) -> int:
        """The device's protocol version."""
        if self._closed:
            raise HumidifierError(f"humidifier on {self.port_url!r} is closed")
        r = self._link.transact(format_command("PING"))
        if r.kind != "HELLO":
            raise HumidifierProtocolError(f"humidifier on {self.port_url!r}: PING answered with {r}")
        return r.version

    def close(self) -> None:
        """Switch off (best effort) and release the port; idempotent."""
        if self._closed:
            return
        self._stop_keepalive()
        self._closed = True
        self._finalizer()  # safe_off + close_port, exactly once

    def __enter__(self) -> SerialHumidifier:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def __del__(self):  # the finaliser does the work; this only covers interpreters that skip it
        try:
            if not getattr(self, "_closed", True):
                self._finalizer()
        except Exception:  # noqa: BLE001
            pass
