"""The webcam's image pipeline (sim/webcam.py): identity when ideal, and each stage doing what its source says.

Small frames (320x180) where the stage does not depend on the resolution; the paper's 1280x720 where it does (JPEG,
rolling shutter, identity)."""

import dataclasses
import math

import numpy as np
import pytest

from wiper_sim.sim.webcam import (SRGB_DN_TO_LINEAR, WebcamParams, WebcamPipeline, apply_rolling_shutter,
                                  jpeg_round_trip, linear_to_srgb, linear_to_srgb_slope, rolling_shutter_row_times,
                                  vignette_map)

H, W = 180, 320
HD = (720, 1280)
FPS = 30.0

# What the tests hold the realistic pipeline to (the values themselves come from docs/reality.md).
WET_OVER_DRY_GAIN_MAX = 0.5  # a white blob over 30 % of a mid-grey frame at least halves the AE gain (measured 0.25)
JPEG_PSNR_DB = (36.0, 46.0)  # q85 4:2:2 round trip of a noisy rendered-like frame (measured 40.4 dB)


def textured_frame(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A rendered-like frame: smooth shading, hard-edged shapes, a little noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:height, :width] / max(height, width)
    base = 60 + 120 * x[..., None] * np.array([1.0, 0.9, 0.8]) + 40 * y[..., None]
    disc = (x - 0.5) ** 2 + (y - 0.3) ** 2 < 0.02
    base[disc] = [200, 60, 50]
    base[(x > 0.1) & (x < 0.2) & (y > 0.2)] = [30, 40, 180]
    return np.clip(base + rng.normal(0, 1.7, base.shape), 0, 255).astype(np.uint8)


def mist_scene(wet: bool, grey_dn: int = 100, white_dn: int = 245) -> np.ndarray:
    """A mid-grey plate; wet: a white disc over 30 % of the frame at its centre, like the mist's cross."""
    img = np.full((H, W, 3), grey_dn, np.uint8)
    if wet:
        yy, xx = np.mgrid[:H, :W]
        radius = math.sqrt(0.3 * H * W / math.pi)
        img[(xx - W / 2 + 0.5) ** 2 + (yy - H / 2 + 0.5) ** 2 < radius ** 2] = white_dn
    return img


def loops_only(**overrides) -> WebcamParams:
    return WebcamParams.realistic(**{"jpeg_quality": None, "noise_enabled": False, **overrides})


# ------------------------------------------------------------------------------------------------- identity
def test_ideal_pipeline_returns_its_input():
    every_level = np.broadcast_to(np.arange(256, dtype=np.uint8)[:, None, None], (256, 4, 3)).copy()
    pipe = WebcamPipeline(WebcamParams.ideal(), np.random.default_rng(0))
    for image in (textured_frame(*HD), every_level):
        for kwargs in ({}, {"dt_s": 1 / FPS}, {"stamp_s": 1.0, "image_velocity_px_s": (500.0, -300.0)}):
            out = pipe.process(image, **kwargs)
            assert out.dtype == np.uint8 and np.array_equal(out, image)


def test_the_tone_curve_undoes_the_decoding_exactly():
    """At unit gains the sensor-and-tone table maps every DN to itself: only the stages change a frame."""
    pipe = WebcamPipeline(WebcamParams(noise_enabled=True), np.random.default_rng(0))
    values, _ = pipe._tables()
    assert np.array_equal(np.round(values[:, 0, :]), np.repeat(np.arange(256.0)[:, None], 3, axis=1))
    np.testing.assert_allclose(255 * linear_to_srgb(SRGB_DN_TO_LINEAR), np.arange(256), atol=1e-9)


def test_every_parameter_has_its_unit_and_doc_and_ranges_are_enforced():
    for f in dataclasses.fields(WebcamParams):
        assert f.metadata.get("doc"), f.name
        if f.type not in ("bool", "str"):
            assert f.metadata.get("unit"), f.name
    with pytest.raises(ValueError):
        WebcamParams.realistic(vignette_corner=1.5)
    with pytest.raises(ValueError):
        WebcamParams.realistic(jpeg_chroma="411")


# ------------------------------------------------------------------------------------------------- vignetting
def test_vignetting_falls_monotonically_to_the_corner_value():
    corner = WebcamParams.realistic().vignette_corner
    v = vignette_map(*HD, corner)
    assert v.max() <= 1.0 and v[HD[0] // 2, HD[1] // 2] > 0.9999
    diagonal = v[np.linspace(HD[0] // 2, 0, 300).astype(int), np.linspace(HD[1] // 2, 0, 300).astype(int)]
    assert np.all(np.diff(diagonal) <= 0)
    assert abs(v[0, 0] - corner) < 0.005  # the corner pixel's centre sits 0.1 % inside the corner
    # Through the pipeline (vignetting alone on a flat field), in linear light.
    pipe = WebcamPipeline(WebcamParams(vignette_corner=corner), np.random.default_rng(0))
    out = pipe.process(np.full((*HD, 3), 200, np.uint8))
    ratio = SRGB_DN_TO_LINEAR[out[..., 1]] / SRGB_DN_TO_LINEAR[200]
    assert abs(ratio[0, 0] - corner) < 0.02 and abs(ratio[HD[0] // 2, HD[1] // 2] - 1.0) < 0.01
    row = out[HD[0] // 2, HD[1] // 2:, 1].astype(int)
    assert np.all(np.diff(row) <= 0)


# ------------------------------------------------------------------------------------------------- exposure
def test_auto_exposure_settles_on_the_target_mean():
    p = loops_only()
    pipe = WebcamPipeline(p, np.random.default_rng(0))
    pipe.process(mist_scene(False))
    assert abs(pipe.metered - p.ae_target) < 1e-6
    lo, hi = p.gain_limits
    assert lo < pipe.gain < hi and pipe.analog_gain == 1.0


def test_a_white_mist_lowers_the_gain_within_three_time_constants():
    p = loops_only()
    dry, wet = mist_scene(False), mist_scene(True)
    settled_wet = WebcamPipeline(p)
    settled_wet.process(wet)
    pipe = WebcamPipeline(p)
    dry_out = pipe.process(dry)
    gain_dry, gain_wet = pipe.gain, settled_wet.gain
    assert gain_wet / gain_dry < WET_OVER_DRY_GAIN_MAX
    frames_per_tau = round(p.ae_time_constant_s * FPS)
    progress = []
    for _ in range(3 * frames_per_tau):
        wet_out = pipe.process(wet, 1 / FPS)
        progress.append(math.log(pipe.gain / gain_dry) / math.log(gain_wet / gain_dry))
    assert np.all(np.diff(progress) > 0)
    assert 0.5 < progress[frames_per_tau - 1] < 0.7  # first order: 1 - 1/e = 0.63 after one time constant
    assert progress[-1] > 0.9  # 1 - 1/e^3 = 0.95 (the saturated blob slows the first frames a little)
    # Dry and wet frames differ: the same grey plate comes out darker once the mist is in view.
    assert int(dry_out[5, 5, 1]) - int(wet_out[5, 5, 1]) > 30


def test_a_dark_scene_runs_out_of_exposure_and_then_of_gain():
    p = loops_only()
    pipe = WebcamPipeline(p)
    pipe.process(np.full((H, W, 3), 3, np.uint8))
    assert pipe.exposure_s == p.max_exposure_s
    assert pipe.gain == pytest.approx(p.gain_limits[1]) and pipe.analog_gain == pytest.approx(p.max_analog_gain)


# ------------------------------------------------------------------------------------------------- white balance
def tinted(image: np.ndarray, red: float, blue: float) -> np.ndarray:
    linear = SRGB_DN_TO_LINEAR[image] * np.array([red, 1.0, blue])
    return np.round(255 * linear_to_srgb(linear)).astype(np.uint8)


def test_auto_white_balance_neutralises_a_tinted_scene_slowly():
    p = loops_only(ae_enabled=False)
    neutral = textured_frame(H, W)
    warm = tinted(neutral, 1.3, 0.75)
    pipe = WebcamPipeline(p)
    pipe.process(neutral)
    r0, b0 = pipe.wb_gains[0], pipe.wb_gains[2]
    settled = WebcamPipeline(p)
    settled.process(warm)
    r_inf, b_inf = settled.wb_gains[0], settled.wb_gains[2]
    assert r_inf / r0 == pytest.approx(1 / 1.3, rel=0.03) and b_inf / b0 == pytest.approx(1 / 0.75, rel=0.03)
    for _ in range(round(p.awb_time_constant_s * FPS)):
        out = pipe.process(warm, 1 / FPS)
    progress = math.log(pipe.wb_gains[0] / r0) / math.log(r_inf / r0)
    assert 0.55 < progress < 0.7  # one time constant
    for _ in range(round(4 * p.awb_time_constant_s * FPS)):
        out = pipe.process(warm, 1 / FPS)
    # After five time constants the warm scene comes out with the neutral scene's colour balance.
    means = SRGB_DN_TO_LINEAR[out].reshape(-1, 3).mean(axis=0)
    neutral_means = SRGB_DN_TO_LINEAR[pipe_neutral_output(p, neutral)].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means / means[1], neutral_means / neutral_means[1], rtol=0.03)


def pipe_neutral_output(p: WebcamParams, image: np.ndarray) -> np.ndarray:
    return WebcamPipeline(p).process(image)


def test_a_white_mist_pulls_the_white_balance_toward_neutral():
    """Gray-world on a tinted scene: a neutral white blob over 30 % of the view weakens the correction."""
    p = loops_only(ae_enabled=False)
    scene = tinted(np.full((H, W, 3), 120, np.uint8), 1.3, 0.75)
    misty = scene.copy()
    misty[mist_scene(True)[..., 0] == 245] = 210  # white, below the gray-world clip level
    gains = []
    for image in (scene, misty):
        pipe = WebcamPipeline(p)
        pipe.process(image)
        gains.append(pipe.wb_gains.copy())
    assert abs(math.log(gains[1][0])) < 0.8 * abs(math.log(gains[0][0]))
    assert abs(math.log(gains[1][2])) < 0.8 * abs(math.log(gains[0][2]))


# ------------------------------------------------------------------------------------------------- noise
def band_variances_e2(p: WebcamParams, levels: np.ndarray, seed: int) -> np.ndarray:
    """Variance, in e-^2, of the sensor-only pipeline's output over flat bands at the given DN levels."""
    image = np.repeat(np.repeat(levels.astype(np.uint8), 40)[None, :, None], 400, axis=0).repeat(3, axis=2)
    out = WebcamPipeline(p, np.random.default_rng(seed)).process(image)
    electrons = SRGB_DN_TO_LINEAR[out].reshape(400, len(levels), 40, 3) * p.full_well_e
    return electrons.transpose(1, 0, 2, 3).reshape(len(levels), -1).var(axis=1)


def test_noise_variance_grows_with_the_signal_over_a_read_noise_floor():
    p = WebcamParams(noise_enabled=True, read_noise_e=WebcamParams.realistic().read_noise_e)  # sensor only, gain 1
    levels = np.array([20, 50, 90, 130, 170, 210, 240])  # DN 20 = 42 e-: no clipping at black
    measured = band_variances_e2(p, levels, seed=3)
    signal = SRGB_DN_TO_LINEAR[levels] * p.full_well_e
    lsb = p.full_well_e / (2 ** p.adc_bits - 1)  # the 10-bit ADC's step, e-
    dn8 = p.full_well_e / (255 * linear_to_srgb_slope(SRGB_DN_TO_LINEAR[levels]))  # the output's 8-bit step, e-
    model = signal + p.read_noise_e ** 2 + lsb ** 2 / 12 + dn8 ** 2 / 12
    assert np.all(np.diff(measured) > 0)  # shot noise: the variance grows with the signal
    np.testing.assert_allclose(measured, model, rtol=0.1)  # Poisson: variance = signal in e-, plus the floor
    # The floor does not depend on the signal: more read noise adds its square (seen where shot noise is small).
    louder = band_variances_e2(dataclasses.replace(p, read_noise_e=8.0), levels[:2], seed=4)
    np.testing.assert_allclose(louder - measured[:2], 8.0 ** 2 - p.read_noise_e ** 2, rtol=0.2)


def test_noise_is_drawn_from_the_generator_and_differs_between_frames():
    image = textured_frame(H, W)
    p = WebcamParams.realistic(jpeg_quality=None)
    a, b = WebcamPipeline(p, np.random.default_rng(7)), WebcamPipeline(p, np.random.default_rng(7))
    first = [a.process(image, 1 / FPS) for _ in range(3)]
    assert all(np.array_equal(x, b.process(image, 1 / FPS)) for x in first)
    d = first[1].astype(float) - first[2].astype(float)
    assert 1.0 < d.std() / math.sqrt(2) < 3.0  # independent draws of ~1.5-2 DN per frame
    assert abs(np.corrcoef(d[:-1].ravel(), d[1:].ravel())[0, 1]) < 0.05  # white, spatially


# ------------------------------------------------------------------------------------------------- MJPEG
def test_jpeg_round_trip_costs_a_few_dn_and_is_deterministic():
    p = WebcamParams.realistic()
    image = textured_frame(*HD)
    out = jpeg_round_trip(image, p.jpeg_quality, p.jpeg_chroma)
    assert np.array_equal(out, jpeg_round_trip(image, p.jpeg_quality, p.jpeg_chroma))
    err = out.astype(float) - image.astype(float)
    psnr = 10 * math.log10(255 ** 2 / np.mean(err ** 2))
    assert JPEG_PSNR_DB[0] < psnr < JPEG_PSNR_DB[1]
    assert 1.0 < np.abs(err).mean() < 4.0
    # 4:2:2 keeps more colour than 4:2:0 at a red/blue edge.
    err420 = jpeg_round_trip(image, p.jpeg_quality, "420").astype(float) - image
    assert np.mean(err ** 2) < np.mean(err420 ** 2)


# ------------------------------------------------------------------------------------------------- rolling shutter
def test_rolling_shutter_row_times_are_linear_and_centred():
    t = rolling_shutter_row_times(720, 0.025)
    assert t[0] < 0 < t[-1] and abs(t.mean()) < 1e-12
    np.testing.assert_allclose(np.diff(t), 0.025 / 720)


def edge_positions(image: np.ndarray, axis: int) -> np.ndarray:
    """Position of a bright-then-dark edge along `axis` in every line, in pixel-edge coordinates: the line's
    bright fraction summed (exact under linear interpolation, which preserves the area of a step)."""
    g = image[..., 1].astype(float)
    g = g if axis == 1 else g.T
    lo, hi = g.min(), g.max()
    return ((g - lo) / (hi - lo)).sum(axis=1)


def test_rolling_shutter_shears_a_moving_edge_linearly():
    height, width = HD
    image = np.full((height, width, 3), 40, np.uint8)
    image[:, : width // 2] = 220
    velocity = 600.0  # px/s to the right: a camera panning at ~0.4 rad/s
    readout = WebcamParams.realistic().readout_s
    out = apply_rolling_shutter(image, (velocity, 0.0), readout)
    x = edge_positions(out, axis=1)
    rows = np.arange(height)
    slope, intercept = np.polyfit(rows, x, 1)
    assert slope == pytest.approx(velocity * readout / height, rel=0.01)
    assert intercept + slope * (height - 1) / 2 == pytest.approx(width / 2, abs=0.05)  # middle row: unmoved
    assert np.abs(x - (slope * rows + intercept)).max() < 0.05
    # Through the pipeline, with the velocity the camera would hand over.
    pipe = WebcamPipeline(WebcamParams(readout_s=readout))
    assert np.array_equal(pipe.process(image, image_velocity_px_s=(velocity, 0.0)), out)
    assert np.array_equal(pipe.process(image), image)  # no velocity given: still


def test_rolling_shutter_stretches_a_vertically_moving_scene():
    height, width = HD
    image = np.full((height, width, 3), 40, np.uint8)
    image[: height // 4] = 220
    velocity, readout = 900.0, 0.025  # px/s downwards
    out = apply_rolling_shutter(image, (0.0, velocity), readout)
    y = edge_positions(out, axis=0).mean()
    line = readout / height
    # The edge at y0 is seen where y - v t(y) = y0, t(y) = (y - yc) line.
    yc = (height - 1) / 2
    expected = (height / 4 - 0.5 - velocity * line * yc) / (1 - velocity * line) + 0.5  # edge coordinates
    assert y == pytest.approx(expected, abs=0.05)
