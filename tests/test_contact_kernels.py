"""The compiled contact read (sim/contact_kernels.py) gives the numpy form's values bit for bit: np.sum's order,
and the pad-plate contacts of a pressed pad and of cones of every kind, against the numpy read it replaced (kept
here as its specification)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.robot.motion import Line, follow
from wiper_sim.sim.arm import PadContacts, SimArm
from wiper_sim.sim import native_steps
from wiper_sim.sim.contact_kernels import pad_plate_contacts, tool_contact_wrench
from wiper_sim.sim.numpy_sums import numpy_sum
from wiper_sim.sim.world import SimWorld
from wiper_sim.trial.poses import facing_stage_pose


def _read_numpy(data, pad_side, pyramidal):
    ncon = data.ncon
    con = data.contact
    geom = con.geom[:ncon]
    side = pad_side[geom[:, 0], geom[:, 1]]
    sel = np.flatnonzero(side >= 0)
    adr, dim = con.efc_address[sel], con.dim[sel]
    force = np.zeros(adr.size)
    if pyramidal:
        rows = np.maximum(2 * (dim - 1), 1)
        for k in np.flatnonzero(adr >= 0):
            force[k] = data.efc_force[adr[k]:adr[k] + rows[k]].sum()
    else:
        live = adr >= 0
        force[live] = data.efc_force[adr[live]]
    return geom[sel, side[sel]], con.pos[sel], np.maximum(force, 0.0)


def _assert_equal(data, pad_side, pyramidal):
    con = data.contact
    got = pad_plate_contacts(con.geom, con.pos, con.efc_address, con.dim, data.efc_force, pad_side, pyramidal)
    expected = _read_numpy(data, pad_side, pyramidal)
    for a, b in zip(got, expected):
        assert np.array_equal(a, b)
    return got


def test_numpy_sum_takes_np_sums_order():
    rng = np.random.default_rng(0)
    for n in range(0, 41):
        for _ in range(50):
            values = rng.normal(size=n + 3) * 10.0 ** rng.integers(-8, 8, n + 3)
            assert numpy_sum(values, 2, n) == values[2:2 + n].sum()


@pytest.mark.parametrize("cone", ["pyramidal", "elliptic"])
@pytest.mark.parametrize("condim", [1, 3, 4, 6])
def test_contacts_of_every_cone_equal_the_numpy_read(cone, condim):
    xml = native_steps.PROBE_XML.replace("<mujoco>", f'<mujoco><option cone="{cone}"/>')
    model = mujoco.MjModel.from_xml_string(xml)
    model.geom_condim[:] = condim
    data = mujoco.MjData(model)
    for _ in range(20):
        mujoco.mj_step(model, data)
    side = np.full((model.ngeom, model.ngeom), -1, dtype=np.int8)
    side[0, 1:3], side[0, 3] = 1, 0  # the spheres' contacts with the plane; the last read with the plane as the pad
    got = _assert_equal(data, side, cone == "pyramidal")
    assert got[0].size == 3 and np.all(got[2] > 0.0)
    con = data.contact  # one contact's views are contiguous (another compiled variant): the same first contact
    first = pad_plate_contacts(con.geom[:1], con.pos[:1], con.efc_address[:1], con.dim[:1], data.efc_force, side,
                               cone == "pyramidal")
    assert con.geom[:1].flags.c_contiguous and all(np.array_equal(a, b[:1]) for a, b in zip(first, got))


def _pressed_pad(on_step=None):
    """The wiper from 10 mm in front of the plate to 4 mm into it, in joint impedance; `on_step(world, dt)` after
    every physics step."""
    world = SimWorld(load_scenario())
    arm = SimArm(world)
    world_T_stage = world.cell.world_T_stage
    away = facing_stage_pose(world_T_stage, (0.0, -0.06, 0.0), 0.01)
    into = facing_stage_pose(world_T_stage, (0.0, -0.06, 0.0), -0.004)
    arm.reset_to(arm.solve_ik(away, "wiper"))
    if on_step is not None:
        world.add_step_hook("check", on_step)
    follow(arm, Line(away, into, 0.02, "wiper"), 100.0)
    return world, arm


def test_a_pressed_pad_reads_the_numpy_contacts_at_every_step():
    counts = []

    def check(world, dt):
        if world.data.ncon:
            reader = PadContacts.of(world)
            counts.append(_assert_equal(world.data, reader._pad_side, reader._pyramidal)[0].size)

    world, _ = _pressed_pad(check)
    reader = PadContacts.of(world)
    assert counts and max(counts) >= 6  # several tufts pressed
    assert np.array_equal(reader.read()[2], _read_numpy(world.data, reader._pad_side, reader._pyramidal)[2])


@pytest.mark.skipif(not native_steps.library_loaded(), reason="MuJoCo's library is not callable from compiled code here")
def test_the_tools_true_wrench_from_compiled_code_sums_as_the_loop_through_the_bindings():
    """Bit for bit where BLAS's 3 x 3 product sums in order, as on the machines this was measured on; held to
    rounding here, as BLAS builds may differ."""
    world, arm = _pressed_pad()
    contacts = world.data.contact
    on_tool = arm._tool_geoms()
    first = on_tool[contacts.geom[:, 0]]
    picked = np.flatnonzero(first != on_tool[contacts.geom[:, 1]])
    origin = world.data.site_xpos[arm.site_ids["wiper"]]
    compiled = tool_contact_wrench(world.model._address, world.data._address, picked, first[picked], contacts.frame,
                                   contacts.pos, origin)
    through_bindings = arm._tool_contact_sum(picked, first, origin)
    assert picked.size >= 6 and through_bindings[2] != 0.0
    np.testing.assert_allclose(compiled, through_bindings, rtol=1e-13, atol=1e-15)
