"""The LBR iiwa 14 R820's axis limits (KUKA's data sheet), and whether a joint has reached one.

The iiwa stops when an axis reaches its limit. The twin's MJCF puts the hard stop there, and its differential IK
and the host IK keep `IK_LIMIT_MARGIN_DEG` inside it. In Cartesian impedance nothing holds a joint off the stop:
a wrist that the Cartesian law pushes on reaches it, and the joint-torque force estimate then reads the stop's
torque as contact force. `joint_at_axis_limit` is how a trial sees that a real arm would have stopped.
"""

from __future__ import annotations

import numpy as np

POSITION_LIMITS_DEG = np.array([170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0])  # A1..A7, ±
IK_LIMIT_MARGIN_DEG = 2.0
# Within this of the limit a joint is at it: MuJoCo's limit constraint acts from the limit itself (margin 0), and
# the position-controlled arm, whose IK stops 2 deg short, never comes this close.
AT_LIMIT_TOLERANCE_DEG = 0.5


def joint_at_axis_limit(q_rad: np.ndarray) -> str | None:
    """None while every joint keeps more than AT_LIMIT_TOLERANCE_DEG inside its axis limit; else which joint,
    where it is and its limit, in words."""
    q_deg = np.rad2deg(np.asarray(q_rad, dtype=float))
    inside_deg = POSITION_LIMITS_DEG - np.abs(q_deg)
    i = int(np.argmin(inside_deg))
    if inside_deg[i] > AT_LIMIT_TOLERANCE_DEG:
        return None
    return f"joint A{i + 1} at {q_deg[i]:.1f} deg, at its axis limit of ±{POSITION_LIMITS_DEG[i]:g} deg"
