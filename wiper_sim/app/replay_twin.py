"""A recorded run on the twin (`replay_twin`).

`replay_twin(path)` builds the twin for the log's scenario and drives its arm as the run did, in the recorded
control mode (/arm/control_mode): in joint impedance through the recorded joint trajectory (/arm/state, sampled
after every servo), in Cartesian impedance through the recorded set-points (/arm/command) and the recorded
stiffness with the twin's impedance law; the recorded humidifier and camera calls at their places in the call
order. It reports how the twin's estimated wrench and camera images differ from the recorded ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from wiper_sim.app.replay import complete_calls, cut_info, log_scenario, open_log
from wiper_sim.record import LogError, RunLogReader
from wiper_sim.sim.backend import SimBackend
from wiper_sim.sim.joint_replay import JointReplayer

CONTACT_FORCE_N = 1.0  # a recorded wrench sample above this (|f|, N) counts as in contact


@dataclass
class _ArmState:
    seq: int
    t_s: float
    after: str
    command_seq: int | None
    q: np.ndarray | None
    force_n: np.ndarray | None


def _arm_states(reader: RunLogReader) -> list[_ArmState]:
    """The recorded /arm/state samples in call order (LogError if the log has none)."""
    reader.require("/arm/state")
    states = []
    for m in sorted(reader.messages("/arm/state"), key=lambda m: m.data["seq"]):
        d = m.data
        try:
            q = None if d.get("positions_rad") is None else np.array(d["positions_rad"], float).reshape(-1)
            f = None if d.get("force_n") is None else np.array(d["force_n"], float).reshape(3)
            states.append(_ArmState(int(d["seq"]), float(d["t_s"]), str(d["after"]), d.get("command_seq"), q, f))
        except (KeyError, TypeError, ValueError) as exc:
            raise LogError(f"{reader.path}: malformed message on /arm/state at byte {m.offset}: {exc}") from None
    if not states or states[0].q is None:
        raise LogError(f"{reader.path}: /arm/state has no starting joint angles to put the twin's arm at")
    return states


def image_difference(recorded: np.ndarray, twin: np.ndarray) -> dict:
    """Mean absolute difference (DN, 0..255) and PSNR (dB) of two uint8 images of one shape."""
    if recorded.shape != twin.shape:
        return {"mean_abs_diff_dn": None, "psnr_db": None, "note": f"shapes differ: {recorded.shape} vs {twin.shape}"}
    diff = recorded.astype(np.float64) - twin.astype(np.float64)
    mse = float(np.mean(diff ** 2))
    psnr = math.inf if mse == 0 else 10.0 * math.log10(255.0 ** 2 / mse)
    return {"mean_abs_diff_dn": float(np.mean(np.abs(diff))), "psnr_db": psnr}


@dataclass
class _TwinRun:
    """What the twin produced while following the log: wrench samples and frames, paired with the recorded."""

    force_pairs: list = field(default_factory=list)   # (t_s, recorded force (3,), twin force (3,))
    frame_rows: list = field(default_factory=list)    # one comparison (_compare_frames) per recorded frame
    notes: list = field(default_factory=list)


def _compare_frames(rec, twin) -> dict:
    """A recorded frame against the twin's: stamps, camera pose difference, image difference (numbers only, so
    that no image outlives its comparison: a long log's frames are decoded one at a time)."""
    row = {"recorded_stamp_s": float(rec.stamp_s), "twin_stamp_s": float(twin.stamp_s),
           "recorded_index": rec.meta.get("index"),
           "pose_diff_mm": float(np.linalg.norm(rec.world_T_cam[:3, 3] - twin.world_T_cam[:3, 3]) * 1000.0)}
    row.update(image_difference(np.asarray(rec.image), np.asarray(twin.image)))
    return row


def _compare_stream(recorded_samples: list, twin: list) -> list[dict]:
    """Each recorded stream frame (decoded now, one at a time) against the twin frame nearest in time."""
    if not twin:
        return []
    stamps = np.array([f.stamp_s for f in twin])
    rows = []
    for sample in recorded_samples:
        rec = sample.frame
        rows.append(_compare_frames(rec, twin[int(np.argmin(np.abs(stamps - rec.stamp_s)))]))
    return rows


def _drive_twin(reader: RunLogReader, backend, states: list[_ArmState]) -> _TwinRun:
    """Walk the recorded calls in call order and do to the twin what moved the world: control-mode switches, servo
    (joint control: to the recorded joint angles after it; Cartesian impedance: the recorded set-point through the
    impedance law), stop, clock waits, humidifier on/off, camera frames and streams."""
    data = reader.data()
    run = _TwinRun()
    joints = JointReplayer(backend.arm, states[0].q)
    after_command = {s.command_seq: s for s in states if s.command_seq is not None}
    stream_frames = {}
    for f in data.frames:
        if f.source == "stream" and f.has_frame:
            stream_frames.setdefault(f.call_index, []).append(f)
    calls = sorted([(c.seq, "command", c) for c in data.commands] + [(c.seq, "clock", c) for c in data.clock]
                   + [(h.seq, "humidifier", h) for h in data.humidifier] + [(s.seq, "stream", s) for s in data.streams]
                   + [(f.seq, "frame", f) for f in data.frames if f.source == "frame"]
                   + [(m.seq, "control_mode", m) for m in data.control_modes], key=lambda x: x[0])
    for _, kind, call in calls:
        if call.error is not None:
            run.notes.append(f"seq {call.seq}: the recorded {kind} call raised ({call.error}); skipped")
            continue
        if kind == "control_mode":
            joints.set_control_mode(call.mode, call.stiffness)
        elif kind == "command":
            state = after_command.get(call.seq)
            if call.kind == "stop":
                joints.stop()
            elif call.kind == "servo":
                if joints.impedance and call.world_T_tcp is not None:
                    joints.servo(call.world_T_tcp, call.duration_s, call.tcp)
                    if state is not None and state.force_n is not None:
                        run.force_pairs.append((backend.world.time, state.force_n, backend.arm.wrench("wiper")[:3]))
                elif state is None or state.q is None:
                    joints.hold(call.duration_s)
                else:
                    joints.go(state.q, call.duration_s)
                    if state.force_n is not None:
                        run.force_pairs.append((backend.world.time, state.force_n, backend.arm.wrench("wiper")[:3]))
        elif kind == "clock" and call.call == "wait":
            joints.hold(call.duration_s)
        elif kind == "humidifier":
            if call.command == "on":
                backend.humidifier.on(call.intensity)
            elif call.command == "off":
                backend.humidifier.off()
        elif kind == "stream":
            if call.command == "start":
                backend.camera.start_stream()
            else:
                run.frame_rows += _compare_stream(stream_frames.get(call.call_index, []), backend.camera.stop_stream())
        elif kind == "frame" and call.has_frame:
            run.frame_rows.append(_compare_frames(call.frame, backend.camera.frame()))
    return run


def _finite(values) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(v)]


def _summary(values: list[float]) -> dict:
    if not values:
        return {"mean": None, "min": None, "max": None}
    return {"mean": float(np.mean(values)), "min": float(np.min(values)), "max": float(np.max(values))}


def _force_report(pairs: list) -> dict:
    if not pairs:
        return {"n_samples": 0, "rms_force_diff_n": None, "max_force_diff_n": None}
    rec = np.array([p[1] for p in pairs])
    twin = np.array([p[2] for p in pairs])
    d = np.linalg.norm(rec - twin, axis=1)
    return {"n_samples": int(len(pairs)), "rms_force_diff_n": float(np.sqrt(np.mean(d ** 2))),
            "max_force_diff_n": float(d.max()), "rms_recorded_force_n": float(np.sqrt(np.mean(np.sum(rec ** 2, 1)))),
            "rms_twin_force_n": float(np.sqrt(np.mean(np.sum(twin ** 2, 1)))),
            "rms_fz_diff_n": float(np.sqrt(np.mean((rec[:, 2] - twin[:, 2]) ** 2)))} | _contact_report(rec, twin, d)


def _contact_report(rec: np.ndarray, twin: np.ndarray, d: np.ndarray) -> dict:
    """The same over the samples in contact (a recorded |f| above CONTACT_FORCE_N)."""
    sel = np.linalg.norm(rec, axis=1) > CONTACT_FORCE_N
    if not sel.any():
        return {"n_contact_samples": 0, "rms_contact_force_diff_n": None, "rms_recorded_contact_force_n": None}
    return {"n_contact_samples": int(sel.sum()), "rms_contact_force_diff_n": float(np.sqrt(np.mean(d[sel] ** 2))),
            "rms_recorded_contact_force_n": float(np.sqrt(np.mean(np.sum(rec[sel] ** 2, 1))))}


def _image_report(frames: list[dict]) -> dict:
    psnr = [f["psnr_db"] for f in frames if f["psnr_db"] is not None]
    return {"n_frames": len(frames),
            "mean_abs_diff_dn": _summary(_finite(f["mean_abs_diff_dn"] for f in frames)),
            "psnr_db": _summary(_finite(psnr)), "n_identical": int(sum(1 for p in psnr if p == math.inf)),
            "camera_pose_diff_mm": _summary(_finite(f["pose_diff_mm"] for f in frames)),
            "frames": frames}


def replay_twin(path, reader: RunLogReader | None = None, *, allow_truncated: bool = False) -> dict:
    """Drive the twin through the log's recorded commands in their control modes and compare (module docstring).

    Returns a JSON-ready report: "forces" (n_samples, rms_force_diff_n, max_force_diff_n, ... in N, over every
    recorded wrench sample after a servo), "images" (per recorded frame at its recorded time: mean absolute
    difference in DN and PSNR in dB against the twin's frame, with summaries; PSNR inf for identical images),
    "log", "scenario", "sim_time_s" and "notes"; for a log cut short (see open_log) also "log_truncated"
    (cut_info), and the first note says how far the twin followed it."""
    reader = reader or open_log(path, allow_truncated=allow_truncated)
    scenario = log_scenario(reader)
    states = _arm_states(reader)
    backend = SimBackend(scenario)
    try:
        run = _drive_twin(reader, backend, states)
        sim_time = backend.world.time
    finally:
        backend.close()
    report = {"log": str(reader.path), "scenario": scenario.name, "seed": scenario.seed, "sim_time_s": sim_time,
              "forces": _force_report(run.force_pairs), "images": _image_report(run.frame_rows),
              "notes": run.notes + ["the twin's arm follows the recorded joint angles in joint position control and "
                                    "the recorded set-points through its Cartesian impedance law where the run "
                                    "used that mode; forces are the estimated wrench at the wiper (N)"]}
    info = cut_info(reader)
    if info is not None:
        last = info["last_message"]
        _, dropped = complete_calls(reader.data())
        report["notes"].insert(0, f"the log was cut short ({info['cut']}): the twin followed it as far as it goes, "
                                  f"to its last complete message ({last['topic']} seq {last['seq']}, "
                                  f"{last['t_s']:.3f} s into the run); what the run did after is not in the log")
        report["notes"][1:1] = [f"{d}: the twin's stream is compared with those only" for d in dropped]
        report["log_truncated"] = info
    return report
