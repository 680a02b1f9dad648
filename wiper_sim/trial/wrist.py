"""The wiper's roll about its own axis, chosen per wiping phase so that the joints stay off their axis limits.

The pad is symmetric under a half turn about the wiper's z axis (a tuft grid centred on the `wiper` site), so a
wiper pose and the same pose turned by π about its z axis wipe alike. At wide plate poses the roll the plane frame
gives (`EstimatedPlane.wiper_pose`, roll 0) puts the wrist near a limit (A7 of the iiwa at az -40, el +20); the
half turn takes it to the middle of its range. `choose_wiper_roll` asks the arm's planner (`solve_ik`, the twin's;
the physical arm has none, and keeps roll 0) for the stroke line's ends and centre with each roll and keeps roll 0
unless it comes within ROLL_FLIP_MARGIN_DEG of a limit and the half turn keeps farther off.
`quarter_turn_rad` plans the half turn (and the turn back, for a look) as two quarter turns, in the direction the
planner's A7 goes, so that the move cannot take the short way round onto the A7 stop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiper_sim.geometry import make_pose, rot_z
from wiper_sim.robot.joint_limits import POSITION_LIMITS_DEG

WIPER_ROLLS_RAD = (0.0, np.pi)  # the rolls the symmetric pad allows
ROLL_FLIP_MARGIN_DEG = 15.0  # roll 0 is kept while every joint stays this far inside its limit over the line
A3 = 2  # the elbow joint (KUKA's E1: the redundancy the Cartesian servo holds at 0)
A6 = 5  # the wrist pitch: at 0, A5 and A7 align (the wrist singularity)
A7 = 6  # the flange joint: it turns the tool about (nearly) its own axis


def rolled(world_T_wiper: np.ndarray, roll_rad: float) -> np.ndarray:
    """world_T_wiper turned by `roll_rad` about its own z axis."""
    return world_T_wiper @ make_pose(rot_z(roll_rad))


def limit_margin_deg(q_rad: np.ndarray) -> float:
    """The smallest distance (deg) of any joint to its axis limit (robot/joint_limits.POSITION_LIMITS_DEG)."""
    return float(np.min(POSITION_LIMITS_DEG - np.abs(np.rad2deg(np.asarray(q_rad, dtype=float)))))


def half_turn_seed(q_rad: np.ndarray) -> np.ndarray:
    """Joints with A7 turned by π toward the middle of its range: the IK seed for the half-turned wiper."""
    q = np.array(q_rad, dtype=float)
    q[A7] -= np.pi if q[A7] > 0.0 else -np.pi
    return q


def wrist_flip_seed(q_rad: np.ndarray) -> np.ndarray:
    """Joints with A6 mirrored through 0: the IK seed for the other wrist branch (a view whose joints flip A6,
    which a Cartesian line cannot reach through the wrist singularity)."""
    q = np.array(q_rad, dtype=float)
    q[A6] = -q[A6]
    return q


def line_poses(plane, line: tuple[float, float, float], standoff_m: float) -> list[np.ndarray]:
    """world_T_wiper (roll 0) of a stroke line (x_a, x_b, y) mm on an EstimatedPlane: the standoff (m) above its
    centre, then its centre and its two ends on the plane."""
    xa, xb, y = line
    xc = 0.5 * (xa + xb)
    return [plane.wiper_pose(xc, y, -standoff_m)] + [plane.wiper_pose(x, y, 0.0) for x in (xc, xa, xb)]


def line_solutions(solve, poses_world_T_wiper, q_seed: np.ndarray) -> list[np.ndarray] | None:
    """IK solutions of the poses in order, each seeded from the last (the first from `q_seed`); None where one
    has none."""
    out, q = [], np.asarray(q_seed, dtype=float)
    for pose in poses_world_T_wiper:
        try:
            q = np.asarray(solve(pose, "wiper", q), dtype=float)
        except (RuntimeError, ValueError):
            return None
        out.append(q)
    return out


def choose_wiper_roll(arm, line_poses_world_T_wiper, q_now_rad) -> tuple[float, dict]:
    """The wiper roll (rad, 0 or π) for a phase whose strokes pass through `line_poses_world_T_wiper` (roll 0,
    the standoff above the line's centre first, then the line's centre and ends), from joints `q_now_rad`, and
    each roll's smallest joint margin (deg, None where the planner has no solution) for the record.

    Roll 0 is kept where the arm has no planner, where its margin is at least ROLL_FLIP_MARGIN_DEG, or where
    the half turn does no better. The half turn is planned from `half_turn_seed` (the arm gets there through
    `quarter_turn_rad`)."""
    solve = getattr(arm, "solve_ik", None)
    if solve is None or q_now_rad is None:
        return 0.0, {}
    margins = {}
    for roll in WIPER_ROLLS_RAD:
        seed = q_now_rad if roll == 0.0 else half_turn_seed(q_now_rad)
        qs = line_solutions(solve, [rolled(p, roll) for p in line_poses_world_T_wiper], seed)
        margins[roll] = None if qs is None else min(limit_margin_deg(q) for q in qs)
    m0, m1 = margins[0.0], margins[np.pi]
    flip = m1 is not None and (m0 is None or (m0 < ROLL_FLIP_MARGIN_DEG and m1 > m0))
    record = {f"wiper_roll_{round(np.degrees(r))}_margin_deg": None if m is None else round(m, 2)
              for r, m in margins.items()}
    return (np.pi if flip else 0.0), record


def quarter_turn_rad(arm, world_T_wiper_goal: np.ndarray, roll_rad: float, q_now_rad) -> float:
    """The roll (rad) of the waypoint a half turn to `world_T_wiper_goal` turned by `roll_rad` goes through (and
    its way back): the goal turned a quarter turn short, the way the planner's A7 goes (from `q_now_rad` to its
    solution of the goal), so that no leg of the move is a rotation of about π, whose direction a straight line
    would pick by rounding (onto the A7 stop, or round the other way)."""
    qs = line_solutions(arm.solve_ik, [rolled(world_T_wiper_goal, roll_rad)], half_turn_seed(q_now_rad))
    turn = 1.0 if qs is None or qs[0][A7] >= q_now_rad[A7] else -1.0
    # A7's axis is the flange's z, the wiper's z up to the mount: A7 + δ turns the wiper by about +δ about its z
    # where the wiper's z is along the flange's, -δ where it is against it.
    return roll_rad - turn * _axis_sign(arm) * np.pi / 2.0


@dataclass
class WristTurn:
    """The phase's wiper roll (rad, 0 or π), and whether the wrist is turned to it now."""

    roll_rad: float = 0.0
    quarter_rad: float | None = None  # the waypoint's roll (quarter_turn_rad), planned at the first turn
    turned: bool = False

    def moves(self, arm, world_T_wiper: np.ndarray, turned: bool) -> list[np.ndarray]:
        """The wiper poses (at `world_T_wiper`, roll 0, turned) to move through to be `turned` or not: none where
        the wrist is so already or the roll is 0; else the quarter turn, then (turning) the rolled pose."""
        if self.roll_rad == 0.0 or self.turned == turned:
            return []
        if self.quarter_rad is None:
            self.quarter_rad = quarter_turn_rad(arm, world_T_wiper, self.roll_rad, arm.joint_positions())
        self.turned = turned
        return [rolled(world_T_wiper, r) for r in (self.quarter_rad, self.roll_rad)[:2 if turned else 1]]


def _axis_sign(arm) -> float:
    """+1 where the wiper's z axis points along the flange's, -1 against it (from the arm's tool poses)."""
    try:
        z_wiper, z_flange = arm.tool_pose("wiper")[:3, 2], arm.tool_pose("flange")[:3, 2]
    except (RuntimeError, ValueError):
        return 1.0
    return 1.0 if float(z_wiper @ z_flange) >= 0.0 else -1.0
