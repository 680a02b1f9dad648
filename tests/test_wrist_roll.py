"""The wiper's roll per wiping phase (wiper_sim/trial/wrist.py), over a fake arm planner: pure, no MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

from wiper_sim.geometry import make_pose, rot_z
from wiper_sim.trial.wrist import (ROLL_FLIP_MARGIN_DEG, choose_wiper_roll, half_turn_seed, limit_margin_deg,
                                   WristTurn, quarter_turn_rad, rolled)

BASE = make_pose(rot_z(0.3), (0.8, 0.1, 0.4))  # the line's poses share this orientation (roll 0)
LINE = [BASE @ make_pose(None, (dx, 0.0, 0.0)) for dx in (0.0, -0.09, 0.09)]
Q_NOW = np.deg2rad([30.0, 30.0, 0.0, -70.0, 110.0, -70.0, -170.0])


def _roll_of(pose) -> float:
    """The pose's roll about its z axis relative to BASE (rad, in (-π, π])."""
    x = BASE[:3, :3].T @ pose[:3, 0]
    return float(np.arctan2(x[1], x[0]))


class FakePlanner:
    """`solve_ik` gives joints whose A7 (deg) is `a7_deg(roll)` and whose A4 is `a4_deg(roll)` (others well inside
    their limits), or refuses the rolls `refuse(roll)` names; records the seeds it was given."""

    def __init__(self, a7_deg, a4_deg=lambda roll: -60.0, refuse=lambda roll: False):
        self.a7_deg, self.a4_deg, self.refuse, self.seeds = a7_deg, a4_deg, refuse, []

    def solve_ik(self, world_T_tcp, tcp="flange", q_init=None):
        roll = _roll_of(world_T_tcp)
        self.seeds.append((round(np.degrees(roll)), None if q_init is None else np.array(q_init)))
        if self.refuse(roll):
            raise RuntimeError("no IK solution: outside the iiwa's reach or limits")
        return np.deg2rad([20.0, 40.0, 10.0, self.a4_deg(roll), 90.0, -60.0, self.a7_deg(roll)])

    def tool_pose(self, tcp="flange"):
        return BASE  # the wiper's z along the flange's


def _near_zero(roll):
    return abs(roll) < 0.1


def test_the_half_turn_is_chosen_where_roll_0_comes_near_a_limit_and_it_keeps_farther_off():
    arm = FakePlanner(a7_deg=lambda roll: -168.0 if _near_zero(roll) else 12.0, a4_deg=lambda roll: -85.0)
    roll, record = choose_wiper_roll(arm, LINE, Q_NOW)
    assert roll == pytest.approx(np.pi)
    assert record == {"wiper_roll_0_margin_deg": 7.0, "wiper_roll_180_margin_deg": 35.0}
    # The half turn is planned from the seed with A7 turned by π toward the middle of its range.
    pi_seeds = [q for r, q in arm.seeds if abs(r) == 180]
    assert len(pi_seeds) == len(LINE)
    assert np.degrees(pi_seeds[0][6]) == pytest.approx(10.0)
    assert np.degrees(half_turn_seed(np.deg2rad([0, 0, 0, 0, 0, 0, 30.0]))[6]) == pytest.approx(-150.0)


def test_roll_0_is_kept_where_it_stays_outside_the_margin_even_if_the_half_turn_does_better():
    a7 = 175.0 - ROLL_FLIP_MARGIN_DEG - 1.0  # 16 deg inside its limit
    arm = FakePlanner(a7_deg=lambda roll: a7 if _near_zero(roll) else 0.0, a4_deg=lambda roll: -30.0)
    roll, record = choose_wiper_roll(arm, LINE, Q_NOW)
    assert roll == 0.0 and record["wiper_roll_0_margin_deg"] == pytest.approx(16.0)


def test_roll_0_is_kept_where_the_half_turn_does_no_better_or_has_no_solution():
    worse = FakePlanner(a7_deg=lambda roll: -170.0 if _near_zero(roll) else 172.0)
    assert choose_wiper_roll(worse, LINE, Q_NOW)[0] == 0.0
    unsolved = FakePlanner(a7_deg=lambda roll: -170.0, refuse=lambda roll: not _near_zero(roll))
    roll, record = choose_wiper_roll(unsolved, LINE, Q_NOW)
    assert roll == 0.0 and record["wiper_roll_180_margin_deg"] is None


def test_the_half_turn_is_chosen_where_roll_0_has_no_solution_over_the_line():
    arm = FakePlanner(a7_deg=lambda roll: 5.0, refuse=_near_zero)
    roll, record = choose_wiper_roll(arm, LINE, Q_NOW)
    assert roll == pytest.approx(np.pi) and record["wiper_roll_0_margin_deg"] is None


def test_an_arm_without_a_planner_keeps_roll_0():
    class Physical:
        def tool_pose(self, tcp="flange"):
            return BASE
    assert choose_wiper_roll(Physical(), LINE, Q_NOW) == (0.0, {})


@pytest.mark.parametrize("a7_goal_deg", [10.0, -165.0])
def test_the_half_turn_goes_through_a_quarter_turn_the_way_a7_goes_and_back_the_same_way(a7_goal_deg):
    arm = FakePlanner(a7_deg=lambda roll: a7_goal_deg)
    arm.joint_positions = lambda: Q_NOW  # A7 now at -170 deg: it must turn positive
    assert np.degrees(quarter_turn_rad(arm, BASE, np.pi, Q_NOW)) == pytest.approx(90.0)
    wrist = WristTurn(np.pi)
    there = wrist.moves(arm, BASE, turned=True)
    assert len(there) == 2 and wrist.turned
    assert np.degrees(_roll_of(there[0])) == pytest.approx(90.0) and np.allclose(there[1], rolled(BASE, np.pi))
    assert wrist.moves(arm, BASE, turned=True) == []  # turned already
    back = wrist.moves(arm, BASE, turned=False)  # for a look: back through the same quarter turn only
    assert len(back) == 1 and np.allclose(back[0], there[0]) and not wrist.turned
    down = FakePlanner(a7_deg=lambda roll: -175.0)  # a goal below A7 now: the other way round
    assert np.degrees(quarter_turn_rad(down, BASE, np.pi, Q_NOW)) == pytest.approx(270.0)
    assert WristTurn(0.0).moves(arm, BASE, turned=True) == []  # roll 0: no extra moves


def test_limit_margin_is_the_smallest_distance_to_any_axis_limit():
    assert limit_margin_deg(np.deg2rad([0, 0, 0, 0, 0, 0, -170.0])) == pytest.approx(5.0)
    assert limit_margin_deg(np.deg2rad([0, 110.0, 0, 0, 0, 0, 0])) == pytest.approx(10.0)
