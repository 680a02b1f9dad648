"""lbr_fri_ros2_stack's numbers, topics and messages as rosbridge carries them (JSON dicts), for LbrFriRos2Arm.

Numbers (KUKA FRI, friClientIf.h): session IDLE 0, MONITORING_WAIT 1, MONITORING_READY 2, COMMANDING_WAIT 3,
COMMANDING_ACTIVE 4; client command mode NO_COMMAND_MODE 0, JOINT_POSITION 1 (POSITION in FRI 1.x), WRENCH 2,
TORQUE 3, CARTESIAN_POSE 4; the control modes are in hardware/fri_modes.py.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from wiper_sim.hardware.lbr_kinematics import JOINT_NAMES
from wiper_sim.hardware.rosbridge import RosMessageError

COMMANDING_ACTIVE = 4
SESSION_STATES = {0: "IDLE", 1: "MONITORING_WAIT", 2: "MONITORING_READY", 3: "COMMANDING_WAIT", 4: "COMMANDING_ACTIVE"}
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
