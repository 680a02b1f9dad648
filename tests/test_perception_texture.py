"""The model estimator's texture-parallax fit, and its reasons for bad frames and bad scans (synthetic, no MuJoCo).

Views of the synthetic misted cross (wiper_sim.perception.synthetic: grain fixed on the plate) at 640x360 along an arc
about the cross centre; each is segmented ("diff" against a mist-free view from the same pose), measured, and its
mist texture extracted, as `trial.active_vapor.analyse_frame` does on the twin.
"""

import numpy as np
import pytest

from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.perception.cross import CrossMeasurement, measure_cross
from wiper_sim.perception.normal import ModelFitSettings, ViewObservation, estimate_model, estimate_paper
from wiper_sim.perception.segment import SegmentContext, expected_cross_rect, mist_texture, segment
from wiper_sim.perception.synthetic import WORLD_T_STAGE, SyntheticScene, camera_pose

INTR = CameraIntrinsics.from_fovy(640, 360, 43.3)
PSIS = np.arange(-24.0, 24.1, 2.0)
DT_S = 0.08  # time between views: 2 deg at ~25 deg/s, as the twin's 50 mm/s scan


def _observe(scene, psi_deg, t_s, mist=True, mask_override=None):
    pose = camera_pose(np.deg2rad(psi_deg), 0.0)
    image, _ = scene.render(pose, mist=mist, intr=INTR, noise_seed=int(1000 + 10 * psi_deg), t_s=t_s)
    ref, _ = scene.render(pose, mist=False, intr=INTR, noise_seed=int(2000 + 10 * psi_deg))
    ctx = SegmentContext(reference=ref, rect=expected_cross_rect(INTR, pose, WORLD_T_STAGE, 50.0), intrinsics=INTR,
                         world_T_cam=pose, world_T_ref=pose, plane_point_world=WORLD_T_STAGE[:3, 3],
                         plane_normal_world=WORLD_T_STAGE[:3, 0])
    mask = segment("diff", image, ctx) if mask_override is None else mask_override
    cam_T_stage = np.linalg.inv(pose) @ WORLD_T_STAGE
    m = measure_cross(mask, INTR, plane_point_cam=cam_T_stage[:3, 3], plane_normal_cam=cam_T_stage[:3, 0],
                      min_area_px=100)
    tex = mist_texture(image, ref, mask, ctx) if m.mist_visible else None
    return ViewObservation(m, pose, t_s, tex)


_cache = {}


def arc_scan(az, el=0.0):
    if (az, el) not in _cache:
        scene = SyntheticScene(azimuth_deg=az, elevation_deg=el, seed=3)
        _cache[(az, el)] = [_observe(scene, p, k * DT_S) for k, p in enumerate(PSIS)]
    return _cache[(az, el)]


@pytest.mark.parametrize("az,el", [(15.0, 0.0), (-25.0, 6.0)])
def test_texture_fit_recovers_the_normal(az, el):
    est = estimate_model(arc_scan(az, el), WORLD_T_STAGE, INTR)
    assert est.valid, est.reason
    assert est.method == "model"
    assert abs(est.azimuth_deg - az) < 0.7 and abs(est.elevation_deg - el) < 0.7
    assert abs(est.details["plane_offset_mm"]) < 0.5
    assert 0.0 < est.uncertainty_deg < 1.0


def test_a_wrong_plane_is_not_hidden():
    """The fit is sensitive: a plate 3 mm off the stage origin, without the offset term, moves the azimuth by more
    than a degree (so the regression bound can catch geometry mistakes); with the offset term it is recovered."""
    obs = arc_scan(15.0)
    shifted = WORLD_T_STAGE.copy()
    shifted[:3, 3] += 0.003 * WORLD_T_STAGE[:3, 0]
    est = estimate_model(obs, shifted, INTR, ModelFitSettings(fit_offset=False))
    assert not est.valid or abs(est.azimuth_deg - 15.0) > 1.0
    est = estimate_model(obs, shifted, INTR, ModelFitSettings(fit_offset=True))
    assert est.valid and abs(est.azimuth_deg - 15.0) < 0.7 and est.details["plane_offset_mm"] == pytest.approx(-3.0,
                                                                                                            abs=0.5)


def test_no_mist_anywhere_says_so():
    scene = SyntheticScene(azimuth_deg=0.0, seed=3)
    obs = [_observe(scene, p, k * DT_S, mist=False) for k, p in enumerate(PSIS[::4])]
    assert all("no mist visible" in o.measurement.reason for o in obs)
    for est in (estimate_model(obs, WORLD_T_STAGE, INTR), estimate_paper(obs, WORLD_T_STAGE)):
        assert not est.valid and np.isnan(est.azimuth_rad)
    est = estimate_model(obs, WORLD_T_STAGE, INTR)
    assert "no cross in any" in est.reason and f"{len(obs)} x no mist visible" in est.reason


def test_a_mask_with_no_cross_shape_is_not_used():
    scene = SyntheticScene(azimuth_deg=0.0, seed=3)
    yy, xx = np.mgrid[:INTR.height, :INTR.width]
    disc = (xx - 320) ** 2 + (yy - 180) ** 2 < 60**2
    obs = [_observe(scene, p, k * DT_S, mask_override=disc) for k, p in enumerate(PSIS[::4])]
    assert all(o.measurement.reason.startswith("not a cross") for o in obs)
    est = estimate_model(obs, WORLD_T_STAGE, INTR)
    assert not est.valid and "not a cross" in est.reason


def _as_blob(o):
    """The observation with its cross measurement replaced by a shape failure (mist seen, no cross found)."""
    blob = CrossMeasurement(valid=False, reason="not a cross: arms 280 x 100 px are not 1.6 times longer than ...")
    return ViewObservation(blob, o.world_T_cam, o.t_s, o.texture)


def test_blob_frames_add_their_grain_when_the_scan_shows_the_cross():
    """A steep plate's frames may show a mist blob, not a cross: its grain is used once a few frames show the cross;
    a scan of blobs only is refused, saying how many frames showed a cross."""
    obs = arc_scan(15.0)
    mostly_blobs = [o if k % 8 == 0 else _as_blob(o) for k, o in enumerate(obs)]
    est = estimate_model(mostly_blobs, WORLD_T_STAGE, INTR)
    assert est.valid, est.reason
    assert abs(est.azimuth_deg - 15.0) < 0.7
    assert est.details["frames_blob_only"] == sum(1 for k in range(len(obs)) if k % 8)
    too_few = [o if k == 0 else _as_blob(o) for k, o in enumerate(obs)]
    est = estimate_model(too_few, WORLD_T_STAGE, INTR)
    assert not est.valid and f"only 1 of {len(obs)} frames show a cross" in est.reason
    assert "not a cross" in est.reason


def test_cut_arms_flagged_and_paper_drops_them():
    obs = arc_scan(15.0)
    m = obs[0].measurement
    cut = {s: True for s in ("left", "right")}
    m2 = type(m)(**{**m.__dict__, "cut": {**m.cut, **cut}, "h_valid": False, "valid": False,
                    "reason": "left half-arm cut off at the image border"})
    obs2 = [ViewObservation(m2, o.world_T_cam, o.t_s, o.texture) for o in obs]
    p = estimate_paper(obs2, WORLD_T_STAGE)
    assert not p.valid and "no measurable horizontal arm" in p.reason
    # The texture on the plate is still good where an arm is cut: the model estimator keeps the frames.
    est = estimate_model(obs2, WORLD_T_STAGE, INTR)
    assert est.valid and abs(est.azimuth_deg - 15.0) < 0.7


def test_scan_too_short_or_too_fast():
    obs = arc_scan(15.0)
    short = obs[10:14]  # 4 views over 6 degrees
    est = estimate_model(short, WORLD_T_STAGE, INTR)
    assert not est.valid and "span only" in est.reason and np.isnan(est.azimuth_rad)
    # Frames so sparse (a camera far too slow for the scan, or a scan too fast for it) that no two views with a
    # baseline lie within 1.5 s of each other.
    sparse = [ViewObservation(o.measurement, o.world_T_cam, 2.0 * k, o.texture) for k, o in enumerate(obs[::6])]
    est = estimate_model(sparse, WORLD_T_STAGE, INTR)
    assert not est.valid and "too few frame pairs" in est.reason


def test_scan_too_slow_is_refused_before_spraying():
    from wiper_sim.config import load_scenario
    from wiper_sim.trial.active_vapor import TrialRefused, plan_scan

    scenario = load_scenario(None, ["scan.speed_mm_s=10"])
    with pytest.raises(TrialRefused, match="minimum speed"):
        plan_scan(scenario, camera_pose(0.0, 0.0), WORLD_T_STAGE)


def test_scan_acceleration_limit_sets_the_fastest_scan():
    """At the default 0.5 m/s² a 50-degree scan cannot take under ~1.5 s whatever the speed; a higher limit
    (the scan-time sweep's 4 m/s²) lets it go faster, and the limit is part of the plan."""
    from wiper_sim.config import load_scenario
    from wiper_sim.trial.active_vapor import plan_scan

    def duration(*overrides):
        scenario = load_scenario(None, ["scan.speed_mm_s=500", "scan.t_completion_s=60", *overrides])
        return plan_scan(scenario, camera_pose(0.0, 0.0), WORLD_T_STAGE).path.duration_s

    assert duration() > 1.4
    assert duration("scan.accel_m_s2=4") < 0.6 * duration()
    with pytest.raises(Exception, match="accel_m_s2"):
        duration("scan.accel_m_s2=0")


def test_pose_latency_is_fitted_on_an_out_and_back_scan():
    """Poses 80 ms older than their images bias the fit on a fast scan; with `fit_pose_latency` the latency is
    fitted (the scan's out-and-back path tells it from a turn of the plate) and the bias mostly removed."""
    az, latency_s, dt_s = 15.0, 0.08, 0.04  # 2 deg per frame at 50 deg/s: the poses lag 4 deg
    path = np.concatenate([np.arange(0.0, -24.1, -2.0), np.arange(-22.0, 24.1, 2.0)])  # out, then across
    times = dt_s * np.arange(len(path))
    scene = SyntheticScene(azimuth_deg=az, seed=3)
    obs = []
    for psi, t in zip(path, times):
        seen = _observe(scene, psi, t)
        lagged = camera_pose(np.deg2rad(np.interp(t - latency_s, times, path)), 0.0)
        obs.append(ViewObservation(seen.measurement, lagged, t, seen.texture))
    naive = estimate_model(obs, WORLD_T_STAGE, INTR)
    fitted = estimate_model(obs, WORLD_T_STAGE, INTR, ModelFitSettings(fit_pose_latency=True))
    # measured: naive 14.94 deg (its legs balanced), fitted 15.19 deg with ~80 ms
    assert fitted.valid, fitted.reason
    # Unfitted, the latency biases the two legs of the scan opposite ways (by ~2.5 deg each): the balanced joint
    # fit lands between them, but its stated 1-sigma carries their spread and the estimate says it cannot be
    # trusted, while the latency fit leaves them consistent.
    legs = naive.details["legs_deg"]
    assert abs(legs["azimuth+"][0] - legs["azimuth-"][0]) > 2.0
    assert not naive.valid and "too uncertain" in naive.reason
    assert fitted.details["pose_latency_ms"] == pytest.approx(1000 * latency_s, abs=10.0)
    assert naive.details["pose_latency_ms"] == 0.0
    assert abs(fitted.azimuth_deg - az) < 0.5
    fitted_legs = fitted.details["legs_deg"]
    assert abs(fitted_legs["azimuth+"][0] - fitted_legs["azimuth-"][0]) < 0.3 * abs(legs["azimuth+"][0] - legs["azimuth-"][0])


def test_the_drying_of_the_arms_is_modelled_on_an_out_and_back_scan():
    """Arms that dry from their flanks in (30 % of their width a second) move the band-passed flanks between views
    0.3 s apart: on its own that reads as a tilt whose sign follows the way the view turns, so the scan's two legs
    disagree. The fit's drying shrink finds the rate and takes up much of it; the estimate keeps its accuracy."""
    az, dt_s, rate_per_s = 15.0, 0.08, 0.3
    path = np.concatenate([np.arange(0.0, -24.1, -2.0), np.arange(-22.0, 24.1, 2.0)])  # out, then across
    scene = SyntheticScene(azimuth_deg=az, seed=3, narrowing_per_s=rate_per_s)
    obs = [_observe(scene, psi, k * dt_s) for k, psi in enumerate(path)]
    plain = estimate_model(obs, WORLD_T_STAGE, INTR, ModelFitSettings(fit_drying=False))
    dried = estimate_model(obs, WORLD_T_STAGE, INTR)

    def leg_gap(est):
        legs = est.details["legs_deg"]
        return abs(legs["azimuth+"][0] - legs["azimuth-"][0])

    # measured: legs 2.5 deg apart without the drying term, 1.7 with it; rate fitted 0.31/s; azimuth 15.40 / 15.25
    # (the synthetic arms' ends recede along the arms too, which the model leaves out: neutral on the twin's scans)
    assert dried.valid, dried.reason
    assert dried.details["drying_shrink"] is not None and plain.details["drying_shrink"] is None
    assert leg_gap(plain) > 1.5
    assert leg_gap(dried) < 0.8 * leg_gap(plain)
    assert abs(dried.azimuth_deg - az) < 0.5
    assert 0.5 * rate_per_s < dried.details["drying_shrink"][0] < 2.0 * rate_per_s  # 1/s at the scan's middle


def test_the_dry_views_texture_is_taken_out_of_the_grain():
    """The film veils the dry view's texture (a reflection, the photo behind glass) by its local opacity; the
    local regression on the dry view's band-passed texture removes it and keeps the grain."""
    import cv2

    from wiper_sim.perception.segment import band_pass, without_reference_texture

    rng = np.random.default_rng(0)
    grain = band_pass(cv2.GaussianBlur(rng.standard_normal((200, 300)).astype(np.float32), (0, 0), 1.0), 2.0)
    reference = band_pass(cv2.GaussianBlur(rng.standard_normal((200, 300)).astype(np.float32), (0, 0), 1.0), 2.0)
    opacity = np.linspace(0.2, 0.8, 300, dtype=np.float32)[None, :].repeat(200, axis=0)
    seen = grain - opacity * 5.0 * reference  # the reflection's texture five times the grain's

    def corr(a, b):
        return float(np.corrcoef(a[20:-20, 20:-20].ravel(), b[20:-20, 20:-20].ravel())[0, 1])

    cleaned = without_reference_texture(seen, reference, 8.0)
    assert corr(seen, grain) < 0.5
    assert corr(cleaned, grain) > 0.9
    # a plain dry view (no texture) leaves the grain as it is
    assert np.allclose(without_reference_texture(grain, np.zeros_like(grain), 8.0), grain)


def test_bilinear_sampling_takes_any_number_of_points():
    """A frame with more textured pixels than cv2.remap takes in one map column (32767; a glass plate over a photo
    seen square on, with the elevation scan, has them) is sampled like a small one."""
    from wiper_sim.perception.parallax import sample_bilinear

    rng = np.random.default_rng(1)
    values = rng.standard_normal((300, 400)).astype(np.float32)
    x = rng.uniform(-5.0, 405.0, 50_000)
    y = rng.uniform(-5.0, 305.0, 50_000)
    got = sample_bilinear(values, x, y)
    assert got.shape == (50_000,)
    inside = (x >= 0) & (x <= 398) & (y >= 0) & (y <= 298)
    x0, y0 = np.floor(x[inside]).astype(int), np.floor(y[inside]).astype(int)
    fx, fy = x[inside] - x0, y[inside] - y0
    want = (values[y0, x0] * (1 - fx) * (1 - fy) + values[y0, x0 + 1] * fx * (1 - fy)
            + values[y0 + 1, x0] * (1 - fx) * fy + values[y0 + 1, x0 + 1] * fx * fy)
    assert np.allclose(got[inside], want, atol=0.05)  # OpenCV interpolates at 1/32 px
    far = (x < -1.0) | (x > 401.0) | (y < -1.0) | (y > 301.0)
    assert np.all(got[far] == 0.0)
    assert np.array_equal(sample_bilinear(values, x[:100], y[:100]), got[:100])


def _plain_sources_with_shrink(res, x):
    """PairResiduals.pair_sources's drying branch as numpy (the form the compiled transfer replaced)."""
    from wiper_sim.geometry import invert

    n_w, point_w, poses, shears = res._views(x, range(len(res.pairs)))
    rate_terms = res.drying(x)
    k_inv = np.linalg.inv(res.k)
    y_s, z_s, x_s = res.stage_r[:, 1], res.stage_r[:, 2], res.stage_r[:, 0]
    out = []
    for i, j in res.pairs:
        fi, fj = res.frames[i], res.frames[j]
        q = shears[j] @ fj.image_pixels
        rays = poses[j][:3, :3] @ (k_inv @ q)
        origin = poses[j][:3, 3]
        on_plane = origin[:, None] + rays * (((point_w - origin) @ n_w) / (n_w @ rays))
        rel = on_plane - point_w[:, None]
        a, b = y_s @ rel, z_s @ rel
        dt, tau = fj.t_s - fi.t_s, 0.5 * (fi.t_s + fj.t_s) - res.t_mid_s
        half = len(rate_terms) // 2
        grow_v = 1.0 + sum(c * tau ** n for n, c in enumerate(rate_terms[:half])) * dt
        grow_h = 1.0 + sum(c * tau ** n for n, c in enumerate(rate_terms[half:])) * dt
        vertical = np.abs(a) < np.abs(b)
        a, b = np.where(vertical, a * grow_v, a), np.where(vertical, b, b * grow_h)
        w = -(a * (n_w @ y_s) + b * (n_w @ z_s)) / (n_w @ x_s)
        earlier = point_w[:, None] + y_s[:, None] * a + z_s[:, None] * b + x_s[:, None] * w
        cam_T_world = invert(poses[i])
        src = res.k @ (cam_T_world[:3, :3] @ earlier + cam_T_world[:3, 3][:, None])
        out.append((fi.from_image @ np.linalg.inv(shears[i]) @ (src / src[2]))[:2])
    return out


def test_the_compiled_transfer_through_the_drying_plane_gives_the_numpy_forms_pixels():
    """pair_sources with a drying shrink (compiled, perception/plane_transfer.py) against the numpy form it replaced,
    on the synthetic scan's pairs, for shrinks of either sign, a tilted plane and an offset: the same source pixels
    to 1e-9 px (and a shrink moves them by far more than that)."""
    from wiper_sim.perception.parallax import PairResiduals, select_pairs

    obs = arc_scan(15.0)
    pairs = select_pairs(obs)
    res = PairResiduals(obs, pairs, INTR, WORLD_T_STAGE, fit_offset=True, fit_pose_latency=False, fit_drying=True)
    assert len(pairs) >= 4 and res.drying_terms == 4
    for x in ([0.2, 0.05, 0.4, 0.3, -0.1, -0.2, 0.05], [-0.4, -0.1, -1.0, -0.5, 0.2, 0.6, -0.3]):
        x = np.array(x)
        fast, plain = res.pair_sources(x), _plain_sources_with_shrink(res, x)
        still = res.pair_sources(np.concatenate([x[:3], np.zeros(4)]))
        for f, p, s in zip(fast, plain, still):
            assert f.shape == p.shape
            assert np.max(np.abs(f - p)) < 1e-9
            assert np.max(np.abs(f - s)) > 1e-3  # the shrink moved them


def test_the_rolling_shutter_maps_kept_per_frame_follow_the_poses_that_with_changes_moves():
    """The two poses about each frame's time that its rolling-shutter map reads are kept per (frame, latency); the
    maps equal fresh ones for every plane tried, and a copy with a frame's pose read later (the error budget's
    `with_changes`) gets that frame's new map, not the kept one."""
    from wiper_sim.perception.parallax import PairResiduals, select_pairs
    from wiper_sim.perception.pose_track import PoseTrack

    obs = arc_scan(15.0)
    pairs = select_pairs(obs)
    track = PoseTrack([o.t_s for o in obs], [o.world_T_cam for o in obs])
    res = PairResiduals(obs, pairs, INTR, WORLD_T_STAGE, fit_offset=True, fit_pose_latency=False, track=track,
                        readout_s=0.03, fit_drying=True)
    index = range(len(pairs))

    def shears(r, x):
        return r._views(np.array(x), index)[3]

    first = shears(res, [0.1, 0.02])
    kept = shears(res, [-0.2, 0.05])  # another plane, poses from the cache
    res._cams_cache.clear()
    fresh = shears(res, [-0.2, 0.05])
    assert all(np.array_equal(kept[k], fresh[k]) for k in fresh)
    assert any(not np.array_equal(first[k], kept[k]) for k in kept)  # the map depends on the plane
    frame = pairs[len(pairs) // 2][1]
    later = res.with_changes(time_offsets_s={frame: 0.05})
    moved = shears(later, [-0.2, 0.05])
    later._cams_cache.clear()
    assert all(np.array_equal(moved[k], shears(later, [-0.2, 0.05])[k]) for k in moved)
    assert not np.array_equal(moved[frame], kept[frame])  # the copy did not keep the original's poses


def test_the_pair_maps_kept_per_plane_give_fresh_sources_and_follow_with_changes():
    """The pairs' maps depend on the plane and the latency only, so the fit's steps in the drying coefficients reuse
    them: the sources equal those of a copy that keeps nothing, bit for bit, for a drying step, a new plane and
    back; and a copy with a frame's pose read later (the error budget's `with_changes`) does not get the kept ones."""
    from wiper_sim.perception.parallax import PairResiduals, select_pairs
    from wiper_sim.perception.pose_track import PoseTrack

    obs = arc_scan(15.0)
    pairs = select_pairs(obs)
    track = PoseTrack([o.t_s for o in obs], [o.world_T_cam for o in obs])
    res = PairResiduals(obs, pairs, INTR, WORLD_T_STAGE, fit_offset=True, fit_pose_latency=False, track=track,
                        readout_s=0.03, fit_drying=True)
    base = np.array([0.1, 0.02, 0.3, 0.2, -0.1, 0.1, 0.05])
    steps = [base, base + [0, 0, 0, 0.01, 0, 0, 0], base + [0.001, 0, 0, 0, 0, 0, 0],
             base + [0, 0, 0, 0, 0, 0, 0.01], np.concatenate([base[:3], np.zeros(4)])]
    for x in steps:
        fresh = res.with_changes()  # a copy that keeps nothing yet
        for kept, new in zip(res.pair_sources(x), fresh.pair_sources(x)):
            assert np.array_equal(kept, new)
    assert 0 < len(res._maps_cache) <= 4
    frame = pairs[len(pairs) // 2][1]
    later = res.with_changes(time_offsets_s={frame: 0.05})
    assert not later._maps_cache
    moved = later.pair_sources(base)
    pair = next(p for p, (i, j) in enumerate(pairs) if frame in (i, j))
    assert not np.array_equal(moved[pair], res.pair_sources(base)[pair])
