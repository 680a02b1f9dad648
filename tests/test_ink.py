"""The ink stain and its removal (wiper_sim/sim/ink.py): geometry, determinism, Preston removal, calibration."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wiper_sim.config import InkConfig
from wiper_sim.sim.ink import (INK_RGB, InkField, kinematic_round_trips, regulated_force_n,
                               unregulated_force_n)

PLATE_MM, CELL_MM = 300.0, 1.0
HALF_PAD = np.array([30.0, 20.0])  # the 60 x 40 mm pad as one contact point


def make_field(seed: int = 0, **overrides) -> InkField:
    return InkField(PLATE_MM, CELL_MM, dataclasses.replace(InkConfig(), **overrides), np.random.default_rng(seed))


@pytest.fixture(scope="module")
def calibration():
    """Mean true α (%) over seeds 0-2 for the stand-in wipes, computed once for the module."""
    stroke = InkConfig().length_mm + 60.0
    profiles = {"F5": lambda s: 5.0, "F1": lambda s: 1.0, "F2": lambda s: 2.0,
                "regulated": regulated_force_n(), "unregulated": unregulated_force_n(stroke, lost_fraction=0.3)}
    out = {}
    for name, force in profiles.items():
        alphas = []
        for seed in range(3 if name in ("F5", "regulated", "unregulated") else 1):
            field = make_field(seed)
            kinematic_round_trips(field, force)
            alphas.append(field.true_alpha_pct())
        out[name] = float(np.mean(alphas))
    return out


# ---------------------------------------------------------------------------------------------- the stain


def test_stain_area_and_extent_match_a_150_by_20_mm_stain_on_the_plate():
    cfg = InkConfig()
    field = make_field(0)
    area = field.true_coverage_mm2()
    assert 2500.0 <= area <= 3300.0, area
    rows, cols = np.nonzero(field.visible_mask())
    x, y = field.cell_centres_mm()
    xs, ys = x[cols], y[rows]
    assert cfg.length_mm - 12 <= xs.max() - xs.min() <= cfg.length_mm + 8
    assert cfg.width_mm - 4 <= ys.max() - ys.min() <= cfg.width_mm + 10
    assert abs(xs.mean() - cfg.centre_x_mm) < 3 and abs(ys.mean() - cfg.centre_y_mm) < 2
    # Row 0 is the top edge: a stain 60 mm below the centre lies in the lower half of the array.
    assert rows.min() > field.n // 2


def test_stain_has_irregular_edges_uneven_density_and_a_dried_share():
    field = make_field(1)
    mask = field.visible_mask()
    cols = np.flatnonzero(mask.any(0))[20:-20]
    top_rows = np.array([np.flatnonzero(mask[:, c])[0] for c in cols])
    assert top_rows.std() > 0.5  # the top edge wobbles (cells of 1 mm)
    loose = field.loose_um[mask]
    assert loose.std() / loose.mean() > 0.3
    dried_share = np.count_nonzero(field.dried_um > 0) / np.count_nonzero(mask)
    assert abs(dried_share - InkConfig().dried_fraction) < 0.03


def test_stain_is_determined_by_the_seed():
    a, b, c = make_field(7), make_field(7), make_field(8)
    assert np.array_equal(a.loose_um, b.loose_um) and np.array_equal(a.dried_um, b.dried_um)
    assert not np.array_equal(a.loose_um, c.loose_um)


@pytest.mark.parametrize("kwargs, word", [
    (dict(plate_size_mm=300.0, cell_mm=0.7), "cell_mm"),
    (dict(plate_size_mm=-1.0, cell_mm=1.0), "plate_size_mm"),
    (dict(plate_size_mm=300.0, cell_mm=1.0, rng=123), "rng"),
    (dict(plate_size_mm=100.0, cell_mm=1.0), "centre_x_mm"),
])
def test_bad_construction_arguments_raise_naming_the_argument(kwargs, word):
    args = dict(config=InkConfig(), rng=np.random.default_rng(0)) | kwargs
    with pytest.raises(ValueError, match=word):
        InkField(**args)


def test_bad_wipe_arguments_raise_naming_the_argument():
    field = make_field(0)
    p = np.array([[0.0, -60.0]])
    v = np.array([[50.0, 0.0]])
    with pytest.raises(ValueError, match="normal_forces_n"):
        field.wipe(p, [-1.0], v, HALF_PAD, 0.01)
    with pytest.raises(ValueError, match="normal_forces_n"):
        field.wipe(p, [1.0, 2.0], v, HALF_PAD, 0.01)
    with pytest.raises(ValueError, match="sliding_velocities_mm_s"):
        field.wipe(p, [1.0], np.zeros((2, 2)), HALF_PAD, 0.01)
    with pytest.raises(ValueError, match="patch_half_size_mm"):
        field.wipe(p, [1.0], v, [30.0, 0.0], 0.01)
    with pytest.raises(ValueError, match="dt_s"):
        field.wipe(p, [1.0], v, HALF_PAD, -0.01)


# ---------------------------------------------------------------------------------------------- removal


def one_step(field, force_n=5.0, speed_mm_s=50.0, dt_s=0.01, at=(0.0, -60.0)):
    return field.wipe(np.array([at]), np.array([force_n]), np.array([[speed_mm_s, 0.0]]), HALF_PAD, dt_s)


def test_a_stationary_pad_removes_nothing():
    field = make_field(0)
    before = field.thickness_um.copy()
    for _ in range(50):
        assert one_step(field, force_n=8.0, speed_mm_s=0.0) == 0.0
    assert np.array_equal(field.thickness_um, before)


def test_zero_force_removes_nothing():
    field = make_field(0)
    before = field.thickness_um.copy()
    kinematic_round_trips(field, lambda s: 0.0, round_trips=1)
    assert np.array_equal(field.thickness_um, before)
    assert field.true_alpha_pct() == 0.0


def test_removal_follows_preston_in_force_and_speed():
    """One short step (nothing runs out): lifted volume ∝ (p - p_pickup) and ∝ |v|."""
    cfg = InkConfig()
    area_mm2 = 4 * HALF_PAD.prod()
    lifted = {(f, v): one_step(make_field(0, smear_fraction=0.0), f, v, dt_s=0.001)
              for f in (2.0, 4.0, 8.0) for v in (25.0, 50.0)}
    assert lifted[(2.0, 50.0)] < lifted[(4.0, 50.0)] < lifted[(8.0, 50.0)]
    assert lifted[(4.0, 50.0)] == pytest.approx(2.0 * lifted[(4.0, 25.0)], rel=1e-6)
    excess = {f: f / area_mm2 * 1000.0 - cfg.pickup_pressure_kpa for f in (2.0, 8.0)}
    assert lifted[(8.0, 50.0)] / lifted[(2.0, 50.0)] == pytest.approx(excess[8.0] / excess[2.0], rel=0.05)
    # More passes at more force lift more ink in all (the dried-in layer too).
    vols = []
    for force in (3.0, 6.0, 12.0):
        field = make_field(0)
        kinematic_round_trips(field, lambda s, f=force: f, round_trips=1)
        vols.append(field.lifted_volume_mm3)
    assert vols[0] < vols[1] < vols[2]


def test_below_the_pickup_pressure_the_cloth_lifts_nothing():
    cfg = InkConfig()
    force = 0.9 * cfg.pickup_pressure_kpa / 1000.0 * 4 * HALF_PAD.prod()
    assert one_step(make_field(0), force_n=force) == 0.0


def test_force_is_conserved_when_split_over_several_contact_points():
    """One 60x40 rectangle at F equals six 20x20 rectangles tiling it at F/6 each."""
    one, six = make_field(0, smear_fraction=0.0), make_field(0, smear_fraction=0.0)
    one_step(one, force_n=6.0, dt_s=0.002)
    offsets = np.stack(np.meshgrid([-20.0, 0.0, 20.0], [-10.0, 10.0]), -1).reshape(-1, 2)
    six.wipe(np.array([0.0, -60.0]) + offsets, np.full(6, 1.0), np.tile([50.0, 0.0], (6, 1)), [10.0, 10.0], 0.002)
    assert np.allclose(one.thickness_um, six.thickness_um, atol=1e-9)


def test_contact_points_off_the_plate_are_ignored():
    """Points whose rectangles lie wholly past an edge touch nothing, even ink on the edge cells."""
    alone, with_off = make_field(0), make_field(0)
    for field in (alone, with_off):
        field.loose_um[:, [0, -1]] = 5.0
        field.loose_um[[0, -1], :] = 5.0
    v = np.array([[50.0, 0.0]])
    off = np.array([[185.0, 0.0], [-185.0, 0.0], [0.0, 175.0], [0.0, -175.0]])
    alone.wipe(np.array([[0.0, -60.0]]), [3.0], v, HALF_PAD, 0.01)
    with_off.wipe(np.vstack([[0.0, -60.0], off]), np.full(5, 3.0), np.repeat(v, 5, 0), HALF_PAD, 0.01)
    assert np.array_equal(alone.thickness_um, with_off.thickness_um)
    assert with_off.wipe(off, np.full(4, 3.0), np.repeat(v, 4, 0), HALF_PAD, 0.01) == 0.0
    # Half over the edge: the overhang presses nothing, the part on the plate wipes the edge cells.
    assert with_off.wipe(np.array([[150.0, 0.0]]), [3.0], v, HALF_PAD, 0.01) > 0.0


def test_smear_is_laid_behind_the_pad_and_volume_is_conserved():
    """A pad moving -x over a 60 x 40 mm patch of 5 µm ink, in the plate's clean upper right: smear at x > 90 mm."""
    field = make_field(0)
    pad_at = (60.0, 60.0)
    field.loose_um[:, :] = 0.0
    field.dried_um[:, :] = 0.0
    x, y = field.cell_centres_mm()
    field.loose_um[np.ix_(np.abs(y - 60.0) <= 20, np.abs(x - 60.0) <= 30)] = 5.0
    v0 = field.volume_mm3()
    lifted = field.wipe(np.array([pad_at]), [5.0], [[-50.0, 0.0]], HALF_PAD, 0.01)
    assert lifted > 0
    strip = field.loose_um[np.ix_(np.abs(y - 60.0) <= 19, (x > 90.0) & (x < 93.0))]
    assert (strip > 0).all()
    assert field.loose_um[np.ix_(np.abs(y - 60.0) <= 19, x < 30.0)].max() == 0.0  # nothing ahead of the pad
    assert field.volume_mm3() == pytest.approx(v0 - lifted + field.smeared_volume_mm3, rel=1e-9)
    assert field.smeared_volume_mm3 == pytest.approx(InkConfig().smear_fraction * lifted, rel=1e-6)


# ---------------------------------------------------------------------------------------------- calibration


def test_calibration_constant_5_n_removes_55_to_65_percent(calibration):
    assert 55.0 <= calibration["F5"] <= 65.0, calibration


def test_calibration_contact_lost_over_30_percent_removes_about_45_percent(calibration):
    assert 40.0 <= calibration["unregulated"] <= 52.0, calibration
    assert calibration["regulated"] >= calibration["unregulated"] + 8.0, calibration
    # The stand-in's pad is 60 mm along the stroke and 40 mm across (the twin's is 40 x 60): it lifts 1.5 times
    # more per pass than the twin's, so it beats the twin's regulated α (about 52 %, benchmarks/wiping.py).
    assert 52.0 <= calibration["regulated"] <= 74.0, calibration


def test_calibration_alpha_grows_with_force(calibration):
    assert calibration["F1"] < calibration["F2"] < calibration["F5"], calibration
    assert calibration["F1"] < 40.0


def test_more_round_trips_lift_the_dried_in_layer_too():
    """The closed loop's premise: what three round trips leave (mostly dried-in ink) goes with more passes."""
    alphas = []
    for trips in (3, 12):
        field = make_field(0)
        kinematic_round_trips(field, lambda s: 5.0, round_trips=trips)
        alphas.append(field.true_alpha_pct())
    assert alphas[0] < 70.0 and alphas[1] >= 95.0, alphas


def test_a_line_off_the_stain_cleans_only_the_part_it_covers():
    aligned, offset = make_field(0), make_field(0)
    kinematic_round_trips(aligned, lambda s: 5.0)
    kinematic_round_trips(offset, lambda s: 5.0, line_y_mm=InkConfig().centre_y_mm + 25.0)
    assert offset.true_alpha_pct() < aligned.true_alpha_pct() - 25.0


def test_true_alpha_is_zero_before_wiping_and_copies_are_independent():
    field = make_field(0)
    assert field.true_alpha_pct() == 0.0
    twin = field.copy()
    kinematic_round_trips(twin, lambda s: 5.0, round_trips=1)
    assert field.true_alpha_pct() == 0.0 and twin.true_alpha_pct() > 30.0
    assert twin.true_alpha_pct(initial=field.true_coverage_mm2()) == pytest.approx(twin.true_alpha_pct())
    with pytest.raises(ValueError, match="initial"):
        twin.true_alpha_pct(initial=0.0)


# ---------------------------------------------------------------------------------------------- texture, speed


def test_rgba_texture_is_blue_with_alpha_growing_with_thickness_and_clear_where_clean():
    field = make_field(0)
    tex = field.rgba_texture()
    assert tex.shape == (field.n, field.n, 4) and tex.dtype == np.uint8
    assert (tex[..., :3] == INK_RGB).all()
    h = field.thickness_um
    assert (tex[..., 3][h == 0] == 0).all()
    assert (tex[..., 3][field.visible_mask()] >= 60).all()
    order = np.argsort(h.ravel())
    assert (np.diff(tex[..., 3].ravel()[order].astype(int)) >= 0).all()
