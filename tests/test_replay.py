"""Record a twin trial, replay it through the pipeline (the same record) and on the twin (small differences);
bad logs and existing outputs give one clear line and exit 2, writing nothing."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap")

from wiper_sim import cli  # noqa: E402
from wiper_sim.config import load_scenario  # noqa: E402
from wiper_sim.geometry import CameraIntrinsics  # noqa: E402
from wiper_sim.record import RecordedTruth, RunLog, RunLogReader  # noqa: E402
from wiper_sim.app.replay import TIMING_KEYS, compare_records, replay_log, scenario_from_dict  # noqa: E402

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
# A twin trial at reduced cost: a 640x360 camera and one wiping round trip (about 40 s here).
# The ideal cell: the replay's bounds below were measured on it (the realistic webcam's noise and MJPEG add ~0.3 DN
# to every frame's difference); tests/test_reality.py replays a realistic trial and checks its record.
CHEAP = ["reality.profile=ideal", "camera.width=640", "camera.height=360", "wipe.round_trips=1"]


def _replay_cli(*argv: str) -> int:
    args = cli.build_parser().parse_args(["replay", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def twin_log(tmp_path_factory):
    """A recorded twin trial: (log path, the live record)."""
    from wiper_sim.app.twin import run_trial

    folder = tmp_path_factory.mktemp("twin_log")
    scenario = load_scenario(SCENARIOS / "paper_mirror.yaml", CHEAP)
    outcome = run_trial(scenario, record_path=folder / "trial.mcap")
    return folder / "trial.mcap", outcome.record


def _without_timings(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in TIMING_KEYS}


def test_twin_log_holds_the_truth_and_the_arm_state(twin_log):
    path, live = twin_log
    reader = RunLogReader(path)
    topics = reader.topics
    for topic in ("/truth/angles", "/truth/normal", "/truth/mist_mask", "/truth/ink_alpha", "/truth/contact_force",
                  "/arm/state", "/run/result"):
        assert topic in topics, topic
    # one state sample at the start and one after every servo/stop
    assert topics["/arm/state"] == topics["/arm/command"] + 1
    truth = RecordedTruth.from_reader(reader)
    assert truth.angles_deg() == (live["azimuth_true_deg"], live["elevation_true_deg"])
    if live.get("alpha_true_pct") is not None:
        assert truth.alpha_final_pct == pytest.approx(live["alpha_true_pct"])
    assert scenario_from_dict(reader.scenario()).to_dict() == reader.scenario()


def test_the_live_record_says_where_its_wall_time_went(twin_log):
    """phase_wall_s has every phase of a full trial and adds up to wall_time_s; the twin's frames carry their render
    times (tests/test_phase_times.py has the rest; nothing here depends on how fast this computer is)."""
    _, live = twin_log
    assert live["status"] == "ok"
    phases = live["phase_wall_s"]
    assert list(phases) == ["approach", "reference_scan", "spray", "scan", "estimate", "wipe", "score"]
    assert all(v > 0.0 for v in phases.values())
    assert sum(phases.values()) == pytest.approx(live["wall_time_s"], rel=0.03)
    # every frame the trial kept: the start-pose reference, the dry scan's, the scan's and the scoring looks
    assert live["render_frames"] > live["n_frames"]
    assert 0.0 < live["render_ms_per_frame"] <= live["capture_ms_per_frame"]


def test_replay_gives_exactly_the_live_record(twin_log, tmp_path):
    path, live = twin_log
    out = tmp_path / "replay"
    rc = _replay_cli(str(path), "--out", str(out))
    replayed = json.loads((out / "result.json").read_text())
    assert compare_records(live, replayed) == []
    # the estimates, F-scores and α themselves, not only "no differences found"
    live_json = json.loads(json.dumps(live, default=float))
    assert _without_timings(replayed) == _without_timings(live_json)
    for key in ("azimuth_est_deg", "mist_fscore", "frame_fscores", "frame_ious", "normal_error_deg", "alpha_pct",
                "alpha_true_pct", "force_max_n", "force_in_band_frac"):
        assert replayed[key] == live_json[key], key
    assert live["mist_fscore"] is not None and live["estimates"]["model"]["azimuth_deg"] is not None
    assert rc == (0 if live["status"] == "ok" else 1)

    # result.json is never replaced without --force, and the refusal comes before any work
    before = (out / "result.json").read_bytes()
    assert _replay_cli(str(path), "--out", str(out)) == 2
    assert (out / "result.json").read_bytes() == before
    (out / "result.json").write_text("{}")
    _replay_cli(str(path), "--out", str(out), "--force")
    assert compare_records(live, json.loads((out / "result.json").read_text())) == []


def test_a_log_without_truth_is_scored_without_it(twin_log, tmp_path):
    """A hardware log has no /truth/*: the truth fields come out None, everything else as recorded."""
    path, live = twin_log
    stripped = tmp_path / "no_truth.mcap"
    reader = RunLogReader(path)
    with RunLog(stripped, clock=None) as log:
        for m in sorted(reader.messages(), key=lambda m: m.data["seq"]):
            if not m.topic.startswith("/truth/"):
                data = dict(m.data)
                seq, t_s = data.pop("seq"), data.pop("t_s")
                log._seq = seq
                log.write(m.topic, data, t_s)
    outcome = replay_log(stripped)
    record = outcome.record
    assert outcome.extras["truth"] is False and outcome.extras["unused_calls"] == {}
    assert any(d.startswith("mist_fscore") for d in outcome.extras["differences"])
    assert record["azimuth_true_deg"] is None and record.get("mist_fscore") is None
    assert record["alpha_true_pct"] is None and record["normal_error_deg"] is None
    assert record["azimuth_est_deg"] == live["azimuth_est_deg"]
    assert record["alpha_pct"] == live["alpha_pct"]


def test_twin_replay_reports_small_finite_differences(twin_log, tmp_path):
    path, _ = twin_log
    out = tmp_path / "twin"
    assert _replay_cli(str(path), "--out", str(out), "--twin") == 0
    report = json.loads((out / "twin_report.json").read_text())
    forces, images = report["forces"], report["images"]
    assert forces["n_samples"] > 1000
    assert math.isfinite(forces["rms_force_diff_n"]) and math.isfinite(forces["max_force_diff_n"])
    # The same trial on the same twin (twin_log's trial, deterministic). Before the replay re-enacted the control
    # mode (at 000c155): rms difference 0.280 N of an rms recorded force of 2.258 N (12.4 %), rms f_z 0.199 N,
    # contact samples (|f| > 1 N) rms 0.67 N of 5.5 N: the recorded run wiped in Cartesian impedance (1500 N/m) and
    # the replay followed its joint angles in joint position control, a few tenths of a mm off them against the
    # pad's 2000 N/m. Now the Cartesian-impedance phases replay the recorded set-points and stiffness through the
    # twin's impedance law (sim/joint_replay.py), measured at the force branch: 5652 samples, rms 0.058 N of
    # 2.145 N (2.7 %), rms f_z 0.005 N; the largest, 2.63 N, is in a joint-control move as before. Bounds about
    # twice the measured, and the 10 % on the contact samples. Images: 219 frames, mean |difference|
    # 0.67 DN (largest frame 1.54 DN), PSNR 37.4 dB mean, 31.8 dB the worst frame; camera position 0.30 mm mean,
    # 0.88 mm largest (at 000c155); after the blur fix (sim/camera.advance_pose) PSNR 33.9 dB mean, 29.5 dB worst,
    # mean |difference| 0.82 DN (largest 1.62 DN). The bounds leave about 1.5 times those.
    assert forces["rms_force_diff_n"] < 0.05 * forces["rms_recorded_force_n"]
    assert forces["n_contact_samples"] > 500
    assert forces["rms_contact_force_diff_n"] < 0.1 * forces["rms_recorded_contact_force_n"]
    assert forces["rms_fz_diff_n"] < 0.03 and forces["max_force_diff_n"] < 4.0
    assert images["n_frames"] > 50
    assert all(math.isfinite(f["mean_abs_diff_dn"]) for f in images["frames"])
    assert images["mean_abs_diff_dn"]["mean"] < 1.0 and images["mean_abs_diff_dn"]["max"] < 2.5
    assert images["psnr_db"]["mean"] > 31.5 and images["psnr_db"]["min"] > 27.7
    assert images["camera_pose_diff_mm"]["mean"] < 0.5 and images["camera_pose_diff_mm"]["max"] < 1.5
    before = (out / "twin_report.json").read_bytes()
    assert _replay_cli(str(path), "--out", str(out), "--twin") == 2
    assert (out / "twin_report.json").read_bytes() == before


# ---------------------------------------------------------------------------------------------------------------
# Bad input: one line naming the file and the offset or topic, exit 2, nothing written


class _Clock:
    t = 0.0

    def now(self):
        return self.t


def _small_log(path, topics=("/run/scenario", "/clock", "/arm/tool_pose")):
    with RunLog(path, _Clock()) as log:
        if "/run/scenario" in topics:
            log.scenario(load_scenario().to_dict())
        for k in range(200):
            if "/clock" in topics:
                log.write("/clock", {"call": "now", "duration_s": None}, t_s=k * 0.01)
            if "/arm/tool_pose" in topics:
                log.write("/arm/tool_pose", {"tcp": "flange", "world_T_tcp": np.eye(4).reshape(16)}, t_s=k * 0.01)
    return path


def _bad_input(capsys, tmp_path, log, *expected):
    out = tmp_path / "out"
    assert _replay_cli(str(log), "--out", str(out)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(log) in err, err
    for text in expected:
        assert text in err, err
    assert not out.exists()
    return err


def test_truncated_log(tmp_path, capsys):
    good = _small_log(tmp_path / "good.mcap")
    cut = tmp_path / "cut.mcap"
    data = good.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    _bad_input(capsys, tmp_path, cut, "truncated", "at byte")


def test_corrupted_log(tmp_path, capsys):
    good = _small_log(tmp_path / "good.mcap")
    bad = tmp_path / "bad.mcap"
    data = bytearray(good.read_bytes())
    middle = len(data) // 3
    data[middle:middle + 16] = bytes(b ^ 0x5A for b in data[middle:middle + 16])
    bad.write_bytes(bytes(data))
    _bad_input(capsys, tmp_path, bad, "at byte")


def test_logs_of_other_formats(tmp_path, capsys):
    png = tmp_path / "picture.mcap"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    _bad_input(capsys, tmp_path, png, "not an MCAP file", "PNG")
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not a log\n")
    _bad_input(capsys, tmp_path, text, "not an MCAP file")
    from mcap.writer import Writer

    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        channel = writer.register_channel("/chatter", "json", schema)
        writer.add_message(channel, log_time=0, data=b"{}", publish_time=0)
        writer.finish()
    _bad_input(capsys, tmp_path, foreign, "not a wiper_sim run log", "/chatter")
    _bad_input(capsys, tmp_path, tmp_path / "nowhere.mcap", "no such log file")


def test_missing_topic(tmp_path, capsys):
    log = _small_log(tmp_path / "partial.mcap")
    _bad_input(capsys, tmp_path, log, "topic /arm/command is missing")
    no_scenario = _small_log(tmp_path / "no_scenario.mcap", topics=("/clock",))
    _bad_input(capsys, tmp_path, no_scenario, "topic /run/scenario is missing")


def test_twin_replay_needs_the_arm_state(tmp_path, capsys):
    log = tmp_path / "old.mcap"
    with RunLog(log, _Clock()) as run:
        run.scenario(load_scenario().to_dict())
        run.write("/clock", {"call": "now", "duration_s": None}, t_s=0.0)
        run.write("/arm/tool_pose", {"tcp": "flange", "world_T_tcp": np.eye(4).reshape(16)}, t_s=0.0)
        run.write("/arm/command", {"kind": "stop", "tcp": None, "world_T_tcp": None, "duration_s": None}, t_s=0.0)
        run.camera_info(CameraIntrinsics.from_fovy(64, 48, 60.0), 30.0)
    out = tmp_path / "out"
    assert _replay_cli(str(log), "--out", str(out), "--twin") == 2
    err = capsys.readouterr().err
    assert "/arm/state" in err and str(log) in err and not out.exists()


def test_a_scenario_key_this_version_does_not_know(tmp_path):
    data = load_scenario().to_dict()
    data["plate"]["colour"] = "red"
    from wiper_sim.record import LogError

    with pytest.raises(LogError, match="plate.colour"):
        scenario_from_dict(data, "some.mcap: /run/scenario")
    data = load_scenario().to_dict()
    data["plate"]["azimuth_deg"] = 500.0
    with pytest.raises(LogError, match="plate.azimuth_deg"):
        scenario_from_dict(data, "some.mcap: /run/scenario")


def test_copied_log_replays_from_anywhere(twin_log, tmp_path):
    """The log is self-contained: a copy elsewhere replays to the same record (no reference to the live run)."""
    path, live = twin_log
    copy = tmp_path / "elsewhere" / "copy.mcap"
    copy.parent.mkdir()
    shutil.copy(path, copy)
    reader = RunLogReader(copy)
    assert reader.result()["status"] == live["status"]
