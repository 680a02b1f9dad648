"""The wiping pad (assets/ezgripper/ezgripper.xml): a bed of sprung sphere tufts, its stiffness, footprint and
contact reading (sim/arm.py PadContacts), and the ink field's tile removal that integrates it per step."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wiper_sim.config import InkConfig, load_scenario
from wiper_sim.sim.arm import pad_contact_geoms
from wiper_sim.sim.ink import InkField
from wiper_sim.sim.ink_layer import tuft_grid
from wiper_sim.sim.scene import build_cell

TUFTS = 12
PAD_STIFFNESS_N_PER_MM = 2.0   # pressed flat: 5 N squeeze the pad 2.5 mm (the box pad's spring, kept)
FOOTPRINT_MM = (40.0, 60.0)


@pytest.fixture(scope="module")
def model():
    return build_cell(load_scenario(None, [])).model


def test_the_pad_touches_through_its_tufts_only(model):
    tufts = pad_contact_geoms(model)
    assert len(tufts) == TUFTS
    assert all(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE for g in tufts)
    pad = model.geom("wiper_pad").id
    assert model.geom_contype[pad] == 0 and model.geom_conaffinity[pad] == 0
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    r = data.geom_xmat[pad].reshape(3, 3)
    local_mm = (data.geom_xpos[tufts] - data.geom_xpos[pad]) @ r * 1000.0
    assert tuft_grid(local_mm[:, :2]) == (3, 4)
    # the tufts' tiles tile the sponge's 40 x 60 mm face; the tufts' tips lie on the face (the wiper site)
    extent = local_mm[:, :2].max(0) - local_mm[:, :2].min(0) + np.array(FOOTPRINT_MM) / (3, 4)
    np.testing.assert_allclose(extent, FOOTPRINT_MM, atol=0.02)  # the file rounds to 0.01 mm
    tips_mm = local_mm[:, 2] + model.geom_size[tufts, 0] * 1000.0
    np.testing.assert_allclose(tips_mm, model.geom_size[pad, 2] * 1000.0, atol=0.02)


def test_the_pad_pressed_flat_is_2_N_per_mm(model):
    """5 N spread over the tufts squeeze the face 2.5 mm: tufts in series with the backing slide."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    tufts = pad_contact_geoms(model)
    bodies = model.geom_bodyid[tufts]
    approach = data.site("wiper").xmat.reshape(3, 3)[:, 2]
    start = data.geom_xpos[tufts].copy()
    for _ in range(1500):
        data.xfrc_applied[bodies, :3] = -5.0 / TUFTS * approach
        data.qpos[:7], data.qvel[:7] = 0.0, 0.0  # hold the arm where it is (no actuators needed)
        mujoco.mj_step(model, data)
    squeeze_mm = float(np.mean((start - data.geom_xpos[tufts]) @ approach)) * 1000.0
    assert squeeze_mm == pytest.approx(5.0 / PAD_STIFFNESS_N_PER_MM, rel=0.03)


def test_tile_budgets_add_so_per_step_removal_can_be_applied_at_once():
    """Removing b1 then b2 under a tile lifts exactly what b1 + b2 does (loose film first, then the dried layer)."""
    cfg = InkConfig(smear_fraction=0.0)
    one = InkField(300.0, 1.0, cfg, np.random.default_rng(3))
    two = one.copy()
    centre = np.array([[cfg.centre_x_mm, cfg.centre_y_mm]])
    r0, r1, c0, c1, cells, on = one.tile_bounds(centre, [6.67, 7.5])
    assert on.all() and cells[0] == 14 * 16
    depths = one.preston_depth_um([0.4, 0.4, 0.4], np.full(3, cells[0]), [0.1, 0.1, 0.1])
    # p = 0.4 N / 224 mm² = 1.79 kPa; k (p - p_pickup) s
    assert depths[0] == pytest.approx(cfg.preston_k_um_per_kpa_mm * (400.0 / 224.0 - cfg.pickup_pressure_kpa) * 0.1)
    for d in depths * 40:
        one.remove_tiles(r0, r1, c0, c1, [d], [[1.0, 0.0]])
    two.remove_tiles(np.repeat(r0, 3), np.repeat(r1, 3), np.repeat(c0, 3), np.repeat(c1, 3), depths * 40,
                     np.tile([1.0, 0.0], (3, 1)))
    np.testing.assert_allclose(one.loose_um, two.loose_um, atol=1e-12)
    np.testing.assert_allclose(one.dried_um, two.dried_um, atol=1e-12)
    assert one.lifted_volume_mm3 == pytest.approx(two.lifted_volume_mm3) and one.lifted_volume_mm3 > 0


def test_tile_bounds_match_the_wipe_rectangles():
    field = InkField(300.0, 1.0, InkConfig(), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    for _ in range(100):
        pts, half = rng.uniform(-170, 170, (12, 2)), rng.uniform(0.3, 9, 2)
        for a, b in zip(field.tile_bounds(pts, half), field._rects(pts, half)):
            np.testing.assert_array_equal(a, b)
