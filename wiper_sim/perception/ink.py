"""Blue-ink extraction from a camera image and the paper's wiping scores (numpy + OpenCV; no MuJoCo, no ground truth).

The camera (RGB, 8-bit) looks at the plate from about 250 mm. Behind the ink there is either a mirror reflecting the
room and the orange-grey robot, or glass with a wall or a photo behind it. Water-based blue ink adds blue and takes
away red and green, so the test is chromatic, not a brightness test:

- blueness = B - max(G, 0.8 R) (8-bit DN) is about 0 on greys, negative on orange, skin, wood and most photos, and grows
  with the ink's opacity a roughly as 110·a on a grey background (ink RGB ≈ (30, 60, 170));
- red enters at weight RED_WEIGHT = 0.8, so B - max(G, 0.8 R): ink over red or orange looks purple (B close to R)
  and is still ink;
- the blue chromaticity b = B / (R + G + B) must also exceed `min_chroma` (grey is 1/3): blue must be the largest
  share, which rejects dark, noisy pixels.

The colour mask is the pixels passing both after a median filter, with components smaller than `min_area_px`
dropped. `method="grabcut"` refines it with OpenCV's GrabCut (as the paper did), seeded by the colour mask: strong
blue = sure ink, the colour mask = probable ink, a ring around it = probable background, the rest = background,
run on the crop around the mask only.

Limits: very faint ink (opacity below about 0.5) over a saturated orange reflection is not blue any more and is
missed (so is half-lifted, thinned dried-in ink over the mirror or a photo: up to ~19 points of α there in
tests/test_perception_ink.py's synthetic views with the recalibrated ink); blue things behind the glass (a sky,
a blue suit: skimage's rocket and astronaut) pass the colour test, so
give an `roi` around the plate or the stain there. On synthetic views (tests/test_perception_ink.py) the F-score is
0.93-0.99 over grey, the orange-grey mirror reflection, and the coffee and chelsea photos, before and after wiping.
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from wiper_sim.perception.segment import grabcut

METHODS = ("color", "grabcut")
RED_WEIGHT = 0.8
"""Red enters the blueness at this weight: ink over red or orange looks purple, B close to R, yet clearly ink."""


class InkScores(NamedTuple):
    """The paper's wiping scores (section IV-B)."""

    a_unwiped_mm2: float
    """A_unwiped = A_initial · N_final / N_initial (mm²)."""
    alpha_pct: float
    """α = (A_initial - A_unwiped) / A_initial · 100 (%)."""


def ink_scores(n_initial_px: int, n_final_px: int, a_initial_mm2: float) -> InkScores:
    """The paper's A_unwiped and α from the ink pixel counts before and after wiping.

    Args:
        n_initial_px: N_initial, ink pixels before wiping (> 0).
        n_final_px: N_final, ink pixels after wiping (>= 0; may exceed N_initial when the wipe smears).
        a_initial_mm2: A_initial (mm², > 0); the paper uses 5000 mm² (InkConfig.area_initial_mm2).
    """
    if not (np.isfinite(n_initial_px) and n_initial_px > 0):
        raise ValueError(f"n_initial_px = {n_initial_px!r}: must be a positive pixel count")
    if not (np.isfinite(n_final_px) and n_final_px >= 0):
        raise ValueError(f"n_final_px = {n_final_px!r}: must be a pixel count >= 0")
    if not (np.isfinite(a_initial_mm2) and a_initial_mm2 > 0):
        raise ValueError(f"a_initial_mm2 = {a_initial_mm2!r}: must be a positive area in mm²")
    a_unwiped = a_initial_mm2 * float(n_final_px) / float(n_initial_px)
    return InkScores(a_unwiped, (a_initial_mm2 - a_unwiped) / a_initial_mm2 * 100.0)


# The blueness (DN) above which a pixel can be ink: clear of the greys (about 0) and of the photos' blues.
MIN_BLUENESS_DN = 18.0


def segment_ink(image: np.ndarray, method: str = "color", roi=None, *, min_blueness: float = MIN_BLUENESS_DN,
                min_chroma: float = 0.34, min_area_px: int = 12, grabcut_iterations: int = 2) -> np.ndarray:
    """Mask of the blue-ink pixels of an RGB image.

    Args:
        image: (H, W, 3) uint8 RGB (channel order R, G, B), or floats in 0..1.
        method: "color" (the chromatic test) or "grabcut" (GrabCut seeded by it).
        roi: optional (x0, y0, x1, y1) pixel box (x1, y1 exclusive) to search; pixels outside are False.
        min_blueness: least B - max(G, RED_WEIGHT·R) of an ink pixel (DN, after a 3x3 median).
        min_chroma: least B / (R + G + B) of an ink pixel.
        min_area_px: connected components smaller than this (pixels) are dropped.
        grabcut_iterations: GrabCut iterations (method "grabcut").

    Returns:
        (H, W) bool mask, True on ink.
    """
    rgb = _as_rgb8(image)
    if method not in METHODS:
        raise ValueError(f"method = {method!r}: allowed: {', '.join(METHODS)}")
    y0, y1, x0, x1 = _roi_bounds(roi, rgb.shape[:2])
    mask = np.zeros(rgb.shape[:2], dtype=bool)
    crop = rgb[y0:y1, x0:x1]
    if crop.size == 0:
        return mask
    blueness, chroma = _colour_features(crop)
    colour = (blueness >= min_blueness) & (chroma >= min_chroma)
    colour = _drop_small(colour, min_area_px)
    if method == "grabcut" and colour.any():
        colour = _grabcut(crop, colour, blueness >= 2.0 * min_blueness, grabcut_iterations)
    mask[y0:y1, x0:x1] = colour
    return mask


def blueness(image: np.ndarray) -> np.ndarray:
    """(H, W) blueness B - max(G, RED_WEIGHT·R) (DN) after a 3x3 median: the colour test's first feature."""
    return _colour_features(_as_rgb8(image))[0]


def coverage_blueness(image: np.ndarray, mask: np.ndarray, fraction: float = 0.4, quantile: float = 90.0) -> float:
    """A share of the blueness of solid ink in `image` (DN): `fraction` x the `quantile` % blueness over `mask`.

    As `min_blueness`, a pixel then counts as ink when solid ink covers about `fraction` of it, or when ink about
    as thin as the twin's visibility threshold covers it (1.2 µm shows at an opacity of about 0.45 of solid ink),
    so a ragged, broken stain after a wipe and the compact stain before it are counted by one rule. The default
    threshold (18 DN, about 1/6 of solid ink) counts every pixel an ink edge touches, which makes a broken stain
    look larger. Take it from the image before wiping and keep it for the images after.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != np.shape(image)[:2] or not mask.any():
        raise ValueError(f"mask: must be a non-empty (H, W) = {np.shape(image)[:2]} boolean ink mask")
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction = {fraction!r}: must be in (0, 1]")
    if not 0.0 < quantile <= 100.0:
        raise ValueError(f"quantile = {quantile!r}: must be in (0, 100] %")
    return fraction * float(np.percentile(blueness(image)[mask], quantile))


def _as_rgb8(image) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"image has shape {arr.shape}: must be (H, W, 3) RGB")
    if arr.dtype == np.uint8:
        return arr
    if np.issubdtype(arr.dtype, np.floating):
        if not np.isfinite(arr).all() or arr.min() < 0 or arr.max() > 1:
            raise ValueError("image: a float image must hold finite values in 0..1")
        return np.round(arr * 255.0).astype(np.uint8)
    raise ValueError(f"image has dtype {arr.dtype}: must be uint8 or float in 0..1")


def _roi_bounds(roi, shape):
    h, w = shape
    if roi is None:
        return 0, h, 0, w
    try:
        x0, y0, x1, y1 = (int(v) for v in roi)
    except (TypeError, ValueError):
        raise ValueError(f"roi = {roi!r}: must be (x0, y0, x1, y1) in pixels") from None
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise ValueError(f"roi = {roi!r}: must satisfy 0 <= x0 < x1 <= {w} and 0 <= y0 < y1 <= {h}")
    return y0, y1, x0, x1


def _colour_features(rgb8: np.ndarray):
    """Blueness B - max(R, G) (DN) and chromaticity B / (R + G + B) after a 3x3 median filter."""
    smooth = cv2.medianBlur(np.ascontiguousarray(rgb8), 3).astype(np.float32)
    r, g, b = smooth[..., 0], smooth[..., 1], smooth[..., 2]
    return b - np.maximum(g, RED_WEIGHT * r), b / (r + g + b + 1e-3)


def _drop_small(mask: np.ndarray, min_area_px: int) -> np.ndarray:
    if min_area_px <= 1 or not mask.any():
        return mask
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area_px
    keep[0] = False
    return keep[labels]


def _grabcut(rgb8, colour, strong, iterations: int, ring_px: int = 15) -> np.ndarray:
    """GrabCut on the crop around the colour mask, seeded by it; returns the refined mask (crop size)."""
    h, w = colour.shape
    ys, xs = np.nonzero(colour)
    y0, y1 = max(ys.min() - 2 * ring_px, 0), min(ys.max() + 2 * ring_px + 1, h)
    x0, x1 = max(xs.min() - 2 * ring_px, 0), min(xs.max() + 2 * ring_px + 1, w)
    sub, seed = colour[y0:y1, x0:x1], strong[y0:y1, x0:x1]
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1, 2 * ring_px + 1))
    near = cv2.dilate(sub.astype(np.uint8), kernel).astype(bool)
    sure = cv2.erode((sub & seed).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    gc = np.full(sub.shape, cv2.GC_BGD, np.uint8)
    gc[near] = cv2.GC_PR_BGD
    gc[sub] = cv2.GC_PR_FGD
    gc[sure] = cv2.GC_FGD
    if not (gc == cv2.GC_BGD).any() and not (gc == cv2.GC_PR_BGD).any():
        return colour
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb8[y0:y1, x0:x1]), cv2.COLOR_RGB2BGR)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        grabcut(bgr, gc, None, bgd, fgd, max(int(iterations), 1), cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return colour  # GrabCut needs samples of both classes; the colour mask stands
    out = np.zeros_like(colour)
    out[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return out
