"""The native step path (sim/native_steps.py) gives what the per-step Python path gives, bit for bit: free motion,
a contact that begins inside a tick (the pad pressed onto the plate in joint impedance, the ink worn), and the IK
servo step."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.robot.motion import Line, follow
from wiper_sim.sim import native_steps
from wiper_sim.sim.arm import SimArm
from wiper_sim.sim.ink_layer import InkLayer
from wiper_sim.sim.world import SimWorld
from wiper_sim.trial.poses import facing_stage_pose, spray_start_pose

pytestmark = pytest.mark.skipif(not native_steps.available()[0], reason="native steps unavailable here")


def _cell(native: bool):
    world = SimWorld(load_scenario())
    ink = InkLayer(world, np.random.default_rng(1))
    arm = SimArm(world)
    if not native:
        world._native = None
        arm.ik._native = False
    runs = []
    if world._native is not None:  # count the runner's calls that stopped at a contact
        name, runner = world._native

        def counted(n, times):
            done = runner(n, times)
            runs.append((done, world.data.ncon))
            return done

        world._native = (name, counted)
    return world, arm, ink, runs


def _state(world, arm, ink):
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(world.model, spec))
    mujoco.mj_getState(world.model, world.data, state, spec)
    return (state, arm.tau_ext.copy(), arm._sensing.copy(), arm.drain_true_pad_forces(), ink.ink.thickness_um.copy(),
            ink.lifted_steps, ink.contact_force_n, world.rng.bit_generator.state["state"])


def _press(native: bool):
    """The wiper from 10 mm in front of the plate to 4 mm into it, in joint impedance, then held."""
    world, arm, ink, runs = _cell(native)
    world_T_stage = world.cell.world_T_stage
    away = facing_stage_pose(world_T_stage, (0.0, -0.06, 0.0), 0.01)
    into = facing_stage_pose(world_T_stage, (0.0, -0.06, 0.0), -0.004)
    arm.reset_to(arm.solve_ik(away, "wiper"))
    follow(arm, Line(away, into, 0.02, "wiper"), 100.0)
    arm.servo(into, 0.1, "wiper")
    return _state(world, arm, ink), runs


def _sweep(native: bool):
    """The nozzle along a 100 mm line and back in front of the plate: no contact."""
    world, arm, ink, runs = _cell(native)
    start = spray_start_pose(world.cell.world_T_stage, 0.1)
    arm.reset_to(arm.solve_ik(start, "nozzle"))
    goal = start.copy()
    goal[:3, 3] += world.cell.world_T_stage[:3, 1] * 0.1
    follow(arm, Line(start, goal, 0.05, "nozzle"), 100.0)
    follow(arm, Line(goal, start, 0.05, "nozzle"), 100.0)
    return _state(world, arm, ink), runs


def _assert_same(fast, plain):
    for a, b in zip(fast, plain):
        if isinstance(a, np.ndarray):
            assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
        else:
            assert a == b


def test_free_motion_natively_equals_the_per_step_path_bit_for_bit():
    (fast, runs), (plain, _) = _sweep(True), _sweep(False)
    assert len(runs) > 300 and all(done == 5 and ncon == 0 for done, ncon in runs)  # every tick ran natively
    assert fast[3].shape[0] > 1500 and np.all(fast[3][:, 1] == 0.0)  # the pad's truth, one row a step
    assert np.max(np.abs(fast[1])) > 0.0  # the noisy sensing ran
    _assert_same(fast, plain)


def test_a_contact_begun_inside_a_tick_hands_that_step_to_the_hooks_and_equals_the_per_step_path():
    (fast, runs), (plain, _) = _press(True), _press(False)
    stops = [done for done, ncon in runs if ncon > 0]
    assert stops and any(done < 5 for done in stops)  # a runner stopped inside a tick, at the first touch
    assert fast[5] > 0 and np.max(fast[3][:, 1]) > 1.0  # the ink was worn, the pad pressed (N)
    _assert_same(fast, plain)


def test_the_probed_fields_read_what_the_bindings_read():
    world, arm, ink, _ = _cell(True)
    fields = native_steps.DataFields(world.data)
    world_T_stage = world.cell.world_T_stage
    arm.reset_to(arm.solve_ik(facing_stage_pose(world_T_stage, (0.0, -0.06, 0.0), -0.004), "wiper"))
    for _ in range(20):
        world.tick()
        assert fields.ncon[0] == world.data.ncon and fields.time[0] == world.data.time
    assert world.data.ncon > 0


def test_the_native_ik_servo_step_equals_the_python_one():
    world = SimWorld(load_scenario())
    arm = SimArm(world)
    site = arm.site_ids["nozzle"]
    start = spray_start_pose(world.cell.world_T_stage, 0.1)
    q = arm.solve_ik(start, "nozzle")
    for offset in ([0.0, 0.0, 0.0], [0.02, -0.01, 0.03], [0.3, 0.2, -0.1]):  # the last far: the speed limit acts
        target = start.copy()
        target[:3, 3] += offset
        arm.ik._native = True
        fast = arm.ik.step(q, target, site, world.control_dt)
        arm.ik._native = False
        plain = arm.ik.step(q, target, site, world.control_dt)
        assert np.array_equal(fast, plain)
        q = fast


def test_without_the_native_library_the_arm_steps_through_the_bindings(monkeypatch):
    monkeypatch.setattr(native_steps, "_UNAVAILABLE", "no libmujoco here (test)")
    native_steps.field_offsets.cache_clear()
    try:
        assert native_steps.available() == (False, "no libmujoco here (test)")
        world = SimWorld(load_scenario())
        arm = SimArm(world)
        assert world._native is None and arm._native_fields is None
        world.run_for(0.05)
        assert world.time == pytest.approx(0.05)
    finally:
        monkeypatch.undo()
        native_steps.field_offsets.cache_clear()
    assert native_steps.available()[0]


def test_the_runner_stays_off_while_its_hook_is_not_among_the_step_hooks():
    world = SimWorld(load_scenario())
    SimArm(world)
    world.tick()
    world._step_hooks = [(name, hook) for name, hook in world._step_hooks if name != "arm"]
    assert world._native_steps() == 0
    world._step_hooks = world._step_hooks + [("check", lambda w, dt: None)]  # a hook without a batch
    assert world._native_steps() == 0


def test_a_tick_begun_in_contact_or_short_of_memory_runs_through_the_bindings(monkeypatch):
    world, arm, ink, runs = _cell(True)
    world.tick()
    assert arm._native_sensed_steps(5, np.zeros(5)) == 5
    monkeypatch.setattr(native_steps, "MEMORY_SHARE", world.data.maxuse_arena / world.data.narena)
    assert arm._native_sensed_steps(5, np.zeros(5)) == 0
    monkeypatch.undo()
    world_T_stage = world.cell.world_T_stage
    arm.reset_to(arm.solve_ik(facing_stage_pose(world_T_stage, (0.0, -0.06, 0.0), -0.004), "wiper"))
    world.tick()
    assert world.data.ncon > 0 and arm._native_sensed_steps(5, np.zeros(5)) == 0
