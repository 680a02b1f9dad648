"""Normal estimators over synthetic arc scans (truth masks at 640x360, to keep the tests fast)."""

import numpy as np
import pytest

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.perception.cross import CrossMeasurement, measure_cross
from wiper_sim.perception.normal import (
    ModelFitSettings, ScanTimingError, ViewObservation, check_scan_timing, estimate_model, estimate_paper,
    tilt_from_length, viewpoint_angles)
from wiper_sim.perception.synthetic import INTRINSICS, WORLD_T_STAGE, SyntheticScene, camera_pose

INTR = CameraIntrinsics.from_fovy(640, 360, 43.3)  # most scans at half resolution: 4x faster
# The paper's argmax needs the full 1280x720: near the peak L changes by < 1 px between 4-degree viewpoints.
STEP = 4.0


def _scan(az, el=0.0, psis=np.arange(-28.0, 28.1, STEP), psis_el=(), range_mm=None, intr=INTR):
    scene = SyntheticScene(azimuth_deg=az, elevation_deg=el, range_mm=range_mm)
    views = [(p, 0.0) for p in psis] + [(0.0, e) for e in psis_el]
    obs = []
    for pa, pe in views:
        t = camera_pose(np.deg2rad(pa), np.deg2rad(pe))
        obs.append(ViewObservation(measure_cross(scene.truth_mask(t, intr=intr), intr, depth_m=0.1), t))
    return obs


_cache = {}


def scan(key):
    if key not in _cache:
        az, el, rng = key[:3]
        intr = key[3] if len(key) > 3 else INTR
        if rng is not None:  # the far half fades: scan the side the plate faces
            psis = np.sign(az) * np.arange(-8.0, 44.1, STEP)
        else:
            psis = np.arange(-28.0, 28.1, STEP) + (10.0 if az > 10 else -10.0 if az < -10 else 0.0)
        _cache[key] = _scan(az, el, psis, np.arange(-16.0, 24.1, STEP) if el else (), rng, intr)
    return _cache[key]


@pytest.mark.parametrize("az", [-20.0, 0.0, 20.0])
def test_model_and_paper_azimuth(az):
    obs = scan((az, 0.0, None, INTRINSICS))
    m = estimate_model(obs, WORLD_T_STAGE, INTRINSICS)
    assert m.valid, m.reason
    assert abs(m.azimuth_deg - az) < 1.0
    assert abs(m.elevation_deg) < 1.0
    assert 0.0 < m.uncertainty_deg < 1.0
    p = estimate_paper(obs, WORLD_T_STAGE)
    assert p.valid and "elevation_not_scanned" in p.flags and p.elevation_rad == 0.0
    assert abs(p.azimuth_deg - az) <= STEP / 2 + 0.5


@pytest.mark.parametrize("az", [-30.0, 30.0])
def test_model_copes_with_faded_far_half(az):
    obs = scan((az, 0.0, 103.0))
    assert all(o.measurement.valid for o in obs)
    m = estimate_model(obs, WORLD_T_STAGE, INTR)
    assert m.valid, m.reason
    assert abs(m.azimuth_deg - az) < 1.0


def test_elevation_scan():
    obs = scan((10.0, 8.0, None))
    m = estimate_model(obs, WORLD_T_STAGE, INTR)
    assert m.valid and abs(m.azimuth_deg - 10.0) < 1.0 and abs(m.elevation_deg - 8.0) < 1.0
    assert np.allclose(m.normal, [np.cos(m.elevation_rad) * np.cos(m.azimuth_rad),
                                  np.cos(m.elevation_rad) * np.sin(m.azimuth_rad), np.sin(m.elevation_rad)])
    p = estimate_paper(obs, WORLD_T_STAGE)
    assert p.valid and "elevation_not_scanned" not in p.flags
    assert abs(p.azimuth_deg - 10.0) <= STEP / 2 + 0.5 and abs(p.elevation_deg - 8.0) <= STEP / 2 + 0.5


def test_viewpoint_angles():
    az, el = viewpoint_angles(camera_pose(np.deg2rad(12.0), np.deg2rad(-5.0)), WORLD_T_STAGE)
    assert np.rad2deg(az) == pytest.approx(12.0) and np.rad2deg(el) == pytest.approx(-5.0)


def test_maximum_at_scan_edge_is_invalid():
    obs = [o for o in scan((20.0, 0.0, None))
           if viewpoint_angles(o.world_T_cam, WORLD_T_STAGE)[0] < np.deg2rad(10.0)]
    p = estimate_paper(obs, WORLD_T_STAGE)
    assert not p.valid and "edge" in p.reason
    m = estimate_model(obs, WORLD_T_STAGE, INTR, ModelFitSettings(max_extrapolation_deg=5.0))
    assert not m.valid and "outside the scanned range" in m.reason


def test_too_few_and_all_invalid_frames():
    obs = scan((0.0, 0.0, None))
    for est in (estimate_paper(obs[:2], WORLD_T_STAGE), estimate_model(obs[:2], WORLD_T_STAGE, INTR)):
        assert not est.valid and "too few valid frames" in est.reason
    bad = [ViewObservation(CrossMeasurement(valid=False, reason="no mist visible"), o.world_T_cam) for o in obs]
    for est in (estimate_paper(bad, WORLD_T_STAGE), estimate_model(bad, WORLD_T_STAGE, INTR)):
        assert not est.valid and np.isnan(est.azimuth_rad)
        assert "all" in est.reason or "no cross in any of the" in est.reason
        assert "no mist visible" in est.reason or est.method == "paper"


def test_scan_timing():
    assert check_scan_timing(100.0, 1.02, 50.0, 6.0) == pytest.approx(17.0)
    with pytest.raises(ScanTimingError, match="minimum speed 17.0 mm/s"):
        check_scan_timing(100.0, 1.02, 15.0, 6.0)
    assert issubclass(ScanTimingError, ValueError)


def test_tilt_from_length():
    assert np.rad2deg(tilt_from_length(50.0, 50.0 / np.cos(np.deg2rad(20.0)))) == pytest.approx(20.0)
