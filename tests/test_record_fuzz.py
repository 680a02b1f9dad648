"""Property tests: whatever bytes the run-log reader gets, it answers with data or a LogError, nothing else."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from wiper_sim.geometry import CameraIntrinsics, make_pose  # noqa: E402
from wiper_sim.record import MCAP_MAGIC, LogError, RunLog, RunLogReader  # noqa: E402
from wiper_sim.robot.interfaces import Frame  # noqa: E402
from log_clocks import TickingClock  # noqa: E402

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])



@pytest.fixture(scope="module")
def valid_log(tmp_path_factory) -> bytes:
    """A small valid log: two chunks (events flush), every kind of message, three 16x12 PNG frames."""
    path = tmp_path_factory.mktemp("fuzz") / "valid.mcap"
    rng = np.random.default_rng(0)
    with RunLog(path, TickingClock(0.01), chunk_size=2048) as log:
        log.scenario({"name": "fuzz", "seed": 1})
        log.event("phase_start", phase="scan")
        log.camera_info(CameraIntrinsics.from_fovy(16, 12, 60.0), 30.0)
        for k in range(3):
            image = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
            log.frame(Frame(image, 0.1 * k, make_pose(translation=(k, 0, 0)), CameraIntrinsics.from_fovy(16, 12, 60.0)),
                      "frame", k)
            log.write("/arm/wrench", {"tcp": "wiper", "force_n": rng.normal(size=3), "torque_nm": [0.0, 0.0, 0.0]})
            log.write("/arm/tool_pose", {"tcp": "flange", "world_T_tcp": np.eye(4).ravel()})
        log.event("phase_end", phase="scan")
        log.result({"ok": True})
    data = path.read_bytes()
    assert RunLogReader(path).data().frames  # it is valid
    return data


def _read(tmp_path, data: bytes, name: str = "fuzzed.mcap", **options):
    """Read `data` as a log from `tmp_path / name`; returns (reader, RunData), or None after a LogError. Anything
    else fails the test. A reader reads its file again for messages() and frames, so the file must stay as it
    was while the reader is used: give a reader that is compared with another its own name."""
    path = tmp_path / name
    path.write_bytes(data)
    try:
        reader = RunLogReader(path, **options)
        return reader, reader.data()
    except LogError as exc:
        assert str(path) in str(exc)
        return None


def _same(a, b) -> bool:
    return [(m.topic, m.data) for m in a.messages()] == [(m.topic, m.data) for m in b.messages()]


@FUZZ
@given(data=st.binary(max_size=3000), with_magic=st.booleans())
def test_random_bytes_raise_only_log_errors(tmp_path, data, with_magic):
    assert _read(tmp_path, (MCAP_MAGIC if with_magic else b"") + data) is None


@FUZZ
@given(fraction=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_logs_are_refused(tmp_path, valid_log, fraction):
    cut = valid_log[: int(fraction * len(valid_log))]
    assert _read(tmp_path, cut) is None  # a truncated log never reads as a complete one


@FUZZ
@given(fraction=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_logs_read_partially_when_allowed(tmp_path, valid_log, fraction):
    result = _read(tmp_path, valid_log[: int(fraction * len(valid_log))], allow_truncated=True)
    if result is not None:  # what it reads is a prefix of the full log (its clock only goes forward)
        reader, _ = result
        assert reader.truncated_at is not None
        partial = [(m.topic, m.data) for m in reader.messages()]
        full = [(m.topic, m.data) for m in _read(tmp_path, valid_log, "original.mcap")[0].messages()]
        assert partial == full[: len(partial)]


@FUZZ
@given(bit=st.integers(min_value=0))
def test_bit_flips_are_caught_or_harmless(tmp_path, valid_log, bit):
    flipped = bytearray(valid_log)
    bit %= len(valid_log) * 8
    flipped[bit // 8] ^= 1 << (bit % 8)
    result = _read(tmp_path, bytes(flipped))
    if result is not None:  # a flip that reads must not have changed what was logged
        original = _read(tmp_path, valid_log, "original.mcap")
        assert _same(result[0], original[0])


@FUZZ
@given(start=st.integers(min_value=0), junk=st.binary(min_size=1, max_size=64))
def test_overwritten_spans_raise_only_log_errors(tmp_path, valid_log, start, junk):
    start %= len(valid_log)
    damaged = valid_log[:start] + junk + valid_log[start + len(junk):]
    result = _read(tmp_path, damaged)
    if result is not None:
        assert _same(result[0], _read(tmp_path, valid_log, "original.mcap")[0])
