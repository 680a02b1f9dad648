"""The run-log format: its topics, their JSON schemas, and the constants that mark a file as a run log.

A run log is an MCAP file whose channels carry JSON messages (message encoding "json") described by JSON schemas
(schema encoding "jsonschema"), so Foxglove and the `mcap` CLI can open it. Every message carries `seq` (one
counter per log: the order in which the trial made its calls) and `t_s` (the run's Clock, seconds since the run
start); the MCAP log time is `t_s` in nanoseconds. Poses are 4x4 `world_T_<tcp>` matrices in metres, stored
row-major as 16 numbers; wrenches are force (N) and torque (N·m) in the tcp frame; joint angles are rad.
Non-finite floats are stored as {"$float": "nan" | "inf" | "-inf"} so that the files stay standard JSON.

Topics (see TOPIC_SCHEMAS for the schemas):
  /run/scenario  the scenario (a dict)            /run/event   free-form events (phase start/end, errors)
  /run/result    the result record (a dict)       /clock       Clock.now() results and Clock.wait() calls
  /arm/tool_pose tool_pose() results              /arm/joint_state  joint_positions() results
  /arm/wrench    wrench() results                 /arm/command      servo() set-points and stop()
  /arm/control_mode  set_control_mode() calls     /humidifier/state on(), off() and is_on reads
  /camera/info   intrinsics and rate (foxglove.CameraCalibration-compatible)
  /camera/frame  per frame: stamp, world_T_cam, intrinsics, exposure, meta, image shape
  /camera/image  per frame: the image (foxglove.CompressedImage-compatible, base64 PNG or JPEG `data`)
  /camera/stream start_stream() and stop_stream() calls
  /arm/state     not a trial call: joint angles and wrench sampled by RecordingArm at the start and after every
                 servo()/stop() (the joint trajectory for `wiper-sim replay --twin`)
  /truth/angles, /truth/normal, /truth/mist_mask, /truth/ink_alpha, /truth/contact_force, /truth/reality
                 a twin run's scoring ground truth, written after the trial (wiper_sim/record/truth.py)
"""

from __future__ import annotations

from wiper_sim.robot.interfaces import ControlMode

LOG_FORMAT = "wiper_sim.run_log"  # the "format" of the "wiper_sim" metadata record that marks a run log
LOG_VERSION = "1"
MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first (and last) eight bytes of every MCAP file

# --------------------------------------------------------------------------------------------------------------
# Schemas (JSON Schema, draft 2020-12)

_NUM = {"oneOf": [{"type": "number"},
                  {"type": "object", "properties": {"$float": {"enum": ["nan", "inf", "-inf"]}},
                   "required": ["$float"]}]}
_OPT_NUM = {"oneOf": [_NUM, {"type": "null"}]}
_POSE = {"type": ["array", "null"], "items": _NUM, "minItems": 16, "maxItems": 16,
         "description": "4x4 world_T_x in metres, row-major"}
_STR = {"type": "string"}
_OPT_STR = {"type": ["string", "null"]}
_INT = {"type": "integer"}
_INTRINSICS = {"type": "object", "description": "pinhole intrinsics in pixels",
               "properties": {k: (_INT if k in ("width", "height") else _NUM)
                              for k in ("width", "height", "fx", "fy", "cx", "cy")},
               "required": ["width", "height", "fx", "fy", "cx", "cy"]}
_TIME = {"type": "object", "properties": {"sec": _INT, "nsec": _INT}, "required": ["sec", "nsec"]}


def _schema(title: str, props: dict, required: list[str] | None = None) -> dict:
    base = {"seq": {**_INT, "description": "call order within the log"},
            "t_s": {**_NUM, "description": "run clock, seconds since the run start"},
            "error": {**_OPT_STR, "description": "the backend's exception where the call raised"}}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": {**base, **props}, "required": ["seq", "t_s", *(required or list(props))]}


def _vec(n: int, unit: str) -> dict:
    return {"type": ["array", "null"], "items": _NUM, "minItems": n, "maxItems": n, "description": unit}


TOPIC_SCHEMAS: dict[str, tuple[str, dict]] = {
    "/run/scenario": ("wiper_sim.Scenario", _schema("scenario", {"scenario": {"type": "object"}})),
    "/run/event": ("wiper_sim.Event", _schema("event", {"name": _STR, "data": {"type": "object"}})),
    "/run/result": ("wiper_sim.Result", _schema("result", {"result": {"type": "object"}})),
    "/clock": ("wiper_sim.ClockCall", _schema("clock call", {"call": {"enum": ["now", "wait"]},
                                                              "duration_s": _OPT_NUM}, ["call"])),
    "/arm/tool_pose": ("wiper_sim.ToolPose", _schema("tool pose", {"tcp": _STR, "world_T_tcp": _POSE})),
    "/arm/joint_state": ("wiper_sim.JointState", _schema("joint state", {
        "names": {"type": "array", "items": _STR}, "positions_rad": {"type": ["array", "null"], "items": _NUM}})),
    "/arm/wrench": ("wiper_sim.Wrench", _schema("wrench in the tcp frame", {
        "tcp": _STR, "force_n": _vec(3, "N"), "torque_nm": _vec(3, "N·m")})),
    "/arm/command": ("wiper_sim.ArmCommand", _schema("arm command", {
        "kind": {"enum": ["servo", "stop"]}, "tcp": _OPT_STR, "world_T_tcp": _POSE, "duration_s": _OPT_NUM},
        ["kind"])),
    "/arm/control_mode": ("wiper_sim.ControlMode", _schema("control mode", {
        "mode": {"enum": [m.value for m in ControlMode]}, "ros_id": _INT,
        "stiffness": {"type": ["object", "null"]},
        "served_as": {**_OPT_STR, "description": "how a backend with a fixed mode served the request "
                                                 "(lbr_fri_ros2: hardware/fri_modes.py); absent where as asked"}},
        ["mode", "ros_id", "stiffness"])),
    "/humidifier/state": ("wiper_sim.HumidifierState", _schema("humidifier", {
        "command": {"enum": ["on", "off", "query"]}, "intensity": _OPT_NUM, "is_on": {"type": ["boolean", "null"]}})),
    "/camera/info": ("foxglove.CameraCalibration", _schema("camera calibration", {
        "timestamp": _TIME, "frame_id": _STR, "width": _INT, "height": _INT, "distortion_model": _STR,
        "D": {"type": "array", "items": _NUM}, "K": _vec(9, "px"), "R": _vec(9, ""), "P": _vec(12, "px"),
        "intrinsics": _INTRINSICS, "fps": _NUM})),
    "/camera/frame": ("wiper_sim.CameraFrame", _schema("camera frame metadata", {
        "source": {"enum": ["frame", "stream"]}, "call_index": _INT, "frame_index": _INT, "stamp_s": _OPT_NUM,
        "world_T_cam": _POSE, "intrinsics": {"oneOf": [_INTRINSICS, {"type": "null"}]}, "exposure_s": _OPT_NUM,
        "meta": {"type": ["object", "null"]},
        "image": {"type": ["object", "null"], "properties": {
            "shape": {"type": "array", "items": _INT}, "dtype": _STR, "format": _STR}}})),
    "/camera/image": ("foxglove.CompressedImage", _schema("compressed image", {
        "timestamp": _TIME, "frame_id": _STR, "format": _STR, "frame_index": _INT,
        "data": {"type": "string", "contentEncoding": "base64"}})),
    "/camera/stream": ("wiper_sim.CameraStream", _schema("camera stream call", {
        "command": {"enum": ["start", "stop"]}, "call_index": _INT, "n_frames": {"type": ["integer", "null"]}},
        ["command", "call_index"])),
    # Not trial calls: the arm's measured state, sampled by RecordingArm when it starts and after every
    # servo()/stop(), so that a log holds the joint trajectory and the wrench even where the trial never asked.
    "/arm/state": ("wiper_sim.ArmState", _schema("arm state after a command", {
        "after": {"enum": ["start", "servo", "stop"]}, "command_seq": {"type": ["integer", "null"]},
        "positions_rad": {"type": ["array", "null"], "items": _NUM}, "tcp": _STR,
        "force_n": _vec(3, "N"), "torque_nm": _vec(3, "N·m")}, ["after", "positions_rad", "tcp"])),
    # Ground truth of a twin run (scoring only; see wiper_sim/record/truth.py). Hardware logs have none.
    "/truth/angles": ("wiper_sim.TruthAngles", _schema("true plate angles", {
        "azimuth_deg": _NUM, "elevation_deg": _NUM})),
    "/truth/normal": ("wiper_sim.TruthNormal", _schema("true plate normal, stage frame", {
        "normal_stage": _vec(3, "unit vector")})),
    "/truth/mist_mask": ("wiper_sim.TruthMistMask", _schema("true mist mask of one frame", {
        "frame_index": {**_INT, "description": "the frame's meta['index'] (the simulated camera's counter)"},
        "shape": {"type": "array", "items": _INT}, "format": _STR,
        "data": {"type": "string", "contentEncoding": "base64", "description": "PNG, 0 or 255 per pixel"}})),
    "/truth/ink_alpha": ("wiper_sim.TruthInkAlpha", _schema("true wiped fraction, per ink_alpha_pct() call", {
        "calls": {"type": "array", "items": _OPT_NUM, "description": "%"}, "final": _OPT_NUM})),
    "/truth/contact_force": ("wiper_sim.TruthContactWrench", _schema("true contact wrench, per call", {
        "tcp": {"type": "array", "items": _STR},
        "wrench": {"type": "array", "items": _vec(6, "N, N·m"), "description": "fx fy fz tx ty tz per call"}})),
    "/truth/reality": ("wiper_sim.TruthReality", _schema("the reality profile's drawn errors (sim/reality.py)", {
        "reality": {"type": "object", "description": "as result.json's `reality` section"}})),
}
TOPICS = tuple(TOPIC_SCHEMAS)
JOINT_NAMES = ("a1", "a2", "a3", "a4", "a5", "a6", "a7")
