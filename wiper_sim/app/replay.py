"""Replay of a recorded run through the pipeline (`replay_log`); on the twin, see app/replay_twin.py.

`replay_log(path)` rebuilds the scenario from /run/scenario and the stage frame from the log, and runs the same
trial code (`trial.run.run_on_devices`) over replay devices that serve back, in call order, what the recorded
run measured (poses, wrenches, frames bit-exact from PNG, humidifier state, clock times). A twin log also holds
its scoring truth (/truth/*; record/truth.py), so the replay scores as the live run did: the replayed record
equals the recorded one except for the timing fields (TIMING_KEYS). A hardware log has no truth: the replay
scores without it (the truth fields None), as the live hardware run did.

A log cut short (its writer killed: no summary, no footer, a chunk cut in the middle), opened with
`open_log(path, allow_truncated=True)`, replays as far as it goes: the recorded calls are those of its complete
messages (a stream stop whose frames the cut left incomplete is left out, and so is the truth, which a twin run
writes after the trial), the trial runs over them in order, and the first call past the last recorded one raises
LogEnded inside the trial (so does every later call; the clock reads the time of the log's last message from
then on). The record keeps what the trial had computed by then, its status says where the log ended
("truncated: the log ends at /arm/command call #4210 (servo) in the wipe phase (40 %), 41.873 s into the run;
cut at byte 30912512"), and "log_truncated" (cut_info, plus where the replay ended) says what came back. A call
that differs from the recorded one is still a ReplayDivergence: only a trial that has made every recorded call
runs out of log. `replay_twin` on a cut log drives the twin to the log's last complete message and says so.

Every problem with the log raises `LogError` naming the file and the byte offset or topic.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from wiper_sim.config import Scenario, ScenarioError, flatten, load_scenario, schema_keys
from wiper_sim.record import (
    LogError,
    RecordedTruth,
    ReplayArm,
    ReplayCamera,
    ReplayClock,
    ReplayHumidifier,
    ReplayScript,
    ReplaySession,
    RunData,
    RunLogReader,
    from_json,
    open_replay,
    to_json,
)
from wiper_sim.robot.devices import Devices
from wiper_sim.robot.layout import world_T_stage_for
from wiper_sim.trial.run import run_on_devices

# Fields of a result record that measure the computer, not the trial: they differ between any two runs.
TIMING_KEYS = ("wall_time_s", "perception_ms_per_frame", "phase_wall_s", "render_ms_per_frame", "capture_ms_per_frame",
               "render_frames")
# Topics every replay through the pipeline needs.
REPLAY_TOPICS = ("/run/scenario", "/clock", "/arm/tool_pose", "/arm/command")


# --------------------------------------------------------------------------------------------- the log's scenario


def scenario_from_dict(data: dict, source: str = "/run/scenario") -> Scenario:
    """The Scenario of a logged `Scenario.to_dict()`; every value validated by the schema. Keys the current
    schema lacks raise LogError naming `source`; keys the log lacks keep their defaults (see missing_keys)."""
    flat = flatten(data)
    known = schema_keys()
    unknown = sorted(k for k in flat if k not in known)
    if unknown:
        raise LogError(f"{source}: the logged scenario has keys this version does not know: {unknown[:8]}")
    try:
        scenario = load_scenario(None, flat)
    except ScenarioError as exc:
        raise LogError(f"{source}: the logged scenario does not validate: {exc.key} = {exc.value!r}: "
                       f"{exc.allowed}") from None
    scenario.source = source
    return scenario


def missing_keys(data: dict) -> list[str]:
    """Schema keys a logged scenario does not set (their defaults are used)."""
    flat = flatten(data)
    return sorted(k for k in schema_keys() if k not in flat)


def _world_T_stage(reader: RunLogReader, scenario: Scenario) -> np.ndarray:
    """The stage frame the recorded trial used: the logged "world_T_stage" event, else the scenario's."""
    for event in reader.events():
        if event.name == "world_T_stage":
            pose = np.array(event.data.get("world_T_stage"), dtype=float)
            if pose.shape != (4, 4) or not np.isfinite(pose).all():
                raise LogError(f"{reader.path}: /run/event world_T_stage at seq {event.seq} is not a finite 4x4 "
                               f"pose: {str(event.data)[:80]}")
            return pose
    return world_T_stage_for(scenario)


def open_log(path, *, allow_truncated: bool = False) -> RunLogReader:
    """The log, checked whole on opening, with the topics a replay needs (LogError otherwise). With
    `allow_truncated` a log cut short opens too (`reader.truncated_at` says where it was cut) if it holds what a
    recording writes first, the scenario and the camera's info; a complete log opens as without it."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such log file")
    reader = RunLogReader(path, allow_truncated=allow_truncated)
    cut = "" if reader.truncated_at is None else f" (the log was cut short: {_cut_text(reader)})"
    try:
        reader.require(*(REPLAY_TOPICS if not cut else REPLAY_TOPICS[:1]))
    except LogError as exc:
        raise LogError(f"{exc}{cut}") from None
    if not reader.topics.get("/camera/frame") and not reader.topics.get("/camera/info"):
        raise LogError(f"{path}: topic /camera/frame is missing (no frames and no /camera/info to replay a camera "
                       f"from; the log has {sorted(reader.topics)}){cut}")
    return reader


def log_scenario(reader: RunLogReader) -> Scenario:
    """The recorded run's scenario (LogError naming the file if it cannot be rebuilt)."""
    return scenario_from_dict(reader.scenario(), f"{reader.path}: /run/scenario")


# --------------------------------------------------------------------------------------------- a log cut short


def _cut_text(reader: RunLogReader) -> str:
    """What the reader says was cut, without its '(truncated log?)' guess."""
    return (reader.truncation or f"at byte {reader.truncated_at}").replace(" (truncated log?)", "")


def cut_info(reader: RunLogReader) -> dict | None:
    """Where a log read with allow_truncated was cut and what came back (None for a complete log): the byte
    offset and file size, the reader's words, the number of complete messages, and the last of them (topic, seq,
    t_s: seconds into the run)."""
    if reader.truncated_at is None:
        return None
    last = reader.last_message()
    return {"cut_at_byte": int(reader.truncated_at), "file_bytes": int(reader.size), "cut": _cut_text(reader),
            "messages": int(sum(reader.topics.values())),
            "last_message": None if last is None else {"topic": last.topic, "seq": int(last.data["seq"]),
                                                       "t_s": float(last.data["t_s"])},
            "result_in_log": "/run/result" in reader.topics}


def cut_line(reader: RunLogReader) -> str:
    """One line saying where a log was cut and what came back (for the command's stderr)."""
    info = cut_info(reader)
    last = info["last_message"]
    what = "nothing" if last is None else (f"{info['messages']} complete messages, the last on {last['topic']} "
                                          f"(seq {last['seq']}) at {last['t_s']:.3f} s into the run")
    tail = ("; its data is whole (the result is in it)" if info["result_in_log"] else
            "; replaying what is there")
    return f"{reader.path}: the log was cut short at byte {info['cut_at_byte']} of {info['file_bytes']}: {what}{tail}"


class LogEnded(RuntimeError):
    """The replayed trial asked for a call after the last one a log cut short holds: the replay ends there.
    `phase` is the trial phase (and fraction done) it had reached."""

    def __init__(self, topic: str, index: int, asked: str, phase: tuple[str, float] | None):
        self.topic, self.index, self.asked, self.phase = topic, index, asked, phase
        super().__init__(f"the log ends before {topic} call #{index}: {asked}")

    def again(self) -> LogEnded:
        return LogEnded(self.topic, self.index, self.asked, self.phase)

    def where(self, t_s: float) -> str:
        call = self.asked.split("(", 1)[0]
        phase = "" if self.phase is None else f" in the {self.phase[0]} phase ({100 * self.phase[1]:.0f} %)"
        return f"{self.topic} call #{self.index} ({call}){phase}, {t_s:.3f} s into the run"


class _CutScript(ReplayScript):
    """The recorded calls of a log cut short, in strict call order. Once the trial has made every one of them,
    its next call raises LogEnded, and so does every call after it (where a complete log's script raises
    ReplayDivergence); a call that differs from the recorded one before that is a ReplayDivergence as ever.
    `phase` is the trial's progress, kept up to date by the devices' progress callback."""

    def __init__(self, data: RunData, end_t_s: float):
        super().__init__(data, strict_order=True)
        self.end_t_s = end_t_s
        self.ended: LogEnded | None = None
        self.phase: tuple[str, float] | None = None

    def past_the_end(self, topic: str, asked: str) -> bool:
        if self.ended is None and self.position >= len(self.order):
            self.ended = LogEnded(topic, self.cursor[topic], asked, self.phase)
        return self.ended is not None

    def next(self, topic: str, asked: str):
        if self.past_the_end(topic, asked):
            raise self.ended.again()
        return super().next(topic, asked)

    def progress(self, phase: str, fraction: float) -> None:
        if self.ended is None:
            self.phase = (phase, float(fraction))


class _CutClock(ReplayClock):
    """A replay clock over a _CutScript: past the log's end, now() reads the time of its last message (so that a
    trial's closing time reads still come), and wait() raises LogEnded."""

    def now(self) -> float:
        if self.script.past_the_end("/clock", "now()"):
            return self.script.end_t_s
        return super().now()


def complete_calls(data: RunData) -> tuple[RunData, list[str]]:
    """The recorded calls of a cut log that a replay can serve: a stream stop whose frames the cut left
    incomplete (they are logged after the stop call) is left out. Returns the data and what was left out."""
    dropped, streams = [], []
    for s in data.streams:
        if s.command == "stop" and s.n_frames is not None:
            got = sum(1 for f in data.frames if f.source == "stream" and f.call_index == s.call_index)
            if got != s.n_frames:
                dropped.append(f"/camera/stream stop call {s.call_index} (seq {s.seq}): {got} of its {s.n_frames} "
                               f"frames are before the cut")
                continue
        streams.append(s)
    return dataclasses.replace(data, streams=streams), dropped


def _cut_session(data: RunData, end_t_s: float) -> ReplaySession:
    """open_replay's devices over a cut log's calls (see _CutScript)."""
    script = _CutScript(data, end_t_s)
    has_camera = bool(data.camera_info or any(f.has_frame for f in data.frames))
    return ReplaySession(arm=ReplayArm(None, script=script),
                         camera=ReplayCamera(None, script=script) if has_camera else None,
                         humidifier=ReplayHumidifier(None, script=script), clock=_CutClock(None, script=script),
                         script=script)


def _cut_truth(reader: RunLogReader) -> tuple[RecordedTruth | None, str]:
    """The ground truth of a cut log, if the cut spared all of it (a twin run writes it after the trial)."""
    try:
        truth = RecordedTruth.from_reader(reader)
    except LogError as exc:
        return None, f"the log's ground truth is cut ({exc}); scored without it"
    if truth is None:
        return None, "the log holds no ground truth (a twin run writes it after the trial); scored without it"
    return truth, "the log's ground truth is whole"


def _frames_served(script: ReplayScript) -> int:
    """How many frames the replayed trial was given: one per frame() call, a stream's frames per stop call."""
    stops = script.queues["/camera/stream"][: script.cursor["/camera/stream"]]
    served = {s.call_index for s in stops if s.command == "stop"}
    streamed = sum(1 for f in script.data.frames if f.source == "stream" and f.has_frame and f.call_index in served)
    return script.cursor["/camera/frame"] + streamed


def _cut_outcome(outcome, script: _CutScript, info: dict, dropped: list[str], truth_note: str) -> None:
    """Say in the record where the replay of a cut log ended (see the module docstring)."""
    record = outcome.record
    ended = script.ended
    trial_status = record["status"]
    cut = f"cut at byte {info['cut_at_byte']}"
    trial = "" if trial_status == "ok" else f"; the replayed trial: {trial_status}"
    if ended is not None:
        record["status"] = f"truncated: the log ends at {ended.where(script.end_t_s)}; {cut}"
        if trial_status.startswith("error: LogEnded"):
            record.pop("traceback", None)
    elif script.position < len(script.order):
        record["status"] = (f"truncated: the replayed trial stopped after {script.position} of the log's "
                            f"{len(script.order)} recorded calls{trial}; {cut}")
    elif not info["result_in_log"]:
        record["status"] = (f"truncated: the log ends after the trial's last device call, before its "
                            f"/run/result{trial}; {cut}")
    info.update(ended_at=None if ended is None else {
        "topic": ended.topic, "call_index": ended.index, "asked": ended.asked,
        "phase": None if ended.phase is None else ended.phase[0],
        "phase_fraction": None if ended.phase is None else ended.phase[1]},
        trial_status=trial_status, calls_replayed=int(script.position), calls_in_log=len(script.order),
        frames_replayed=_frames_served(script), left_out=dropped, truth=truth_note)
    record["log_truncated"] = info


# --------------------------------------------------------------------------------------------- replay_log


def replay_log(path, reader: RunLogReader | None = None, *, allow_truncated: bool = False):
    """The recorded trial run again over its log: a TrialOutcome whose record equals the recorded one (but for
    TIMING_KEYS). `outcome.extras` holds "recorded" (the log's /run/result or None), "differences" (see
    compare_records), "truth" (whether the log had ground truth), "unused_calls" and "defaulted_keys".

    A log cut short (a reader opened with allow_truncated, or `allow_truncated` here) replays as far as it goes
    (see the module docstring): the record's status says where it ended and record["log_truncated"] what came
    back; "differences" leave "log_truncated" out."""
    reader = reader or open_log(path, allow_truncated=allow_truncated)
    scenario = log_scenario(reader)
    world_T_stage = _world_T_stage(reader, scenario)
    info = cut_info(reader)
    if info is None:
        truth = RecordedTruth.from_reader(reader)
        session = open_replay(reader)
    else:
        truth, truth_note = _cut_truth(reader)
        data, dropped = complete_calls(reader.data())
        last = info["last_message"]
        session = _cut_session(data, last["t_s"] if last else 0.0)
    if session.camera is None:
        raise LogError(f"{reader.path}: topic /camera/info is missing: no camera to replay")
    devices = Devices(session.arm, session.humidifier, session.camera, session.clock)
    if info is not None:
        devices.progress = session.script.progress
    outcome = run_on_devices(devices, scenario, world_T_stage, truth)
    recorded = reader.data().result
    outcome.extras.update(truth=truth is not None)
    if info is not None:
        _cut_outcome(outcome, session.script, info, dropped, truth_note)
    outcome.extras.update(recorded=recorded, unused_calls=session.remaining(),
                          defaulted_keys=missing_keys(reader.scenario()),
                          differences=None if recorded is None else compare_records(
                              recorded, outcome.record, TIMING_KEYS + ("log_truncated",)))
    return outcome


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _diff(a, b, where: str, out: list[str]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                out.append(f"{where}{key}: only in the {'replayed' if key in b else 'recorded'} record")
            else:
                _diff(a[key], b[key], f"{where}{key}.", out)
    elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        for i, (x, y) in enumerate(zip(a, b)):
            _diff(x, y, f"{where}[{i}].", out)
    elif not _same(a, b):
        out.append(f"{where.rstrip('.')}: recorded {str(a)[:80]}, replayed {str(b)[:80]}")


def compare_records(recorded: dict, replayed: dict, ignore=TIMING_KEYS) -> list[str]:
    """Where two result records differ (one line per field), after both pass through the log's JSON form;
    the `ignore` keys (timings) are left out. An empty list: the same record."""
    a = from_json(to_json({k: v for k, v in recorded.items() if k not in ignore}))
    b = from_json(to_json({k: v for k, v in replayed.items() if k not in ignore}))
    out: list[str] = []
    _diff(a, b, "", out)
    return out


# --------------------------------------------------------------------------------------------- replay_twin
