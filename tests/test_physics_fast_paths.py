"""The per-physics-step code's faster forms give the plain forms' bits: the small solves, the Cartesian impedance law,
the IK servo's step, the pad-plate contact reading and the ink layer's steps without a touch. (A trial's record is
bit-identical across them too; speed is measured by benchmarks/physics.py and benchmarks/trial_speed.py.)"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wiper_sim import linalg
from wiper_sim.config import load_scenario
from wiper_sim.geometry import look_at_rotation, pose_error
from wiper_sim.robot.interfaces import ControlMode
from wiper_sim.sim.arm import _EYE7, _SOLVE_DAMPING6, READY_QPOS, PadContacts, SimArm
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
    null = _EYE7 - jac.T @ np.linalg.solve(jac @ jac.T + _SOLVE_DAMPING6, jac)
    tau += null @ (20.0 * (READY_QPOS - data.qpos[arm._qpos_rows]) - 2.0 * qvel)
    return np.clip(tau, lower, upper)


def test_the_cartesian_impedance_law_gives_the_plain_laws_bits_while_the_arm_moves():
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
        assert np.array_equal(fast, _plain_cartesian_torque(arm))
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
        jac_aug = np.vstack([jac, ik._e1_row])
        err_aug = np.append(error, ik.e1_weight * (ik.rest[2] - q[2]))
        q = q + jac_aug.T @ np.linalg.solve(jac_aug @ jac_aug.T + ik._damping7, err_aug)
    step = q - start
    ratio = np.max(np.abs(step) / (ik.velocity_limits * dt))
    if ratio > 1.0:
        step /= ratio
    return np.clip(start + step, ik.lower + ik.margin, ik.upper - ik.margin)


def test_the_ik_step_gives_the_plain_steps_bits_near_and_far_and_at_the_speed_limit():
    world, arm = _arm_at_spray_start()
    site = arm.site_ids["nozzle"]
    q = arm.joint_positions()
    start = arm.tool_pose_site(site)
    rng = np.random.default_rng(3)
    for shift_m in (0.0005, 0.01, 0.2):  # within a tick's reach, a few ticks, far (the speed limit scales the step)
        target = start.copy()
        target[:3, 3] += rng.standard_normal(3) * shift_m
        fast = arm.ik.step(q, target, site, world.control_dt)
        assert np.array_equal(fast, _plain_ik_step(arm.ik, q, target, site, world.control_dt))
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
