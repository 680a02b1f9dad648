"""The mist model: deposition geometry, drying physics, visibility, texture, true mask, errors, and the paper's
observations it is calibrated to (tests/mist_experiments.py holds the scenarios, shared with benchmarks/mist.py;
the slow ones run once per module)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from wiper_sim.config import HumidifierConfig, MistConfig, RoomConfig, SprayConfig
from wiper_sim.geometry import CameraIntrinsics, invert, look_at_rotation, make_pose, rot_y
from wiper_sim.sim import psychrometrics
from wiper_sim.sim.mist import MistError, MistField

import mist_experiments as experiments  # tests/mist_experiments.py, shared with benchmarks/mist.py

TWO_L = SprayConfig().arm_length_mm


def field(seed=0, size=160.0, **kw) -> MistField:
    return MistField(size, np.random.default_rng(seed), **kw)


def facing(distance_mm: float, x_mm: float = 0.0, y_mm: float = 0.0) -> np.ndarray:
    """plate_T_nozzle: on the normal through (x, y), spraying straight at the plate."""
    return make_pose(look_at_rotation([0.0, 0.0, -1.0], up_hint=[0.0, 1.0, 0.0]),
                     [x_mm * 1e-3, y_mm * 1e-3, distance_mm * 1e-3])


# --------------------------------------------------------------------------------------------- deposition


def test_deposit_lands_in_front_and_conserves_water():
    f = field()
    volume = f.deposit(facing(60.0), 1.0, 1.0)
    h = f.humidifier
    assert volume > 0.0
    assert volume <= h.flow_ul_s * (1 - 60.0 / h.range_mm) ** h.falloff_exponent * 1.05
    assert f.water_volume_ul() == pytest.approx(volume, rel=1e-5)
    i, j = np.unravel_index(np.argmax(f.film_um), f.film_um.shape)
    assert abs(f.x_mm[j]) < 12 and abs(f.y_mm[i]) < 12  # the footprint sits on the spray axis


@pytest.mark.parametrize("case", ["away", "behind", "occluded", "beyond_range", "off", "parallel"])
def test_no_deposit(case):
    f = field()
    pose = facing(60.0)
    kwargs = {}
    if case == "away":
        pose = make_pose(look_at_rotation([0.0, 0.0, 1.0], up_hint=[0.0, 1.0, 0.0]), [0, 0, 0.06])
    elif case == "behind":
        pose = facing(-60.0)
    elif case == "occluded":
        kwargs["occluded"] = True
    elif case == "beyond_range":
        pose = facing(f.humidifier.range_mm + 1.0)
    elif case == "parallel":
        pose = make_pose(look_at_rotation([1.0, 0.0, 0.0], up_hint=[0.0, 1.0, 0.0]), [0, 0, 0.01])
    intensity = 0.0 if case == "off" else 1.0
    assert f.deposit(pose, 0.5, intensity, **kwargs) == 0.0
    assert not f.film_um.any()


def test_deposit_scales_with_intensity_and_dwell():
    a, b = field(), field()
    a.deposit(facing(80.0), 0.2, 1.0)
    b.deposit(facing(80.0), 0.4, 0.5)
    np.testing.assert_allclose(a.film_um, b.film_um, rtol=1e-5)


def test_rate_falls_with_distance_and_footprint_widens():
    peaks, widths = [], []
    for d in (40.0, 70.0, 100.0):
        f = field(mist=MistConfig(grain_std=0.0, unevenness_std=0.0))
        f.deposit(facing(d), 1.0)
        row = f.film_um[f.n // 2]
        peaks.append(row.max())
        widths.append(np.count_nonzero(row > 0.5 * row.max()))
    assert peaks[0] > peaks[1] > peaks[2] > 0
    assert widths[0] < widths[1] < widths[2]


def test_oblique_plate_gets_elongated_weaker_footprint_and_nothing_beyond_range():
    flat = field(mist=MistConfig(grain_std=0.0, unevenness_std=0.0))
    flat.deposit(facing(70.0), 1.0)
    tilted = field(mist=MistConfig(grain_std=0.0, unevenness_std=0.0))
    pose = invert(make_pose(rot_y(math.radians(40.0)))) @ facing(70.0)
    tilted.deposit(pose, 1.0)

    def extent(film, axis):
        prof = film.max(axis=axis)
        return np.count_nonzero(prof > 0.3 * film.max())

    c = flat.n // 2  # the spray axis hits the plate centre: the same plume there, through a surface tilted by 40°
    centre = lambda film: film[c - 1:c + 1, c - 1:c + 1].mean()  # noqa: E731
    assert centre(tilted.film_um) == pytest.approx(math.cos(math.radians(40.0)) * centre(flat.film_um), rel=0.05)
    assert tilted.water_volume_ul() == pytest.approx(flat.water_volume_ul(), rel=0.15)
    assert extent(tilted.film_um, 0) > 1.15 * extent(flat.film_um, 0)  # along the tilted x
    assert extent(tilted.film_um, 1) == pytest.approx(extent(flat.film_um, 1), abs=3)
    # per-cell distance: every cell beyond the range from the nozzle stays dry
    far = field(mist=MistConfig(grain_std=0.0, unevenness_std=0.0))
    pose = invert(make_pose(rot_y(math.radians(40.0)))) @ facing(100.0)
    far.deposit(pose, 1.0)
    nozzle = pose[:3, 3] * 1e3
    xx, yy = np.meshgrid(far.x_mm, far.y_mm)
    dist = np.sqrt((xx - nozzle[0]) ** 2 + (yy - nozzle[1]) ** 2 + nozzle[2] ** 2)
    assert far.film_um[dist >= far.humidifier.range_mm].max() == 0.0
    assert far.film_um[dist < far.humidifier.range_mm].max() > 0.0


def test_footprint_window_holds_the_whole_deposit():
    """The bounding window must not clip the plume: compare with the rate over the full plate."""
    f = field(mist=MistConfig(grain_std=0.0, unevenness_std=0.0))
    for az, d, dx in ((0.0, 30.0, 0.0), (35.0, 60.0, 10.0), (-50.0, 90.0, -20.0), (10.0, 105.0, 5.0)):
        pose = invert(make_pose(rot_y(math.radians(az)))) @ facing(d, dx)
        nozzle, axis = pose[:3, 3] * 1e3, pose[:3, 2]
        window = f._footprint_window(nozzle, axis)
        full = f._deposit_rate_um_s(nozzle, axis, (0, f.n, 0, f.n))
        i0, i1, j0, j1 = window
        inside = full[i0:i1, j0:j1].sum()
        assert inside >= 0.99999 * full.sum() > 0


# --------------------------------------------------------------------------------------------- drying


def test_drying_faster_when_hotter_and_drier():
    f = field()
    assert f.drying_rate_um_s(30.0, 50.0) > f.drying_rate_um_s(25.0, 50.0) > f.drying_rate_um_s(20.0, 50.0)
    assert f.drying_rate_um_s(23.0, 30.0) > f.drying_rate_um_s(23.0, 50.0) > f.drying_rate_um_s(23.0, 80.0)
    assert f.drying_rate_um_s(23.0, 100.0) == 0.0
    a, b = field(), field()
    for g in (a, b):
        g.deposit(facing(60.0), 1.0)
        g._psi[:] = 0.0
    a.evaporate(2.0, 30.0, 40.0)
    b.evaporate(2.0, 20.0, 70.0)
    assert a.water_volume_ul() < b.water_volume_ul()


def test_plume_air_keeps_film_wet_then_clears():
    wet, open_air = field(), field()
    for g in (wet, open_air):
        g.deposit(facing(60.0), 1.0)
    open_air._plume_source = None  # as if the plume's air had already cleared
    before = wet.water_volume_ul()
    wet.evaporate(0.05)
    open_air.evaporate(0.05)
    under_plume, in_room = before - wet.water_volume_ul(), before - open_air.water_volume_ul()
    assert in_room > 10.0 * under_plume > 0.0
    wet.evaporate(10.0 * wet.humidifier.plume_clear_time_s)
    assert wet._psi.max() < 1e-3  # cleared


def test_psychrometrics_magnus_and_wet_bulb():
    assert psychrometrics.saturation_pressure_kpa(20.0) == pytest.approx(2.339, rel=5e-3)
    assert psychrometrics.saturation_pressure_kpa(30.0) == pytest.approx(4.246, rel=5e-3)
    assert psychrometrics.wet_bulb_c(20.0, 100.0) == pytest.approx(20.0, abs=1e-3)
    assert 13.0 < psychrometrics.wet_bulb_c(20.0, 50.0) < 14.5  # psychrometric chart: 13.7 °C


# --------------------------------------------------------------------------------------------- grain, visibility


def test_determinism_from_the_seed():
    a, b, c = field(seed=3), field(seed=3), field(seed=4)
    for g in (a, b, c):
        g.deposit(facing(70.0), 0.5)
        g.evaporate(0.5, 23.0, 50.0)
    np.testing.assert_array_equal(a.film_um, b.film_um)
    np.testing.assert_array_equal(a.rgba_texture(), b.rgba_texture())
    assert not np.array_equal(a.film_um, c.film_um)
    assert a.grain.mean() == pytest.approx(1.0, abs=1e-3)
    assert 0.2 < a.grain.std() < 0.5  # grainy


def test_opacity_threshold_and_visible_area():
    f = field()
    m = f.mist
    f.film_um[:] = 0.0
    f.film_um[10:20, 10:30] = m.opacity_onset_um * 0.9  # below the onset: invisible
    f.film_um[40:50, 40:60] = f.visible_thickness_um * 1.01
    f._wet = (0, f.n, 0, f.n)
    assert f.opacity()[15, 15] == 0.0
    assert f.opacity()[45, 45] >= m.visible_opacity
    assert f.visible_mask().sum() == 200
    assert f.visible_area_mm2() == pytest.approx(200 * f.cell_mm**2)


def test_texture_colour_alpha_and_double_draw_correction():
    f = field()
    f.deposit(facing(50.0), 1.0)
    tex = f.rgba_texture().copy()
    assert tex.shape == (f.n, f.n, 4) and tex.dtype == np.uint8
    dry = f.film_um <= f.mist.opacity_onset_um
    assert (tex[..., 3][dry] == 0).all() and tex[..., 3].max() > 200
    rgb = tex[..., :3].reshape(-1, 3).astype(float).mean(axis=0)
    assert 220 < rgb[0] < rgb[1] < rgb[2] < 255  # slightly bluish white
    assert tex[..., 0].std() > 1.0  # the grain shows
    corrected = f.rgba_texture(double_draw_correction=True)[..., 3].astype(float) / 255
    shown = 1 - (1 - corrected) ** 2
    np.testing.assert_allclose(shown, f.opacity(), atol=2.5 / 255)
    out = np.zeros((f.n, f.n, 4), np.uint8)
    f.rgba_texture(out=out)
    np.testing.assert_array_equal(out, tex)


# --------------------------------------------------------------------------------------------- true mask


def _naive_mask(f, plate_T_cam, intr):
    rays = intr.pixel_rays(1)
    d = rays @ plate_T_cam[:3, :3].T
    o = plate_T_cam[:3, 3] * 1e3
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[..., 2]
    x, y = o[0] + t * d[..., 0], o[1] + t * d[..., 1]
    j = np.floor((x + f.size_mm / 2) / f.cell_mm)
    i = np.floor((f.size_mm / 2 - y) / f.cell_mm)
    ok = (t > 0) & (o[2] > 0) & (j >= 0) & (j < f.n) & (i >= 0) & (i < f.n)
    out = np.zeros(ok.shape, bool)
    out[ok] = f.visible_mask()[i[ok].astype(int), j[ok].astype(int)]
    return out


def test_true_mask_matches_ray_casting_and_excludes_behind_and_occluded():
    f = field()
    f.deposit(facing(50.0, x_mm=20.0), 1.5)
    intr = CameraIntrinsics(160, 120, 150.0, 150.0, 79.5, 59.5)
    cam = make_pose(rot_y(0.4) @ look_at_rotation([0.0, 0.0, -1.0], up_hint=[0.0, 1.0, 0.0]), [0.07, 0.01, 0.2])
    mask = f.true_mask(cam, intr)
    ref = _naive_mask(f, cam, intr)
    assert mask.shape == (120, 160) and ref.any()
    assert np.count_nonzero(mask != ref) <= 2  # rounding on cell borders
    np.testing.assert_array_equal(f.true_mask(cam, intr, step=2), f.true_mask(cam, intr)[::2, ::2])
    behind = cam.copy()
    behind[2, 3] = -0.2
    assert not f.true_mask(behind, intr).any()
    away = make_pose(look_at_rotation([0.0, 0.0, 1.0], up_hint=[0.0, 1.0, 0.0]), [0.0, 0.0, 0.2])
    assert not f.true_mask(away, intr).any()
    occluded = np.zeros((120, 160), bool)
    occluded[:, :80] = True
    assert not f.true_mask(cam, intr, occluded)[:, :80].any()
    np.testing.assert_array_equal(f.true_mask(cam, intr, occluded)[:, 80:], mask[:, 80:])


def test_true_mask_of_a_view_across_the_plates_horizon_is_the_ray_cast_one():
    # Looking along the plate from low over it: the image's top rows see above the plane's horizon, where the
    # ray-plane homography would wrap round to the plate behind the camera.
    f = field()
    for x_mm, y_mm in ((0.0, -40.0), (0.0, 40.0)):  # mist behind the camera and in front of it
        f.deposit(facing(50.0, x_mm, y_mm), 1.5)
    intr = CameraIntrinsics(160, 120, 60.0, 60.0, 79.5, 59.5)  # 90 deg of view, looking 6 deg down
    cam = make_pose(look_at_rotation([0.0, 1.0, -0.1], up_hint=[0.0, 0.0, 1.0]), [0.0, 0.0, 0.02])
    mask, ref = f.true_mask(cam, intr), _naive_mask(f, cam, intr)
    above = (intr.pixel_rays(1) @ cam[:3, :3].T)[..., 2] >= 0
    assert above.any() and ref.any()  # the horizon crosses the image, and mist is seen below it
    assert np.count_nonzero(mask != ref) <= 2 and not mask[above].any()


# --------------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("temperature, humidity, name", [
    (-50.0, 50.0, "temperature_c"), (200.0, 50.0, "temperature_c"), (float("nan"), 50.0, "temperature_c"),
    (23.0, -1.0, "humidity_pct"), (23.0, 101.0, "humidity_pct")])
def test_bad_room_names_the_field(temperature, humidity, name):
    f = field()
    with pytest.raises(MistError, match=rf"{name} = .*allowed"):
        f.evaporate(0.1, temperature, humidity)
    with pytest.raises(MistError, match=name):
        MistField(100.0, np.random.default_rng(0), room=RoomConfig(temperature, humidity))


@pytest.mark.parametrize("value", [0.0, -5.0])
def test_bad_range_names_the_field(value):
    with pytest.raises(MistError, match=r"humidifier\.range_mm = .*allowed: \(0, 500\] mm"):
        field(humidifier=HumidifierConfig(range_mm=value))


def test_grid_too_fine_names_the_field():
    with pytest.raises(MistError, match=r"mist\.grid_mm = 0\.01: allowed: \[0\.1, 10\] mm"):
        MistField(300.0, np.random.default_rng(0), mist=dataclasses.replace(MistConfig(), grid_mm=0.01))
    with pytest.raises(MistError, match=r"mist\.grid_mm = 0\.1: a 600 mm plate .*fit in memory.*grid_mm >= 0\.15"):
        MistField(600.0, np.random.default_rng(0), mist=dataclasses.replace(MistConfig(), grid_mm=0.1))


def test_bad_calls_name_the_argument():
    f = field()
    with pytest.raises(MistError, match="intensity = 1.5"):
        f.deposit(facing(50.0), 0.1, 1.5)
    with pytest.raises(MistError, match="dt_s = -1"):
        f.evaporate(-1.0)
    with pytest.raises(MistError, match="plate_T_nozzle"):
        f.deposit(np.eye(3), 0.1)
    with pytest.raises(MistError, match="rng"):
        MistField(100.0, 0)


# --------------------------------------------------------------------------------------------- the paper's targets


@pytest.fixture(scope="module")
def cross_100mm():
    return experiments.cross_run(0.0, 100.0, 23.0, 50.0, seed=0, snapshot_times=(0.0, 3.0), plate_size_mm=160.0)


def test_cross_vanishes_about_6_s_after_spraying(cross_100mm):
    assert cross_100mm["peak_mm2"] > 1000.0
    assert 5.0 <= cross_100mm["lifetime_s"] <= 7.0


def test_both_arms_still_visible_3_s_after_spraying(cross_100mm):
    """Both arms form fully; 3 s later both still show, the vertical one (sprayed a reciprocation earlier) as well
    as the horizontal one. Known conflict with the 6 s lifetime: at +3 s the arms are ~60 % of 2l long (80 % would
    need a ~8 s lifetime), see benchmarks/results/mist.json `visible_arms_after_spray`."""
    f, films = cross_100mm["field"], cross_100mm["films"]
    h0, v0 = (sum(experiments.visible_run_mm(f, films[0.0], axis)) for axis in ("x", "y"))
    h3, v3 = (sum(experiments.visible_run_mm(f, films[3.0], axis)) for axis in ("x", "y"))
    assert h0 >= 0.95 * TWO_L and v0 >= 0.95 * TWO_L
    assert h3 >= 0.5 * TWO_L and v3 >= 0.5 * TWO_L
    assert v3 >= 0.8 * h3


def test_no_mist_from_120_mm():
    run = experiments.cross_run(0.0, 120.0, 23.0, 50.0, seed=0, snapshot_times=(), plate_size_mm=160.0)
    assert run["peak_mm2"] == 0.0


def test_short_one_way_spray_leaves_almost_nothing():
    short = experiments.single_pass_area_mm2(1.5, plate_size_mm=160.0)
    long_ = experiments.single_pass_area_mm2(4.0, plate_size_mm=160.0)
    assert long_ > 300.0
    assert short < 0.05 * long_


def test_heavier_misting_drying_times():
    times = [experiments.heavy_drying_s(t, 65.0, plate_size_mm=160.0) for t in (20.0, 25.0, 30.0)]
    for got, paper in zip(times, (92.0, 74.0, 68.0)):
        assert got == pytest.approx(paper, rel=0.2)
    assert times[0] > times[1] > times[2]


@pytest.mark.parametrize("azimuth", [0.0, 20.0, -20.0, 40.0, -40.0])
def test_arm_on_the_plate_is_2l_over_cos_from_60_mm(azimuth):
    """Sprayed from 60 mm the whole cross is in range: the film's horizontal arm, end to end at half thickness,
    is 2l / cos θ within 3 % on the mean deposit (speckle off); the visible extent is longer by the plume's width."""
    run = experiments.cross_run(azimuth, 60.0, 23.0, 50.0, seed=0, snapshot_times=(0.0,), plate_size_mm=200.0,
                          mist=experiments.mean_deposit())
    f, film = run["field"], run["films"][0.0]
    geometric = TWO_L / math.cos(math.radians(azimuth))
    left, right = experiments.visible_run_mm(f, film, "x")
    assert min(left, right) >= 0.5 * geometric  # the whole cross forms, both halves
    assert experiments.film_arm_length_mm(f, film, geometric / 2) == pytest.approx(geometric, rel=0.03)
    assert left + right > 1.1 * geometric  # the visible ends lie beyond the sweep's ends, by the plume's width


@pytest.mark.parametrize("seed", [1, 2])
def test_speckled_arm_scatters_about_the_geometric_length(seed):
    """With the seed's speckle the half-thickness points move by a few per cent (measured 0.97-1.06)."""
    azimuth = 20.0
    run = experiments.cross_run(azimuth, 60.0, 23.0, 50.0, seed=seed, snapshot_times=(0.0,), plate_size_mm=200.0)
    geometric = TWO_L / math.cos(math.radians(azimuth))
    length = experiments.film_arm_length_mm(run["field"], run["films"][0.0], geometric / 2)
    assert length == pytest.approx(geometric, rel=0.08)


def test_far_half_fades_from_100_mm_at_30_deg():
    azimuth = 30.0
    run = experiments.cross_run(azimuth, 100.0, 23.0, 50.0, seed=0, snapshot_times=(0.0,), plate_size_mm=160.0)
    left, right = experiments.visible_run_mm(run["field"], run["films"][0.0], "x")
    far, near = (right, left) if experiments.far_side_sign(azimuth, 100.0) > 0 else (left, right)
    half = TWO_L / 2 / math.cos(math.radians(azimuth))
    assert near >= 0.8 * half
    assert far <= 0.5 * half
