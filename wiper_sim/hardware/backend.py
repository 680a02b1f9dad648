"""The physical cell as a trial's Devices: the iiwa over rosbridge (iiwa_stack or lbr_fri_ros2_stack, behind SafeArm), the serial humidifier and
the gripper camera (posed by the arm's "camera" TCP), with a wall clock. See docs/hardware.md.

`HardwareBackend.from_config(path, enable=True)` opens them from the cell YAML (hardware/cell.py);
`hardware_devices(path, enable, dry_run)` is what a run uses: the real devices only with `enable=True` (the CLI's
--i-have-checked-the-cell), with `dry_run=True` the stand-ins of hardware/dry_run.py that move nothing.
"""

from __future__ import annotations

import time

from wiper_sim.hardware.cell import CellConfig, CellConfigError
from wiper_sim.hardware.dry_run import dry_run_devices
from wiper_sim.hardware.safety import SafeArm, require_hardware_flag
from wiper_sim.robot.devices import Devices

ENABLE_FLAG = "--i-have-checked-the-cell"


class WallClock:
    """Seconds since construction (monotonic); wait() sleeps."""

    def __init__(self):
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def wait(self, duration_s: float) -> None:
        time.sleep(max(0.0, float(duration_s)))


def robot_arm(config: CellConfig):
    """The raw arm of the cell's `robot.stack`: IiwaRosArm (iiwa_stack, ROS 1) or LbrFriRos2Arm (lbr_fri_ros2)."""
    robot = config.robot
    common = dict(host=str(robot.get("host", "localhost")), port=int(robot.get("port", 9090)),
                  timeout_s=float(robot.get("timeout_s", 2.0)),
                  flange_T_tcp={k: v for k, v in config.tools.items() if k != "flange"},
                  world_T_base=robot.get("world_T_base"))
    if robot.get("stack", "iiwa_stack") == "lbr_fri_ros2":
        from wiper_sim.hardware.admittance import AdmittanceLimits
        from wiper_sim.hardware.lbr_fri_ros2 import LbrFriRos2Arm
        from wiper_sim.robot.interfaces import ControlMode

        return LbrFriRos2Arm(namespace=str(robot.get("namespace", "/lbr")),
                             control_mode=ControlMode(robot.get("control_mode", "position")),
                             command_controller=str(robot.get("command_controller",
                                                              "lbr_joint_position_command_controller")),
                             session_stiffness=robot.get("cartesian_stiffness"),
                             stiffness_source=f"{config.source}: robot.cartesian_stiffness",
                             admittance=AdmittanceLimits(cutoff_hz=float(robot.get("admittance_cutoff_hz", 1.0))),
                             **common)
    from wiper_sim.hardware.iiwa_ros import IiwaRosArm

    return IiwaRosArm(namespace=str(robot.get("namespace", "/iiwa")), **common)


class HardwareBackend:
    """The real cell's devices: `.arm` (SafeArm over IiwaRosArm or LbrFriRos2Arm, by robot.stack), `.humidifier`, `.camera`, `.clock`, and the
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

        if "port" not in config.humidifier:
            raise CellConfigError(config.source, "humidifier.port", None, "the humidifier's serial port is required")
        raw = robot_arm(config)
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
