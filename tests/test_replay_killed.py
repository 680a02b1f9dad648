"""A recorded run SIGKILLed part-way, after the spray, then `wiper-sim replay`: one line on stderr says where the
log was cut, the trial replays until the recorded calls run out, result.json says it was truncated and keeps
what had been computed, and the replay exits 1 (an incomplete run; 2 is for logs that cannot be replayed).

- test_a_killed_twin_run_replays_up_to_the_cut: a real cheap twin trial (`wiper-sim run ... --record`) in a child
  process, killed at a seeded random point of its scan, estimate or wipe phases (read off its progress bars on
  stderr), then `wiper-sim replay` in-process; 25 s here on an idle machine, 50-90 s under a load of 7 on 2 cores.
- test_a_killed_dry_run_recording_replays_up_to_the_cut: the fast variant: the same trial over the dry run's
  stand-in devices (no MuJoCo; a stand-in stream of noise frames), recorded with open_run_log and killed at a
  seeded random tick after the spray; a few seconds.
- the slow ones (-m slow): more kill points, and `--twin` on a killed log.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap")

from wiper_sim import cli  # noqa: E402
from wiper_sim.record import LogError, ReplayCamera, RunLogReader  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CHEAP = ["--set", "camera.width=640", "--set", "camera.height=360", "--set", "wipe.round_trips=1"]
# Where a kill may land: a phase of the trial after the spray (its progress bar's name on stderr), and a delay
# after that bar first shows. One seeded choice per test run, so that CI kills at the same place every time.
KILL_PHASES = ("scan", "estimate", "wipe: look", "wipe")
SEED = 20240611


def _replay_cli(*argv: str) -> int:
    args = cli.build_parser().parse_args(["replay", *argv])
    return args.func(args)


def _digest(image) -> str:
    image = np.ascontiguousarray(image)
    return hashlib.sha256(image.tobytes() + str((image.shape, image.dtype)).encode()).hexdigest()


@pytest.fixture
def served_frames(monkeypatch):
    """The digests of the frames the replay devices hand the trial, in call order."""
    served: list[str] = []
    frame, stop_stream = ReplayCamera.frame, ReplayCamera.stop_stream

    def recording_frame(self):
        f = frame(self)
        served.append(_digest(f.image))
        return f

    def recording_stop(self):
        frames = stop_stream(self)
        served.extend(_digest(f.image) for f in frames)
        return frames

    monkeypatch.setattr(ReplayCamera, "frame", recording_frame)
    monkeypatch.setattr(ReplayCamera, "stop_stream", recording_stop)
    return served


class _StderrWatcher:
    """Reads a child's stderr (tqdm bars, separated by \\r) in a thread; `wait_for(phase)` blocks until the bar
    named `phase` has shown."""

    def __init__(self, stream):
        self.text = ""
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        while True:
            chunk = os.read(stream.fileno(), 4096)
            if not chunk:
                return
            with self._lock:
                self.text += chunk.decode("utf-8", "replace")

    def phases(self) -> list[str]:
        with self._lock:
            text = self.text
        names = []
        for line in re.split(r"[\r\n]", text):
            name = line.split("|", 1)[0].strip()
            if "|" in line and (not names or names[-1] != name):
                names.append(name)
        return names

    def wait_for(self, phase: str, child: subprocess.Popen, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if phase in self.phases():
                return True
            if child.poll() is not None:
                return False
            time.sleep(0.02)
        return False


def _kill_twin_run(tmp_path: Path, seed: int) -> tuple[Path, str, float, list[str]]:
    """A cheap recorded twin trial, SIGKILLed `delay` s after the progress bar of a seeded random phase after the
    spray first shows. Returns the log, the phase, the delay and the phases the child had shown."""
    rng = random.Random(seed)
    phase, delay = rng.choice(KILL_PHASES), round(rng.uniform(0.2, 2.0), 2)
    log = tmp_path / "killed.mcap"
    child = subprocess.Popen(
        [sys.executable, "-m", "wiper_sim.cli", "run", "scenarios/paper_mirror.yaml", *CHEAP, "--record", str(log),
         "--out", str(tmp_path / "live")], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(REPO)})
    watcher = _StderrWatcher(child.stderr)
    try:
        reached = watcher.wait_for(phase, child, timeout_s=240)
        assert reached, f"the run never showed the {phase!r} bar: {watcher.phases()} (rc {child.poll()})"
        time.sleep(delay)
        assert child.poll() is None, f"the run ended before the kill ({phase} + {delay} s): {watcher.phases()}"
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=30) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    return log, phase, delay, watcher.phases()


def _check_killed_replay(log: Path, out: Path, capsys, served: list[str], rc: int) -> tuple[dict, RunLogReader]:
    """What every replay of a killed log must give (see the module docstring); returns result.json's record and
    the cut log's reader."""
    with pytest.raises(LogError, match=r"truncated log\?"):
        RunLogReader(log)  # a strict read refuses it, as before
    reader = RunLogReader(log, allow_truncated=True)
    cut = reader.truncated_at
    last = reader.last_message()

    # one line on stderr names the cut: the byte, the messages that came back, the last one
    err_lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err_lines) == 1, err_lines
    line = err_lines[0]
    assert line.startswith(f"wiper-sim replay: {log}: the log was cut short at byte {cut} of {log.stat().st_size}")
    assert f"{sum(reader.topics.values())} complete messages, the last on {last.topic} (seq {last.data['seq']})" \
           in line and "replaying what is there" in line
    assert rc == 1  # an incomplete run: it replayed, but it is not the whole trial

    record = json.loads((out / "result.json").read_text())
    info = record["log_truncated"]
    # the log ends at a call of the trial, or (a kill while the trial computed after its last call) after them
    assert re.fullmatch(rf"truncated: the log ends (at |after the trial's last device call).*; cut at byte {cut}",
                        record["status"]), record["status"]
    assert (info["ended_at"] is not None) == record["status"].startswith("truncated: the log ends at ")
    assert "traceback" not in record  # the end of the log is not an error of the trial
    assert info["cut_at_byte"] == cut and info["messages"] == sum(reader.topics.values())
    assert info["last_message"] == {"topic": last.topic, "seq": last.data["seq"], "t_s": last.data["t_s"]}
    assert info["result_in_log"] is False
    # The trial made every recorded call, each checked against the recording in strict call order, and asked for
    # more: what the log holds is the start of what the run did, none of it skipped or reordered.
    assert info["calls_replayed"] == info["calls_in_log"] > 0
    assert record["sim_time_s"] == pytest.approx(last.data["t_s"] - reader.data().clock[0].t_s)

    # the frames the trial was given are the log's own frames, bit-exact, in call order, and only those
    data = reader.data()
    dropped = {int(re.search(r"stop call (\d+)", d).group(1)) for d in info["left_out"]}
    stops = {s.call_index for s in data.streams if s.command == "stop" and s.call_index not in dropped}
    logged = [f for f in data.frames if f.has_frame and (f.source == "frame" or f.call_index in stops)]
    assert info["frames_replayed"] == len(served) == len(logged)
    assert served == [_digest(f.frame.image) for f in logged]
    return record, reader


def _check_fields_kept(record: dict, reader: RunLogReader) -> None:
    """A twin replay whose log holds the scan's frames (paper_mirror's second stream: the first is the reference
    scan) has the scan's estimate, from every one of them; one whose log ends before has none."""
    info = record["log_truncated"]
    left_out = {int(re.search(r"stop call (\d+)", d).group(1)) for d in info["left_out"]}
    scan_stop = [s for s in reader.data().streams if s.command == "stop" and s.call_index == 1]
    if scan_stop and 1 not in left_out:
        assert record["n_frames"] == scan_stop[0].n_frames > 0
        assert record["estimates"]["model"]["n_valid_frames"] > 0 and record["azimuth_est_deg"] is not None
        assert record["wipe_normal_source"].startswith("estimate")  # what the wiping was to go along
    else:
        assert record["azimuth_est_deg"] is None and record.get("n_frames") is None


def test_a_killed_twin_run_replays_up_to_the_cut(tmp_path, capsys, served_frames):
    log, phase, delay, shown = _kill_twin_run(tmp_path, SEED)
    assert "spray" in shown and shown.index(phase) > shown.index("spray")  # killed after the spray
    out = tmp_path / "replay"
    rc = _replay_cli(str(log), "--out", str(out))
    record, reader = _check_killed_replay(log, out, capsys, served_frames, rc)
    info = record["log_truncated"]
    # the log holds the spray whole (the humidifier went off) and ends at or before the phase of the kill
    assert [h.command for h in reader.data().humidifier][:2] == ["on", "off"]
    order = ["approach", "reference scan", "spray", "scan", "estimate", "wipe: look", "wipe"]
    assert info["ended_at"] is not None  # a twin run is killed long before its last device call
    assert order.index(info["ended_at"]["phase"]) <= order.index(phase), (info["ended_at"], phase, delay)
    _check_fields_kept(record, reader)
    assert record["azimuth_true_deg"] is None and "scored without it" in info["truth"]  # the truth comes last


# --------------------------------------------------------------------------------------------- the fast variant

_DRY_RUN_KILLED = """
import os, signal, sys
import numpy as np
from wiper_sim.app.recording import open_run_log
from wiper_sim.config import load_scenario
from wiper_sim.hardware.dry_run import dry_run_devices
from wiper_sim.robot.interfaces import Frame
from wiper_sim.robot.layout import world_T_stage_for
from wiper_sim.trial.run import run_on_devices

path, kill_at = sys.argv[1], int(sys.argv[2])
scenario = load_scenario("scenarios/paper_mirror.yaml", ["camera.width=160", "camera.height=96"])
devices, raw = dry_run_devices(None, scenario)
camera, started = devices.camera, []

def start_stream():
    started.append(len(raw.setpoints))
    camera.start_stream()

def stop_stream():  # a stand-in stream: noise frames, one per 20 set-points of the stream
    camera.stop_stream()
    k = camera.intrinsics
    rng = np.random.default_rng(len(started))
    return [Frame(rng.integers(0, 256, (k.height, k.width, 3), dtype=np.uint8), sp.t_s, raw.tool_pose("camera"),
                  k, meta={"index": i}) for i, sp in enumerate(raw.setpoints[started[-1]::20])]

class Camera:
    intrinsics = property(lambda self: camera.intrinsics)
    fps = property(lambda self: camera.fps)
    frame = staticmethod(camera.frame)
    start_stream = staticmethod(start_stream)
    stop_stream = staticmethod(stop_stream)

devices.camera = Camera()
ticks = []

def progress(phase, fraction):  # killed at the kill_at-th progress report after the spray
    if phase not in ("approach", "reference scan", "spray"):
        ticks.append(phase)
        if len(ticks) >= kill_at:
            print(phase, flush=True)
            os.kill(os.getpid(), signal.SIGKILL)

devices.progress = progress
world_T_stage = world_T_stage_for(scenario)
log, recorded = open_run_log(path, devices, scenario, world_T_stage)
run_on_devices(recorded, scenario, world_T_stage)
log.close()
print("not killed", len(ticks), flush=True)
"""


def _kill_dry_run(tmp_path: Path, seed: int) -> tuple[Path, str]:
    log = tmp_path / "killed_dry.mcap"
    kill_at = random.Random(seed).randrange(1, 320)  # the scan reports ~300 ticks, then the estimate
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(_DRY_RUN_KILLED), str(log), str(kill_at)],
                          cwd=REPO, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert done.returncode == -signal.SIGKILL, (done.stdout, done.stderr[-2000:])
    return log, done.stdout.strip()


def test_a_killed_dry_run_recording_replays_up_to_the_cut(tmp_path, capsys, served_frames):
    log, phase = _kill_dry_run(tmp_path, SEED)
    assert phase in ("scan", "estimate")
    out = tmp_path / "replay"
    rc = _replay_cli(str(log), "--out", str(out))
    record, reader = _check_killed_replay(log, out, capsys, served_frames, rc)
    ended = record["log_truncated"]["ended_at"]
    assert ended is None or ended["phase"] in ("spray", "scan", "estimate"), ended

    # result.json is never replaced without --force, and the refusal comes before any work
    assert _replay_cli(str(log), "--out", str(out)) == 2
    assert "exists; pass --force" in capsys.readouterr().err


def test_a_log_cut_before_its_scenario_or_camera_is_bad_input(tmp_path, capsys):
    """Cut before anything a replay can use: the one clear LogError line, exit 2, nothing written."""
    from wiper_sim.geometry import CameraIntrinsics
    from wiper_sim.record import RunLog

    class Clock:
        t = 0.0

        def now(self):
            self.t += 1e-3
            return self.t

    full = tmp_path / "full.mcap"
    with RunLog(full, Clock()) as log:
        log.event("world_T_stage", world_T_stage=np.eye(4))  # flushed: on disk before the scenario
        before_scenario = full.stat().st_size
        log.scenario({"name": "x"})
        log.flush()
        after_scenario = full.stat().st_size
        log.camera_info(CameraIntrinsics.from_fovy(64, 48, 60.0), 30.0)
    data = full.read_bytes()
    for name, size, match in [("no_scenario", before_scenario, "topic /run/scenario is missing"),
                              ("no_camera", after_scenario, "topic /camera/frame is missing")]:
        cut = tmp_path / f"{name}.mcap"
        cut.write_bytes(data[:size])
        out = tmp_path / f"out_{name}"
        assert _replay_cli(str(cut), "--out", str(out)) == 2
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(err) == 1 and match in err[0] and "the log was cut short" in err[0], err
        assert not out.exists()


# --------------------------------------------------------------------------------------------- slow ones


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(4))
def test_killed_twin_runs_at_more_points_replay_and_drive_the_twin(tmp_path, capsys, served_frames, seed):
    log, phase, delay, shown = _kill_twin_run(tmp_path, seed)
    out = tmp_path / "replay"
    rc = _replay_cli(str(log), "--out", str(out))
    record, reader = _check_killed_replay(log, out, capsys, served_frames, rc)
    _check_fields_kept(record, reader)

    # --twin: the twin follows the log as far as it goes, and says so
    rc = _replay_cli(str(log), "--out", str(out), "--twin")
    assert rc == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "the log was cut short" in err[0]
    report = json.loads((out / "twin_report.json").read_text())
    assert report["log_truncated"]["cut_at_byte"] == reader.truncated_at
    assert report["notes"][0].startswith("the log was cut short") and "as far as it goes" in report["notes"][0]
    commands_after_servo = sum(1 for s in reader.data().commands if s.kind == "servo")
    assert 0 < report["forces"]["n_samples"] <= commands_after_servo
