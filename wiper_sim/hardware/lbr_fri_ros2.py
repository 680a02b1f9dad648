"""The KUKA LBR iiwa 14 over lbr_fri_ros2_stack (KUKA FRI through ROS 2) through rosbridge, with roslibpy.

`LbrFriRos2Arm` implements `wiper_sim.robot.interfaces.Arm` on the stack's own topics (namespace `/lbr`, the
`robot_name` of lbr_bringup) and ros2_control controllers (docs/ros_mapping.md):

- state: `/lbr/state` lbr_fri_idl/msg/LBRState (lbr_state_broadcaster: `measured_joint_position[7]`,
  `external_torque[7]`, `session_state`, `control_mode`, `client_command_mode`, ...), `/lbr/joint_states`
  sensor_msgs/msg/JointState (joint_state_broadcaster, joints A1..A7), `/lbr/force_torque_broadcaster/wrench`
  geometry_msgs/msg/WrenchStamped (force_torque_broadcaster on the hardware's `estimated_ft_sensor`: the external
  wrench at `lbr/link_ee`, the flange, in its axes; f = pinv_damped(Jᵀ)·τ_ext with damping 0.2 and a 2 N / 0.5 N·m
  threshold subtracted, lbr_system_config.yaml);
- commands: `/lbr/command/joint_position` lbr_fri_idl/msg/LBRJointPositionCommand (`joint_position[7]`, rad; the
  lbr_joint_position_command_controller) or, with `command_controller="forward_position_controller"`,
  `/lbr/forward_position_controller/commands` std_msgs/msg/Float64MultiArray (`data[7]`);
- services: `/lbr/controller_manager/list_controllers` (controller_manager_msgs/srv/ListControllers) and
  `/lbr/controller_manager/switch_controller` (controller_manager_msgs/srv/SwitchController: activate_controllers,
  deactivate_controllers, strictness 2 = STRICT, activate_asap, timeout; answers `ok` and, from Jazzy on, `message`).

FRI has no Cartesian pose command in the stack's position mode, so `servo` solves the inverse kinematics on the host
(hardware/lbr_kinematics.py, lbr_description's iiwa14 chain) and streams joint set-points at `publish_rate_hz`, each
at most `max_joint_speed_rad_per_s` × period from the last; `tool_pose` is the forward kinematics of
`measured_joint_position`. The FRI control mode (position, joint or Cartesian impedance, and the impedance itself) is
chosen in the LBRServer app on the smartPAD when the session starts and cannot be switched from ROS: the arm expects
`control_mode` (the cell file's `robot.control_mode`), `set_control_mode` checks the session's mode and raises
`ControlModeError` when it differs, and every motion is refused with `FriSessionError` unless the session is
COMMANDING_ACTIVE (4), the control mode is the expected one and the client command mode is JOINT_POSITION (1).

Numbers (KUKA FRI, friClientIf.h): session IDLE 0, MONITORING_WAIT 1, MONITORING_READY 2, COMMANDING_WAIT 3,
COMMANDING_ACTIVE 4; control mode POSITION 0, CART_IMP 1, JOINT_IMP 2, NO_CONTROL 3; client command mode
NO_COMMAND_MODE 0, JOINT_POSITION 1 (POSITION in FRI 1.x), WRENCH 2, TORQUE 3, CARTESIAN_POSE 4.

Where the names come from (lbr-stack/lbr_fri_ros2_stack and lbr_fri_idl): LBRState.msg, the controllers of
lbr_ros2_control/config/lbr_controllers.yaml and its docs (`command/joint_position`, `state`), lbr_bringup's
ros2_control.py (controller_manager and spawners in the `robot_name` namespace, default `lbr`; `ctrl` choices),
hardware.launch.py (joint_state_broadcaster, force_torque_broadcaster, lbr_state_broadcaster), ft_estimator.cpp (the
wrench rotated into the chain tip). Not verified against a running stack: the rosbridge JSON of the int8 fields and
float64[7] arrays (taken to be numbers and lists, as rosbridge converts them), and that joint_states carries
velocities. Wrench and torque commands (`command/wrench`, `command/torque`) are not used: they need the WRENCH /
TORQUE client command modes.

Timeouts and lost connections behave as in iiwa_ros.IiwaRosArm (hardware/rosbridge.py): `TimeoutError` naming the
topic or service, `RosConnectionError` naming `ws://host:port` after `reconnect_timeout_s`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping

import numpy as np

from wiper_sim.geometry import invert
from wiper_sim.hardware.arm_frames import check_target, flange_T, tool_frames, transform_wrench
from wiper_sim.hardware.lbr_kinematics import JOINT_NAMES, forward_kinematics, inverse_kinematics
from wiper_sim.hardware.rosbridge import ControlModeError, LinkedArm, RosbridgeLink, RosMessageError
from wiper_sim.robot.interfaces import CartesianStiffness, ControlMode

LOGGER = logging.getLogger(__name__)

COMMANDING_ACTIVE = 4
SESSION_STATES = {0: "IDLE", 1: "MONITORING_WAIT", 2: "MONITORING_READY", 3: "COMMANDING_WAIT", 4: "COMMANDING_ACTIVE"}
FRI_CONTROL_MODES = {0: "POSITION_CONTROL", 1: "CARTESIAN_IMPEDANCE_CONTROL", 2: "JOINT_IMPEDANCE_CONTROL",
                     3: "NO_CONTROL"}
FRI_CONTROL_MODE_OF = {ControlMode.POSITION: 0, ControlMode.CARTESIAN_IMPEDANCE: 1, ControlMode.JOINT_IMPEDANCE: 2}
CLIENT_COMMAND_MODES = {0: "NO_COMMAND_MODE", 1: "JOINT_POSITION", 2: "WRENCH", 3: "TORQUE", 4: "CARTESIAN_POSE"}
JOINT_POSITION_COMMAND_MODE = 1
STRICT = 2
# command controller -> (topic relative to the namespace, message type)
COMMAND_CONTROLLERS = {
    "lbr_joint_position_command_controller": ("command/joint_position", "lbr_fri_idl/msg/LBRJointPositionCommand"),
    "forward_position_controller": ("forward_position_controller/commands", "std_msgs/msg/Float64MultiArray"),
}
# controllers of lbr_controllers.yaml that claim the joints' command interfaces (one may be active at a time)
CLAIMING_CONTROLLERS = ("joint_trajectory_controller", "forward_position_controller",
                        "lbr_joint_position_command_controller", "lbr_torque_command_controller",
                        "lbr_wrench_command_controller")
STATE_TYPES = {"state": "lbr_fri_idl/msg/LBRState", "joint_states": "sensor_msgs/msg/JointState",
               "force_torque_broadcaster/wrench": "geometry_msgs/msg/WrenchStamped"}


class FriSessionError(RuntimeError):
    """A motion refused because the FRI session is not commanding in the expected modes; names what it found."""


# -- messages ------------------------------------------------------------------------------------------------
def seven(msg: Mapping, field: str, topic: str) -> np.ndarray:
    """A float64[7] field of a message."""
    try:
        values = np.array([float(v) for v in msg[field]])
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"{topic}: needs {field}[7] ({exc!r}) in {msg!r}") from exc
    if values.shape != (7,) or not np.all(np.isfinite(values)):
        raise RosMessageError(f"{topic}: {field} must hold 7 finite numbers, got {msg[field]!r}")
    return values


def state_number(msg: Mapping, field: str, topic: str) -> int:
    try:
        return int(msg[field])
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"{topic}: an LBRState needs the integer {field} ({exc!r})") from exc


def wrench_stamped(msg: Mapping, topic: str) -> np.ndarray:
    """(fx, fy, fz, tx, ty, tz) of a geometry_msgs/msg/WrenchStamped."""
    try:
        wrench = msg["wrench"]
        return np.array([float(wrench["force"][k]) for k in "xyz"] + [float(wrench["torque"][k]) for k in "xyz"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"{topic}: a geometry_msgs/msg/WrenchStamped needs wrench.force and wrench.torque "
                              f"x/y/z ({exc!r}) in {msg!r}") from exc


def joint_state_velocities(msg: Mapping, topic: str) -> np.ndarray:
    """A1..A7 velocities (rad/s) of a sensor_msgs/msg/JointState, by joint name."""
    try:
        by_name = dict(zip(msg["name"], msg["velocity"]))
        return np.array([float(by_name[name]) for name in JOINT_NAMES])
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"{topic}: a sensor_msgs/msg/JointState with name and velocity for "
                              f"{', '.join(JOINT_NAMES)} expected ({exc!r})") from exc


def command_message(controller: str, q_rad: np.ndarray) -> dict:
    """The joint position command of `controller` (rad)."""
    values = [float(v) for v in q_rad]
    if controller == "forward_position_controller":
        return {"layout": {"dim": [], "data_offset": 0}, "data": values}
    return {"joint_position": values}


def step_toward(q_from: np.ndarray, q_to: np.ndarray, max_step_rad: float) -> np.ndarray:
    """q_from moved toward q_to by at most max_step_rad on every joint (all joints scaled alike)."""
    delta = q_to - q_from
    largest = float(np.max(np.abs(delta)))
    return q_to.copy() if largest <= max_step_rad else q_from + delta * (max_step_rad / largest)


# -- the adapter -------------------------------------------------------------------------------------------------
class LbrFriRos2Arm(LinkedArm):
    """Arm over lbr_fri_ros2_stack through rosbridge (roslibpy, ROS 2). Connects on construction; `close()` after.

    Args:
        host, port: rosbridge WebSocket (defaults to localhost:9090).
        namespace: lbr_bringup's robot_name (`/lbr`).
        timeout_s: limit on every wait (connection, state messages, service answers).
        flange_T_tcp: name -> 4x4 flange_T_tcp for "nozzle", "camera", "wiper"; "flange" (link_ee) is identity.
        world_T_base: the robot base `link_0` in the world.
        control_mode: the FRI control mode the LBRServer session runs in (chosen on the smartPAD).
        command_controller: "lbr_joint_position_command_controller" or "forward_position_controller".
        publish_rate_hz: the joint set-point stream's rate (the controller_manager's update_rate is 100 Hz).
        max_joint_speed_rad_per_s: the set-point stream's speed limit on every joint.
        max_state_age_s, reconnect_timeout_s, transport: as for IiwaRosArm.
    """

    def __init__(self, host: str = "localhost", port: int = 9090, namespace: str = "/lbr", timeout_s: float = 2.0,
                 flange_T_tcp: dict | None = None, world_T_base: np.ndarray | None = None,
                 control_mode: ControlMode = ControlMode.POSITION,
                 command_controller: str = "lbr_joint_position_command_controller", publish_rate_hz: float = 100.0,
                 max_joint_speed_rad_per_s: float = 0.5, max_state_age_s: float = 0.5,
                 reconnect_timeout_s: float = 5.0, transport: str | None = None):
        if command_controller not in COMMAND_CONTROLLERS:
            raise ValueError(f"command_controller {command_controller!r}: one of {sorted(COMMAND_CONTROLLERS)}")
        if not publish_rate_hz > 0 or not max_joint_speed_rad_per_s > 0:
            raise ValueError(f"publish_rate_hz {publish_rate_hz} and max_joint_speed_rad_per_s "
                             f"{max_joint_speed_rad_per_s} must be positive")
        self.ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.timeout_s = float(timeout_s)
        self.mode = ControlMode(control_mode)
        self.command_controller = command_controller
        self.publish_rate_hz = float(publish_rate_hz)
        self.max_joint_speed_rad_per_s = float(max_joint_speed_rad_per_s)
        self._flange_T_tcp = tool_frames(flange_T_tcp)
        self._world_T_base = np.eye(4) if world_T_base is None else np.asarray(world_T_base, dtype=float)
        self._q_command: np.ndarray | None = None
        self._controller_active = False
        self._link = RosbridgeLink(host, port, timeout_s, max_state_age_s, reconnect_timeout_s, transport,
                                   owner="LbrFriRos2Arm")
        self.url = self._link.url
        for relative, msg_type in STATE_TYPES.items():
            self._link.subscribe(self.topic(relative), msg_type)
        relative, msg_type = COMMAND_CONTROLLERS[command_controller]
        self.command_topic = self.topic(relative)
        self._link.advertise(self.command_topic, msg_type)

    # -- plumbing --------------------------------------------------------------------------------------------
    def topic(self, relative: str) -> str:
        return f"{self.ns}/{relative}"

    def _state(self) -> dict:
        return self._link.fresh(self.topic("state"))

    def _require_commanding(self, what: str) -> dict:
        """The fresh LBRState, or FriSessionError unless COMMANDING_ACTIVE in the expected modes."""
        name = self.topic("state")
        state = self._state()
        session = state_number(state, "session_state", name)
        control = state_number(state, "control_mode", name)
        command = state_number(state, "client_command_mode", name)
        expected = FRI_CONTROL_MODE_OF[self.mode]
        if session != COMMANDING_ACTIVE:
            self._q_command = None  # the next motion starts from the measured joints again
            raise FriSessionError(
                f"refusing to {what}: the FRI session on {name} is {SESSION_STATES.get(session, session)} "
                f"({session}), not COMMANDING_ACTIVE (4); start LBRServer on the smartPAD (or re-run lbr_bringup "
                f"after the session dropped)")
        if control != expected:
            raise FriSessionError(
                f"refusing to {what}: the FRI control mode on {name} is {FRI_CONTROL_MODES.get(control, control)} "
                f"({control}), this arm expects {FRI_CONTROL_MODES[expected]} ({expected}) for {self.mode.value}")
        if command != JOINT_POSITION_COMMAND_MODE:
            raise FriSessionError(
                f"refusing to {what}: the FRI client command mode on {name} is "
                f"{CLIENT_COMMAND_MODES.get(command, command)} ({command}); joint position commands need "
                f"JOINT_POSITION (1): select client command mode POSITION in LBRServer")
        return state

    def _reported_T_tcp(self, tcp: str) -> np.ndarray:
        return flange_T(self._flange_T_tcp, tcp)

    def _publish(self, q_rad: np.ndarray) -> None:
        self._link.publish(self.command_topic, command_message(self.command_controller, q_rad))
        self._q_command = np.array(q_rad, dtype=float)

    # -- controllers -------------------------------------------------------------------------------------------
    def _service(self, name: str) -> str:
        return self.topic(f"controller_manager/{name}")

    def list_controllers(self) -> dict[str, str]:
        """name -> state ("active", "inactive", ...) from controller_manager/list_controllers."""
        name = self._service("list_controllers")
        response = self._link.call(name, "controller_manager_msgs/srv/ListControllers", {})
        try:
            return {str(c["name"]): str(c["state"]) for c in response["controller"]}
        except (KeyError, TypeError) as exc:
            raise RosMessageError(f"service {name}: answer without controller[].name/state: {response!r}") from exc

    def activate_command_controller(self) -> None:
        """Make `command_controller` the one active joint-claiming controller (switch_controller, STRICT)."""
        states = self.list_controllers()
        if self.command_controller not in states:
            raise ControlModeError(
                f"controller {self.command_controller} is not loaded in {self._service('')[:-1]} (loaded: "
                f"{sorted(states)}); launch lbr_bringup with ctrl:={self.command_controller}", "not loaded")
        deactivate = [c for c in CLAIMING_CONTROLLERS if c != self.command_controller and states.get(c) == "active"]
        activate = [] if states[self.command_controller] == "active" else [self.command_controller]
        if activate or deactivate:
            self._switch(activate, deactivate)
        self._controller_active = True

    def _switch(self, activate: list[str], deactivate: list[str]) -> None:
        name = self._service("switch_controller")
        sec = int(self.timeout_s)
        request = {"activate_controllers": activate, "deactivate_controllers": deactivate, "strictness": STRICT,
                   "activate_asap": True, "timeout": {"sec": sec, "nanosec": int((self.timeout_s - sec) * 1e9)}}
        response = self._link.call(name, "controller_manager_msgs/srv/SwitchController", request)
        if not isinstance(response, Mapping) or "ok" not in response:
            raise RosMessageError(f"service {name}: answer without 'ok': {response!r}")
        if not response["ok"]:
            message = str(response.get("message", ""))
            raise ControlModeError(f"controller_manager refused to activate {activate} and deactivate {deactivate} "
                                   f"on {name}: {message or 'no message'}", message)

    # -- Arm ---------------------------------------------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        """A1..A7 (rad): LBRState.measured_joint_position."""
        return seven(self._state(), "measured_joint_position", self.topic("state"))

    def external_joint_torques(self) -> np.ndarray:
        """A1..A7 (N·m): LBRState.external_torque (low-passed at 10 Hz by the stack)."""
        return seven(self._state(), "external_torque", self.topic("state"))

    def joint_velocities(self) -> np.ndarray:
        """A1..A7 (rad/s) from joint_states."""
        name = self.topic("joint_states")
        return joint_state_velocities(self._link.fresh(name), name)

    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        """Measured world_T_tcp (metres): forward kinematics of measured_joint_position."""
        return self._world_T_base @ forward_kinematics(self.joint_positions()) @ self._reported_T_tcp(tcp)

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        """External wrench (N, N·m) from force_torque_broadcaster/wrench (at link_ee), in the tcp frame."""
        name = self.topic("force_torque_broadcaster/wrench")
        return transform_wrench(wrench_stamped(self._link.fresh(name), name), self._reported_T_tcp(tcp))

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        """Solve the IK for the set-point and stream joint positions toward it for duration_s (at most
        max_joint_speed_rad_per_s), checking the session before every set-point."""
        world_T_tcp = check_target(world_T_tcp, duration_s)
        state = self._require_commanding("move")
        if not self._controller_active:
            self.activate_command_controller()
        if self._q_command is None:
            self._q_command = seven(state, "measured_joint_position", self.topic("state"))
        base_T_flange = invert(self._world_T_base) @ world_T_tcp @ invert(self._reported_T_tcp(tcp))
        q_goal = inverse_kinematics(base_T_flange, self._q_command)
        self._stream(q_goal, float(duration_s))

    def _stream(self, q_goal: np.ndarray, duration_s: float) -> None:
        """One set-point per period for duration_s (at least one), each a bounded step toward q_goal."""
        period = 1.0 / self.publish_rate_hz
        max_step = self.max_joint_speed_rad_per_s * period
        start = time.monotonic()
        deadline = start + duration_s
        for tick in range(max(1, int(np.ceil(duration_s / period - 1e-9)))):
            if tick:
                self._require_commanding("go on moving")
            self._publish(step_toward(self._q_command, q_goal, max_step))
            time.sleep(max(0.0, min(start + (tick + 1) * period, deadline) - time.monotonic()))

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> None:
        """Check that the FRI session runs in `mode` (it cannot be switched from ROS) and activate the command
        controller; ControlModeError names both modes when they differ. The impedance is the LBRServer's."""
        mode = ControlMode(mode)
        name = self.topic("state")
        control = state_number(self._state(), "control_mode", name)
        wanted = FRI_CONTROL_MODE_OF[mode]
        if control != wanted:
            found = FRI_CONTROL_MODES.get(control, str(control))
            raise ControlModeError(
                f"{mode.value} needs FRI control mode {FRI_CONTROL_MODES[wanted]} ({wanted}), the session on {name} "
                f"runs {found} ({control}); lbr_fri_ros2_stack cannot switch it: restart LBRServer on the smartPAD "
                f"with FRI control mode {FRI_CONTROL_MODES[wanted]}", found)
        if stiffness is not None and mode is ControlMode.CARTESIAN_IMPEDANCE:
            LOGGER.info("LbrFriRos2Arm: Cartesian stiffness %s is not sent: FRI takes the impedance the LBRServer "
                        "app was started with", stiffness)
        self.activate_command_controller()
        self.mode = mode

    def stop(self) -> None:
        """Hold: command the measured joint position once (nothing to do unless the session is commanding)."""
        name = self.topic("state")
        state = self._state()
        if state_number(state, "session_state", name) != COMMANDING_ACTIVE:
            self._q_command = None
            return
        self._publish(seven(state, "measured_joint_position", name))
