"""Misted-area extraction: an image (and what the robot knows about it) in, a boolean mask HxW out.

Pure image processing (numpy + OpenCV); no simulator import, no ground truth. Images are HxWx3 uint8 RGB.
Pixel coordinates: u right, v down, origin at the centre of the top-left pixel; a rectangle is (x, y, w, h) in px.

Methods (the names are fixed by the scenario schema, `scan.segmentation`):
- "grabcut": the paper's method, cv2.grabCut initialised with a rectangle around the expected cross region.
- "diff": the pre/post-spray difference. The reference frame (no mist, taken from the scan's start pose) is
  registered to the current view (ORB feature homography on the background, else the plate-plane homography from
  the two camera poses), then the mist's opacity is estimated per pixel as an alpha-matte against the mist colour,
  thresholded (Otsu, then half the mist's own opacity), cleaned by morphology, and brought back to full resolution.
- "diff_grabcut": the "diff" mask seeds GrabCut at a reduced scale (sure/probable fore- and background bands).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from wiper_sim.geometry import CameraIntrinsics, invert

METHODS = ("grabcut", "diff", "diff_grabcut")
Rect = tuple[int, int, int, int]


@dataclass
class SegmentContext:
    """What a segmentation method may use besides the image; everything optional except what a method needs.

    reference: HxWx3 uint8 RGB frame without mist, taken before spraying (from `world_T_ref`).
    rect: the expected cross region in the current frame, (x, y, w, h) px (see `expected_cross_rect`).
    intrinsics, world_T_cam, world_T_ref: camera model and poses (m, CV camera frames) for registration.
    plane_point_world, plane_normal_world: the plate plane assumed for the pose homography (m; default: the
        plane through the point `plane_depth_m` along the reference camera's optical axis, facing it).
    register: "auto" (features, else pose, else none), "features", "pose" or "none".
    work_scale: the scale at which "diff" works (0.25: 320x180 for a 1280x720 frame).
    grabcut_scale, grabcut_iterations: GrabCut at this scale (1.0 = the paper; ~8 s per 1280x720 frame on one core).

    A context is one frame's: the steps that two methods share on the same image and reference (the feature
    homography, the "diff" mask that also seeds "diff_grabcut") are computed once and remembered in it
    (`remember`), so the model's and the paper's segmentations and the grain cost no more than their own parts.
    """

    reference: np.ndarray | None = None
    rect: Rect | None = None
    intrinsics: CameraIntrinsics | None = None
    world_T_cam: np.ndarray | None = None
    world_T_ref: np.ndarray | None = None
    plane_point_world: np.ndarray | None = None
    plane_normal_world: np.ndarray | None = None
    plane_depth_m: float = 0.100
    register: str = "auto"
    work_scale: float = 0.25
    grabcut_scale: float = 0.25
    grabcut_iterations: int = 3
    memo: dict = field(default_factory=dict, repr=False, compare=False)

    def remember(self, key: tuple, image: np.ndarray, reference: np.ndarray, compute):
        """`compute()` for this image and reference, once: a later call with the same key and the same two arrays
        (the same objects) gets the first call's value."""
        hit = self.memo.get(key)
        if hit is not None and hit[0] is image and hit[1] is reference:
            return hit[2]
        value = compute()
        self.memo[key] = (image, reference, value)
        return value


# ------------------------------------------------------------------------------------------------ geometry helpers


def plane_homography(intrinsics: CameraIntrinsics, world_T_src: np.ndarray, world_T_dst: np.ndarray,
                     plane_point_world, plane_normal_world) -> np.ndarray:
    """3x3 H mapping pixels of the src camera to pixels of the dst camera for points on a plane (world, m).

    H = K (R + t n^T / d) K^-1 with (R, t) = dst_T_src and the plane n.X = d in the src camera frame.
    """
    src_T_world = invert(world_T_src)
    n = src_T_world[:3, :3] @ np.asarray(plane_normal_world, float)
    p = src_T_world[:3, :3] @ np.asarray(plane_point_world, float) + src_T_world[:3, 3]
    d = float(n @ p)
    if abs(d) < 1e-9:
        raise ValueError("plane_homography: the plane passes through the source camera centre")
    dst_T_src = invert(world_T_dst) @ world_T_src
    k = intrinsics.matrix
    h = k @ (dst_T_src[:3, :3] + np.outer(dst_T_src[:3, 3], n) / d) @ np.linalg.inv(k)
    return h / h[2, 2]


def expected_cross_rect(intrinsics: CameraIntrinsics, world_T_cam: np.ndarray, world_T_stage: np.ndarray,
                        arm_length_mm: float, arm_width_mm: float = 20.0, centre_stage=(0.0, 0.0, 0.0),
                        max_tilt_deg: float = 35.0, margin_px: int = 16) -> Rect:
    """Bounding rectangle (x, y, w, h) px, clipped to the image, of where the cross can appear in this view.

    The cross is the spray-frame cross (half extent l + width/2, in the stage y-z plane about `centre_stage`, m)
    projected onto any plate tilted by up to `max_tilt_deg` about the centre; only commanded geometry is used.
    """
    h = (arm_length_mm + arm_width_mm) / 2000.0
    depth = h * np.tan(np.deg2rad(max_tilt_deg))
    c = np.asarray(centre_stage, float)
    pts = np.array([c + [x, y, z] for x in (-depth, depth) for y in (-h, h) for z in (-h, h)])
    cam_T_stage = invert(world_T_cam) @ world_T_stage
    p_cam = pts @ cam_T_stage[:3, :3].T + cam_T_stage[:3, 3]
    if np.any(p_cam[:, 2] <= 1e-6):
        return (0, 0, intrinsics.width, intrinsics.height)
    uv = intrinsics.project(p_cam)
    x0 = int(np.clip(np.floor(uv[:, 0].min()) - margin_px, 0, intrinsics.width - 1))
    y0 = int(np.clip(np.floor(uv[:, 1].min()) - margin_px, 0, intrinsics.height - 1))
    x1 = int(np.clip(np.ceil(uv[:, 0].max()) + margin_px, x0 + 1, intrinsics.width))
    y1 = int(np.clip(np.ceil(uv[:, 1].max()) + margin_px, y0 + 1, intrinsics.height))
    return (x0, y0, x1 - x0, y1 - y0)


# ------------------------------------------------------------------------------------------------ checks


def _check_image(image, name: str = "image") -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"{name} must be HxWx3 uint8 RGB, got shape {image.shape} dtype {image.dtype}")
    return image


def _check_rect(rect, shape) -> Rect:
    if rect is None:
        raise ValueError("this method needs a rectangle (x, y, w, h) around the expected cross region")
    x, y, w, h = (int(round(v)) for v in rect)
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, shape[1]), min(y + h, shape[0])
    if x1 - x0 < 4 or y1 - y0 < 4:
        raise ValueError(f"rectangle {rect} lies (almost) outside the {shape[1]}x{shape[0]} image")
    return (x0, y0, x1 - x0, y1 - y0)


# ------------------------------------------------------------------------------------------------ GrabCut


GRABCUT_RNG_SEED = 0x6C0FFEE


def grabcut(*args) -> None:
    """cv2.grabCut with OpenCV's global random generator seeded first. GrabCut's colour models start from a k-means
    that draws from that generator, so without a seed the mask depends on whatever used it before (the twin's
    sensor noise, another trial in the process) and a replay would not give the live run's masks."""
    cv2.setRNGSeed(GRABCUT_RNG_SEED)
    cv2.grabCut(*args)


def segment_grabcut(image: np.ndarray, rect: Rect, iterations: int = 3, scale: float = 1.0) -> np.ndarray:
    """The paper's segmentation: cv2.grabCut initialised with `rect` (x, y, w, h px, full-resolution coordinates).

    `scale` < 1 runs GrabCut on a resized image (the mask is resized back); 1.0 is the paper's full resolution.
    Returns the foreground (definite + probable) as a bool mask HxW.
    """
    image = _check_image(image)
    rect = _check_rect(rect, image.shape)
    small, s = _resize(image, scale)
    r = tuple(int(round(v * s)) for v in rect)
    r = (r[0], r[1], max(r[2], 2), max(r[3], 2))
    mask = np.zeros(small.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    grabcut(cv2.cvtColor(small, cv2.COLOR_RGB2BGR), mask, r, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_RECT)
    fg = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.float32)
    return _upsample_mask(fg, image.shape[:2])


# ------------------------------------------------------------------------------------------------ difference


def _resize(image: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    if scale >= 0.999:
        return image, 1.0
    h, w = image.shape[:2]
    size = (max(int(round(w * scale)), 8), max(int(round(h * scale)), 8))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), size[0] / w


def _resized(context: "SegmentContext", image: np.ndarray, scale: float) -> tuple[np.ndarray, float]:
    """`_resize`, remembered in the frame's context; read-only, since several steps share it."""
    def resize_read_only():
        small, s = _resize(image, scale)
        if small is not image:  # a scale of 1 gives the caller's own array back: leave its flags alone
            small.flags.writeable = False
        return small, s

    return context.remember(("resized", scale, id(image)), image, None, resize_read_only)


def _upsample_mask(mask_small: np.ndarray, shape) -> np.ndarray:
    """A small 0/1 mask to a full-resolution bool mask with a smooth (sub-pixel interpolated) boundary."""
    if mask_small.shape == tuple(shape):
        return mask_small > 0.5
    soft = cv2.GaussianBlur(mask_small.astype(np.float32), (0, 0), 0.7)
    return cv2.resize(soft, (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR) > 0.5


def _feature_homography(ref_gray: np.ndarray, cur_gray: np.ndarray, exclude: Rect | None) -> np.ndarray | None:
    """H (ref px -> cur px, at the images' scale) from ORB matches on the background, or None if unreliable."""
    orb = cv2.ORB_create(nfeatures=800, fastThreshold=10)
    cur_mask = np.full(cur_gray.shape, 255, np.uint8)
    if exclude is not None:
        x, y, w, h = exclude
        cur_mask[y:y + h, x:x + w] = 0
    kr, dr = orb.detectAndCompute(ref_gray, None)
    kc, dc = orb.detectAndCompute(cur_gray, cur_mask)
    if dr is None or dc is None or len(kr) < 30 or len(kc) < 30:
        return None
    matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(dr, dc)
    if len(matches) < 30:
        return None
    src = np.float32([kr[m.queryIdx].pt for m in matches])
    dst = np.float32([kc[m.trainIdx].pt for m in matches])
    h, inl = cv2.findHomography(src, dst, cv2.RANSAC, 2.0)
    if h is None or inl is None or int(inl.sum()) < 25 or inl.mean() < 0.25:
        return None
    return h


def _pose_homography(context: SegmentContext) -> np.ndarray | None:
    c = context
    if c.intrinsics is None or c.world_T_cam is None or c.world_T_ref is None:
        return None
    if c.plane_point_world is not None and c.plane_normal_world is not None:
        point, normal = c.plane_point_world, c.plane_normal_world
    else:
        axis = c.world_T_ref[:3, 2]
        point, normal = c.world_T_ref[:3, 3] + c.plane_depth_m * axis, -axis
    return plane_homography(c.intrinsics, c.world_T_ref, c.world_T_cam, point, normal)


def _poses_agree(context: SegmentContext, max_shift_m: float = 1e-3, max_turn_deg: float = 0.2) -> bool:
    """True when the reference was taken from (nearly) the current camera pose (translation, rotation)."""
    c = context
    if c.world_T_cam is None or c.world_T_ref is None or c.intrinsics is None:
        return False
    d = invert(np.asarray(c.world_T_ref, float)) @ np.asarray(c.world_T_cam, float)
    turn = np.rad2deg(np.arccos(np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    return bool(np.linalg.norm(d[:3, 3]) <= max_shift_m and turn <= max_turn_deg)


def register_reference(image: np.ndarray, reference: np.ndarray, context: SegmentContext | None = None,
                       scale: float = 0.25) -> tuple[np.ndarray, np.ndarray, str]:
    """The reference warped onto the current view at `scale`: (warped HsxWsx3 float32, valid HsxWs bool, how).

    `how` says which registration was used: "features", "pose" or "none".
    """
    context = context or SegmentContext()
    cur, s = _resized(context, image, scale)
    ref, _ = _resized(context, reference, scale)
    mode = context.register
    if mode not in ("auto", "features", "pose", "none"):
        raise ValueError(f"unknown registration {mode!r}: use auto, features, pose or none")
    h, how = None, "none"
    if mode == "auto" and _poses_agree(context):
        # A per-viewpoint reference from the dry scan: the same view, so the pose homography is exact for the
        # plate and within a fraction of a pixel for anything else; no feature matching needed.
        mode = "pose"
    if mode in ("auto", "features"):
        f = max(s, 0.5)  # features on a grey image at half resolution (or the work scale, if larger)

        def features():
            rg, f_used = _resize(cv2.cvtColor(reference, cv2.COLOR_RGB2GRAY), f)
            cg, _ = _resize(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY), f)
            return _feature_homography(rg, cg, None), f_used  # RANSAC rejects the (unmatched) mist features

        hg, f = context.remember(("feature_homography", f), image, reference, features)
        if hg is not None:
            sg = np.diag([s / f, s / f, 1.0])
            h, how = sg @ hg @ np.linalg.inv(sg), "features"
    if h is None and mode in ("auto", "pose"):
        hp = _pose_homography(context)
        if hp is not None:
            ss = np.diag([s, s, 1.0])
            h, how = ss @ hp @ np.linalg.inv(ss), "pose"
    size = (cur.shape[1], cur.shape[0])
    if h is None:
        return ref.astype(np.float32), np.ones(cur.shape[:2], bool), "none"
    if how == "pose" and np.allclose(h, np.eye(3), atol=1e-6):
        return ref.astype(np.float32), np.ones(cur.shape[:2], bool), how
    warped = cv2.warpPerspective(ref.astype(np.float32), h, size, flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REPLICATE)
    valid = cv2.warpPerspective(np.ones(ref.shape[:2], np.uint8), h, size, flags=cv2.INTER_NEAREST) > 0
    return warped, valid, how


def _otsu(values: np.ndarray) -> float:
    v = np.clip(values, 0, 255).astype(np.uint8).reshape(-1, 1)
    if v.size == 0:
        return 255.0
    thr, _ = cv2.threshold(v, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return float(thr)


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    m = mask.astype(np.uint8)
    h, w = m.shape
    flood = np.pad(m, 1).copy()
    cv2.floodFill(flood, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 1)
    return (m | (1 - flood[1:-1, 1:-1])).astype(bool)


def _keep_cross_components(mask: np.ndarray, rect_small: Rect | None, min_frac: float = 0.05) -> np.ndarray:
    """Keep the largest component and those at least `min_frac` of its area that touch the expected region."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    if rect_small is not None:
        x, y, w, h = rect_small
        inside = np.bincount(labels[y:y + h, x:x + w].ravel(), minlength=n)[1:]
        areas = np.where(inside > 0, areas, 0)
        if areas.max() == 0:
            return np.zeros_like(mask, bool)
    keep = np.flatnonzero(areas >= max(min_frac * areas.max(), 1)) + 1
    return np.isin(labels, keep)


def difference_alpha(image: np.ndarray, reference: np.ndarray, context: SegmentContext | None = None):
    """Per-pixel mist opacity estimate at `context.work_scale`, the first mask, and the registration used.

    Returns (alpha HsxWs float32, mask0 HsxWs bool, valid HsxWs bool, how). alpha solves
    I = (1 - a) R + a M for a (least squares over RGB) with R the registered reference and M the mist colour,
    itself estimated from the pixels that the Otsu threshold of |I - R| selects.
    """
    context = context or SegmentContext()
    s = context.work_scale
    cur, s = _resized(context, image, s)
    ref_w, valid, how = register_reference(image, reference, context, s)
    cur = cv2.GaussianBlur(cur.astype(np.float32), (0, 0), 1.0)
    ref_w = cv2.GaussianBlur(ref_w, (0, 0), 1.0)
    # Tolerant difference: distance of the current pixel from the local range of the reference (3x3), per channel.
    k = np.ones((3, 3), np.uint8)
    ref_hi, ref_lo = cv2.dilate(ref_w, k), cv2.erode(ref_w, k)
    diff = np.maximum(np.maximum(cur - ref_hi, ref_lo - cur), 0.0).max(axis=2)
    diff[~valid] = 0.0
    roi = np.ones(diff.shape, bool)
    if context.rect is not None:
        x, y, w, h = (int(round(v * s)) for v in context.rect)
        roi[:] = False
        roi[max(y, 0):y + h, max(x, 0):x + w] = True
    thr = max(_otsu(diff[roi & valid]), 6.0)
    mask0 = (diff > thr) & roi & valid
    if np.count_nonzero(mask0) < 20:
        return np.zeros(diff.shape, np.float32), mask0, valid, how
    core = cv2.erode(mask0.astype(np.uint8), k, iterations=2).astype(bool)
    if np.count_nonzero(core) < 20:
        core = mask0
    mist = np.median(cur[core], axis=0)
    dm = mist[None, None, :] - ref_w
    num = ((cur - ref_w) * dm).sum(axis=2)
    den = (dm * dm).sum(axis=2) + 15.0**2
    alpha = np.clip(num / den, 0.0, 1.5).astype(np.float32)
    alpha[~valid] = 0.0
    return alpha, mask0, valid, how


def segment_difference(image: np.ndarray, reference: np.ndarray, context: SegmentContext | None = None,
                       return_small: bool = False) -> np.ndarray:
    """The better method: registered pre/post difference -> opacity -> threshold -> morphology. Bool mask HxW.

    The threshold is half of the mist's median opacity in the Otsu core, i.e. the mask is the region where the mist
    is at least half as dense as in its core, independent of how bright the background behind it is.
    """
    image = _check_image(image)
    reference = _check_image(reference, "reference")
    if reference.shape != image.shape:
        raise ValueError(f"reference shape {reference.shape} differs from image shape {image.shape}")
    context = context or SegmentContext()
    key = ("diff_mask_small", context.work_scale, context.rect, context.register)
    out = context.remember(key, image, reference, lambda: _difference_mask_small(image, reference, context))
    if return_small:
        return out.copy()
    return _upsample_mask(out.astype(np.float32), image.shape[:2])


def _difference_mask_small(image: np.ndarray, reference: np.ndarray, context: SegmentContext) -> np.ndarray:
    """`segment_difference`'s mask at the work scale."""
    alpha, mask0, valid, _ = difference_alpha(image, reference, context)
    s = alpha.shape[1] / image.shape[1]
    if np.count_nonzero(mask0) < 20:
        out = np.zeros(alpha.shape, bool)
    else:
        a_core = float(np.median(alpha[mask0]))
        alpha = cv2.GaussianBlur(alpha, (0, 0), 1.0)
        m = alpha > 0.5 * a_core
        if context.rect is not None:
            x, y, w, h = (int(round(v * s)) for v in context.rect)
            roi = np.zeros_like(m)
            pad = 2
            roi[max(y - pad, 0):y + h + pad, max(x - pad, 0):x + w + pad] = True
            m &= roi
        m = m.astype(np.uint8)
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
        rect_s = None if context.rect is None else tuple(int(round(v * s)) for v in context.rect)
        out = _fill_holes(_keep_cross_components(m, rect_s))
    return out


@dataclass
class MistTexture:
    """The mist's own grain in one frame, for registering views of the plate to each other.

    `values`: float32 crop at `scale` of the full-resolution frame: a band-pass (difference of Gaussians) of the
    frame minus its registered mist-free reference, inside the (eroded) mist mask, 0 elsewhere. `origin_px`: (x, y)
    of the crop's top-left pixel in the scaled image. The mist's grain is fixed on the plate, so two views of it are
    related by the plate-plane homography while the mask's edges recede as the mist dries.
    """

    values: np.ndarray
    origin_px: tuple[int, int]
    scale: float

    @property
    def support_px(self) -> int:
        return int(np.count_nonzero(self.values))


def band_pass(grey: np.ndarray, sigma_px: float) -> np.ndarray:
    """Difference of Gaussians: Gaussian(sigma/2) - Gaussian(2 sigma), float32."""
    return cv2.GaussianBlur(grey, (0, 0), 0.5 * sigma_px) - cv2.GaussianBlur(grey, (0, 0), 2.0 * sigma_px)


def without_reference_texture(band: np.ndarray, reference_band: np.ndarray, window_px: float) -> np.ndarray:
    """`band` minus its local least-squares share of `reference_band` (Gaussian windows of `window_px`).

    The film veils what the dry plate shows (a mirror's reflection, the photo behind glass) by its local opacity,
    so the wet-minus-dry difference carries that texture times -opacity; it moves with the reflection's or the
    background's parallax, not the plate's. The opacity changes slowly beside the grain, so a local regression
    on the dry view's own band-passed texture finds and removes it."""
    num = cv2.GaussianBlur(band * reference_band, (0, 0), window_px)
    den = cv2.GaussianBlur(reference_band * reference_band, (0, 0), window_px)
    return band - (num / np.maximum(den, 1e-3)) * reference_band


def mist_texture(image: np.ndarray, reference: np.ndarray, mask: np.ndarray, context: SegmentContext | None = None,
                 scale: float = 0.5, sigma_px: float = 2.0, erode_px: int = 2,
                 margin_px: int = 8, reference_window_px: float = 8.0) -> MistTexture | None:
    """The band-passed mist grain inside `mask` (bool HxW, full resolution) at `scale`; None if the mask is empty.

    sigma_px, erode_px, margin_px, reference_window_px are at `scale`. Band: Gaussian(sigma/2) - Gaussian(2 sigma)
    of the grey difference, less the dry view's texture that the film veils (`without_reference_texture`, in
    windows of `reference_window_px`, twice the band's outer sigma; 0: kept).
    """
    image = _check_image(image)
    reference = _check_image(reference, "reference")
    mask = np.asarray(mask, bool)
    if not mask.any():
        return None
    context = context or SegmentContext()
    ys, xs = np.nonzero(mask[::4, ::4])
    if len(xs) == 0:
        ys, xs = np.nonzero(mask)
        step = 1
    else:
        step = 4
    h_full, w_full = mask.shape
    ref_w, valid, _ = register_reference(image, reference, context, scale)
    hs, ws = ref_w.shape[:2]
    s = ws / w_full
    pad = margin_px + int(np.ceil(3 * sigma_px))
    x0 = max(int(xs.min() * step * s) - pad, 0)
    y0 = max(int(ys.min() * step * s) - pad, 0)
    x1 = min(int((xs.max() + 1) * step * s) + pad + 1, ws)
    y1 = min(int((ys.max() + 1) * step * s) + pad + 1, hs)
    cur, _ = _resized(context, image, scale)
    ref_crop = ref_w[y0:y1, x0:x1]
    d = (cur[y0:y1, x0:x1].astype(np.float32) - ref_crop).mean(axis=2)
    band = band_pass(d, sigma_px)
    if reference_window_px > 0.0:
        band = without_reference_texture(band, band_pass(ref_crop.mean(axis=2).astype(np.float32), sigma_px),
                                         reference_window_px)
    m = cv2.resize(mask.astype(np.uint8), (ws, hs), interpolation=cv2.INTER_AREA)[y0:y1, x0:x1]
    m = (m > 0) & valid[y0:y1, x0:x1]
    if erode_px > 0:
        m = cv2.erode(m.astype(np.uint8), np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)).astype(bool)
    values = np.where(m, band, 0.0).astype(np.float32)
    values[m & (values == 0.0)] = 1e-6  # 0 marks "no texture"; keep in-mask pixels distinguishable
    return MistTexture(values, (x0, y0), s)


def segment_diff_grabcut(image: np.ndarray, reference: np.ndarray, context: SegmentContext | None = None) -> np.ndarray:
    """GrabCut at `context.grabcut_scale` seeded by the "diff" mask: eroded = sure mist, far outside = sure not."""
    image = _check_image(image)
    context = context or SegmentContext()
    seed_small = segment_difference(image, reference, context, return_small=True)
    small, s = _resized(context, image, context.grabcut_scale)
    seed = cv2.resize(seed_small.astype(np.uint8), (small.shape[1], small.shape[0]), interpolation=cv2.INTER_NEAREST)
    if np.count_nonzero(seed) < 20:
        return np.zeros(image.shape[:2], bool)
    r = max(2, int(round(0.012 * small.shape[1])))
    ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    sure_fg = cv2.erode(seed, ker).astype(bool)
    maybe = cv2.dilate(seed, ker).astype(bool)
    gc = np.full(seed.shape, cv2.GC_BGD, np.uint8)
    gc[maybe] = cv2.GC_PR_BGD
    gc[seed.astype(bool)] = cv2.GC_PR_FGD
    gc[sure_fg] = cv2.GC_FGD
    ys, xs = np.nonzero(maybe)
    pad = 3 * r
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, seed.shape[0])
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, seed.shape[1])
    crop = np.ascontiguousarray(cv2.cvtColor(small[y0:y1, x0:x1], cv2.COLOR_RGB2BGR))
    gmask = np.ascontiguousarray(gc[y0:y1, x0:x1])
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        grabcut(crop, gmask, None, bgd, fgd, int(context.grabcut_iterations), cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return _upsample_mask(seed.astype(np.float32), image.shape[:2])
    out = np.zeros(seed.shape, np.float32)
    out[y0:y1, x0:x1] = ((gmask == cv2.GC_FGD) | (gmask == cv2.GC_PR_FGD))
    out = _fill_holes(_keep_cross_components(out > 0.5, None)).astype(np.float32)
    return _upsample_mask(out, image.shape[:2])


# ------------------------------------------------------------------------------------------------ dispatcher


def segment(method: str, frame_image: np.ndarray, context: SegmentContext | None = None) -> np.ndarray:
    """Misted-area mask (bool HxW) of `frame_image` with one of METHODS; see the module docstring."""
    context = context or SegmentContext()
    image = _check_image(frame_image)
    if method not in METHODS:
        raise ValueError(f"unknown segmentation method {method!r}; choose one of {METHODS}")
    if method == "grabcut":
        rect = context.rect
        if rect is None:
            h, w = image.shape[:2]
            rect = (w // 8, h // 8, 3 * w // 4, 3 * h // 4)
        return segment_grabcut(image, rect, context.grabcut_iterations, context.grabcut_scale)
    if context.reference is None:
        raise ValueError(f"method {method!r} needs context.reference (the frame taken before spraying)")
    if np.asarray(context.reference).shape != image.shape:
        raise ValueError(f"reference shape {np.asarray(context.reference).shape} differs from image {image.shape}")
    if method == "diff":
        return segment_difference(image, context.reference, context)
    return segment_diff_grabcut(image, context.reference, context)
