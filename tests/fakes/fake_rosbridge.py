"""A local rosbridge v2 server playing the iiwa_stack side of a KUKA LBR iiwa, for adapter tests.

The server, its protocol and its test controls are tests/fakes/rosbridge_server.py's `RosbridgeServer`.

It integrates the commanded Cartesian pose (moving toward it at a limited speed), publishes the iiwa_stack state
topics at `rate_hz`, answers `configuration/ConfigureControlMode` (or refuses with a configurable error text), and
can drop every connection on demand (TCP abort, optionally refusing reconnects for a while).

Everything it saw is kept in `received` and every protocol violation in `errors`, so tests can assert both.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from fakes.rosbridge_server import RosbridgeServer

IIWA_STATE_TYPES = {
    "state/CartesianPose": "iiwa_msgs/CartesianPose",
    "state/CartesianWrench": "iiwa_msgs/CartesianWrench",
    "state/JointPosition": "iiwa_msgs/JointPosition",
    "state/ExternalJointTorque": "iiwa_msgs/JointTorque",
    "state/DestinationReached": "std_msgs/Time",
}
IIWA_COMMAND_TYPES = {
    "command/CartesianPose": "geometry_msgs/PoseStamped",
    "command/CartesianPoseLin": "geometry_msgs/PoseStamped",
}
CONFIGURE_SERVICE = "configuration/ConfigureControlMode"


def _quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _matrix_to_quat(r) -> list[float]:
    # Shepperd's method, kept independent of the adapter's code
    t = np.trace(r)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    return [float(v) for v in q]


def _rotvec(r) -> np.ndarray:
    angle = math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2)))
    if angle < 1e-9:
        return np.zeros(3)
    if math.pi - angle < 1e-6:
        w, v = np.linalg.eigh((r + r.T) / 2)
        return v[:, int(np.argmax(w))] * angle
    return np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2 * math.sin(angle)) * angle


def _expmap(v) -> np.ndarray:
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _stamp(t: float) -> dict:
    return {"secs": int(t), "nsecs": int((t % 1.0) * 1e9)}


@dataclass
class FakeIiwaState:
    position_m: np.ndarray = field(default_factory=lambda: np.array([0.5, 0.0, 0.6]))
    rotation: np.ndarray = field(default_factory=lambda: np.diag([1.0, -1.0, -1.0]))
    target_position_m: np.ndarray | None = None
    target_rotation: np.ndarray | None = None
    force_flange_n: np.ndarray = field(default_factory=lambda: np.zeros(3))
    torque_flange_nm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    joints_rad: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.5, 0.0, -1.2, 0.0, 1.0, 0.0]))
    ext_torque_nm: np.ndarray = field(default_factory=lambda: np.zeros(7))
    control_mode: int = 0
    arrived: bool = True


class FakeIiwaRosbridge(RosbridgeServer):
    """Start with `with FakeIiwaRosbridge() as bridge:`; connect to `bridge.host`, `bridge.port`."""

    STATE_TYPES = IIWA_STATE_TYPES
    COMMAND_TYPES = IIWA_COMMAND_TYPES
    STACK = "iiwa_stack"

    def __init__(self, namespace: str = "/iiwa", rate_hz: float = 100.0, max_speed_m_per_s: float = 0.5,
                 max_rot_rad_per_s: float = 1.5, host: str = "127.0.0.1"):
        super().__init__(namespace, rate_hz, host)
        self.max_speed = max_speed_m_per_s
        self.max_rot = max_rot_rad_per_s
        self.state = FakeIiwaState()
        self.commands: list[tuple[str, np.ndarray]] = []
        self.mode_error: str | None = None  # answer ConfigureControlMode with success false and this text
        self._seq = 0

    # -- test controls ----------------------------------------------------------------------------------------
    def set_wrench(self, force_flange_n, torque_flange_nm=(0.0, 0.0, 0.0)) -> None:
        """The external wrench the robot estimates, at the flange origin, in flange axes (as iiwa_stack sends)."""
        with self.lock:
            self.state.force_flange_n = np.asarray(force_flange_n, float)
            self.state.torque_flange_nm = np.asarray(torque_flange_nm, float)

    def pose(self) -> np.ndarray:
        with self.lock:
            pose = np.eye(4)
            pose[:3, :3] = self.state.rotation
            pose[:3, 3] = self.state.position_m
            return pose

    # -- protocol ---------------------------------------------------------------------------------------------
    def _command(self, topic: str, msg) -> None:
        try:
            pose = msg["pose"]
            p = np.array([float(pose["position"][k]) for k in "xyz"])
            q = np.array([float(pose["orientation"][k]) for k in "xyzw"])
            frame = msg["header"]["frame_id"]
        except (KeyError, TypeError, ValueError) as exc:
            self.errors.append(f"{topic}: not a geometry_msgs/PoseStamped ({exc!r}): {msg}")
            return
        if not np.all(np.isfinite(p)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            self.errors.append(f"{topic}: non-finite position or non-unit quaternion {q}")
            return
        if np.linalg.norm(p) > 1.5:  # the iiwa 14 reaches about 0.82 m: this is millimetres or garbage
            self.errors.append(f"{topic}: position {p} is out of reach (metres expected)")
            return
        if frame not in ("", "iiwa_link_0"):
            self.errors.append(f"{topic}: frame_id {frame!r}, iiwa_stack expects poses in iiwa_link_0")
        with self.lock:
            self.state.target_position_m = p
            self.state.target_rotation = _quat_to_matrix(q / np.linalg.norm(q))
            self.state.arrived = False
            pose4 = np.eye(4)
            pose4[:3, :3] = self.state.target_rotation
            pose4[:3, 3] = p
            self.commands.append((topic, pose4))

    def _answer(self, service: str, args: dict):
        if service != self.topic(CONFIGURE_SERVICE):
            return None
        success, error = self._configure(args)
        return {"success": success, "error": error}

    def _configure(self, args: dict) -> tuple[bool, str]:
        if self.mode_error is not None:
            return False, self.mode_error
        mode = args.get("control_mode")
        if mode not in (0, 1, 2):
            return False, f"control mode {mode} not supported by this fake"
        if mode == 2:
            ci = args.get("cartesian_impedance") or {}
            stiffness, damping = ci.get("cartesian_stiffness") or {}, ci.get("cartesian_damping") or {}
            for k in "xyz":
                if not 0.0 <= float(stiffness.get(k, -1)) <= 5000.0:
                    return False, f"cartesian_stiffness.{k} = {stiffness.get(k)} outside [0, 5000] N/m"
            for k in "abc":
                if not 0.0 <= float(stiffness.get(k, -1)) <= 300.0:
                    return False, f"cartesian_stiffness.{k} = {stiffness.get(k)} outside [0, 300] Nm/rad"
            for k in "xyzabc":
                if not 0.1 <= float(damping.get(k, -1)) <= 1.0:
                    return False, f"cartesian_damping.{k} = {damping.get(k)} outside [0.1, 1]"
        with self.lock:
            self.state.control_mode = mode
        return True, ""

    # -- the robot ---------------------------------------------------------------------------------------------
    def _integrate(self, dt: float) -> bool:
        with self.lock:
            s = self.state
            if s.target_position_m is None or s.arrived:
                return False
            dp = s.target_position_m - s.position_m
            dist = float(np.linalg.norm(dp))
            step = self.max_speed * dt
            s.position_m = s.target_position_m.copy() if dist <= step else s.position_m + dp / dist * step
            dr = _rotvec(s.target_rotation @ s.rotation.T)
            angle = float(np.linalg.norm(dr))
            rstep = self.max_rot * dt
            s.rotation = (s.target_rotation.copy() if angle <= rstep
                          else _expmap(dr / angle * rstep) @ s.rotation)
            if dist <= step and angle <= rstep:
                s.arrived = True
                return True
            return False

    def _state_messages(self, reached: bool) -> dict:
        now = time.time()
        self._seq += 1
        with self.lock:
            s = self.state
            header = {"seq": self._seq, "stamp": _stamp(now), "frame_id": "iiwa_link_0"}
            q = _matrix_to_quat(s.rotation)
            pose = {"position": dict(zip("xyz", map(float, s.position_m))), "orientation": dict(zip("xyzw", q))}
            vec = lambda v: dict(zip("xyz", map(float, v)))  # noqa: E731
            axes = lambda v: {f"a{i + 1}": float(x) for i, x in enumerate(v)}  # noqa: E731
            messages = {
                "state/CartesianPose": {"poseStamped": {"header": header, "pose": pose},
                                        "redundancy": {"status": -1, "turn": -1, "e1": 0.0}},
                "state/CartesianWrench": {
                    "header": {**header, "frame_id": "iiwa_link_ee"},
                    "wrench": {"force": vec(s.force_flange_n), "torque": vec(s.torque_flange_nm)},
                    "inaccuracy": {"force": vec([0.5] * 3), "torque": vec([0.1] * 3)},
                },
                "state/JointPosition": {"header": header, "position": axes(s.joints_rad)},
                "state/ExternalJointTorque": {"header": header, "torque": axes(s.ext_torque_nm)},
            }
            if reached:
                messages["state/DestinationReached"] = {"data": _stamp(now)}
        return messages
