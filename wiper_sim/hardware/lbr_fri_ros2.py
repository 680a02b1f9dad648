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
`control_mode` (the cell file's `robot.control_mode`), and `set_control_mode` serves what the trial asks on that
fixed mode (hardware/fri_modes.py): natively, as position streaming into the session's spring, or, for Cartesian
impedance on a position or joint impedance session, through a host admittance (hardware/admittance.py) that streams
the joints of the set-point moved by K⁻¹ · F_ext, F_ext the stack's wrench estimate. Every motion is refused with
`FriSessionError` unless the session is COMMANDING_ACTIVE (4), the control mode is the expected one and the client
command mode is JOINT_POSITION (1).

The FRI numbers (session states, control and client command modes) are in hardware/lbr_messages.py and
hardware/fri_modes.py.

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
from wiper_sim.hardware.admittance import Admittance, AdmittanceLimits, offset_pose
from wiper_sim.hardware.arm_frames import check_target, flange_T, tool_frames, transform_wrench
from wiper_sim.hardware.fri_modes import (FRI_CONTROL_MODE_OF, FRI_CONTROL_MODES, NATIVE, ServedMode,
                                          cartesian_spring_of, fri_name, serve)
from wiper_sim.hardware.lbr_kinematics import forward_kinematics, inverse_kinematics
from wiper_sim.hardware.lbr_messages import (
    CLAIMING_CONTROLLERS,
    CLIENT_COMMAND_MODES,
    COMMAND_CONTROLLERS,
    COMMANDING_ACTIVE,
    JOINT_POSITION_COMMAND_MODE,
    SESSION_STATES,
    STATE_TYPES,
    STRICT,
    command_message,
    joint_state_velocities,
    seven,
    state_number,
    step_toward,
    wrench_stamped,
)
from wiper_sim.hardware.rosbridge import ControlModeError, LinkedArm, RosbridgeLink, RosMessageError
from wiper_sim.robot.interfaces import CartesianSpring, CartesianStiffness, ControlMode

LOGGER = logging.getLogger(__name__)
__all__ = ["COMMAND_CONTROLLERS", "FriSessionError", "LbrFriRos2Arm"]


class FriSessionError(RuntimeError):
    """A motion refused because the FRI session is not commanding in the expected modes; names what it found."""


# -- the adapter -------------------------------------------------------------------------------------------------
class LbrFriRos2Arm(LinkedArm):
    """Arm over lbr_fri_ros2_stack through rosbridge (roslibpy, ROS 2). Connects on construction; `close()` after.

    Args:
        host, port: rosbridge WebSocket (defaults to localhost:9090).
        namespace: lbr_bringup's robot_name (`/lbr`).
        timeout_s: limit on every wait (connection, state messages, service answers).
        flange_T_tcp: name -> 4x4 flange_T_tcp for "nozzle", "camera", "wiper"; "flange" (link_ee) is identity.
        world_T_base: the robot base `link_0` in the world.
        control_mode: the FRI control mode the LBRServer session runs in (chosen on the smartPAD; the cell's
            robot.control_mode).
        command_controller: "lbr_joint_position_command_controller" or "forward_position_controller".
        publish_rate_hz: the joint set-point stream's rate (the controller_manager's update_rate is 100 Hz).
        max_joint_speed_rad_per_s: the set-point stream's speed limit on every joint.
        session_stiffness: the LBRServer's Cartesian stiffness (CARTESIAN_IMPEDANCE_CONTROL), as the cell file
            states it in robot.cartesian_stiffness (`stiffness_source` names that field in errors); None: unstated.
        admittance: the host admittance's filter and limits (hardware/admittance.py) where a Cartesian spring is
            emulated.
        max_state_age_s, reconnect_timeout_s, transport: as for IiwaRosArm.
    """

    def __init__(self, host: str = "localhost", port: int = 9090, namespace: str = "/lbr", timeout_s: float = 2.0,
                 flange_T_tcp: dict | None = None, world_T_base: np.ndarray | None = None,
                 control_mode: ControlMode = ControlMode.POSITION,
                 command_controller: str = "lbr_joint_position_command_controller", publish_rate_hz: float = 100.0,
                 max_joint_speed_rad_per_s: float = 0.5, max_state_age_s: float = 0.5,
                 reconnect_timeout_s: float = 5.0, transport: str | None = None,
                 session_stiffness: CartesianStiffness | None = None,
                 stiffness_source: str = "robot.cartesian_stiffness", admittance: AdmittanceLimits | None = None):
        if command_controller not in COMMAND_CONTROLLERS:
            raise ValueError(f"command_controller {command_controller!r}: one of {sorted(COMMAND_CONTROLLERS)}")
        if not publish_rate_hz > 0 or not max_joint_speed_rad_per_s > 0:
            raise ValueError(f"publish_rate_hz {publish_rate_hz} and max_joint_speed_rad_per_s "
                             f"{max_joint_speed_rad_per_s} must be positive")
        self.ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.timeout_s = float(timeout_s)
        self.session_mode = ControlMode(control_mode)  # what the LBRServer runs
        self.mode = self.session_mode  # what the trial last asked for
        self.session_stiffness = session_stiffness
        self.stiffness_source = stiffness_source
        self.admittance_limits = admittance or AdmittanceLimits()
        self.served = ServedMode(self.mode, FRI_CONTROL_MODE_OF[self.mode], NATIVE)
        self._admittance: Admittance | None = None
        self._warned: set[tuple[str, int, str]] = set()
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
        expected = FRI_CONTROL_MODE_OF[self.session_mode]
        if session != COMMANDING_ACTIVE:
            self._q_command = None  # the next motion starts from the measured joints again
            raise FriSessionError(
                f"refusing to {what}: the FRI session on {name} is {SESSION_STATES.get(session, session)} "
                f"({session}), not COMMANDING_ACTIVE (4); start LBRServer on the smartPAD (or re-run lbr_bringup "
                f"after the session dropped)")
        if control != expected:
            raise FriSessionError(
                f"refusing to {what}: the FRI control mode on {name} is {FRI_CONTROL_MODES.get(control, control)} "
                f"({control}), this arm expects {FRI_CONTROL_MODES[expected]} ({expected}), the cell's "
                f"robot.control_mode {self.session_mode.value}")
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
        """Stream joint positions toward the set-point for duration_s (at most max_joint_speed_rad_per_s), checking
        the session before every one: the set-point's IK solution, or, where a Cartesian spring is emulated, the IK
        solution of the set-point moved by the admittance's offset, recomputed every period."""
        world_T_tcp = check_target(world_T_tcp, duration_s)
        state = self._start_moving()
        if self._admittance is None:
            q_goal = inverse_kinematics(self._base_T_flange(world_T_tcp, tcp), self._q_command)
            self._stream(lambda _state: q_goal, float(duration_s), state)
        else:
            period_s = 1.0 / self.publish_rate_hz
            self._stream(lambda now: self._compliant_goal(now, world_T_tcp, tcp, period_s), float(duration_s), state)

    def servo_joints(self, q_rad: np.ndarray, duration_s: float) -> None:
        """Stream joint positions toward the joint set-point `q_rad` (A1..A7, rad) for duration_s, at most
        max_joint_speed_rad_per_s, checking the session before every one (a point-to-point move's building block)."""
        q_goal = np.array(q_rad, dtype=float)
        if q_goal.shape != (7,) or not np.all(np.isfinite(q_goal)):
            raise ValueError(f"servo_joints: {q_goal.tolist()} is not 7 finite joint angles (rad)")
        if duration_s < 0:
            raise ValueError(f"duration_s {duration_s} must be >= 0")
        self._stream(lambda _state: q_goal, float(duration_s), self._start_moving())

    def _start_moving(self) -> dict:
        """The state before a motion's first set-point: the session checked, the command controller active, and,
        in a new session, the command started from the measured joints (and the spring from the set-point)."""
        state = self._require_commanding("move")
        if not self._controller_active:
            self.activate_command_controller()
        if self._q_command is None:
            self._q_command = seven(state, "measured_joint_position", self.topic("state"))
            if self._admittance is not None:
                self._admittance.reset()  # a new session: the spring starts from the set-point again
        return state

    def _base_T_flange(self, world_T_tcp: np.ndarray, tcp: str) -> np.ndarray:
        return invert(self._world_T_base) @ world_T_tcp @ invert(self._reported_T_tcp(tcp))

    def _compliant_goal(self, state: dict, world_T_set: np.ndarray, tcp: str, period_s: float) -> np.ndarray:
        """The joints of world_T_set · set_T_cmd(K⁻¹ F_ext): the estimated wrench at the tcp, turned from the
        measured tcp's axes into the set-point's, through the admittance."""
        q_measured = seven(state, "measured_joint_position", self.topic("state"))
        world_T_tcp = self._world_T_base @ forward_kinematics(q_measured) @ self._reported_T_tcp(tcp)
        wrench_tcp = self.wrench(tcp)
        set_R_tcp = world_T_set[:3, :3].T @ world_T_tcp[:3, :3]
        wrench_set = np.concatenate([set_R_tcp @ wrench_tcp[:3], set_R_tcp @ wrench_tcp[3:]])
        offset_set = self._admittance.update(wrench_set, period_s)
        world_T_cmd = world_T_set @ offset_pose(offset_set)
        return inverse_kinematics(self._base_T_flange(world_T_cmd, tcp), self._q_command)

    def _stream(self, goal, duration_s: float, state: dict) -> None:
        """One set-point per period for duration_s (at least one), each a bounded step toward goal(state).

        A period the host missed (a stall, a loaded machine) is skipped, not made up: set-points caught up in a burst
        would be one jump of several steps, faster than max_joint_speed_rad_per_s, and the stack's command guard
        ends the FRI session on a jump."""
        period = 1.0 / self.publish_rate_hz
        max_step = self.max_joint_speed_rad_per_s * period
        start = time.monotonic()
        deadline = start + duration_s
        ticks = max(1, int(np.ceil(duration_s / period - 1e-9)))
        tick = 0
        while tick < ticks:
            if tick:
                state = self._require_commanding("go on moving")
            self._publish(step_toward(self._q_command, goal(state), max_step))
            now = time.monotonic()
            tick = max(tick + 1, int((now - start) / period))  # the next period, or the latest one begun if late
            time.sleep(max(0.0, min(start + tick * period, deadline) - now))

    @property
    def cartesian_spring(self) -> CartesianSpring:
        """Whose spring Cartesian impedance gets on the cell's session (fri_modes.cartesian_spring_of): on a
        POSITION_CONTROL or JOINT_IMPEDANCE_CONTROL session the host admittance's, made from the wrench estimate."""
        return cartesian_spring_of(FRI_CONTROL_MODE_OF[self.session_mode])

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> str:
        """Serve `mode` on the session's fixed FRI control mode (hardware/fri_modes.py: natively, by position
        streaming, or by a host admittance with `stiffness`) and activate the command controller. Returns how it
        is served (one line; a logging warning the first time a request is mapped to something else). Raises
        ControlModeError, before anything moves, where the session is not the cell's robot.control_mode, does not
        take joint positions, or cannot serve the mode safely."""
        mode = ControlMode(mode)
        name = self.topic("state")
        state = self._state()
        control = state_number(state, "control_mode", name)
        expected = FRI_CONTROL_MODE_OF[self.session_mode]
        if control != expected:
            raise ControlModeError(
                f"{mode.value} refused: the FRI session on {name} runs {fri_name(control)}, the cell's "
                f"robot.control_mode {self.session_mode.value} says {fri_name(expected)}; restart LBRServer on the "
                f"smartPAD with {FRI_CONTROL_MODES[expected]} or correct robot.control_mode", fri_name(control))
        command = state_number(state, "client_command_mode", name)
        if command != JOINT_POSITION_COMMAND_MODE:
            raise ControlModeError(
                f"{mode.value} refused: the FRI client command mode on {name} is "
                f"{CLIENT_COMMAND_MODES.get(command, command)} ({command}); this arm only streams joint positions: "
                "select client command mode POSITION in LBRServer", CLIENT_COMMAND_MODES.get(command, str(command)))
        served = serve(mode, stiffness, control, self.session_stiffness, self.stiffness_source)
        self.activate_command_controller()
        key = (mode.value, control, served.how)
        if served.how != NATIVE and key not in self._warned:
            self._warned.add(key)
            LOGGER.warning("LbrFriRos2Arm %s: %s", self.url, served.line())
        keep = served.admittance and self._admittance is not None and self._admittance.stiffness == served.stiffness
        if not keep:  # the same spring asked again goes on from where it is
            if self._admittance is not None and np.any(self._admittance.offset_set):
                LOGGER.info("LbrFriRos2Arm: the emulated spring's offset %s (m, rad) is dropped; the next set-point "
                            "is taken as it is", np.round(self._admittance.offset_set, 4).tolist())
            self._admittance = Admittance(served.stiffness, self.admittance_limits) if served.admittance else None
        cutoff = self.admittance_limits.cutoff_hz
        self.mode, self.served = mode, served
        return served.line() + (f" (cutoff {cutoff:g} Hz)" if served.admittance else "")

    def stop(self) -> None:
        """Hold: command the measured joint position once (nothing to do unless the session is commanding)."""
        name = self.topic("state")
        state = self._state()
        if state_number(state, "session_state", name) != COMMANDING_ACTIVE:
            self._q_command = None
            return
        self._publish(seven(state, "measured_joint_position", name))
