"""The mist's physical appearance (sim/mist_grain.py, sim/mist_light.py, sim/mist_decal.py): a grain whose scale
comes from the deposit, not the grid; a pattern that changes as the film dries; forward scattering; the ideal
profile's static mist unchanged."""

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from wiper_sim.config import MistConfig, ScenarioError, load_scenario, resolve_reality
from wiper_sim.geometry import make_pose
from wiper_sim.sim.mist import MistField, speckle_field
from wiper_sim.sim.mist_decal import MIST_RGB, MIST_SHADE, MistDecal
from wiper_sim.sim.mist_grain import MistAppearance, eddy_scale_mm, grain_spectrum, radial_spectrum
from wiper_sim.sim.mist_light import hg_phase, model_lights, scatter_factor

sys.path.insert(0, str(Path(__file__).parent))
from mist_experiments import sampled_path, spray  # noqa: E402

PHYSICAL = MistAppearance(grain="physical")
SEEDS = range(5)
BAND_CYC_MM = np.linspace(0.02, 0.38, 10)  # inside the 1 mm grid's Nyquist band (0.5) and the grain's cut-off (0.4)


def _field(grid_mm=1.0, seed=0, appearance=PHYSICAL, **mist):
    cfg = dataclasses.replace(MistConfig(), grid_mm=grid_mm, **mist)
    return MistField(300.0, np.random.default_rng(seed), mist=cfg, appearance=appearance)


def _central_spectrum(field, half_mm=100.0):
    """Radially averaged PSD (cycles/mm) of the relative thickness variation over the plate's central square."""
    lo = int(round((150.0 - half_mm) / field.cell_mm))
    hi = int(round((150.0 + half_mm) / field.cell_mm))
    return radial_spectrum(field.grain[lo:hi, lo:hi] - 1.0, field.cell_mm, BAND_CYC_MM)


# --------------------------------------------------------------------------------------------- the grain's scale


def _grid_change(appearance):
    """Per band: |log(spectrum on 0.5 mm / on 1 mm)| of the seed-mean, and the seed-to-seed scatter of log on 1 mm."""
    coarse = np.array([_central_spectrum(_field(1.0, s, appearance)) for s in SEEDS])
    fine = np.array([_central_spectrum(_field(0.5, s, appearance)) for s in SEEDS])
    change = np.abs(np.log(fine.mean(axis=0) / coarse.mean(axis=0)))
    scatter = np.log(coarse).std(axis=0)
    return change, scatter, coarse


def test_the_physical_grains_spectrum_does_not_depend_on_the_grid():
    change, scatter, coarse = _grid_change(PHYSICAL)
    assert np.all(np.isfinite(coarse)) and np.all(coarse > 0)
    assert np.all(change < scatter), (change, scatter)
    # and it is the designed spectrum: von Kármán (ν = 2/3) at the eddy scale, within the seeds' scatter (above the
    # first band, where the 15 mm unevenness adds its power)
    centres = 0.5 * (BAND_CYC_MM[1:] + BAND_CYC_MM[:-1])
    scale = eddy_scale_mm(MistConfig(), _field().humidifier, 100.0)
    shape = grain_spectrum(2 * math.pi * centres, scale, MistConfig().grain_cutoff_mm)
    ratio = (coarse.mean(axis=0) / shape)[1:]
    assert np.all(np.abs(np.log(ratio / np.median(ratio))) < 3 * scatter[1:] + 0.15), ratio


def test_the_static_speckle_does_depend_on_the_grid():
    """The same check on the old speckle (scale in cells) fails: the check can tell the two apart."""
    change, scatter, _ = _grid_change(MistAppearance(grain="static"))
    assert np.any(change > 3 * scatter), (change, scatter)


def test_the_eddy_scale_comes_from_the_plume_at_the_plate():
    field = _field()
    assert eddy_scale_mm(field.mist, field.humidifier, 100.0) == pytest.approx(2.70, abs=0.01)
    assert eddy_scale_mm(field.mist, field.humidifier, 60.0) < eddy_scale_mm(field.mist, field.humidifier, 100.0)
    # a nozzle farther away: a wider plume, a coarser grain (less power at high frequency, relative to low)
    near = _central_spectrum(_field(appearance=dataclasses.replace(PHYSICAL, spray_distance_mm=50.0)))
    far = _central_spectrum(_field(appearance=dataclasses.replace(PHYSICAL, spray_distance_mm=150.0)))
    assert far[-3] / far[0] < 0.5 * near[-3] / near[0]


# --------------------------------------------------------------------------------------------- the amplitude


def _head_on_film(appearance, **mist):
    field = _field(appearance=appearance, **mist)
    for pose in sampled_path("hold", 100.0, 0.0, 1.0, 0.01):
        field.deposit(pose, 0.01, 1.0)
    return field


def test_the_amplitude_scales_the_grain_and_zero_leaves_none():
    full = _head_on_film(PHYSICAL, unevenness_std=0.0)
    half = _head_on_film(dataclasses.replace(PHYSICAL, grain_amplitude=0.015), unevenness_std=0.0)
    none = _head_on_film(dataclasses.replace(PHYSICAL, grain_amplitude=0.0), unevenness_std=0.0)
    assert np.all(none.grain == 1.0)  # no grain at all
    wet = none.film_um > 0.05 * none.film_um.max()
    assert wet.sum() > 200
    # the film is the grain-free film times the grain: the grain is the film's relative thickness variation
    np.testing.assert_allclose(full.film_um[wet] / none.film_um[wet], full.grain[wet], rtol=1e-4)
    np.testing.assert_allclose(half.grain - 1.0, 0.5 * (full.grain - 1.0), atol=1e-6)
    assert full.grain.std() == pytest.approx(0.03, rel=0.1)
    # the unevenness is the same field whatever the amplitude
    a = _field(appearance=dataclasses.replace(PHYSICAL, grain_amplitude=0.0))
    b = _field(appearance=PHYSICAL)
    assert a.grain.std() == pytest.approx(MistConfig().unevenness_std, rel=0.1)
    assert np.corrcoef(a.grain.ravel(), b.grain.ravel())[0, 1] > 0.9


# --------------------------------------------------------------------------------------------- drying


def _texture(field):
    """The decal's brightness over black (alpha x grey colour), band-passed as perception's grain estimator does
    (difference of Gaussians at 1.5 and 6 mm)."""
    rgba = MistDecal(field).rgba().astype(np.float64)
    grey = rgba[..., 3] / 255.0 * rgba[..., :3].mean(axis=2)
    return ndimage.gaussian_filter(grey, 1.5 / field.cell_mm) - ndimage.gaussian_filter(grey, 6.0 / field.cell_mm)


def _decorrelation(appearance, dry_s=2.0):
    """Correlation of the band-passed texture right after the paper's cross is sprayed and `dry_s` later, over the
    cross's interior (visible at both times, 6 mm in from the edge: the receding edge alone correlates the same
    for both models)."""
    field = _field(appearance=appearance)
    spray(field, sampled_path("cross", 100.0, 0.0, 2.5, 0.01), 23.0, 50.0, dt_s=0.01)
    start, seen = _texture(field), field.visible_mask()
    for _ in range(int(round(dry_s / 0.02))):
        field.evaporate(0.02, 23.0, 50.0)
    end = _texture(field)
    inside = ndimage.binary_erosion(seen & field.visible_mask(), iterations=int(round(6.0 / field.cell_mm)))
    assert inside.sum() > 100
    return float(np.corrcoef(start[inside], end[inside])[0, 1])


def test_the_physical_pattern_decorrelates_as_the_film_dries():
    physical = _decorrelation(PHYSICAL)
    static = _decorrelation(MistAppearance(grain="static"))
    # measured (seed 0, 23 °C, 50 % RH, 2 s): physical 0.57, static 0.93 (the fixed shade keeps the pattern)
    assert physical < 0.75
    assert static > physical + 0.2


# --------------------------------------------------------------------------------------------- forward scattering


def test_brightness_falls_with_the_scattering_angle_as_henyey_greenstein_says():
    g = 0.8
    light = {"directional": True, "pos": np.zeros(3), "dir": np.array([0.0, -math.sin(0.6), -math.cos(0.6)]),
             "diffuse": 0.5, "cutoff_deg": 180.0, "exponent": 0.0, "attenuation": np.array([1.0, 0.0, 0.0])}
    point = np.zeros((1, 3))
    normal = np.array([0.0, 0.0, 1.0])
    angles, factors = [], []
    for view_deg in np.linspace(-60.0, 60.0, 13):  # cameras on an arc in the plate's y-z plane, 0.2 m away
        a = math.radians(view_deg)
        camera = 0.2 * np.array([0.0, math.sin(a), math.cos(a)])
        f = scatter_factor(point, normal, camera, [light], 0.0, 0.0, g, 0.0)[0]
        cos_theta = light["dir"] @ (camera / np.linalg.norm(camera))
        assert f == pytest.approx(float(hg_phase(cos_theta, g)), rel=1e-5)
        angles.append(math.degrees(math.acos(cos_theta)))
        factors.append(f)
    order = np.argsort(angles)
    assert np.all(np.diff(np.array(factors)[order]) < 0)  # the nearer the forward direction, the brighter
    assert max(factors) / min(factors) > 2.5  # 0.19 at 86° to 0.062 at 180°: a front-lit layer seen from the front
    # isotropic droplets: no view dependence at all
    assert scatter_factor(point, normal, np.array([0.0, 0.1, 0.2]), [light], 0.2, 0.3, 0.0, 0.0)[0] == \
        pytest.approx(1.0)
    assert scatter_factor(point, normal, np.array([0.0, 0.1, 0.2]), [light], 0.2, 0.0, 0.0, 0.9)[0] == \
        pytest.approx(scatter_factor(point, normal, np.array([0.0, -0.15, 0.1]), [light], 0.2, 0.0, 0.0, 0.9)[0])
    # a mirror adds the path through its reflection: brighter where the mirrored light travels toward the camera
    camera = 0.2 * np.array([0.0, -math.sin(0.6), math.cos(0.6)])  # where the mirrored light travels
    bare = scatter_factor(point, normal, camera, [light], 0.0, 0.0, g, 0.0)[0]
    mirror = scatter_factor(point, normal, camera, [light], 0.0, 0.0, g, 0.9)[0]
    assert mirror - bare == pytest.approx(0.9 * float(hg_phase(1.0, g)), rel=1e-4)


def _twin(*sets):
    from wiper_sim.sim.backend import SimBackend
    from wiper_sim.trial.poses import spray_start_pose

    scenario = load_scenario(None, ["camera.width=320", "camera.height=180", "camera.noise_std=0", *sets])
    backend = SimBackend(scenario, with_ink=False)
    arm = backend.arm
    arm.reset_to(arm.solve_ik(spray_start_pose(backend.world.cell.world_T_stage, 0.1), "nozzle"))
    backend.clock.wait(0.02)
    return backend


def test_a_dry_films_texture_is_drawn_once_whatever_the_view_and_a_wet_one_for_each_view():
    from wiper_sim.trial.poses import spray_start_pose
    backend = _twin("reality.profile=realistic", "reality.webcam=ideal")
    try:
        layer, world, arm = backend.mist_layer, backend.world, backend.arm
        board = world.decals
        writes = []
        source = board.sources["mist_decal"]
        board.sources["mist_decal"] = lambda camera_world_m: writes.append(tuple(camera_world_m)) or source(
            camera_world_m)
        start = spray_start_pose(world.cell.world_T_stage, 0.1)
        moved = start.copy()
        moved[:3, 3] += [0.0, 0.03, 0.0]

        def frame_at(pose):
            arm.reset_to(arm.solve_ik(pose, "nozzle"))
            return backend.camera.frame().image

        dry = [frame_at(start), frame_at(moved), frame_at(start)]
        assert len(writes) == 1 and not board.view_matters("mist_decal")  # all transparent: no view changes it
        # What the one write gave is what any other view's write would give.
        tex = world.cell.decal_textures["mist_decal"]
        uploaded = world.model.tex_data[world.model.tex_adr[tex]:][:backend.mist.n ** 2 * 4]
        np.testing.assert_array_equal(uploaded, source(np.array(writes[0]) + [0.0, 0.2, 0.1]).reshape(-1))
        layer.deposit(make_pose(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.1)), 0.5, 1.0, False)
        world.tick()
        wet = [frame_at(start), frame_at(moved)]
        assert board.view_matters("mist_decal") and len(writes) == 3  # shaded again for each camera position
        assert not np.array_equal(wet[0], dry[0])
    finally:
        backend.close()


def test_the_uploaded_decal_is_shaded_for_the_rendering_cameras_true_pose():
    backend = _twin("reality.profile=realistic", "reality.webcam=ideal", "reality.hand_eye_translation_mm=5")
    try:
        layer, world = backend.mist_layer, backend.world
        assert layer.decal.view_dependent and world.decals.view_dependent["mist_decal"]
        layer.deposit(make_pose(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.1)), 0.5, 1.0, False)
        world.tick()
        backend.camera.frame()
        cam_id = backend.camera.camera_id
        true_position = np.array(world.data.cam_xpos[cam_id])
        site_position = backend.camera._site_pose()[:3, 3]
        assert np.linalg.norm(true_position - site_position) > 1e-3  # the hand-eye error moved the camera
        tex = world.cell.decal_textures["mist_decal"]
        model = world.model
        uploaded = model.tex_data[model.tex_adr[tex]:model.tex_adr[tex] + backend.mist.n ** 2 * 4].reshape(
            backend.mist.n, backend.mist.n, 4)
        expected = layer.decal.rgba(double_draw_correction=True, shade=layer.shading.factor(true_position)).copy()
        np.testing.assert_array_equal(uploaded, expected)
        # seen from elsewhere, the colour changes by the ratio of the factors
        i0, i1, j0, j1 = backend.mist.wet_window
        other = true_position + np.array([0.0, 0.15, 0.0])
        f_true, f_other = layer.shading.factor(true_position), layer.shading.factor(other)
        assert np.abs(f_other / f_true - 1.0).max() > 0.01
        rgb = layer.decal.rgba(shade=f_other)[i0:i1, j0:j1, 0].astype(float)
        np.testing.assert_allclose(rgb, np.clip(MIST_RGB[0] * f_other, 0, 255), atol=0.51)
    finally:
        backend.close()


def test_the_shading_kept_from_the_last_frame_is_the_one_drawn_afresh():
    from wiper_sim.sim.mist_light import ViewShading

    backend = _twin("reality.profile=realistic", "reality.webcam=ideal")
    try:
        layer, world = backend.mist_layer, backend.world
        layer.deposit(make_pose(np.diag([1.0, -1.0, -1.0]), (0.0, 0.0, 0.1)), 0.5, 1.0, False)
        world.tick()
        camera = np.array(world.data.cam_xpos[backend.camera.camera_id])
        for offset in ([0.0, 0.0, 0.0], [0.0, 0.15, 0.0], [0.05, 0.0, -0.1]):  # the head-on part kept between them
            np.testing.assert_array_equal(layer.shading.factor(camera + offset),
                                          ViewShading(world, backend.mist).factor(camera + offset))
        window = backend.mist.wet_window
        layer.deposit(make_pose(np.diag([1.0, -1.0, -1.0]), (0.06, 0.0, 0.1)), 0.5, 1.0, False)  # a wider film
        assert backend.mist.wet_window != window
        np.testing.assert_array_equal(layer.shading.factor(camera), ViewShading(world, backend.mist).factor(camera))
        # What is kept gives what the whole formula gives: scatter_factor over the window's points, from the camera
        # and from the reference camera on the plate's normal.
        field, shading = backend.mist, layer.shading
        i0, i1, j0, j1 = field.wet_window
        world_T_plate = world.world_T_plate()
        r, origin = world_T_plate[:3, :3], world_T_plate[:3, 3]
        y_m, x_m = field.y_mm[i0:i1, None, None] * 1e-3, field.x_mm[None, j0:j1, None] * 1e-3
        points = origin + y_m * r[:, 1] + x_m * r[:, 0]
        lights, ambient, headlight = model_lights(world.model, world.data)
        terms = (lights, ambient, headlight, shading.g, shading.reflectance)
        reference = origin + shading.reference_distance_m * r[:, 2]
        for offset in ([0.0, 0.0, 0.0], [0.02, -0.1, 0.05]):
            expected = scatter_factor(points, r[:, 2], camera + offset, *terms) / \
                scatter_factor(points, r[:, 2], reference, *terms)
            np.testing.assert_array_equal(shading.factor(camera + offset), expected)
    finally:
        backend.close()


# --------------------------------------------------------------------------------------------- the profiles


def test_the_profiles_resolve_the_mist_keys():
    pinned = load_scenario(None, ["reality.profile=ideal"])
    ideal = resolve_reality(pinned.reality, pinned.camera)
    assert (ideal.mist_grain, ideal.mist_grain_amplitude, ideal.mist_forward_scattering_g) == ("static", 0.03, 0.0)
    real = load_scenario(None, []).reality  # the default
    assert real.profile == "realistic"
    assert (real.mist_grain, real.mist_grain_amplitude, real.mist_forward_scattering_g) == ("physical", 0.03, 0.8)
    mixed = load_scenario(None, ["reality.profile=ideal", "reality.mist_grain=physical",
                                 "reality.mist_grain_amplitude=0"]).reality
    assert (mixed.profile, mixed.mist_grain, mixed.mist_grain_amplitude) == ("ideal", "physical", 0.0)
    for bad in ("reality.mist_grain=speckle", "reality.mist_grain_amplitude=0.9",
                "reality.mist_forward_scattering_g=-0.1", "mist.grain_cutoff_mm=0"):
        with pytest.raises(ScenarioError, match=bad.split("=")[0].replace(".", r"\.")):
            load_scenario(None, [bad])


def test_the_ideal_profile_keeps_the_static_mist_bit_for_bit():
    scenario = load_scenario(None, ["reality.profile=ideal"])
    field = MistField.from_scenario(scenario, np.random.default_rng(7))
    assert field.appearance.grain == "static" and not field.appearance.view_dependent
    expected = speckle_field(field.n, field.cell_mm, scenario.mist, np.random.default_rng(7))
    np.testing.assert_array_equal(field.grain, expected)
    decal = MistDecal(field)
    assert not decal.view_dependent
    shade = np.clip(1.0 + MIST_SHADE * (expected - 1.0) / scenario.mist.grain_std, 0.0, None)
    for k, value in enumerate(MIST_RGB):
        np.testing.assert_array_equal(decal.rgba()[..., k], np.clip(value * shade, 0, 255).astype(np.uint8))
    backend = _twin("reality.profile=ideal")
    try:
        assert not backend.world.decals.view_dependent["mist_decal"]
        assert not hasattr(backend.mist_layer, "shading")
        assert backend.reality.record()["mist"]["grain"] == "static"
    finally:
        backend.close()
