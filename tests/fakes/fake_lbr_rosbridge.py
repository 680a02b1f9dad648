"""A local rosbridge server playing lbr_fri_ros2_stack (ROS 2) for LbrFriRos2Arm's tests.

The server and its protocol are tests/fakes/rosbridge_server.py's. This fake speaks the ROS 2 type names of the stack
(namespace `/lbr`, the hardware.launch.py controllers of lbr_ros2_control/config/lbr_controllers.yaml):
- publishes at `rate_hz`: `state` lbr_fri_idl/msg/LBRState (every field of the message, in its units),
  `joint_states` sensor_msgs/msg/JointState (names A1..A7), `force_torque_broadcaster/wrench`
  geometry_msgs/msg/WrenchStamped (frame `lbr/link_ee`, ROS 2 stamps `sec`/`nanosec`);
- takes `command/joint_position` lbr_fri_idl/msg/LBRJointPositionCommand (`joint_position[7]`) and
  `forward_position_controller/commands` std_msgs/msg/Float64MultiArray (`data[7]`), each only while its controller
  is active, and only in COMMANDING_ACTIVE; a command more than `max_command_jump_rad` from the measured joints is
  refused as lbr_fri_ros2's command guard would (it ends the session there; here it goes to `errors`);
- answers `controller_manager/list_controllers` and `controller_manager/switch_controller` (STRICT and BEST_EFFORT
  as ros2_control: a STRICT switch fails on an unknown controller, on deactivating an inactive one, or when two
  joint-claiming controllers would be active).

The joints follow the last accepted command at `max_joint_speed_rad_per_s`, like FRI's position control.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from fakes.rosbridge_server import RosbridgeServer

LBR_STATE_TYPES = {"state": "lbr_fri_idl/msg/LBRState", "joint_states": "sensor_msgs/msg/JointState",
                   "force_torque_broadcaster/wrench": "geometry_msgs/msg/WrenchStamped"}
LBR_COMMAND_TYPES = {"command/joint_position": "lbr_fri_idl/msg/LBRJointPositionCommand",
                     "forward_position_controller/commands": "std_msgs/msg/Float64MultiArray"}
COMMAND_FIELD = {"command/joint_position": ("joint_position", "lbr_joint_position_command_controller"),
                 "forward_position_controller/commands": ("data", "forward_position_controller")}
CONTROLLER_TYPES = {
    "joint_state_broadcaster": "joint_state_broadcaster/JointStateBroadcaster",
    "force_torque_broadcaster": "force_torque_sensor_broadcaster/ForceTorqueSensorBroadcaster",
    "lbr_state_broadcaster": "lbr_ros2_control/LBRStateBroadcaster",
    "joint_trajectory_controller": "joint_trajectory_controller/JointTrajectoryController",
    "forward_position_controller": "position_controllers/JointGroupPositionController",
    "lbr_joint_position_command_controller": "lbr_ros2_control/LBRJointPositionCommandController",
    "lbr_torque_command_controller": "lbr_ros2_control/LBRTorqueCommandController",
    "lbr_wrench_command_controller": "lbr_ros2_control/LBRWrenchCommandController",
}
CLAIMING = {"joint_trajectory_controller", "forward_position_controller", "lbr_joint_position_command_controller",
            "lbr_torque_command_controller", "lbr_wrench_command_controller"}
LIMITS_RAD = np.deg2rad([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])


def _stamp(t: float) -> dict:
    return {"sec": int(t), "nanosec": int((t % 1.0) * 1e9)}


@dataclass
class FakeLbrState:
    joints_rad: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.5, 0.0, -1.2, 0.0, 1.0, 0.0]))
    target_rad: np.ndarray | None = None
    velocity_rad_per_s: np.ndarray = field(default_factory=lambda: np.zeros(7))
    ext_torque_nm: np.ndarray = field(default_factory=lambda: np.zeros(7))
    wrench_ee: np.ndarray = field(default_factory=lambda: np.zeros(6))
    session_state: int = 4  # COMMANDING_ACTIVE
    control_mode: int = 0  # POSITION_CONTROL
    client_command_mode: int = 1  # JOINT_POSITION


class FakeLbrRosbridge(RosbridgeServer):
    """Start with `with FakeLbrRosbridge() as bridge:`; connect to `bridge.host`, `bridge.port`."""

    STATE_TYPES = LBR_STATE_TYPES
    COMMAND_TYPES = LBR_COMMAND_TYPES
    STACK = "lbr_fri_ros2_stack"

    def __init__(self, namespace: str = "/lbr", rate_hz: float = 100.0, max_joint_speed_rad_per_s: float = 1.0,
                 max_command_jump_rad: float = 0.05, host: str = "127.0.0.1"):
        super().__init__(namespace, rate_hz, host)
        self.max_joint_speed = max_joint_speed_rad_per_s
        self.max_command_jump_rad = max_command_jump_rad
        self.state = FakeLbrState()
        self.controllers = {name: "active" for name in ("joint_state_broadcaster", "force_torque_broadcaster",
                                                        "lbr_state_broadcaster", "joint_trajectory_controller")}
        self.controllers.update({name: "inactive" for name in CONTROLLER_TYPES if name not in self.controllers})
        self.commands: list[tuple[str, np.ndarray]] = []

    # -- test controls ----------------------------------------------------------------------------------------
    def set_wrench(self, force_ee_n, torque_ee_nm=(0.0, 0.0, 0.0)) -> None:
        """The estimated external wrench at lbr/link_ee, in its axes (as force_torque_broadcaster sends it)."""
        with self.lock:
            self.state.wrench_ee = np.concatenate([np.asarray(force_ee_n, float), np.asarray(torque_ee_nm, float)])

    def set_session(self, session_state: int | None = None, control_mode: int | None = None,
                    client_command_mode: int | None = None) -> None:
        with self.lock:
            for name, value in (("session_state", session_state), ("control_mode", control_mode),
                                ("client_command_mode", client_command_mode)):
                if value is not None:
                    setattr(self.state, name, int(value))

    def joints(self) -> np.ndarray:
        with self.lock:
            return self.state.joints_rad.copy()

    # -- protocol ---------------------------------------------------------------------------------------------
    def _command(self, topic: str, msg) -> None:
        relative = self._relative(topic)
        field_name, controller = COMMAND_FIELD[relative]
        try:
            q = np.array([float(v) for v in msg[field_name]])
        except (KeyError, TypeError, ValueError) as exc:
            self.errors.append(f"{topic}: not a {LBR_COMMAND_TYPES[relative]} ({exc!r}): {msg}")
            return
        if q.shape != (7,) or not np.all(np.isfinite(q)) or np.any(np.abs(q) > LIMITS_RAD):
            self.errors.append(f"{topic}: {field_name} {q.tolist()} is not 7 joint angles within the limits (rad)")
            return
        with self.lock:
            if self.controllers.get(controller) != "active":
                self.errors.append(f"{topic}: command while {controller} is {self.controllers.get(controller)}")
                return
            if self.state.session_state != 4:
                self.errors.append(f"{topic}: command in session state {self.state.session_state}")
                return
            jump = float(np.max(np.abs(q - self.state.joints_rad)))
            if jump > self.max_command_jump_rad:
                self.errors.append(f"{topic}: command guard: a jump of {jump:.3f} rad from the measured joints")
                return
            self.state.target_rad = q
            self.commands.append((topic, q))

    def _answer(self, service: str, args: dict):
        if service == self.topic("controller_manager/list_controllers"):
            with self.lock:
                return {"controller": [{"name": name, "state": state, "type": CONTROLLER_TYPES[name],
                                        "claimed_interfaces": [], "required_command_interfaces": [],
                                        "required_state_interfaces": [], "is_chainable": False,
                                        "is_chained": False, "reference_interfaces": [], "chain_connections": []}
                                       for name, state in self.controllers.items()]}
        if service == self.topic("controller_manager/switch_controller"):
            return self._switch(args)
        return None

    def _switch(self, args: dict) -> dict:
        activate = list(args.get("activate_controllers") or [])
        deactivate = list(args.get("deactivate_controllers") or [])
        strict = args.get("strictness") == 2
        with self.lock:
            after = dict(self.controllers)
            for name in deactivate:
                if after.get(name) != "active":
                    if strict:
                        return {"ok": False, "message": f"controller {name} is not active"}
                    continue
                after[name] = "inactive"
            for name in activate:
                if name not in after:
                    if strict:
                        return {"ok": False, "message": f"controller {name} is not loaded"}
                    continue
                after[name] = "active"
            claiming = sorted(n for n, s in after.items() if s == "active" and n in CLAIMING)
            if len(claiming) > 1:
                return {"ok": False, "message": f"resource conflict: {claiming} claim the same joints"}
            self.controllers = after
        return {"ok": True, "message": ""}

    # -- the robot ---------------------------------------------------------------------------------------------
    def _integrate(self, dt: float):
        with self.lock:
            s = self.state
            if s.target_rad is None or s.session_state != 4:
                s.velocity_rad_per_s = np.zeros(7)
                return None
            delta = s.target_rad - s.joints_rad
            largest = float(np.max(np.abs(delta)))
            step = self.max_joint_speed * dt
            moved = s.target_rad.copy() if largest <= step else s.joints_rad + delta * (step / largest)
            s.velocity_rad_per_s = (moved - s.joints_rad) / dt
            s.joints_rad = moved
        return None

    def _state_messages(self, extra) -> dict:
        now = time.time()
        with self.lock:
            s = self.state
            q = [float(v) for v in s.joints_rad]
            commanded = q if s.target_rad is None else [float(v) for v in s.target_rad]
            state = {
                "sample_time": 0.01, "session_state": s.session_state, "connection_quality": 3, "safety_state": 0,
                "operation_mode": 0, "drive_state": 2 if s.session_state == 4 else 1,
                "client_command_mode": s.client_command_mode, "overlay_type": 1, "control_mode": s.control_mode,
                "time_stamp_sec": int(now), "time_stamp_nano_sec": int((now % 1.0) * 1e9),
                "measured_joint_position": q, "commanded_joint_position": commanded,
                "measured_torque": [0.0] * 7, "commanded_torque": [0.0] * 7,
                "external_torque": [float(v) for v in s.ext_torque_nm], "ipo_joint_position": commanded,
                "tracking_performance": 1.0,
            }
            joint_states = {"header": {"stamp": _stamp(now), "frame_id": ""}, "name": [f"A{i}" for i in range(1, 8)],
                            "position": q, "velocity": [float(v) for v in s.velocity_rad_per_s],
                            "effort": [0.0] * 7}
            w = [float(v) for v in s.wrench_ee]
            wrench = {"header": {"stamp": _stamp(now), "frame_id": "lbr/link_ee"},
                      "wrench": {"force": dict(zip("xyz", w[:3])), "torque": dict(zip("xyz", w[3:]))}}
        return {"state": state, "joint_states": joint_states, "force_torque_broadcaster/wrench": wrench}
