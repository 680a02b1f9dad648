"""The webcam's photometric stages on a 720p frame in one compiled pass (numba, cached beside this file).

As OpenCV calls (tests/test_webcam_kernels.py keeps them as the specification) the stages are six passes over the
frame and its float32 copies: the vignetting multiply, the two 256-entry tables, the noise's multiply-add and the
rounding back to 8 bits, ~10 ms of a 720p frame's 25-37 ms development on one core. Here they are one pass (~6 ms)
that reads the render, the vignette and the noise once, and gives the same bytes:

- the vignetting's 8-bit multiply is read from a 256 x 256 table that `cv2.multiply` itself fills (`product_table`);
- the tables are the same float32 values;
- the noise is added as `cv2.accumulateProduct` adds it, fused (one rounding) where this OpenCV build fuses it and
  as a product then a sum where it does not (`opencv_fuses_multiply_add` asks OpenCV once);
- the float32 result is rounded half to even and saturated to 0-255, as `cv2.add(..., dtype=CV_8U)` converts.

It releases the GIL: a stream's frames develop on the camera's own thread while the physics goes on. It runs on one
thread, where OpenCV's calls split a frame over the process's cores: less CPU in all, which is what a trial that
keeps both cores busy needs. tests/test_webcam_kernels.py compares it with the OpenCV form byte for byte.
"""

from __future__ import annotations

import functools

import cv2
import numba
import numpy as np
from numba.core import types
from numba.extending import intrinsic


@intrinsic
def _fused_multiply_add(typingctx, a, b, c):
    """a * b + c in float32 with one rounding (LLVM's fma: the hardware's, or exact in software)."""
    if not (a == types.float32 and b == types.float32 and c == types.float32):
        return None

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return types.float32(types.float32, types.float32, types.float32), codegen


@numba.njit(cache=True, nogil=True)
def photometric(image, vignette, product, values, sigma, noise, fused, out):
    """out (h, w, 3) uint8 := round(values[v, c] + sigma[v, c] * noise), v = product[image, vignette].

    image, vignette: (h, w, 3) uint8 (vignette of shape (0, 0, 3): none); product: (256, 256) uint8; values, sigma:
    (256, 3) float32; noise: (h, w, 3) float32, any strides (shape (0, 0, 3): no noise); fused: whether the
    multiply-add rounds once."""
    height, width = image.shape[0], image.shape[1]
    vignetting = vignette.shape[0] > 0
    noisy = noise.shape[0] > 0
    if out.shape != image.shape or (vignetting and vignette.shape != image.shape) \
            or (noisy and noise.shape != image.shape) or values.shape != (256, 3) or sigma.shape != (256, 3) \
            or product.shape != (256, 256):
        raise ValueError("webcam_kernels.photometric: the arrays' shapes disagree")
    for y in range(height):
        for x in range(width):
            for c in range(3):
                v = image[y, x, c]
                if vignetting:
                    v = product[v, vignette[y, x, c]]
                level = values[v, c]
                if noisy:
                    if fused:
                        level = _fused_multiply_add(sigma[v, c], noise[y, x, c], level)
                    else:
                        level = level + sigma[v, c] * noise[y, x, c]
                level = np.rint(level)
                out[y, x, c] = 0 if level < 0.0 else (255 if level > 255.0 else np.uint8(level))
    return out


@functools.lru_cache(maxsize=None)
def product_table(scale: float) -> np.ndarray:
    """(256, 256) uint8: cv2.multiply(a, b, scale=scale) for every pair of 8-bit values (read-only)."""
    a = np.repeat(np.arange(256, dtype=np.uint8), 256).reshape(256, 256)
    b = np.tile(np.arange(256, dtype=np.uint8), 256).reshape(256, 256)
    table = cv2.multiply(a, b, scale=scale)
    table.setflags(write=False)
    return table


@functools.lru_cache(maxsize=None)
def opencv_fuses_multiply_add() -> bool:
    """Whether this OpenCV's `accumulateProduct` on float32 rounds a * b + c once (an FMA build on FMA hardware)."""
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal(4096).astype(np.float32) for _ in range(2))
    c = rng.standard_normal(4096).astype(np.float32)
    got = c.copy()
    cv2.accumulateProduct(a, b, got)
    fused = (a.astype(np.float64) * b.astype(np.float64) + c.astype(np.float64)).astype(np.float32)
    separate = a * b + c
    if np.array_equal(got, fused):
        return True
    if np.array_equal(got, separate):
        return False
    raise RuntimeError("webcam_kernels: cv2.accumulateProduct rounds neither as one fused multiply-add nor as a "
                       "product then a sum; the compiled photometric pass cannot match it")


NO_PLANE_U8 = np.zeros((0, 0, 3), np.uint8)
NO_PLANE_F32 = np.zeros((0, 0, 3), np.float32)


def warm_up() -> float:
    """Load (on a machine's first run: compile) the kernel for the types the webcam passes. Returns wall s."""
    import time

    start = time.perf_counter()
    image = np.zeros((2, 2, 3), np.uint8)
    tables = np.zeros((256, 3), np.float32)
    noise = np.zeros((4, 4, 3), np.float32)[1:3, 1:3]  # a window of the noise bank: strided
    for fused in (True, False):
        photometric(image, image, product_table(1.0 / 255.0), tables, tables, noise, fused, image.copy())
    photometric(image, NO_PLANE_U8, product_table(1.0 / 255.0), tables, tables, NO_PLANE_F32, True, image.copy())
    return time.perf_counter() - start
