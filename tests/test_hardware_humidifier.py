"""SerialHumidifier against a fake microcontroller in another process on a real pty pair."""

from __future__ import annotations

import gc
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytest.importorskip("serial")
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from fakes.fake_humidifier_mcu import CommandError, FakeMcu, Firmware, parse_command  # noqa: E402
from wiper_sim.hardware.humidifier_serial import (  # noqa: E402
    HumidifierDeviceError,
    HumidifierPortLost,
    HumidifierProtocolError,
    Response,
    SerialHumidifier,
    format_command,
    parse_response,
)
from wiper_sim.robot.interfaces import Humidifier  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def mcu(tmp_path):
    with FakeMcu(tmp_path, wdt_ms=1000, max_runtime_s=30) as fake:
        yield fake


def test_on_status_off_round_trip(mcu):
    with SerialHumidifier(mcu.port, timeout_s=1.0) as hum:
        assert isinstance(hum, Humidifier)
        assert hum.protocol_version == 1 and hum.ping() == 1
        assert not hum.is_on and not mcu.state()["disc_on"]
        hum.on(0.42)
        state = mcu.state()
        assert hum.is_on and state["disc_on"] and state["intensity"] == 42
        status = hum.status()
        assert status.on and status.intensity_pct == 42 and status.watchdog_ms == 1000 and status.watchdog_trips == 0
        hum.on(1.0)
        assert mcu.state()["intensity"] == 100
        hum.off()
        assert not hum.is_on and not mcu.state()["disc_on"]
        assert not hum.status().on
        hum.off()  # always safe, also twice


def test_intensity_is_validated_before_anything_is_sent(mcu):
    with SerialHumidifier(mcu.port) as hum:
        received = mcu.state()["received"]
        for bad in (0.0, -0.1, 1.5, float("nan")):
            with pytest.raises(ValueError, match="intensity"):
                hum.on(bad)
        assert mcu.state()["received"] == received


def test_err_answer_raises_with_code_and_text_and_leaves_disc_off(tmp_path):
    with FakeMcu(tmp_path, pwm=False, max_runtime_s=30) as mcu, SerialHumidifier(mcu.port) as hum:
        with pytest.raises(HumidifierDeviceError, match=r"ERR 5 no intensity control") as info:
            hum.on(0.5)
        assert info.value.code == 5 and mcu.port in str(info.value)
        assert not hum.is_on and not mcu.state()["disc_on"]
        hum.on(1.0)  # full power is what such a device can do
        assert mcu.state()["disc_on"]
        # the firmware answers a raw unknown command and a bad argument with ERR, the host parses both
        link = hum._link
        assert link.transact(b"FOO\n").code == 1
        assert link.transact(b"WDT 5\n").code == 2
        assert link.transact(b"X" * 100 + b"\n").code == 3


def test_watchdog_switches_off_when_controlling_process_is_killed(tmp_path):
    wdt_ms = 500
    with FakeMcu(tmp_path, wdt_ms=wdt_ms, max_runtime_s=30) as mcu:
        controller = subprocess.Popen(
            [sys.executable, "-c", textwrap.dedent(f"""
                import sys, time
                sys.path.insert(0, {str(REPO)!r})
                from wiper_sim.hardware.humidifier_serial import SerialHumidifier
                hum = SerialHumidifier({mcu.port!r}, watchdog_ms={wdt_ms}, keepalive_s=0.1)
                hum.on(0.8)
                print("ON", flush=True)
                time.sleep(30)
            """)],
            stdout=subprocess.PIPE, text=True,
        )
        try:
            assert controller.stdout.readline().strip() == "ON"
            time.sleep(3 * wdt_ms / 1000.0)  # keep-alives hold it on well past the watchdog time
            state = mcu.state()
            assert state["disc_on"] and state["trips"] == 0, state
            controller.send_signal(signal.SIGKILL)
            controller.wait(timeout=5)
            state = mcu.wait_for(lambda s: not s["disc_on"], timeout_s=wdt_ms / 1000.0 + 1.0)
        finally:
            if controller.poll() is None:
                controller.kill()
                controller.wait(timeout=5)
        assert state["trips"] == 1
        # The device switched off on its own watchdog: after the host's silence reached the timeout, within one of
        # its 10 ms polls (measured by the device, so a busy test machine cannot blur it).
        assert wdt_ms <= state["last_trip_silence_ms"] <= wdt_ms + 50.0, state


def test_atexit_switches_off_without_waiting_for_the_watchdog(tmp_path):
    with FakeMcu(tmp_path, wdt_ms=10000, max_runtime_s=30) as mcu:
        code = textwrap.dedent(f"""
            import sys
            sys.path.insert(0, {str(REPO)!r})
            from wiper_sim.hardware.humidifier_serial import SerialHumidifier
            HUM = SerialHumidifier({mcu.port!r}, watchdog_ms=10000, keepalive_s=1.0)
            HUM.on(1.0)
            sys.exit(0)  # no off(): the exit hook must do it
        """)
        subprocess.run([sys.executable, "-c", code], timeout=10, check=True)
        state = mcu.state()
        assert not state["disc_on"] and state["trips"] == 0, state


def test_exception_inside_with_block_switches_off(mcu):
    with pytest.raises(RuntimeError, match="trial failed"):
        with SerialHumidifier(mcu.port) as hum:
            hum.on(1.0)
            assert mcu.state()["disc_on"]
            raise RuntimeError("trial failed")
    assert not mcu.state()["disc_on"]


def test_garbage_collection_switches_off(mcu):
    hum = SerialHumidifier(mcu.port)
    hum.on(1.0)
    assert mcu.state()["disc_on"]
    del hum
    gc.collect()
    state = mcu.wait_for(lambda s: not s["disc_on"], timeout_s=0.5)
    assert state["trips"] == 0


def test_lost_port_is_reported_after_bounded_retries(mcu):
    hum = SerialHumidifier(mcu.port, reconnect_attempts=2, reconnect_backoff_s=0.05)
    hum.on(1.0)
    mcu.kill()  # the cable is pulled: the pty master goes away
    messages = []
    for _ in range(2):  # the keep-alive thread may have seen the loss first; the next call retries
        with pytest.raises(HumidifierPortLost) as info:
            hum.status()
        messages.append(str(info.value))
    assert all(mcu.port in message for message in messages)
    # Bounded: the host gave up after exactly the configured attempts (it did not retry on and on).
    assert any("after 2 reconnect attempts" in message for message in messages), messages
    assert not hum.is_on
    hum.close()  # must not raise with the device gone


def test_lost_port_reconnects_when_device_comes_back(mcu):
    hum = SerialHumidifier(mcu.port, reconnect_attempts=3, reconnect_backoff_s=0.05)
    first_pid = mcu.state()["pid"]
    mcu.restart()  # a reboot: a new pty behind the same symlink
    assert mcu.state()["pid"] != first_pid
    status = hum.status()
    assert not status.on and status.watchdog_ms == 1000  # WDT was re-sent on reconnect
    hum.on(0.3)
    assert mcu.state()["intensity"] == 30
    hum.close()
    assert not mcu.state()["disc_on"]


def test_missing_port_names_the_port(tmp_path):
    missing = str(tmp_path / "ttyNOPE")
    with pytest.raises(HumidifierPortLost, match="ttyNOPE"):
        SerialHumidifier(missing)


def test_loop_url_echo_is_not_a_humidifier():
    # pyserial's loop:// echoes the host's own PING back, which is not a valid answer
    with pytest.raises(HumidifierProtocolError, match="loop://"):
        SerialHumidifier("loop://", timeout_s=0.3)


@pytest.mark.parametrize(
    "line, expected",
    [
        (b"OK ON 50\n", Response("OK", verb="ON", args=("50",))),
        (b"OK OFF\n", Response("OK", verb="OFF")),
        (b"OK KA\r\n", Response("OK", verb="KA")),
        (b"OK WDT 1000\n", Response("OK", verb="WDT", args=("1000",))),
        (b"OK STATUS ON 80 1000 3\n", Response("OK", verb="STATUS", args=("ON", "80", "1000", "3"))),
        (b"ERR 2 intensity 200 outside 0..100\n", Response("ERR", code=2, text="intensity 200 outside 0..100")),
        (b"HELLO wiper-humidifier 1\n", Response("HELLO", version=1)),
        (b"EVT WATCHDOG OFF\n", Response("EVT", verb="WATCHDOG", args=("OFF",))),
    ],
)
def test_parse_response_accepts_the_protocol(line, expected):
    # Every field of the parsed line, not only that parsing did not raise.
    assert parse_response(line) == expected


@pytest.mark.parametrize(
    "line",
    [b"", b"\n", b"ok ON 50\n", b"OK ON 101\n", b"OK ON -1\n", b"OK ON 050\n", b"OK  OFF\n", b" OK OFF\n",
     b"OK OFF extra\n", b"OK STATUS MAYBE 1 1000 0\n", b"OK WDT 5\n", b"ERR x text\n", b"ERR 1\n",
     b"HELLO other-device 1\n", b"HELLO wiper-humidifier\n", b"OK ON 5\xff\n", b"OK\n", b"PING\n",
     b"EVT SOMETHING\n", b"OK " + b"A" * 80 + b"\n"],
)
def test_parse_response_rejects_garbage(line):
    with pytest.raises(HumidifierProtocolError):
        parse_response(line)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=90))
def test_parse_response_fuzz_only_raises_protocol_error(data):
    try:
        response = parse_response(data)
    except HumidifierProtocolError:
        return
    assert response.kind in ("OK", "ERR", "HELLO", "EVT")


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=90))
def test_firmware_parser_fuzz_only_raises_command_error_and_answers_parse(data):
    try:
        parse_command(data)
    except CommandError as exc:
        assert 1 <= exc.code <= 5
    firmware = Firmware()
    for line in data.split(b"\n"):
        answer = firmware.handle(line, time.monotonic())
        assert answer.endswith(b"\n")
        parse_response(answer)  # whatever the firmware says, the host can parse


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(["PING", "ON", "OFF", "STATUS", "KA", "WDT"]), st.integers(0, 10000))
def test_host_commands_are_accepted_by_firmware(verb, value):
    args = ()
    if verb == "ON":
        args = (value % 101,)
    elif verb == "WDT":
        args = (max(100, value),)
    line = format_command(verb, *args)
    assert parse_command(line.rstrip(b"\n"))[0] == verb
    assert parse_response(Firmware().handle(line.rstrip(b"\n"), 0.0)).kind in ("OK", "HELLO")


def test_fake_mcu_is_a_separate_process(mcu):
    assert mcu.state()["pid"] == mcu.proc.pid != os.getpid()
