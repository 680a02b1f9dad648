"""The per-physics-step code's faster forms against the plain forms: the small solves, the pad-plate contact reading and
the ink layer's steps without a touch give the plain forms' bits; the compiled Cartesian impedance law, IK servo step,
joint command and torque sensing (sim/step_kernels.py) give their numbers to rounding (1e-12 relative). Speed is
measured by benchmarks/physics.py and benchmarks/trial_speed.py."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wiper_sim import linalg
from wiper_sim.config import load_scenario
from wiper_sim.geometry import look_at_rotation, pose_error
from wiper_sim.robot.interfaces import ControlMode
from wiper_sim.robot.force import MomentumObserver, WrenchFilter
from wiper_sim.sim.arm import READY_QPOS, SOLVE_DAMPING, PadContacts, SimArm
from wiper_sim.sim.backend import SimBackend
from wiper_sim.sim.world import SimWorld
from wiper_sim.trial.poses import spray_start_pose


def test_solve_gives_numpy_linalg_solve_bits_and_falls_back_for_other_types():
    rng = np.random.default_rng(7)
    for n in (6, 7):
        for _ in range(200):
            jac = np.asfortranarray(rng.standard_normal((n, 7)))
            a = jac @ jac.T + 1e-6 * np.eye(n)
            assert np.array_equal(linalg.solve(a, jac), np.linalg.solve(a, jac))
            b = rng.standard_normal(n)
            assert np.array_equal(linalg.solve(a, b), np.linalg.solve(a, b))
    a32 = (np.eye(3) * 2.0).astype(np.float32)
    x = linalg.solve(a32, np.ones(3, np.float32))
    assert x.dtype == np.linalg.solve(a32, np.ones(3, np.float32)).dtype and np.allclose(x, 0.5)
    stacked = np.eye(3)[None] * 4.0  # not one 2-D system: numpy's own solve, checks and errors
    assert np.array_equal(linalg.solve(stacked, np.ones((1, 3, 1))), np.linalg.solve(stacked, np.ones((1, 3, 1))))
    with pytest.raises(np.linalg.LinAlgError):
        linalg.solve(np.zeros((2, 2))[None], np.ones((1, 2, 1)))


def _arm_at_spray_start() -> tuple[SimWorld, SimArm]:
    world = SimWorld(load_scenario(None, []))
    arm = SimArm(world)
    arm.reset_to(arm.solve_ik(spray_start_pose(world.cell.world_T_stage, 0.1), "nozzle"))
    return world, arm


def _plain_cartesian_torque(arm: SimArm) -> np.ndarray:
    """The law as written before its fast form: np.vstack, @, np.linalg.solve and np.clip."""
    target, site = arm._cart_target
    data = arm.world.data
    error = pose_error(arm.tool_pose_site(site), target)
    mujoco.mj_jacSite(arm.world.model, data, arm._jacp, arm._jacr, site)
    jac = np.vstack([arm._jacp[:, arm.dof_adr], arm._jacr[:, arm.dof_adr]])
    qvel = data.qvel[arm._dofs]
    k, d, lower, upper = arm._impedance_gains()
    tau = jac.T @ (k * error - d * (jac @ qvel))
    null = np.eye(7) - jac.T @ np.linalg.solve(jac @ jac.T + SOLVE_DAMPING * np.eye(6), jac)
    tau += null @ (20.0 * (READY_QPOS - data.qpos[arm._qpos_rows]) - 2.0 * qvel)
    return np.clip(tau, lower, upper)


def _close(fast: np.ndarray, plain: np.ndarray, rtol: float = 1e-12) -> bool:
    """Equal to rounding: within rtol of the larger magnitude (the compiled forms sum in another order)."""
    scale = max(float(np.max(np.abs(plain))), 1e-300)
    return bool(np.max(np.abs(fast - plain)) <= rtol * scale)


def test_the_compiled_cartesian_impedance_law_gives_the_plain_laws_numbers_while_the_arm_moves():
    world, arm = _arm_at_spray_start()
    arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE)
    target, site = arm._cart_target
    moved = target.copy()
    moved[:3, 3] += [0.02, -0.03, 0.01]  # a step in the set-point: the arm accelerates, the torques change
    arm._cart_target = (moved, site)
    checked = 0
    for _ in range(40):
        world.tick()
        arm._cartesian_impedance_torque()
        fast = world.data.ctrl[arm._act_rows].copy()
        assert _close(fast, _plain_cartesian_torque(arm))
        checked += np.count_nonzero(fast)
    assert checked > 0


def _plain_ik_step(ik, qpos_arm, world_T_target, site_id, dt, iterations=2):
    """The IK servo's step as written before its fast form."""
    q = np.array(qpos_arm, dtype=float)
    start = q.copy()
    for _ in range(iterations):
        error = pose_error(ik.site_pose(q, site_id), world_T_target)
        mujoco.mj_comPos(ik.model, ik.data)
        mujoco.mj_jacSite(ik.model, ik.data, ik._jacp, ik._jacr, site_id)
        jac = np.vstack([ik._jacp[:, ik.dof_adr], ik._jacr[:, ik.dof_adr]])
        e1_row = np.zeros((1, 7))
        e1_row[0, 2] = ik.e1_weight
        jac_aug = np.vstack([jac, e1_row])
        err_aug = np.append(error, ik.e1_weight * (ik.rest[2] - q[2]))
        q = q + jac_aug.T @ np.linalg.solve(jac_aug @ jac_aug.T + ik.damping**2 * np.eye(7), err_aug)
    step = q - start
    ratio = np.max(np.abs(step) / (ik.velocity_limits * dt))
    if ratio > 1.0:
        step /= ratio
    return np.clip(start + step, ik.lower + ik.margin, ik.upper - ik.margin)


def test_the_compiled_ik_step_gives_the_plain_steps_numbers_near_and_far_and_at_the_speed_limit():
    world, arm = _arm_at_spray_start()
    site = arm.site_ids["nozzle"]
    q = arm.joint_positions()
    start = arm.tool_pose_site(site)
    rng = np.random.default_rng(3)
    for shift_m in (0.0005, 0.01, 0.2):  # within a tick's reach, a few ticks, far (the speed limit scales the step)
        target = start.copy()
        target[:3, 3] += rng.standard_normal(3) * shift_m
        fast = arm.ik.step(q, target, site, world.control_dt)
        plain = _plain_ik_step(arm.ik, q, target, site, world.control_dt)
        assert _close(fast - q, plain - q, rtol=1e-10) and _close(fast, plain)  # the step itself, and the set-point
    far = start.copy()
    far[:3, 3] += 0.2
    step = arm.ik.step(q, far, site, world.control_dt) - q
    # at the speed limit: the fastest joint moves exactly its limit in the tick, the others less
    assert np.isclose(np.max(np.abs(step) / (arm.ik.velocity_limits * world.control_dt)), 1.0, rtol=1e-12, atol=0)
    assert np.array_equal(arm.ik.site_jacobian(site), np.vstack([arm.ik._jacp[:, arm.ik.dof_adr],
                                                                arm.ik._jacr[:, arm.ik.dof_adr]]))
    assert arm.ik.site_jacobian(site).flags.f_contiguous  # the layout BLAS's sums follow


def _pressed_backend() -> SimBackend:
    """The pad pressed 3 mm into the plate face, square to it (IK on the wiper TCP), contacts computed."""
    backend = SimBackend(load_scenario(None, []))
    world, arm = backend.world, backend.arm
    model, data = world.model, world.data
    face = model.geom("plate_face").id
    normal = data.geom_xmat[face].reshape(3, 3)[:, 2]
    surface = data.geom_xpos[face] + normal * model.geom_size[face, 2]
    target = np.eye(4)
    target[:3, :3] = look_at_rotation(-normal)
    target[:3, 3] = surface - normal * 0.003
    arm.reset_to(arm.solve_ik(target, "wiper"))
    mujoco.mj_forward(model, data)
    return backend


def _plain_read(reader: PadContacts):
    """The pad-plate contacts read as before the fast form (boolean masks, np.where)."""
    data = reader.data
    ncon = data.ncon
    con = data.contact
    geom = con.geom[:ncon]
    is_pad = np.zeros(reader.model.ngeom, dtype=bool)
    is_pad[reader.pad_geoms] = True
    pad1, pad2 = is_pad[geom[:, 0]], is_pad[geom[:, 1]]
    sel = (pad1 & (geom[:, 1] == reader.plate_geom)) | (pad2 & (geom[:, 0] == reader.plate_geom))
    adr, dim = con.efc_address[:ncon][sel], con.dim[:ncon][sel]
    rows = np.maximum(2 * (dim - 1), 1)
    force = data.efc_force[adr[:, None] + np.arange(rows[0])].sum(axis=1)
    geoms = np.where(pad1[sel], geom[sel, 0], geom[sel, 1])
    return geoms, con.pos[:ncon][sel], np.maximum(force, 0.0)


def test_the_pad_plate_contacts_are_read_as_the_plain_read_and_as_mujoco_reports_them():
    backend = _pressed_backend()
    world = backend.world
    model, data = world.model, world.data
    reader = PadContacts.of(world)
    reader._stamp = None
    geoms, pos, force = reader.read()
    assert geoms.size >= 4  # most of the 12 tufts touch
    for fast, plain in zip((geoms, pos, force), _plain_read(reader)):
        assert fast.dtype == plain.dtype and np.array_equal(fast, plain)
    # ... and as mj_contactForce gives them, contact by contact
    wrench = np.zeros(6)
    expected = []
    for i in range(data.ncon):
        g1, g2 = data.contact.geom[i]
        if {int(g1), int(g2)} & {reader.plate_geom} and (g1 in reader.pad_geoms or g2 in reader.pad_geoms):
            mujoco.mj_contactForce(model, data, i, wrench)
            expected.append((int(g1) if g1 in reader.pad_geoms else int(g2), data.contact.pos[i].copy(), wrench[0]))
    assert [g for g, _, _ in expected] == geoms.tolist()
    np.testing.assert_allclose(pos, [p for _, p, _ in expected], rtol=0, atol=0)
    np.testing.assert_allclose(force, [max(f, 0.0) for _, _, f in expected], rtol=1e-12, atol=1e-12)


def test_ink_steps_without_a_touch_remove_nothing_and_leave_no_previous_points():
    backend = SimBackend(load_scenario(None, []))
    world, ink_layer = backend.world, backend.ink_layer
    loose = ink_layer.ink.loose_um.copy()
    world.tick()  # the arm at its ready pose: far from the plate
    assert ink_layer.step_force_n == 0.0 and not ink_layer.in_contact
    assert np.isnan(ink_layer._prev_xy).all() and ink_layer._steps == 0 and ink_layer._touched_steps == 0
    assert np.array_equal(ink_layer.ink.loose_um, loose)
    # pressed: the steps touch, and the tick after them applies what they stored
    pressed = _pressed_backend()
    pressed.world.tick()
    assert pressed.ink_layer.in_contact and pressed.ink_layer.step_force_n > 0.0
    assert np.isfinite(pressed.ink_layer._prev_xy).any()


def _plain_sensing(arm: SimArm, observer: MomentumObserver, lowpass: WrenchFilter, noise: np.ndarray) -> np.ndarray:
    """One physics step of the arm's torque sensing as written in numpy: robot/force.py's observer and low-pass."""
    model, data = arm.world.model, arm.world.data
    mass_full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_full)
    dofs = arm.dof_adr
    mass = mass_full[np.ix_(dofs, dofs)]
    qvel = data.qvel[dofs].copy()
    kv = -model.actuator_biasprm[arm.act_ids, 2]
    tau = data.sensordata[arm.torque_adr] - kv * model.opt.timestep * data.qacc[dofs] + noise
    residual = observer.update(mass, qvel, tau, data.qfrc_bias[dofs].copy(), -arm.joint_damping * qvel,
                               model.opt.timestep)
    return lowpass.update(residual, model.opt.timestep)


@pytest.mark.parametrize("mode", [ControlMode.JOINT_IMPEDANCE, ControlMode.CARTESIAN_IMPEDANCE])
def test_the_compiled_torque_sensing_gives_the_momentum_observers_numbers_step_by_step(mode):
    """The arm pushed by a set-point step (joint or Cartesian impedance): at every physics step the compiled sensing
    (the sensors with their noise, the observer and the low-pass) equals robot/force.py's numpy chain fed the same
    sensor values, and the noise is the world generator's, seven values a step."""
    world, arm = _arm_at_spray_start()
    arm.set_control_mode(mode)
    site = arm.site_ids["nozzle"]
    target = arm.tool_pose_site(site)
    target[:3, 3] += [0.01, -0.02, 0.015]
    observer = MomentumObserver(7, gain_per_s=arm.observer_gain_per_s)
    lowpass = WrenchFilter(cutoff_hz=arm.lowpass_hz)
    twin = np.random.default_rng(world.scenario.seed)  # the world's stream, drawn as the sensors draw it
    twin.bit_generator.state = world.rng.bit_generator.state
    assert arm.torque_noise > 0.0
    arm.reset_to(arm.joint_positions())
    hooks = world._step_hooks
    compared = []

    def check(world_, dt):
        noise = twin.normal(0.0, arm.torque_noise, 7)
        plain = _plain_sensing(arm, observer, lowpass, noise)
        compared.append((arm.tau_ext.copy(), plain))

    world._step_hooks = hooks + [("check", check)]
    if mode == ControlMode.CARTESIAN_IMPEDANCE:
        arm._cart_target = (target, site)
        for _ in range(30):
            world.tick()
    else:
        for _ in range(30):
            arm._command_joints(arm.ik.step(arm.q_set, target, site, world.control_dt), world.control_dt)
    assert len(compared) == 30 * world.steps_per_tick
    assert max(np.max(np.abs(fast)) for fast, _ in compared) > 0.05  # it sensed something (N·m)
    for fast, plain in compared:
        assert _close(fast, plain, rtol=1e-9)
    assert world.rng.bit_generator.state == twin.bit_generator.state  # the same draws, no more, no fewer


def test_the_compiled_joint_command_gives_the_feed_forward_law():
    """ctrl = q_d + (kv q̇_d + M q̈_d) / kp, with the finite-difference velocity and acceleration of the set-points."""
    world, arm = _arm_at_spray_start()
    q0 = arm.q_set.copy()
    dt = world.control_dt
    q1 = q0 + np.linspace(0.001, 0.007, 7)
    mass_full = np.zeros((world.model.nv, world.model.nv))
    mujoco.mj_fullM(world.model, world.data, mass_full)
    mass = mass_full[np.ix_(arm.dof_adr, arm.dof_adr)]
    qd = (q1 - q0) / dt
    expected = q1 + (arm.joint_kv * qd + mass @ (qd / dt)) / arm.joint_kp
    world_tick = world.tick
    world.tick = lambda: None  # the command alone, no step after it
    try:
        arm._command_joints(q1, dt)
    finally:
        world.tick = world_tick
    assert _close(world.data.ctrl[arm.act_ids], expected)
    assert _close(arm._qd_set, qd)
