"""The physical cell as a trial's Devices, from one small YAML file; the dry run; a hardware trial.

`HardwareBackend.from_config(path)` builds the iiwa over rosbridge (IiwaRosArm) wrapped in SafeArm, the serial
humidifier (SerialHumidifier) and the gripper camera (OpenCvCamera, posed by the arm's "camera" TCP), with a wall
clock. `hardware_devices(path, enable, dry_run)` is what a run uses: the real devices only with `enable=True`
(the CLI's --i-have-checked-the-cell); with `dry_run=True` stand-ins that move nothing. `dry_run_plan(scenario,
out_dir)` runs the trial's motion planning (approach, reference scan, spray, scan) against DryRunArm and writes
plan.json and plan.png, stopping before perception (a dry run has no images). See docs/hardware.md.

The cell YAML (every section optional except where a real device needs it; lengths m, angles rad unless named):

    robot:      {host: 172.31.1.147, port: 9090, namespace: /iiwa, timeout_s: 2.0,
                 world_T_base: <4x4>}            # default identity: the robot base is the world origin
    tools:      {nozzle: <4x4>, camera: <4x4>, wiper: <4x4>}   # flange_T_tcp; defaults: assets/mjcf/ezgripper.xml
    humidifier: {port: /dev/ttyACM0, baudrate: 115200, watchdog_ms: 1000, timeout_s: 0.5}
    camera:     {device: 0, width: 1280, height: 720, fps: 30, intrinsics: {fx: , fy: , cx: , cy: }}
    stage:      {world_T_stage: <4x4>}           # the calibrated stage; default scene.world_T_stage_for(scenario)
    safety:     {workspace_min_m: [x, y, z], workspace_max_m: [x, y, z], max_speed_m_per_s: 0.25,
                 force_limit_n: 25.0}
    dry_run:    {start_world_T_flange: <4x4>}   # where the dry run's virtual arm starts

A <4x4> is a row-major list of 4 rows of 4 numbers (metres). Errors name the file, the key and the value.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from wiper_sim.geometry import CameraIntrinsics, make_pose
from wiper_sim.hardware.safety import DryRunArm, SafeArm, SafetyLimits, require_hardware_flag
from wiper_sim.robot.interfaces import Frame
from wiper_sim.trial.devices import Devices

ENABLE_FLAG = "--i-have-checked-the-cell"
EZGRIPPER_MJCF = Path(__file__).resolve().parents[2] / "assets" / "mjcf" / "ezgripper.xml"
TOOL_SITES = {"nozzle": "nozzle", "camera": "camera_site", "wiper": "wiper"}
# ezgripper.xml's sites in its root (= flange) frame, for when MuJoCo cannot read the file: nozzle 190 mm out and
# 60 mm to +y; camera 180 mm out, 90 mm to +y, turned 15.255 deg about x (toed in toward -y: its axis passes
# through (0, 0.06, 0.29)); wiper face 210 mm out.
_C, _S = float(np.cos(np.deg2rad(15.2551))), float(np.sin(np.deg2rad(15.2551)))
FALLBACK_TOOLS = {
    "nozzle": make_pose(np.eye(3), (0.0, 0.060, 0.190)),
    "camera": make_pose(np.array([[1.0, 0.0, 0.0], [0.0, _C, -_S], [0.0, _S, _C]]), (0.0, 0.090, 0.180)),
    "wiper": make_pose(np.eye(3), (0.0, 0.0, 0.210)),
}
# The dry run's virtual start: the flange 0.35 m in front of a stage at x = 0.9 m, the tool's z toward it, y down.
DEFAULT_DRY_START = make_pose(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), (0.55, 0.0, 0.65))

_SECTIONS = {"robot": {"host", "port", "namespace", "timeout_s", "world_T_base"},
             "tools": set(TOOL_SITES),
             "humidifier": {"port", "baudrate", "watchdog_ms", "timeout_s", "keepalive_s"},
             "camera": {"device", "width", "height", "fps", "intrinsics"},
             "stage": {"world_T_stage"},
             "safety": {"workspace_min_m", "workspace_max_m", "max_speed_m_per_s", "force_limit_n"},
             "dry_run": {"start_world_T_flange"}}


class CellConfigError(ValueError):
    """A cell YAML that cannot be used: names the file, the key and the value."""

    def __init__(self, source: str, key: str, value, allowed: str):
        super().__init__(f"{source}: {key} = {str(value)[:120]!r}: {allowed}")
        self.source, self.key, self.value = source, key, value


def flange_T_tcp_from_mjcf(path: Path = EZGRIPPER_MJCF) -> dict[str, np.ndarray]:
    """flange_T_tcp of the nozzle, camera (CV convention) and wiper, read from the gripper's MJCF sites."""
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_path(str(path))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
    except Exception:  # no MuJoCo, or a file it cannot read: the documented numbers
        return {k: v.copy() for k, v in FALLBACK_TOOLS.items()}
    root = model.body("ezgripper").id
    world_T_root = make_pose(data.xmat[root].reshape(3, 3), data.xpos[root])
    out = {}
    for tcp, site in TOOL_SITES.items():
        i = model.site(site).id
        out[tcp] = np.linalg.inv(world_T_root) @ make_pose(data.site_xmat[i].reshape(3, 3), data.site_xpos[i])
    return out


# --------------------------------------------------------------------------------------------- the cell YAML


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
        cfg.tools = flange_T_tcp_from_mjcf()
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
        from wiper_sim.scene import world_T_stage_for

        return world_T_stage_for(scenario)


# --------------------------------------------------------------------------------------------- devices


class WallClock:
    """Seconds since construction (monotonic); wait() sleeps."""

    def __init__(self):
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def wait(self, duration_s: float) -> None:
        time.sleep(max(0.0, float(duration_s)))


class HardwareBackend:
    """The real cell's devices: `.arm` (SafeArm over IiwaRosArm), `.humidifier`, `.camera`, `.clock`, and the
    config (`.config`). Construct with `from_config(path)`, only after `require_hardware_flag`; `close()` after."""

    def __init__(self, config: CellConfig, arm, humidifier, camera, clock, raw_arm=None):
        self.config, self.arm, self.humidifier, self.camera, self.clock = config, arm, humidifier, camera, clock
        self._raw_arm = raw_arm

    @classmethod
    def from_config(cls, path, *, enable: bool = False) -> HardwareBackend:
        """Connect to the cell described in `path`; refuses (HardwareNotEnabledError) unless `enable is True`."""
        require_hardware_flag(enable, ENABLE_FLAG)
        config = CellConfig.load(path)
        from wiper_sim.hardware.camera import OpenCvCamera
        from wiper_sim.hardware.humidifier_serial import SerialHumidifier
        from wiper_sim.hardware.iiwa_ros import IiwaRosArm

        if "port" not in config.humidifier:
            raise CellConfigError(config.source, "humidifier.port", None, "the humidifier's serial port is required")
        robot = config.robot
        raw = IiwaRosArm(str(robot.get("host", "localhost")), int(robot.get("port", 9090)),
                         str(robot.get("namespace", "/iiwa")), float(robot.get("timeout_s", 2.0)),
                         flange_T_tcp={k: v for k, v in config.tools.items() if k != "flange"},
                         world_T_base=robot.get("world_T_base"))
        humidifier = camera = None
        try:
            arm = SafeArm(raw, config.limits)
            h = config.humidifier
            humidifier = SerialHumidifier(str(h["port"]), int(h.get("baudrate", 115200)),
                                          float(h.get("timeout_s", 0.5)), float(h.get("keepalive_s", 0.25)),
                                          int(h.get("watchdog_ms", 1000)))
            clock = WallClock()
            c = config.camera
            camera = OpenCvCamera(c.get("device", 0), int(c.get("width", 1280)), int(c.get("height", 720)),
                                  float(c.get("fps", 30.0)), config.intrinsics(), arm=raw, tool="camera", clock=clock)
        except BaseException:
            for device in (camera, humidifier, raw):
                if device is not None:
                    device.close()
            raise
        return cls(config, arm, humidifier, camera, clock, raw)

    def devices(self) -> Devices:
        return Devices(self.arm, self.humidifier, self.camera, self.clock)

    def close(self) -> None:
        """Humidifier off first, then release every device (each closed even if another fails)."""
        for device in (self.humidifier, self.camera, self._raw_arm):
            try:
                if device is self.humidifier:
                    device.off()
                device.close()
            except Exception:
                pass


class DryRunHumidifier:
    """A humidifier that mists nothing: records each on/off with the dry run's time."""

    def __init__(self, clock):
        self.clock = clock
        self.events: list[dict] = []
        self._on = False

    def on(self, intensity: float = 1.0) -> None:
        self._on = True
        self.events.append({"t_s": self.clock.now(), "event": "humidifier_on", "intensity": float(intensity)})

    def off(self) -> None:
        self._on = False
        self.events.append({"t_s": self.clock.now(), "event": "humidifier_off"})

    @property
    def is_on(self) -> bool:
        return self._on


class DryRunClock:
    """The dry run's virtual time: the last planned set-point's time plus any waits (nothing sleeps)."""

    def __init__(self, arm: DryRunArm):
        self.arm = arm
        self.waited_s = 0.0

    def now(self) -> float:
        return (self.arm.setpoints[-1].t_s if self.arm.setpoints else 0.0) + self.waited_s

    def wait(self, duration_s: float) -> None:
        self.waited_s += max(0.0, float(duration_s))


class DryRunCamera:
    """A camera that sees nothing: frames are mid-grey with the planned camera pose; streams return none
    (the trial then reaches perception with no frames, where the dry run stops)."""

    def __init__(self, arm, clock, intrinsics: CameraIntrinsics, fps: float = 30.0):
        self.arm, self.clock, self._intrinsics, self._fps = arm, clock, intrinsics, float(fps)
        self.events: list[dict] = []

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def fps(self) -> float:
        return self._fps

    def frame(self) -> Frame:
        k = self._intrinsics
        pose = self.arm.tool_pose("camera")
        self.events.append({"t_s": self.clock.now(), "event": "frame", "world_T_cam": pose.tolist()})
        return Frame(np.full((k.height, k.width, 3), 128, np.uint8), self.clock.now(), pose, k,
                     meta={"dry_run": True})

    def start_stream(self) -> None:
        self.events.append({"t_s": self.clock.now(), "event": "start_stream"})

    def stop_stream(self) -> list[Frame]:
        self.events.append({"t_s": self.clock.now(), "event": "stop_stream"})
        return []


def dry_run_devices(config: CellConfig | None = None, scenario=None) -> tuple[Devices, DryRunArm]:
    """Stand-ins that move nothing: a DryRunArm (checked by SafeArm against the cell's limits), a humidifier that
    records on/off, a camera that gives grey frames, a virtual clock. Returns the Devices and the DryRunArm."""
    config = config or CellConfig("<defaults>", tools=flange_T_tcp_from_mjcf())
    raw = DryRunArm(start_world_T_flange=config.dry_start.copy(), flange_T_tcp=dict(config.tools))
    clock = DryRunClock(raw)
    intrinsics = config.intrinsics()
    if intrinsics is None:
        width, height = int(config.camera.get("width", 1280)), int(config.camera.get("height", 720))
        if scenario is not None and not config.camera:
            width, height = scenario.camera.width, scenario.camera.height
        intrinsics = CameraIntrinsics.from_fovy(width, height, 60.0)
    camera = DryRunCamera(raw, clock, intrinsics, float(config.camera.get("fps", 30.0)))
    devices = Devices(SafeArm(raw, config.limits), DryRunHumidifier(clock), camera, clock)
    return devices, raw


def hardware_devices(config_path, enable: bool, dry_run: bool, scenario=None) -> Devices:
    """The Devices a hardware run uses: with `dry_run`, the stand-ins of dry_run_devices (nothing moves, no flag
    needed); else the real cell, which needs `enable is True` (HardwareNotEnabledError otherwise)."""
    if dry_run:
        config = CellConfig.load(config_path) if config_path is not None else None
        return dry_run_devices(config, scenario)[0]
    backend = HardwareBackend.from_config(config_path, enable=enable)
    devices = backend.devices()
    devices.backend = backend  # so the caller can close() it
    return devices


# --------------------------------------------------------------------------------------------- the dry run


class _PlanComplete(Exception):
    """Raised from the progress callback when the trial reaches perception."""


def dry_run_plan(scenario, out_dir, config_path=None, *, overwrite: bool = False) -> dict:
    """Plan the trial's motions (approach, reference scan, spray, scan) on DryRunArm, stop before perception, and
    write out_dir/plan.json (set-points, phases, humidifier and camera events, status) and out_dir/plan.png.

    Nothing moves and no device is opened. A set-point the safety limits refuse ends the plan there, with the
    reason in "status". Refuses to replace existing files unless `overwrite` (FileExistsError)."""
    from wiper_sim.trial.active_vapor import run_active_vapor

    out = Path(out_dir)
    json_path, png_path = out / "plan.json", out / "plan.png"
    for path in (json_path, png_path):
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; choose another folder or overwrite")
    config = CellConfig.load(config_path) if config_path is not None else None
    devices, arm = dry_run_devices(config, scenario)
    phases: list[dict] = []

    def progress(phase: str, fraction: float) -> None:
        if not phases or phases[-1]["phase"] != phase:
            phases.append({"phase": phase, "t_s": devices.clock.now(), "setpoint_index": len(arm.setpoints)})
        if phase == "estimate":
            raise _PlanComplete()

    devices.progress = progress
    world_T_stage = (config.stage_for(scenario) if config is not None else _nominal_stage(scenario))
    status = "incomplete"
    try:
        run_active_vapor(devices, scenario, world_T_stage)
    except _PlanComplete:
        status = ("ok: planned approach, reference scan, spray and scan; stopped before perception "
                  "(a dry run has no images to estimate the normal from, so the wiping phase is not planned)")
    except Exception as exc:  # a refused set-point or an impossible plan: say so, keep what was planned
        status = f"refused: {type(exc).__name__}: {exc}"
    plan = {"scenario": scenario.name, "seed": scenario.seed, "status": status, "world_T_stage": world_T_stage.tolist(),
            "limits": {"workspace_min_m": list(config.limits.workspace_min_m if config else SafetyLimits().workspace_min_m),
                       "workspace_max_m": list(config.limits.workspace_max_m if config else SafetyLimits().workspace_max_m)},
            "phases": phases, "n_setpoints": len(arm.setpoints), "duration_s": devices.clock.now(),
            "humidifier": devices.humidifier.events, "camera": devices.camera.events, **arm.to_dict()}
    out.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(plan, indent=1))
    if arm.setpoints:
        arm.plot_png(png_path, title=f"dry run of {scenario.name}: planned TCP set-points ({status.split(':')[0]})")
    return {"status": status, "plan_json": str(json_path), "plan_png": str(png_path) if arm.setpoints else None,
            "n_setpoints": len(arm.setpoints), "duration_s": plan["duration_s"], "phases": phases}


def _nominal_stage(scenario) -> np.ndarray:
    from wiper_sim.scene import world_T_stage_for

    return world_T_stage_for(scenario)


# --------------------------------------------------------------------------------------------- a hardware trial


def run_hardware_trial(scenario, config_path, *, enable: bool, record_path=None, progress=None):
    """One trial on the real cell (refused unless `enable is True`), recorded to `record_path` when given
    (Recording* wrappers over the safe devices; the log has no ground truth). Returns the TrialOutcome."""
    from wiper_sim.trial.run import run_on_devices

    backend = HardwareBackend.from_config(config_path, enable=enable)
    log = None
    try:
        devices = backend.devices()
        world_T_stage = backend.config.stage_for(scenario)
        if record_path is not None:
            from wiper_sim.record import (RecordingArm, RecordingCamera, RecordingClock, RecordingHumidifier,
                                          RunLog)

            log = RunLog(record_path, backend.clock)
            log.scenario(scenario.to_dict())
            log.event("world_T_stage", world_T_stage=world_T_stage)
            devices = Devices(RecordingArm(devices.arm, log), RecordingHumidifier(devices.humidifier, log),
                              RecordingCamera(devices.camera, log), RecordingClock(devices.clock, log))
        if progress is not None:
            devices.progress = progress
        outcome = run_on_devices(devices, scenario, world_T_stage, None)
        if log is not None:
            log.result(outcome.record)
        return outcome
    finally:
        if log is not None:
            log.close()
        backend.close()


# --------------------------------------------------------------------------------------------- CLI options


def add_hardware_options(run_parser, load=None) -> None:
    """Add --hardware CELL.yaml, --i-have-checked-the-cell and --dry-run to `wiper-sim run`; with either of
    --hardware / --dry-run the run goes to `cmd_run_hardware`, otherwise to the parser's own command."""
    run_parser.add_argument("--hardware", default=None, metavar="CELL.yaml",
                            help="run on the real cell described in CELL.yaml (docs/hardware.md)")
    run_parser.add_argument(ENABLE_FLAG, dest="hardware_enabled", action="store_true",
                            help="confirm that the cell is checked and clear: without it the real robot is never "
                                 "commanded")
    run_parser.add_argument("--dry-run", action="store_true",
                            help="plan the motion (approach, spray, scan) against a virtual arm, write plan.json "
                                 "and plan.png to --out, move nothing")
    twin = run_parser.get_default("func")

    def dispatch(args):
        if args.dry_run or args.hardware is not None:
            return cmd_run_hardware(args, load)
        return twin(args)

    run_parser.set_defaults(func=dispatch)


def cmd_run_hardware(args, load) -> int:
    """`wiper-sim run SCENARIO --dry-run [--hardware CELL.yaml]` or `--hardware CELL.yaml
    --i-have-checked-the-cell [--record LOG]`. Bad input exits 2 with one line; a refusal too."""
    import sys

    from wiper_sim.hardware.safety import HardwareNotEnabledError

    scenario = load(args)
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-seed{scenario.seed}"
    try:
        if args.dry_run:
            result = dry_run_plan(scenario, out, args.hardware)
            print(f"dry run: {result['status']}; {result['n_setpoints']} set-points over {result['duration_s']:.1f} s")
            print(result["plan_json"])
            if result["plan_png"]:
                print(result["plan_png"])
            return 0 if result["status"].startswith("ok") else 1
        if args.record and Path(args.record).exists():
            raise FileExistsError(f"{args.record}: the log exists already; choose a new path")
        outcome = run_hardware_trial(scenario, args.hardware, enable=args.hardware_enabled,
                                     record_path=args.record)
    except (HardwareNotEnabledError, CellConfigError, FileExistsError) as exc:
        print(f"wiper-sim run: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    result_path = out / "result.json"
    result_path.write_text(json.dumps(outcome.record, indent=2, default=float) + "\n")
    print(f"{outcome.record['status']}: azimuth {outcome.record['azimuth_est_deg']} deg estimated (hardware)")
    print(result_path)
    return 0 if outcome.record["status"] == "ok" else 1
