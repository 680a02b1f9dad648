"""The run-log reader on logs that a crash cut short, on messages out of log-time order, and on a log that changes
under an open reader."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap")

from log_clocks import TickingClock  # noqa: E402
from wiper_sim.geometry import CameraIntrinsics, make_pose  # noqa: E402
from wiper_sim.record import LogError, RunLog, RunLogReader  # noqa: E402
from wiper_sim.robot.interfaces import Frame  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
INTRINSICS = CameraIntrinsics.from_fovy(64, 48, 60.0)



def _image(k: int) -> np.ndarray:
    return np.random.default_rng(k).integers(0, 256, (48, 64, 3), dtype=np.uint8)


def _write_samples(log: RunLog, n: int, frames_every: int = 0) -> None:
    rng = np.random.default_rng(1)
    for k in range(n):
        log.write("/arm/wrench", {"tcp": "wiper", "force_n": rng.normal(size=3), "torque_nm": rng.normal(size=3)})
        if frames_every and k % frames_every == 0:
            log.frame(Frame(_image(k), 1e-3 * k, make_pose(translation=(k, 0, 0)), INTRINSICS, meta={"k": k}),
                      "frame", k // frames_every)


def _last_chunk(path: Path) -> tuple[int, int]:
    """(offset, length) of the last chunk of a complete log, from its summary."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    last = max(chunks, key=lambda c: c.chunk_start_offset)
    return last.chunk_start_offset, last.chunk_length


def test_a_log_cut_inside_a_chunk_gives_back_the_complete_messages_before_the_cut(tmp_path):
    path = tmp_path / "full.mcap"
    with RunLog(path, TickingClock()) as log:
        log.event("start")
        _write_samples(log, 4000, frames_every=100)  # one chunk of ~1 MiB: several zstd blocks
    full = RunLogReader(path)
    offset, length = _last_chunk(path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: offset + int(length * 0.8)])  # as a crash in the middle of a write leaves it

    with pytest.raises(LogError, match=rf"record 0x06 \(CHUNK\) is cut short.*truncated log\?.*allow_truncated=True.*"
                                       rf"at byte {offset} of"):
        RunLogReader(cut)
    partial = RunLogReader(cut, allow_truncated=True)
    assert partial.truncated_at == offset
    got = [(m.topic, m.data) for m in partial.messages()]
    want = [(m.topic, m.data) for m in full.messages()]
    chunk_messages = sum(1 for m in full.messages() if m.offset == offset)
    assert len(got) > len(want) - chunk_messages  # messages of the cut chunk came back ...
    assert got == want[: len(got)] and len(got) < len(want)  # ... those before the cut, and only those
    assert f"the cut chunk gave {len(got) - (len(want) - chunk_messages)} complete messages" in partial.truncation
    frames = partial.frames()  # the frames of the cut chunk decode too, streamed or one by one
    assert 0 < len(frames) < len(full.frames())
    for sample, frame in zip(partial.data().frames, frames):
        k = frame.meta["k"]
        assert np.array_equal(frame.image, _image(k)) and np.array_equal(sample.frame.image, _image(k))


_KILLED_WRITER = """
import os, signal, sys
import numpy as np
from wiper_sim.record import RunLog

class Clock:
    t = 0.0
    def now(self):
        self.t += 1e-3
        return self.t

log = RunLog(sys.argv[1], Clock())
log.scenario({"name": "killed"})
for phase in range(3):
    log.event("phase_start", phase=phase)
    for k in range(200):
        log.write("/arm/wrench", {"tcp": "wiper", "force_n": [phase, k, 0.0], "torque_nm": [0.0, 0.0, 0.0]})
log.event("last_flush")
for k in range(50):  # in the chunk being built when the process dies: never on disk
    log.write("/arm/wrench", {"tcp": "wiper", "force_n": [9.0, k, 0.0], "torque_nm": [0.0, 0.0, 0.0]})
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_writer_leaves_a_log_that_reads_up_to_its_last_flush(tmp_path):
    path = tmp_path / "killed.mcap"
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(_KILLED_WRITER), str(path)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == -signal.SIGKILL, done.stderr
    with pytest.raises(LogError, match=r"the file ends before the footer \(truncated log\?\)"):
        RunLogReader(path)
    reader = RunLogReader(path, allow_truncated=True)
    assert reader.truncated_at == path.stat().st_size and "at byte" in reader.truncation
    assert reader.scenario() == {"name": "killed"}
    assert [e.name for e in reader.events()] == ["phase_start"] * 3 + ["last_flush"]
    forces = [tuple(w.wrench[:2]) for w in reader.wrenches()]
    assert forces == [(float(p), float(k)) for p in range(3) for k in range(200)]


def test_messages_come_in_log_time_order_across_chunks(tmp_path):
    path = tmp_path / "order.mcap"
    with RunLog(path, TickingClock(), chunk_size=256) as log:  # many chunks
        for k in range(60):
            log.write("/run/event", {"name": f"e{k}", "data": {}}, t_s=(60 - k) // 2)  # backwards, ties in pairs
    reader = RunLogReader(path)
    names = [m.data["name"] for m in reader.messages("/run/event")]
    expected = sorted((f"e{k}" for k in range(60)), key=lambda n: ((60 - int(n[1:])) // 2, int(n[1:])))
    assert names == expected
    assert [e.name for e in reader.events()] == [f"e{k}" for k in range(60)]  # data() stays in call order


def test_a_log_that_changes_under_an_open_reader_is_refused(tmp_path):
    path = tmp_path / "changing.mcap"
    with RunLog(path, TickingClock()) as log:
        _write_samples(log, 10, frames_every=5)
    reader = RunLogReader(path)
    sample = reader.data().frames[0]
    with RunLog(path, TickingClock(), overwrite=True) as log:
        _write_samples(log, 30)
    with pytest.raises(LogError, match="has changed since it was opened"):
        list(reader.messages())
    with pytest.raises(LogError, match="has changed since it was opened"):
        sample.frame
