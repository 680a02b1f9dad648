"""Guards between a trial and a real arm: limits, a checking wrapper, a dry run, and the hardware flag.

- `SafetyLimits`: workspace box (world metres), maximum Cartesian speed (m/s), force limit (N).
- `SafeArm(arm, limits)`: an Arm that checks every servo target against the box and the speed limit
  (straight-line distance of the TCP / duration) before it goes out, refusing with `SafetyError`; after each
  set-point and on every `wrench()` it stops the arm and raises when |force| exceeds the limit.
- `DryRunArm`: an Arm that moves nothing; it records every planned set-point (time, tcp, pose) and writes them as
  JSON and as a PNG plot (matplotlib, Agg) — what `--dry-run` uses.
- `require_hardware_flag(enabled)`: the real robot is commanded only with an explicit flag.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wiper_sim.geometry import invert
from wiper_sim.robot.interfaces import TCP_NAMES, CartesianSpring, CartesianStiffness, ControlMode, cartesian_spring


class SafetyError(RuntimeError):
    """A command refused, or a motion stopped, by a safety check; the message names the check and the values."""


class HardwareNotEnabledError(SafetyError):
    """The real robot was about to be commanded without the explicit hardware flag."""


def require_hardware_flag(enabled: bool, flag_name: str = "--hardware") -> None:
    """Raise unless the caller passed the explicit flag that allows moving the real robot."""
    if enabled is not True:
        raise HardwareNotEnabledError(
            f"refusing to command the real robot: pass {flag_name} explicitly (got {enabled!r}); "
            "use --dry-run to plan without moving anything"
        )


@dataclass(frozen=True)
class SafetyLimits:
    """Workspace box of the TCP in world metres, max Cartesian TCP speed in m/s, max external force in N."""

    workspace_min_m: tuple[float, float, float] = (0.2, -0.6, 0.05)
    workspace_max_m: tuple[float, float, float] = (1.0, 0.6, 1.2)
    max_speed_m_per_s: float = 0.25
    force_limit_n: float = 25.0

    def __post_init__(self):
        lo, hi = np.asarray(self.workspace_min_m, float), np.asarray(self.workspace_max_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(f"workspace_min_m {self.workspace_min_m} must be below workspace_max_m "
                             f"{self.workspace_max_m} on every axis")
        if not self.max_speed_m_per_s > 0 or not self.force_limit_n > 0:
            raise ValueError(f"max_speed_m_per_s {self.max_speed_m_per_s} and force_limit_n {self.force_limit_n} "
                             "must be positive")

    def check_position(self, position_m, tcp: str = "flange") -> None:
        p = np.asarray(position_m, float)
        lo, hi = np.asarray(self.workspace_min_m), np.asarray(self.workspace_max_m)
        if not np.all(np.isfinite(p)):
            raise SafetyError(f"target position of tcp {tcp!r} is not finite: {p}")
        for axis, name in enumerate("xyz"):
            if not lo[axis] <= p[axis] <= hi[axis]:
                raise SafetyError(
                    f"target of tcp {tcp!r} leaves the workspace box: {name} = {p[axis]:.4f} m outside "
                    f"[{lo[axis]:.4f}, {hi[axis]:.4f}] m (target {np.round(p, 4).tolist()})"
                )

    def check_speed(self, start_m, target_m, duration_s: float, tcp: str = "flange") -> float:
        distance = float(np.linalg.norm(np.asarray(target_m, float) - np.asarray(start_m, float)))
        if duration_s <= 0:
            if distance > 1e-9:
                raise SafetyError(f"tcp {tcp!r}: a move of {distance:.4f} m in duration {duration_s} s")
            return 0.0
        speed = distance / duration_s
        if speed > self.max_speed_m_per_s:
            raise SafetyError(
                f"tcp {tcp!r}: {distance:.4f} m in {duration_s:.4f} s is {speed:.4f} m/s, above the limit "
                f"{self.max_speed_m_per_s:.4f} m/s"
            )
        return speed


def _check_pose(pose) -> np.ndarray:
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise SafetyError(f"a target pose must be a finite 4x4 matrix, got shape {pose.shape}")
    rotation = pose[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0:
        raise SafetyError("a target pose's rotation is not orthonormal with det +1")
    return pose


class SafeArm:
    """Wraps any Arm; checks each servo target and watches the force. Every other call passes through."""

    def __init__(self, arm, limits: SafetyLimits, force_tcp: str = "wiper"):
        self.arm = arm
        self.limits = limits
        self.force_tcp = force_tcp

    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        return self.arm.tool_pose(tcp)

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        target = _check_pose(world_T_tcp)
        self.limits.check_position(target[:3, 3], tcp)
        current = self.arm.tool_pose(tcp)
        self.limits.check_speed(current[:3, 3], target[:3, 3], float(duration_s), tcp)
        self._check_force()
        self.arm.servo(target, duration_s, tcp)
        self._check_force()

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        wrench = np.asarray(self.arm.wrench(tcp), dtype=float)
        self._check_magnitude(wrench, tcp)
        return wrench

    def _check_force(self) -> None:
        self._check_magnitude(np.asarray(self.arm.wrench(self.force_tcp), dtype=float), self.force_tcp)

    def _check_magnitude(self, wrench: np.ndarray, tcp: str) -> None:
        force = float(np.linalg.norm(wrench[:3]))
        if not np.isfinite(force) or force > self.limits.force_limit_n:
            self.arm.stop()
            raise SafetyError(
                f"external force |f| = {force:.2f} N at tcp {tcp!r} exceeds the limit {self.limits.force_limit_n:.2f} N;"
                " the arm was stopped"
            )

    def joint_positions(self) -> np.ndarray:
        return self.arm.joint_positions()

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> str | None:
        return self.arm.set_control_mode(mode, stiffness)

    @property
    def cartesian_spring(self) -> CartesianSpring:
        return cartesian_spring(self.arm)

    def stop(self) -> None:
        self.arm.stop()


@dataclass
class SetPoint:
    t_s: float
    tcp: str
    world_T_tcp: list
    duration_s: float


@dataclass
class DryRunArm:
    """An Arm that moves nothing: servo() records the set-point and 'arrives' at it instantly.

    `flange_T_tcp` maps tcp names to 4x4 flange_T_tcp (identity for any missing name); time advances by each
    set-point's duration on a virtual clock (no sleeping).
    """

    start_world_T_flange: np.ndarray = field(default_factory=lambda: np.eye(4))
    flange_T_tcp: dict = field(default_factory=dict)
    setpoints: list = field(default_factory=list)
    events: list = field(default_factory=list)
    joint_positions_rad: tuple = (0.0,) * 7

    def __post_init__(self):
        self._world_T_flange = np.array(self.start_world_T_flange, dtype=float)
        self._t = 0.0
        self._mode = ControlMode.POSITION

    def _flange_T(self, tcp: str) -> np.ndarray:
        if tcp not in TCP_NAMES and tcp not in self.flange_T_tcp:
            raise KeyError(f"unknown tcp {tcp!r}; known: {sorted(set(TCP_NAMES) | set(self.flange_T_tcp))}")
        return np.asarray(self.flange_T_tcp.get(tcp, np.eye(4)), dtype=float)

    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        return self._world_T_flange @ self._flange_T(tcp)

    def servo(self, world_T_tcp: np.ndarray, duration_s: float, tcp: str = "flange") -> None:
        pose = np.asarray(world_T_tcp, dtype=float)
        if pose.shape != (4, 4):
            raise ValueError(f"world_T_tcp must be 4x4, got {pose.shape}")
        if duration_s < 0:
            raise ValueError(f"duration_s {duration_s} must be >= 0")
        self._t += float(duration_s)
        self.setpoints.append(SetPoint(self._t, tcp, pose.tolist(), float(duration_s)))
        self._world_T_flange = pose @ invert(self._flange_T(tcp))

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        return np.zeros(6)

    def joint_positions(self) -> np.ndarray:
        """The configured start joint angles (a dry run has no kinematics, so they never change)."""
        return np.array(self.joint_positions_rad, dtype=float)

    def set_control_mode(self, mode: ControlMode, stiffness: CartesianStiffness | None = None) -> None:
        self._mode = ControlMode(mode)
        self.events.append({"t_s": self._t, "event": "control_mode", "mode": self._mode.value,
                            "stiffness": None if stiffness is None else {
                                "translational_n_per_m": list(stiffness.translational_n_per_m),
                                "rotational_nm_per_rad": list(stiffness.rotational_nm_per_rad),
                                "damping_ratio": stiffness.damping_ratio}})

    def stop(self) -> None:
        self.events.append({"t_s": self._t, "event": "stop"})

    def to_dict(self) -> dict:
        return {"setpoints": [sp.__dict__ for sp in self.setpoints], "events": list(self.events),
                "units": {"t_s": "s", "world_T_tcp": "4x4, metres", "duration_s": "s"}}

    def write_json(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    def plot_png(self, path, title: str = "dry run: planned TCP set-points") -> Path:
        import matplotlib

        matplotlib.use("Agg", force=False)
        from matplotlib.figure import Figure
        from matplotlib.backends.backend_agg import FigureCanvasAgg

        if not self.setpoints:
            raise ValueError("no set-points to plot")
        fig = Figure(figsize=(10, 4.5))
        FigureCanvasAgg(fig)
        ax3d = fig.add_subplot(1, 2, 1, projection="3d")
        ax_t = fig.add_subplot(1, 2, 2)
        for tcp in sorted({sp.tcp for sp in self.setpoints}):
            pts = [sp for sp in self.setpoints if sp.tcp == tcp]
            xyz = np.array([np.asarray(sp.world_T_tcp)[:3, 3] for sp in pts])
            ts = np.array([sp.t_s for sp in pts])
            ax3d.plot(xyz[:, 0], xyz[:, 1], xyz[:, 2], ".-", label=tcp)
            for k, axis in enumerate("xyz"):
                ax_t.plot(ts, xyz[:, k], ".-", label=f"{tcp} {axis}")
        ax3d.set_xlabel("x [m]")
        ax3d.set_ylabel("y [m]")
        ax3d.set_zlabel("z [m]")
        ax3d.legend(fontsize=7)
        ax_t.set_xlabel("t [s]")
        ax_t.set_ylabel("position [m]")
        ax_t.legend(fontsize=7)
        fig.suptitle(title)
        path = Path(path)
        fig.savefig(path, dpi=80)
        return path
