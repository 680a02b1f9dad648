"""The physical cell's description: one small YAML file, parsed and checked (CellConfig).

The cell YAML (every section optional except where a real device needs it; lengths m, angles rad unless named):

    robot:      {stack: iiwa_stack, host: 172.31.1.147, port: 9090, namespace: /iiwa, timeout_s: 2.0,
                 world_T_base: <4x4>}            # default identity: the robot base is the world origin
                # stack: iiwa_stack (ROS 1, default) | lbr_fri_ros2 (ROS 2; namespace default /lbr, and
                #        control_mode: position | joint_impedance | cartesian_impedance, the LBRServer's FRI mode;
                #        command_controller: lbr_joint_position_command_controller | forward_position_controller;
                #        cartesian_stiffness: {translational_n_per_m: 1500 | [x, y, z], rotational_nm_per_rad: 200 |
                #        [x, y, z]}, the LBRServer's, with control_mode: cartesian_impedance only;
                #        admittance_cutoff_hz: 1.0, the host admittance's low-pass, hardware/admittance.py)
    tools:      {nozzle: <4x4>, camera: <4x4>, wiper: <4x4>}   # flange_T_tcp; defaults: NOMINAL_FLANGE_T_TCP
    humidifier: {port: /dev/ttyACM0, baudrate: 115200, watchdog_ms: 1000, timeout_s: 0.5}
    camera:     {device: 0, width: 1280, height: 720, fps: 30, intrinsics: {fx: , fy: , cx: , cy: }}
    stage:      {world_T_stage: <4x4>}           # the calibrated stage; default robot.layout.world_T_stage_for
    safety:     {workspace_min_m: [x, y, z], workspace_max_m: [x, y, z], max_speed_m_per_s: 0.25,
                 force_limit_n: 25.0}
    dry_run:    {start_world_T_flange: <4x4>}   # where the dry run's virtual arm starts

A <4x4> is a row-major list of 4 rows of 4 numbers (metres). Errors name the file, the key and the value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from wiper_sim.geometry import CameraIntrinsics, make_pose
from wiper_sim.hardware.safety import SafetyLimits
from wiper_sim.robot.layout import world_T_stage_for

TOOLS = ("nozzle", "camera", "wiper")
# The gripper's tool frames in its root (= flange) frame, from the EZGripper mount drawing that the twin's
# assets/ezgripper/ezgripper.xml is built to (a test keeps the two equal): nozzle 190 mm out and 60 mm to +y;
# camera 180 mm out, 90 mm to +y, turned 15.255 deg about x (toed in toward -y: its axis passes through
# (0, 0.06, 0.29)); wiper face 210 mm out.
_C, _S = float(np.cos(np.deg2rad(15.2551))), float(np.sin(np.deg2rad(15.2551)))
_NOMINAL_FLANGE_T_TCP = {
    "nozzle": make_pose(np.eye(3), (0.0, 0.060, 0.190)),
    "camera": make_pose(np.array([[1.0, 0.0, 0.0], [0.0, _C, -_S], [0.0, _S, _C]]), (0.0, 0.090, 0.180)),
    "wiper": make_pose(np.eye(3), (0.0, 0.0, 0.210)),
}
# The dry run's virtual start: the flange 0.35 m in front of a stage at x = 0.9 m, the tool's z toward it, y down.
DEFAULT_DRY_START = make_pose(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), (0.55, 0.0, 0.65))

STACKS = ("iiwa_stack", "lbr_fri_ros2")
_LBR_ONLY = ("control_mode", "command_controller", "cartesian_stiffness", "admittance_cutoff_hz")
_SECTIONS = {"robot": {"stack", "host", "port", "namespace", "timeout_s", "world_T_base", *_LBR_ONLY},
             "tools": set(TOOLS),
             "humidifier": {"port", "baudrate", "watchdog_ms", "timeout_s", "keepalive_s"},
             "camera": {"device", "width", "height", "fps", "intrinsics"},
             "stage": {"world_T_stage"},
             "safety": {"workspace_min_m", "workspace_max_m", "max_speed_m_per_s", "force_limit_n"},
             "dry_run": {"start_world_T_flange"}}


def nominal_flange_T_tcp() -> dict[str, np.ndarray]:
    """flange_T_tcp of the nozzle, camera (CV convention: z along the view) and wiper, from the mount drawing."""
    return {k: v.copy() for k, v in _NOMINAL_FLANGE_T_TCP.items()}


class CellConfigError(ValueError):
    """A cell YAML that cannot be used: names the file, the key and the value."""

    def __init__(self, source: str, key: str, value, allowed: str):
        super().__init__(f"{source}: {key} = {str(value)[:120]!r}: {allowed}")
        self.source, self.key, self.value = source, key, value


def _pose(source: str, key: str, value) -> np.ndarray:
    pose = np.array(value, dtype=float) if isinstance(value, list) else None
    if pose is None or pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise CellConfigError(source, key, value, "must be a 4x4 pose: 4 rows of 4 numbers (metres)")
    rotation = pose[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-4) or not np.allclose(pose[3], [0, 0, 0, 1]):
        raise CellConfigError(source, key, value, "the rotation part must be orthonormal and the last row 0 0 0 1")
    return pose


def _number(source: str, key: str, value, lo: float | None = 0.0, integer: bool = False) -> float:
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if not ok or isinstance(value, bool) or (lo is not None and not value > lo):
        kind = "an integer" if integer else "a number"
        raise CellConfigError(source, key, value, f"must be {kind}" + (f" above {lo:g}" if lo is not None else ""))
    return value


def _robot_stack(source: str, robot: dict) -> str:
    """robot.stack (default iiwa_stack), checked with the keys only lbr_fri_ros2 knows."""
    from wiper_sim.hardware.lbr_messages import COMMAND_CONTROLLERS
    from wiper_sim.robot.interfaces import ControlMode

    stack = robot.get("stack", "iiwa_stack")
    if stack not in STACKS:
        raise CellConfigError(source, "robot.stack", stack, "unknown ROS stack; allowed: " + ", ".join(STACKS))
    for key in _LBR_ONLY:
        if key in robot and stack != "lbr_fri_ros2":
            raise CellConfigError(source, f"robot.{key}", robot[key], "only with robot.stack: lbr_fri_ros2")
    modes = [m.value for m in ControlMode]
    if "control_mode" in robot and robot["control_mode"] not in modes:
        raise CellConfigError(source, "robot.control_mode", robot["control_mode"],
                              "the LBRServer's FRI control mode; allowed: " + ", ".join(modes))
    if "command_controller" in robot and robot["command_controller"] not in COMMAND_CONTROLLERS:
        raise CellConfigError(source, "robot.command_controller", robot["command_controller"],
                              "allowed: " + ", ".join(sorted(COMMAND_CONTROLLERS)))
    if "cartesian_stiffness" in robot:
        if robot.get("control_mode") != "cartesian_impedance":
            raise CellConfigError(source, "robot.cartesian_stiffness", robot["cartesian_stiffness"],
                                  "the LBRServer's Cartesian stiffness: only with robot.control_mode: "
                                  "cartesian_impedance")
        robot["cartesian_stiffness"] = _stiffness(source, robot["cartesian_stiffness"])
    if "admittance_cutoff_hz" in robot:
        _number(source, "robot.admittance_cutoff_hz", robot["admittance_cutoff_hz"])
    return stack


def _stiffness(source: str, value):
    """robot.cartesian_stiffness as a CartesianStiffness: each part a positive number or a list of three."""
    from wiper_sim.robot.interfaces import CartesianStiffness

    key = "robot.cartesian_stiffness"
    parts = {"translational_n_per_m": "N/m", "rotational_nm_per_rad": "N·m/rad"}
    if not isinstance(value, dict) or set(value) != set(parts):
        raise CellConfigError(source, key, value, "must be {translational_n_per_m: N/m, rotational_nm_per_rad: "
                                                  "N·m/rad}, each a number or a list of three")
    springs = {}
    for part, unit in parts.items():
        v = value[part]
        items = v if isinstance(v, list) else [v] * 3
        if len(items) != 3:
            raise CellConfigError(source, f"{key}.{part}", v, f"must be a number or a list of three ({unit})")
        springs[part] = tuple(float(_number(source, f"{key}.{part}", x)) for x in items)
    return CartesianStiffness(**springs)


@dataclass
class CellConfig:
    """The parsed cell YAML (see the module docstring); `source` is the file."""

    source: str
    robot: dict = field(default_factory=dict)
    tools: dict = field(default_factory=dict)
    humidifier: dict = field(default_factory=dict)
    camera: dict = field(default_factory=dict)
    world_T_stage: np.ndarray | None = None
    limits: SafetyLimits = field(default_factory=SafetyLimits)
    dry_start: np.ndarray = field(default_factory=lambda: DEFAULT_DRY_START.copy())

    @classmethod
    def load(cls, path) -> CellConfig:
        path = Path(path)
        source = str(path)
        if not path.is_file():
            raise CellConfigError(source, "file", source, "no such cell configuration file")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise CellConfigError(source, "<yaml>", str(exc).splitlines()[0], "not valid YAML") from None
        if not isinstance(data, dict):
            raise CellConfigError(source, "<top level>", data, "must be a mapping of sections")
        for section, body in data.items():
            if section not in _SECTIONS:
                raise CellConfigError(source, section, body, "unknown section; allowed: " + ", ".join(_SECTIONS))
            if not isinstance(body, dict):
                raise CellConfigError(source, section, body, "must be a mapping")
            for key in body:
                if key not in _SECTIONS[section]:
                    raise CellConfigError(source, f"{section}.{key}", body[key],
                                          "unknown key; allowed: " + ", ".join(sorted(_SECTIONS[section])))
        return cls._parse(source, data)

    @classmethod
    def _parse(cls, source: str, data: dict) -> CellConfig:
        cfg = cls(source)
        cfg.robot = dict(data.get("robot", {}))
        if "world_T_base" in cfg.robot:
            cfg.robot["world_T_base"] = _pose(source, "robot.world_T_base", cfg.robot["world_T_base"])
        if "port" in cfg.robot:
            _number(source, "robot.port", cfg.robot["port"], integer=True)
        cfg.robot["stack"] = _robot_stack(source, cfg.robot)
        cfg.tools = nominal_flange_T_tcp()
        for tcp, value in data.get("tools", {}).items():
            cfg.tools[tcp] = _pose(source, f"tools.{tcp}", value)
        cfg.humidifier = dict(data.get("humidifier", {}))
        cfg.camera = dict(data.get("camera", {}))
        for key in ("width", "height"):
            if key in cfg.camera:
                _number(source, f"camera.{key}", cfg.camera[key], integer=True)
        if "fps" in cfg.camera:
            _number(source, "camera.fps", cfg.camera["fps"])
        stage = data.get("stage", {})
        if "world_T_stage" in stage:
            cfg.world_T_stage = _pose(source, "stage.world_T_stage", stage["world_T_stage"])
        safety = data.get("safety", {})
        try:
            cfg.limits = SafetyLimits(**{k: tuple(v) if isinstance(v, list) else v for k, v in safety.items()})
        except (TypeError, ValueError) as exc:
            raise CellConfigError(source, "safety", safety, str(exc)) from None
        if "start_world_T_flange" in data.get("dry_run", {}):
            cfg.dry_start = _pose(source, "dry_run.start_world_T_flange", data["dry_run"]["start_world_T_flange"])
        return cfg

    def intrinsics(self) -> CameraIntrinsics | None:
        """The camera calibration from camera.intrinsics (fx, fy, cx, cy px), or None (a nominal 60° view)."""
        k = self.camera.get("intrinsics")
        if k is None:
            return None
        if not isinstance(k, dict) or set(k) != {"fx", "fy", "cx", "cy"}:
            raise CellConfigError(self.source, "camera.intrinsics", k, "must be {fx, fy, cx, cy} in pixels")
        for name, value in k.items():
            _number(self.source, f"camera.intrinsics.{name}", value)
        return CameraIntrinsics(int(self.camera.get("width", 1280)), int(self.camera.get("height", 720)),
                                float(k["fx"]), float(k["fy"]), float(k["cx"]), float(k["cy"]))

    def stage_for(self, scenario) -> np.ndarray:
        """The calibrated stage frame, else the twin's nominal one for the scenario."""
        if self.world_T_stage is not None:
            return self.world_T_stage.copy()
        return world_T_stage_for(scenario)
