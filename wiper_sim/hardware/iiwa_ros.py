"""The KUKA LBR iiwa over iiwa_stack (ROS 1) through rosbridge, with roslibpy (docs/ros_mapping.md).

`IiwaRosArm` implements `wiper_sim.robot.interfaces.Arm`:
- commands: geometry_msgs/PoseStamped on `<ns>/command/CartesianPose` (PTP/SmartServo) or
  `<ns>/command/CartesianPoseLin` (straight line), in the robot base frame `iiwa_link_0`;
- state: `<ns>/state/CartesianPose` (iiwa_msgs/CartesianPose; a plain PoseStamped is accepted too),
  `state/CartesianWrench` (iiwa_msgs/CartesianWrench), `state/JointPosition` (iiwa_msgs/JointPosition a1..a7),
  `state/ExternalJointTorque` (iiwa_msgs/JointTorque), `state/DestinationReached` (std_msgs/Time);
- service `<ns>/configuration/ConfigureControlMode` (iiwa_msgs/ConfigureControlMode).

Units: iiwa_stack's ROS messages are in metres, radians, N and N·m (its Java side divides Sunrise's millimetres by
1000). The exceptions are fields iiwa_stack passes through to Sunrise unchanged: in CartesianImpedanceControlMode,
`max_path_deviation` x, y, z are in mm and `max_cartesian_velocity` x, y, z in mm/s. This adapter takes metres
everywhere and converts exactly those fields (`M_TO_MM`).

Frames: the robot reports and takes the pose of its configured endpoint (`reported_tcp`, normally "flange") in
`iiwa_link_0`; `world_T_base` places the base in the world (identity: the base is the world origin) and
`flange_T_tcp` (name -> 4x4) places each TCP on the flange. The wrench on `state/CartesianWrench` is the external
wrench at the endpoint's origin in the endpoint's axes (Sunrise `getExternalForceTorque(frame)`); `wrench(tcp)`
moves it to the requested TCP with the wrench transform.

Every wait has a timeout and raises `TimeoutError` naming the topic or service; a dropped rosbridge connection
raises `RosConnectionError` (after waiting `reconnect_timeout_s` for roslibpy's own reconnect).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Mapping

import numpy as np

from wiper_sim.geometry import invert
from wiper_sim.hardware.arm_frames import (  # noqa: F401 - transform_wrench re-exported
    check_target,
    flange_T,
    tool_frames,
    transform_wrench,
)
from wiper_sim.hardware.rosbridge import (  # noqa: F401 - re-exported: the adapter's errors live there
    ControlModeError,
    LinkedArm,
    RosbridgeLink,
    RosConnectionError,
    RosMessageError,
    RosServiceError,
)
from wiper_sim.robot.interfaces import CartesianStiffness, ControlMode

LOGGER = logging.getLogger(__name__)

M_TO_MM = 1000.0
BASE_FRAME_ID = "iiwa_link_0"
STIFFNESS_XYZ_MAX = 5000.0
STIFFNESS_ABC_MAX = 300.0
DAMPING_RANGE = (0.1, 1.0)


# -- conversions -------------------------------------------------------------------------------------------------
def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w) (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Quaternion (x, y, z, w), w >= 0, of a rotation matrix."""
    r = np.asarray(r, dtype=float)
    w = math.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2.0
    x = math.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2.0
    y = math.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2.0
    z = math.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2.0
    x = math.copysign(x, r[2, 1] - r[1, 2])
    y = math.copysign(y, r[0, 2] - r[2, 0])
    z = math.copysign(z, r[1, 0] - r[0, 1])
    q = np.array([x, y, z, w])
    return q / np.linalg.norm(q)


def pose_to_msg(pose: np.ndarray) -> dict:
    """geometry_msgs/Pose (metres) of a 4x4 pose."""
    q = matrix_to_quaternion(pose[:3, :3])
    return {"position": {"x": float(pose[0, 3]), "y": float(pose[1, 3]), "z": float(pose[2, 3])},
            "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}}


def msg_to_pose(msg: dict, topic: str = "?") -> np.ndarray:
    """4x4 pose of a geometry_msgs/Pose dict (metres)."""
    try:
        p = [float(msg["position"][k]) for k in "xyz"]
        q = [float(msg["orientation"][k]) for k in "xyzw"]
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"{topic}: a geometry_msgs/Pose needs position.x/y/z and orientation.x/y/z/w "
                              f"({exc!r}) in {msg!r}") from exc
    if not np.all(np.isfinite(p + q)) or np.linalg.norm(q) < 1e-6:
        raise RosMessageError(f"{topic}: non-finite position or zero quaternion in {msg!r}")
    pose = np.eye(4)
    pose[:3, :3] = quaternion_to_matrix(q)
    pose[:3, 3] = p
    return pose


def stamped_pose_from_state(msg: dict, topic: str = "?") -> np.ndarray:
    """The pose in an iiwa_msgs/CartesianPose (`poseStamped` or `pose` field) or a geometry_msgs/PoseStamped."""
    if isinstance(msg, dict):
        if isinstance(msg.get("poseStamped"), dict):
            return msg_to_pose(msg["poseStamped"].get("pose"), topic)
        inner = msg.get("pose")
        if isinstance(inner, dict) and isinstance(inner.get("pose"), dict):
            return msg_to_pose(inner["pose"], topic)
        if isinstance(inner, dict):
            return msg_to_pose(inner, topic)
    raise RosMessageError(f"{topic}: neither iiwa_msgs/CartesianPose nor geometry_msgs/PoseStamped: {msg!r}")


def wrench_from_state(msg: dict, topic: str = "?") -> np.ndarray:
    """(fx, fy, fz, tx, ty, tz) of an iiwa_msgs/CartesianWrench (or a geometry_msgs/WrenchStamped inside it)."""
    try:
        wrench = msg["wrench"]
        if "wrench" in wrench:  # older iiwa_msgs: CartesianWrench { geometry_msgs/WrenchStamped wrench }
            wrench = wrench["wrench"]
        values = [float(wrench["force"][k]) for k in "xyz"] + [float(wrench["torque"][k]) for k in "xyz"]
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"{topic}: an iiwa_msgs/CartesianWrench needs wrench.force and wrench.torque "
                              f"x/y/z ({exc!r}) in {msg!r}") from exc
    return np.array(values)


def axes_from_msg(msg: dict, field: str, topic: str = "?") -> np.ndarray:
    """a1..a7 of an iiwa_msgs JointQuantity field (`position`, `torque`)."""
    try:
        return np.array([float(msg[field][f"a{i}"]) for i in range(1, 8)])
    except (KeyError, TypeError, ValueError) as exc:
        raise RosMessageError(f"{topic}: needs {field}.a1..a7 ({exc!r}) in {msg!r}") from exc


def cartesian_impedance_request(stiffness: CartesianStiffness, max_path_deviation_m=(0.05, 0.05, 0.05),
                                max_path_deviation_rad=(0.5, 0.5, 0.5), max_cartesian_velocity_m_per_s=(0.3,) * 3,
                                max_cartesian_velocity_rad_per_s=(1.0,) * 3, nullspace_stiffness=100.0,
                                nullspace_damping=0.7) -> dict:
    """iiwa_msgs/CartesianImpedanceControlMode, validated; the Sunrise mm and mm/s fields converted from metres."""
    xyz, abc, damping = stiffness.translational_n_per_m, stiffness.rotational_nm_per_rad, stiffness.damping_ratio
    for axis, value in zip("xyz", xyz):
        if not 0.0 <= value <= STIFFNESS_XYZ_MAX:
            raise ValueError(f"cartesian_stiffness.{axis} = {value} N/m outside [0, {STIFFNESS_XYZ_MAX}]")
    for axis, value in zip("abc", abc):
        if not 0.0 <= value <= STIFFNESS_ABC_MAX:
            raise ValueError(f"cartesian_stiffness.{axis} = {value} Nm/rad outside [0, {STIFFNESS_ABC_MAX}]")
    if not DAMPING_RANGE[0] <= damping <= DAMPING_RANGE[1]:
        raise ValueError(f"cartesian_damping = {damping} outside [{DAMPING_RANGE[0]}, {DAMPING_RANGE[1]}]")
    if not 0.3 <= nullspace_damping <= 1.0 or nullspace_stiffness < 0:
        raise ValueError(f"nullspace_damping {nullspace_damping} outside [0.3, 1] or nullspace_stiffness "
                         f"{nullspace_stiffness} < 0")
    quantity = lambda lin, rot: {"x": float(lin[0]), "y": float(lin[1]), "z": float(lin[2]),  # noqa: E731
                                 "a": float(rot[0]), "b": float(rot[1]), "c": float(rot[2])}
    return {
        "cartesian_stiffness": quantity(xyz, abc),
        "cartesian_damping": quantity((damping,) * 3, (damping,) * 3),
        "nullspace_stiffness": float(nullspace_stiffness),
        "nullspace_damping": float(nullspace_damping),
        "max_path_deviation": quantity(np.asarray(max_path_deviation_m) * M_TO_MM, max_path_deviation_rad),
        "max_control_force": quantity((0.0,) * 3, (0.0,) * 3),
        "max_control_force_stop": False,
        "max_cartesian_velocity": quantity(np.asarray(max_cartesian_velocity_m_per_s) * M_TO_MM,
                                           max_cartesian_velocity_rad_per_s),
    }


# -- the adapter -------------------------------------------------------------------------------------------------
class IiwaRosArm(LinkedArm):
    """Arm over iiwa_stack through rosbridge (roslibpy). Connects on construction; `close()` when done.

    Args:
        host, port: rosbridge WebSocket (defaults to localhost:9090).
        namespace: iiwa_stack's robot namespace.
        timeout_s: limit on every wait (connection, state messages, service answers).
        flange_T_tcp: name -> 4x4 flange_T_tcp for "nozzle", "camera", "wiper" (and any other); "flange" is identity.
        reported_tcp: which of those the robot's endpoint frame is (what state/CartesianPose reports).
        world_T_base: the robot base `iiwa_link_0` in the world.
        publish_rate_hz: how often servo() re-publishes its set-point while it holds it.
        max_state_age_s: a state message older than this is stale (the robot stopped publishing).
        reconnect_timeout_s: how long a wait lets roslibpy reconnect before raising RosConnectionError.
        transport: roslibpy transport ("twisted" default, "asyncio").
    """

    def __init__(self, host: str = "localhost", port: int = 9090, namespace: str = "/iiwa", timeout_s: float = 2.0,
                 flange_T_tcp: dict | None = None, reported_tcp: str = "flange", world_T_base: np.ndarray | None = None,
                 publish_rate_hz: float = 50.0, max_state_age_s: float = 0.5, reconnect_timeout_s: float = 5.0,
                 state_pose_type: str = "iiwa_msgs/CartesianPose", transport: str | None = None, **impedance_limits):
        self.ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.timeout_s = float(timeout_s)
        self.publish_rate_hz = float(publish_rate_hz)
        self._impedance_limits = impedance_limits
        self._flange_T_tcp = tool_frames(flange_T_tcp)
        if reported_tcp not in self._flange_T_tcp:
            raise ValueError(f"reported_tcp {reported_tcp!r} has no flange_T_tcp entry")
        self._reported_tcp = reported_tcp
        self._world_T_base = np.eye(4) if world_T_base is None else np.asarray(world_T_base, dtype=float)
        self.mode = ControlMode.POSITION
        self._link = RosbridgeLink(host, port, timeout_s, max_state_age_s, reconnect_timeout_s, transport,
                                   owner="IiwaRosArm")
        self.url = self._link.url
        for relative, msg_type in (("state/CartesianPose", state_pose_type),
                                   ("state/CartesianWrench", "iiwa_msgs/CartesianWrench"),
                                   ("state/JointPosition", "iiwa_msgs/JointPosition"),
                                   ("state/ExternalJointTorque", "iiwa_msgs/JointTorque"),
                                   ("state/DestinationReached", "std_msgs/Time")):
            self._link.subscribe(self.topic(relative), msg_type)
        for relative in ("command/CartesianPose", "command/CartesianPoseLin"):
            self._link.advertise(self.topic(relative), "geometry_msgs/PoseStamped")

    # -- plumbing --------------------------------------------------------------------------------------------
    def topic(self, relative: str) -> str:
        return f"{self.ns}/{relative}"

    @property
    def max_state_age_s(self) -> float:
        return self._link.max_state_age_s

    def _fresh(self, name: str, **kwargs) -> dict:
        return self._link.fresh(name, **kwargs)

    def _reported_T_tcp(self, tcp: str) -> np.ndarray:
        return invert(flange_T(self._flange_T_tcp, self._reported_tcp)) @ flange_T(self._flange_T_tcp, tcp)

    # -- Arm ---------------------------------------------------------------------------------------------------
    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        """Measured world_T_tcp (metres) from state/CartesianPose."""
        reported_T_tcp = self._reported_T_tcp(tcp)
        name = self.topic("state/CartesianPose")
        base_T_reported = stamped_pose_from_state(self._fresh(name), name)
        return self._world_T_base @ base_T_reported @ reported_T_tcp

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange", linear: bool = False) -> None:
        """Publish the set-point (PoseStamped in iiwa_link_0, metres) and hold it for duration_s, re-publishing at
        publish_rate_hz and checking that the robot's state stays fresh; `linear` uses command/CartesianPoseLin."""
        world_T_tcp = check_target(world_T_tcp, duration_s)
        base_T_reported = invert(self._world_T_base) @ world_T_tcp @ invert(self._reported_T_tcp(tcp))
        relative = "command/CartesianPoseLin" if linear else "command/CartesianPose"
        message = {"header": {"seq": 0, "stamp": {"secs": 0, "nsecs": 0}, "frame_id": BASE_FRAME_ID},
                   "pose": pose_to_msg(base_T_reported)}
        state = self.topic("state/CartesianPose")
        end = time.monotonic() + float(duration_s)
        period = 1.0 / self.publish_rate_hz
        while True:
            now = time.time()
            message["header"]["stamp"] = {"secs": int(now), "nsecs": int((now % 1.0) * 1e9)}
            self._link.publish(self.topic(relative), message)
            self._fresh(state)  # the robot is alive (raises TimeoutError naming the topic)
            remaining = end - time.monotonic()
            if remaining <= 0:
                return
            time.sleep(min(period, remaining))

    def servo_lin(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        """A straight-line motion (command/CartesianPoseLin)."""
        self.servo(world_T_tcp, duration_s, tcp, linear=True)

    def wait_destination_reached(self, timeout_s: float | None = None) -> None:
        """Wait for the next message on state/DestinationReached."""
        self._fresh(self.topic("state/DestinationReached"), newer_than=time.monotonic(), timeout_s=timeout_s,
                    max_age_s=math.inf)

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        """External wrench (N, N·m) from state/CartesianWrench, moved to and expressed in the tcp frame."""
        name = self.topic("state/CartesianWrench")
        wrench_reported = wrench_from_state(self._fresh(name), name)
        return transform_wrench(wrench_reported, self._reported_T_tcp(tcp))

    def joint_positions(self) -> np.ndarray:
        """a1..a7 (rad) from state/JointPosition."""
        name = self.topic("state/JointPosition")
        return axes_from_msg(self._fresh(name), "position", name)

    def external_joint_torques(self) -> np.ndarray:
        """a1..a7 (N·m) from state/ExternalJointTorque."""
        name = self.topic("state/ExternalJointTorque")
        return axes_from_msg(self._fresh(name), "torque", name)

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> None:
        """ConfigureControlMode: 0 position, 1 joint impedance, 2 Cartesian impedance (validated before sending)."""
        mode = ControlMode(mode)
        request = {"control_mode": mode.ros_id}
        if mode is ControlMode.CARTESIAN_IMPEDANCE:
            request["cartesian_impedance"] = cartesian_impedance_request(stiffness or CartesianStiffness(),
                                                                         **self._impedance_limits)
        elif mode is ControlMode.JOINT_IMPEDANCE:
            request["joint_impedance"] = {
                "joint_stiffness": {f"a{i}": 1000.0 for i in range(1, 8)},
                "joint_damping": {f"a{i}": 0.7 for i in range(1, 8)},
            }
        name = self.topic("configuration/ConfigureControlMode")
        try:
            response = self._link.call(name, "iiwa_msgs/ConfigureControlMode", request)
        except RosServiceError as exc:
            raise ControlModeError(f"service {name} failed: {exc}", str(exc)) from exc
        if not isinstance(response, Mapping) or "success" not in response:
            raise RosMessageError(f"service {name}: answer without 'success': {response!r}")
        if not response["success"]:
            error = str(response.get("error", ""))
            raise ControlModeError(f"the robot refused control mode {mode.value} (control_mode={mode.ros_id}) "
                                   f"on {name}: {error}", error)
        self.mode = mode

    def stop(self) -> None:
        """Hold: re-command the measured pose once (cancels the running set-point on iiwa_stack)."""
        name = self.topic("state/CartesianPose")
        base_T_reported = stamped_pose_from_state(self._fresh(name), name)
        self.servo(self._world_T_base @ base_T_reported, 0.0, tcp=self._reported_tcp)
