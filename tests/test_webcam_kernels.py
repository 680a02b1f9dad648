"""The webcam's compiled photometric pass gives OpenCV's bytes: the six calls it replaces are the specification."""

import cv2
import numpy as np
import pytest

from wiper_sim.sim import webcam_kernels
from wiper_sim.sim.webcam import VIGNETTE_SCALE, WebcamParams, WebcamPipeline


def photometric_opencv(image, vignette_u8, values, sigma, noise):
    """The pipeline's photometric stages as OpenCV calls (the form before sim/webcam_kernels.py): vignette_u8 or
    noise None leaves that stage out; values, sigma (256, 1, 3) float32."""
    lit = image if vignette_u8 is None else cv2.multiply(image, vignette_u8, scale=VIGNETTE_SCALE)
    exposed = cv2.LUT(lit, values)
    if noise is not None:
        cv2.accumulateProduct(cv2.LUT(lit, sigma), noise, exposed)
    return cv2.add(exposed, np.zeros_like(exposed), dtype=cv2.CV_8U)  # rounds half to even and saturates


def _scene(rng, height=90, width=160):
    """A render-like frame: smooth gradients, a saturated patch, a black one and fine noise."""
    y, x = np.mgrid[0:height, 0:width]
    image = np.stack([(x * 255 // width), (y * 255 // height), ((x + y) % 256)], axis=2).astype(np.int32)
    image += rng.integers(-6, 7, image.shape)
    image[5:20, 5:30] = 255
    image[60:80, 100:140] = 0
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("vignette_corner, noise_enabled", [(0.6, True), (1.0, True), (0.6, False), (1.0, False)])
def test_the_compiled_pass_gives_opencvs_bytes(vignette_corner, noise_enabled):
    rng = np.random.default_rng(7)
    params = WebcamParams.realistic(vignette_corner=vignette_corner, noise_enabled=noise_enabled, jpeg_quality=None,
                                    readout_s=0.0)
    pipeline = WebcamPipeline(params, np.random.default_rng(11))
    for gain in (0.4, 1.0, 3.0, 30.0):  # dark, nominal, bright with clipping, AE at its analog gain
        image = _scene(rng)
        pipeline._prepare(*image.shape[:2])
        pipeline.gain, pipeline.wb_gains = gain, np.array([1.3, 1.0, 0.8])
        values, sigma = pipeline._tables()
        bank_state = pipeline._stripe, pipeline.rng.bit_generator.state
        got = pipeline._photometric(image)
        pipeline._stripe, pipeline.rng.bit_generator.state = bank_state  # the same window of the same bank again
        noise = pipeline._noise(*image.shape[:2]) if noise_enabled else None
        vignette = pipeline._vignette_u8 if vignette_corner != 1.0 else None
        expected = photometric_opencv(image, vignette, values, sigma, noise)
        assert got.dtype == np.uint8 and got.shape == image.shape
        np.testing.assert_array_equal(got, expected)
        assert noise is None or not np.array_equal(got, photometric_opencv(image, vignette, values, sigma, None))


def test_the_vignetting_table_is_opencvs_multiply_and_rounding_is_half_to_even():
    table = webcam_kernels.product_table(VIGNETTE_SCALE)
    a, b = np.meshgrid(np.arange(256), np.arange(256), indexing="ij")
    assert table.dtype == np.uint8 and not table.flags.writeable
    np.testing.assert_array_equal(table, np.clip(np.rint(a * b / 255.0), 0, 255))
    # Levels at exact halves, below 0 and above 255, with no vignetting and no noise: only the rounding acts.
    levels = np.array([-3.0, -0.5, 0.5, 1.5, 2.5, 127.5, 254.5, 255.5, 300.0], np.float32)
    values = np.zeros((256, 3), np.float32)
    values[:levels.size] = levels[:, None]
    image = np.repeat(np.arange(levels.size, dtype=np.uint8)[None, :, None], 3, axis=2)
    out = webcam_kernels.photometric(image, webcam_kernels.NO_PLANE_U8, table, values, values,
                                     webcam_kernels.NO_PLANE_F32, True, np.empty_like(image))
    assert out[0, :, 0].tolist() == [0, 0, 0, 2, 2, 128, 254, 255, 255]


def test_the_multiply_add_rounds_as_opencv_does():
    """Cases where level + sigma x deviate lands so near k + 1/2 that one rounding (a fused multiply-add) and two
    (a product, then a sum) give different bytes: the kernel gives the bytes of cv2.accumulateProduct."""
    rng = np.random.default_rng(3)
    pool = 200_000
    sigma = rng.uniform(4.0, 8.0, pool).astype(np.float32)
    deviate = rng.uniform(2.0, 4.0, pool).astype(np.float32)
    product = sigma.astype(np.float64) * deviate  # exact in float64; 8-32 DN, its float32 rounding ~1e-6
    level = (rng.integers(5, 16, pool) + 0.5 - product).astype(np.float32)
    one_rounding = np.rint((level + product).astype(np.float32))
    two_roundings = np.rint(level + sigma * deviate)
    telling = np.flatnonzero(one_rounding != two_roundings)[:256 * 3]
    assert telling.size == 256 * 3
    image = np.repeat(np.arange(256, dtype=np.uint8)[None, :, None], 3, axis=2)  # table entry v at pixel v
    values, sigmas = level[telling].reshape(256, 3), sigma[telling].reshape(256, 3)
    noise = deviate[telling].reshape(1, 256, 3)
    expected = photometric_opencv(image, None, values[:, None, :], sigmas[:, None, :], noise)
    fused = webcam_kernels.opencv_fuses_multiply_add()
    np.testing.assert_array_equal(expected[0], (one_rounding if fused else two_roundings)[telling].reshape(256, 3))
    got = webcam_kernels.photometric(image, webcam_kernels.NO_PLANE_U8, webcam_kernels.product_table(VIGNETTE_SCALE),
                                     values, sigmas, noise, fused, np.empty_like(image))
    np.testing.assert_array_equal(got, expected)
    wrong = webcam_kernels.photometric(image, webcam_kernels.NO_PLANE_U8,
                                       webcam_kernels.product_table(VIGNETTE_SCALE), values, sigmas, noise,
                                       not fused, np.empty_like(image))
    assert np.count_nonzero(wrong != expected) == 256 * 3


def test_mismatched_shapes_are_refused():
    image = np.zeros((4, 4, 3), np.uint8)
    tables = np.zeros((256, 3), np.float32)
    with pytest.raises(ValueError, match="shapes disagree"):
        webcam_kernels.photometric(image, np.zeros((4, 5, 3), np.uint8), webcam_kernels.product_table(VIGNETTE_SCALE),
                                   tables, tables, webcam_kernels.NO_PLANE_F32, True, np.empty_like(image))
