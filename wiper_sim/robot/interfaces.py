"""What a trial may ask of any backend: the twin, the physical cell, or a recorded log.

A trial is sequential code over these four interfaces, and time passes only through them. On the twin a
motion call steps the physics until the motion is done; on the robot it sends commands and waits; over a
log it reads what was recorded. Poses are 4x4 `world_T_<frame>` matrices in metres; wrenches are
(fx, fy, fz, tx, ty, tz) in N and N·m, expressed in the named tool frame.

Tool centre points (TCPs) a backend must know, all rigidly attached to the flange:
- "flange": the iiwa's media flange;
- "nozzle": the humidifier's outlet, z along the spray direction;
- "camera": the gripper camera's optical centre, CV convention (z forward, x right, y down);
- "wiper": the contact face of the wiping tool held in the fingers, z pointing out of the face.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np

from wiper_sim.geometry import CameraIntrinsics

TCP_NAMES = ("flange", "nozzle", "camera", "wiper")


class ControlMode(str, Enum):
    """The iiwa's control modes that a trial uses (iiwa_stack's ConfigureControlMode numbers in `.ros_id`)."""

    POSITION = "position"
    JOINT_IMPEDANCE = "joint_impedance"
    CARTESIAN_IMPEDANCE = "cartesian_impedance"

    @property
    def ros_id(self) -> int:
        return {"position": 0, "joint_impedance": 1, "cartesian_impedance": 2}[self.value]


class CartesianSpring(str, Enum):
    """Where an arm's Cartesian impedance spring comes from when a trial asks for CARTESIAN_IMPEDANCE.

    CONTROLLER: the robot controller's own spring (the twin's SimArm; Sunrise's; FRI's CARTESIAN_IMPEDANCE_CONTROL),
    so K (x_set − x) measures the contact force independently of the wrench estimate. WRENCH_ESTIMATE: emulated on
    the host from the arm's own wrench estimate (lbr_fri_ros2 on a POSITION_CONTROL or JOINT_IMPEDANCE_CONTROL FRI
    session: x_cmd = x_set + K⁻¹ F_est), so K (x_set − x) is that estimate again and can calibrate nothing."""

    CONTROLLER = "controller"
    WRENCH_ESTIMATE = "wrench_estimate"


def cartesian_spring(arm) -> CartesianSpring:
    """How `arm` serves Cartesian impedance: its optional `cartesian_spring` attribute (wrappers forward it); an arm
    that does not say has the controller's own spring."""
    return CartesianSpring(getattr(arm, "cartesian_spring", CartesianSpring.CONTROLLER))


@dataclass(frozen=True)
class CartesianStiffness:
    """Cartesian impedance of the tool: translational N/m (iiwa: at most 5000) and rotational N·m/rad (≤ 300)."""

    translational_n_per_m: tuple[float, float, float] = (2000.0, 2000.0, 2000.0)
    rotational_nm_per_rad: tuple[float, float, float] = (200.0, 200.0, 200.0)
    damping_ratio: float = 0.7


@dataclass
class Frame:
    """One camera image with what a calibrated robot knows about it.

    `image` is HxWx3 uint8 RGB. `world_T_cam` is the camera pose at the middle of the exposure (CV convention),
    from the arm's kinematics and the hand-eye calibration, never from the simulator's ground truth.
    """

    image: np.ndarray
    stamp_s: float
    world_T_cam: np.ndarray
    intrinsics: CameraIntrinsics
    exposure_s: float = 0.0
    meta: dict = field(default_factory=dict)


class Clock(Protocol):
    def now(self) -> float:
        """Seconds since the start of the run (simulated seconds on the twin)."""

    def wait(self, duration_s: float) -> None:
        """Let `duration_s` seconds pass with every device holding its last command."""


@runtime_checkable
class Arm(Protocol):
    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        """Measured `world_T_tcp`."""

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        """Command one Cartesian set-point and hold it for `duration_s` (the building block of every motion)."""

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        """Estimated external wrench on the tool, from the joint torque sensors, in the tcp frame (N, N·m)."""

    def joint_positions(self) -> np.ndarray:
        """Measured joint angles a1..a7 in rad."""

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> str | None:
        """Switch between position control and impedance; raises on a refused switch. A backend that serves the
        mode another way than it was asked (lbr_fri_ros2's fixed FRI mode) returns one line saying how; else None.
        An arm whose Cartesian spring is not the controller's own says so in an optional `cartesian_spring`
        attribute (`cartesian_spring(arm)`, CartesianSpring)."""

    def stop(self) -> None:
        """Hold the current pose; on hardware also cancel any queued motion."""

    # Optional, looked up with getattr: `solve_ik(world_T_tcp, tcp, q_init)` (a planner: joints that reach a pose,
    # raising where none do; the twin's) and `servo_joints(q_rad, duration_s)` (one joint set-point, held for
    # duration_s, in joint impedance or position control: a point-to-point move's building block).


@runtime_checkable
class Humidifier(Protocol):
    def on(self, intensity: float = 1.0) -> None:
        """Start misting; `intensity` in (0, 1] where the device supports it, else only 1.0."""

    def off(self) -> None:
        """Stop misting (always safe to call)."""

    @property
    def is_on(self) -> bool: ...


@runtime_checkable
class Camera(Protocol):
    @property
    def intrinsics(self) -> CameraIntrinsics: ...

    @property
    def fps(self) -> float: ...

    def frame(self) -> Frame:
        """Capture one frame now."""

    def start_stream(self) -> None:
        """Start capturing at the camera's own rate while the trial moves the arm."""

    def stop_stream(self) -> list[Frame]:
        """Stop the stream and return its frames in time order."""

    # Optional: `stream_frames_to(listener)` before `start_stream` hands each frame of that stream to
    # `listener(frame)` as soon as its image is ready, in time order, from the camera's own thread; the trial then
    # analyses a scan while the arm still moves (trial.active_vapor.StreamedScanPerception). The twin's camera has
    # it; a camera without it gives the same trial, its scan analysed after `stop_stream`.
