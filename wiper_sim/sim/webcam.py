"""A UVC webcam's image pipeline applied to a rendered frame: what the paper's USB webcam (1280x720, 30 fps, MJPEG)
does to light before perception sees it.

Stages, in the physical order (docs/reality.md gives each value's source):

0. rolling shutter (geometry): row r is read `(r - (H-1)/2) * readout_s / H` after the middle row, so under an
   image-space velocity the frame is sheared (horizontal motion) and stretched (vertical motion);
1. vignetting: relative illumination falls with the field angle as cos^4 of an effective angle, to
   `vignette_corner` at the image corner;
2. exposure: auto-exposure, a first-order loop in log gain toward a target centre-weighted mean luminance, with
   its time constant and its limits (shortest/longest exposure, analog gain);
3. sensor: shot noise (variance = signal in e-), read noise (e-), the ADC's quantisation, full-well and ADC clipping;
4. auto white balance: gray-world, a slower first-order loop on the R/B gains (digital, after the ADC);
5. tone: sRGB encoding;
6. MJPEG: an IJG JPEG round trip (OpenCV/libjpeg) at a fixed quality with 4:2:2 (or 4:2:0) chroma.

What the render is taken to be: MuJoCo's frame is display-referred; it is read as sRGB-encoded relative radiance
(decoded with the sRGB curve), worked on in linear light, and encoded again with the same curve. So with every
stage off the pipeline is the identity, and the webcam's tone curve is sRGB (its contrast and saturation tweaks,
sharpening and denoising are not modelled).

Cost (the hot path is one compiled pass over the 720p frame, sim/webcam_kernels.py): vignetting is one 8-bit
multiply by a fixed map of v^(1/2.2) in the encoded domain (sRGB is close to a 2.2 power law: 0.5 DN off on average,
2.4 DN at worst, at a 0.6 corner); gains, clipping and tone are one per-channel 256-entry table; the noise's
standard deviation in output DN is a second table of the same index (first-order propagation of the electron
variance through the tone curve), multiplied into a bank of unit normal deviates that is regenerated a sixteenth at
a time each frame and read at a random offset (pixels of two frames take independent deviates unless the offsets
coincide, 1 in 4096).

The AE/AWB loops are stepped once per processed frame, before it is exposed, on statistics of that frame's scene
(every 16th pixel of the render in each direction): the scene is taken to have been what it is now over the whole
interval since the previous frame, so after a long gap (the spray, with no frames taken) the loops have converged
as on a camera that kept streaming. The first frame starts from the settled state (a webcam streams before a trial
starts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import cv2
import numpy as np

from wiper_sim.sim.webcam_kernels import (NO_PLANE_F32, NO_PLANE_U8, opencv_fuses_multiply_add, photometric,
                                         product_table)

LUMA_709 = np.array([0.2126, 0.7152, 0.0722])  # relative luminance of linear sRGB primaries (ITU-R BT.709)
STATS_STRIDE = 16  # AE/AWB statistics on every 16th pixel in each direction (an 80x45 grid at 720p)
NOISE_PAD = 64  # the noise bank is this much larger than the frame in each direction (64^2 offsets)
NOISE_STRIPES = 16  # one stripe of the bank is redrawn per frame
# cv2.randn takes a mean and std per channel: scalars would fill the first channel only and leave the others 0.
UNIT_MEAN, UNIT_STD = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
VIGNETTE_GAMMA = 2.2  # vignetting is applied in the encoded domain as v ** (1 / 2.2)
VIGNETTE_SCALE = 1.0 / 255.0  # the 8-bit multiply by the map (255 = no fall-off)
JPEG_SAMPLING = {"444": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444, "422": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
                 "420": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420}


def srgb_to_linear(encoded: np.ndarray) -> np.ndarray:
    """sRGB EOTF (IEC 61966-2-1): encoded values in [0, 1] to relative linear light."""
    c = np.asarray(encoded, dtype=float)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """sRGB OETF: relative linear light in [0, 1] to encoded values in [0, 1]."""
    x = np.clip(np.asarray(linear, dtype=float), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1.0 / 2.4) - 0.055)


def linear_to_srgb_slope(linear: np.ndarray) -> np.ndarray:
    """d(encoded)/d(linear) of the sRGB OETF."""
    x = np.clip(np.asarray(linear, dtype=float), 1e-12, 1.0)
    return np.where(x <= 0.0031308, 12.92, 1.055 / 2.4 * x ** (1.0 / 2.4 - 1.0))


SRGB_DN_TO_LINEAR = srgb_to_linear(np.arange(256) / 255.0)


@dataclass(frozen=True)
class WebcamParams:
    """Every error source of the webcam's pipeline, with its unit. `ideal()` turns all off (the identity);
    `realistic()` has the values of docs/reality.md. Field metadata: unit, range, doc."""

    # 0. rolling shutter
    readout_s: float = field(default=0.0, metadata=dict(
        unit="s", lo=0.0, hi=1.0,
        doc="time from the first row's readout to the last's (0 = global shutter; at most a frame period)"))
    # 1. vignetting
    vignette_corner: float = field(default=1.0, metadata=dict(
        unit="fraction", lo=0.05, hi=1.0,
        doc="relative illumination at the image corner after the ISP's lens-shading correction (1 = none)"))
    # 2. exposure
    ae_enabled: bool = field(default=False, metadata=dict(doc="auto exposure on (UVC default: aperture priority)"))
    ae_target: float = field(default=0.18, metadata=dict(
        unit="linear luminance", lo=0.01, hi=0.9, doc="the centre-weighted mean luminance AE drives to"))
    ae_time_constant_s: float = field(default=0.2, metadata=dict(
        unit="s", lo=0.0, hi=10.0, doc="first-order time constant of the AE loop (log gain); 0 = instant"))
    ae_centre_sigma: float = field(default=0.5, metadata=dict(
        unit="half-diagonal", lo=0.05, hi=10.0,
        doc="metering weight exp(-r^2/2s^2), r from the centre in half-diagonals (0.5: corners weigh 14 %)"))
    nominal_exposure_s: float = field(default=0.012, metadata=dict(
        unit="s", lo=1e-5, hi=0.1, doc="the exposure the render stands for (gain 1); camera.exposure_ms"))
    min_exposure_s: float = field(default=1e-4, metadata=dict(unit="s", lo=1e-6, hi=0.1,
                                                              doc="the sensor's shortest exposure"))
    max_exposure_s: float = field(default=1.0 / 30.0, metadata=dict(
        unit="s", lo=1e-4, hi=1.0, doc="the longest exposure: one frame period at 30 fps"))
    max_analog_gain: float = field(default=8.0, metadata=dict(
        unit="x", lo=1.0, hi=64.0, doc="analog gain AE may add once the exposure is at its longest"))
    fixed_gain: float = field(default=1.0, metadata=dict(
        unit="x", lo=1e-3, hi=1e3, doc="relative exposure (x analog gain) when AE is off"))
    # 3. sensor
    noise_enabled: bool = field(default=False, metadata=dict(doc="shot, read and quantisation noise on"))
    full_well_e: float = field(default=6000.0, metadata=dict(
        unit="e-", lo=100.0, hi=1e6, doc="electrons at the ADC's full scale at unity analog gain"))
    read_noise_e: float = field(default=3.0, metadata=dict(unit="e- rms", lo=0.0, hi=100.0,
                                                           doc="temporal read noise at unity gain"))
    adc_bits: int = field(default=10, metadata=dict(unit="bit", lo=8, hi=16, doc="ADC resolution"))
    # 4. white balance
    awb_enabled: bool = field(default=False, metadata=dict(doc="auto white balance on (UVC default)"))
    awb_time_constant_s: float = field(default=1.0, metadata=dict(
        unit="s", lo=0.0, hi=30.0, doc="first-order time constant of the AWB loop (log R/B gains)"))
    awb_gain_min: float = field(default=0.5, metadata=dict(unit="x", lo=0.05, hi=1.0, doc="lowest R or B gain"))
    awb_gain_max: float = field(default=2.0, metadata=dict(unit="x", lo=1.0, hi=20.0, doc="highest R or B gain"))
    awb_clip_level: float = field(default=0.95, metadata=dict(
        unit="linear", lo=0.1, hi=1.0, doc="pixels with a channel at or above this are left out of gray-world"))
    # 6. compression
    jpeg_quality: int | None = field(default=None, metadata=dict(
        unit="IJG quality", lo=1, hi=100, doc="MJPEG quality of the round trip (None = uncompressed YUYV)"))
    jpeg_chroma: str = field(default="422", metadata=dict(
        choices=tuple(JPEG_SAMPLING), doc="chroma subsampling of the MJPEG stream"))

    def __post_init__(self):
        for f in fields(self):
            value, meta = getattr(self, f.name), f.metadata
            if value is None or isinstance(value, (bool, str)):
                continue
            if not (meta.get("lo", -math.inf) <= value <= meta.get("hi", math.inf)):
                raise ValueError(f"webcam.{f.name}={value} outside [{meta.get('lo')}, {meta.get('hi')}] "
                                 f"{meta.get('unit', '')}")
        if self.jpeg_chroma not in JPEG_SAMPLING:
            raise ValueError(f"webcam.jpeg_chroma={self.jpeg_chroma!r}: one of {tuple(JPEG_SAMPLING)}")
        if self.min_exposure_s > self.max_exposure_s:
            raise ValueError("webcam.min_exposure_s > max_exposure_s")

    @classmethod
    def ideal(cls) -> "WebcamParams":
        """Every stage off: `process` returns its input."""
        return cls()

    @classmethod
    def realistic(cls, **overrides) -> "WebcamParams":
        """Typical values of a 720p30 UVC webcam (docs/reality.md), fixed before any comparison."""
        values = dict(readout_s=0.025, vignette_corner=0.6, ae_enabled=True, ae_target=0.18, ae_time_constant_s=0.2,
                      ae_centre_sigma=0.5, nominal_exposure_s=0.012, min_exposure_s=1e-4, max_exposure_s=1.0 / 30.0,
                      max_analog_gain=8.0, noise_enabled=True, full_well_e=6000.0, read_noise_e=3.0, adc_bits=10,
                      awb_enabled=True, awb_time_constant_s=1.0, awb_gain_min=0.5, awb_gain_max=2.0,
                      awb_clip_level=0.95, jpeg_quality=85, jpeg_chroma="422")
        values.update(overrides)
        return cls(**values)

    @property
    def gain_limits(self) -> tuple[float, float]:
        """(lowest, highest) relative exposure x analog gain AE can reach."""
        lo = self.min_exposure_s / self.nominal_exposure_s
        hi = self.max_exposure_s / self.nominal_exposure_s * self.max_analog_gain
        return lo, hi

    @property
    def photometric_identity(self) -> bool:
        return (self.vignette_corner == 1.0 and not self.ae_enabled and self.fixed_gain == 1.0
                and not self.awb_enabled and not self.noise_enabled)


# ---------------------------------------------------------------------------------------------- geometry
def rolling_shutter_row_times(height: int, readout_s: float) -> np.ndarray:
    """Time of each row's exposure relative to the middle row's, in s (row 0 first, negative)."""
    line_s = readout_s / height
    return (np.arange(height) - (height - 1) / 2.0) * line_s


def rolling_shutter_matrix(height: int, velocity_px_s, readout_s: float) -> np.ndarray:
    """The 2x3 inverse map (output pixel -> source pixel) of a rolling shutter under a uniform image velocity.

    Output row y is read t(y) = (y - yc) * readout/H after the middle row, when the content has moved by
    v * t(y): out(x, y) = ref(x - vx t(y), y - vy t(y)), an affine map (a shear and a vertical stretch)."""
    vx, vy = (float(v) for v in velocity_px_s)
    line_s = readout_s / height
    yc = (height - 1) / 2.0
    return np.array([[1.0, -vx * line_s, vx * line_s * yc],
                     [0.0, 1.0 - vy * line_s, vy * line_s * yc]])


def apply_rolling_shutter(image: np.ndarray, velocity_px_s, readout_s: float) -> np.ndarray:
    """Resample `image` (the scene at the middle row's time) as a rolling shutter reads it while the image content
    moves at `velocity_px_s` (du/dt, dv/dt). The camera has that velocity already: its motion-blur displacement
    over the exposure (optics.image_motion_px) divided by the exposure time."""
    vx, vy = (float(v) for v in velocity_px_s)
    height, width = image.shape[:2]
    if readout_s <= 0.0 or max(abs(vx), abs(vy)) * readout_s < 0.05:  # under 1/20 px over the whole frame
        return image
    matrix = rolling_shutter_matrix(height, (vx, vy), readout_s)
    return cv2.warpAffine(image, matrix, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


# ---------------------------------------------------------------------------------------------- photometry
def vignette_map(height: int, width: int, corner: float) -> np.ndarray:
    """Relative illumination at each pixel centre: cos^4 of an effective field angle, 1 at the centre and
    `corner` at the image corner, 1 / (1 + k^2 r^2)^2 with r in half-diagonals and k^2 = corner^-1/2 - 1."""
    k2 = corner ** -0.5 - 1.0
    y = (np.arange(height) + 0.5 - height / 2.0)[:, None]
    x = (np.arange(width) + 0.5 - width / 2.0)[None, :]
    r2 = (x * x + y * y) / ((width / 2.0) ** 2 + (height / 2.0) ** 2)
    return 1.0 / (1.0 + k2 * r2) ** 2


def jpeg_round_trip(image_rgb: np.ndarray, quality: int, chroma: str = "422") -> np.ndarray:
    """Encode as a webcam's MJPEG frame (baseline JPEG, IJG quality tables) and decode as the host does."""
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality), cv2.IMWRITE_JPEG_SAMPLING_FACTOR, JPEG_SAMPLING[chroma]]
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(data, cv2.IMREAD_COLOR_RGB)


class WebcamPipeline:
    """The webcam's pipeline with its state (the AE and AWB loops, the noise bank) from frame to frame.

    `process(image, dt_s)` takes an HxWx3 uint8 RGB render and returns what the webcam would deliver. `rng` decides
    every noise pixel (the trial's seed)."""

    def __init__(self, params: WebcamParams | None = None, rng: np.random.Generator | None = None):
        self.params = params or WebcamParams.ideal()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.gain: float = self.params.fixed_gain  # relative exposure x analog gain
        self.wb_gains = np.ones(3)  # R, G, B digital gains (G stays 1)
        self.metered: float | None = None  # the last centre-weighted mean luminance, at the gain then applied
        self._settled = False
        self._last_stamp: float | None = None
        self._shape: tuple[int, int] | None = None
        self._vignette_u8: np.ndarray | None = None
        self._stats_weights: np.ndarray | None = None
        self._stats_vignette: np.ndarray | None = None
        self._bank: np.ndarray | None = None
        self._stripe = 0

    # ------------------------------------------------------------------ state
    @property
    def exposure_s(self) -> float:
        """The exposure AE has chosen (the longest first; analog gain only beyond it)."""
        p = self.params
        return min(self.gain * p.nominal_exposure_s, p.max_exposure_s)

    @property
    def analog_gain(self) -> float:
        p = self.params
        return max(1.0, self.gain * p.nominal_exposure_s / p.max_exposure_s)

    def state(self) -> dict:
        return {"gain": self.gain, "exposure_s": self.exposure_s, "analog_gain": self.analog_gain,
                "wb_r": float(self.wb_gains[0]), "wb_b": float(self.wb_gains[2]), "metered": self.metered}

    def reset(self) -> None:
        """Forget the loops' state: the next frame starts settled on its own scene."""
        self.gain, self.wb_gains, self.metered = self.params.fixed_gain, np.ones(3), None
        self._settled, self._last_stamp = False, None

    # ------------------------------------------------------------------ per-shape caches
    def _prepare(self, height: int, width: int) -> None:
        if self._shape == (height, width):
            return
        p = self.params
        self._shape = (height, width)
        v = vignette_map(height, width, p.vignette_corner)
        self._vignette_u8 = np.repeat(np.round(255.0 * v ** (1.0 / VIGNETTE_GAMMA)).astype(np.uint8)[..., None],
                                      3, axis=2)
        s0 = STATS_STRIDE // 2
        ys, xs = np.arange(s0, height, STATS_STRIDE), np.arange(s0, width, STATS_STRIDE)
        self._stats_vignette = v[np.ix_(ys, xs)][..., None]
        r2 = (((xs + 0.5 - width / 2.0)[None, :]) ** 2 + ((ys + 0.5 - height / 2.0)[:, None]) ** 2) \
            / ((width / 2.0) ** 2 + (height / 2.0) ** 2)
        w = np.exp(-r2 / (2.0 * p.ae_centre_sigma ** 2))
        self._stats_weights = w / w.sum()
        self._bank = None

    def _noise(self, height: int, width: int) -> np.ndarray:
        """Unit normal deviates for this frame: a random window of the bank, whose next stripe is redrawn."""
        if self._bank is None:
            self._bank = np.empty((height + NOISE_PAD, width + NOISE_PAD, 3), np.float32)
            cv2.setRNGSeed(int(self.rng.integers(2**31 - 1)))
            cv2.randn(self._bank, UNIT_MEAN, UNIT_STD)
        else:
            rows = -(-self._bank.shape[0] // NOISE_STRIPES)
            stripe = self._bank[self._stripe * rows:(self._stripe + 1) * rows]
            cv2.setRNGSeed(int(self.rng.integers(2**31 - 1)))
            cv2.randn(stripe, UNIT_MEAN, UNIT_STD)
            self._stripe = (self._stripe + 1) % NOISE_STRIPES
        oy, ox = (int(o) for o in self.rng.integers(NOISE_PAD, size=2))
        return self._bank[oy:oy + height, ox:ox + width]

    # ------------------------------------------------------------------ AE / AWB
    def _meter(self, linear: np.ndarray, gain: float, wb: np.ndarray) -> float:
        exposed = np.minimum(linear * (gain * wb), 1.0)
        return float(np.sum((exposed @ LUMA_709) * self._stats_weights))

    def _gray_world(self, linear: np.ndarray) -> np.ndarray | None:
        p = self.params
        exposed = linear * (self.gain * self.wb_gains)
        usable = np.all(exposed < p.awb_clip_level, axis=2)
        if usable.sum() < 16:
            return None
        means = linear[usable].mean(axis=0)
        if np.any(means <= 1e-6):
            return None
        gains = np.clip(means[1] / means, p.awb_gain_min, p.awb_gain_max)
        gains[1] = 1.0
        return gains

    def _step_loops(self, image: np.ndarray, dt_s: float | None) -> None:
        p = self.params
        if not (p.ae_enabled or p.awb_enabled):
            return
        s0 = STATS_STRIDE // 2
        linear = SRGB_DN_TO_LINEAR[image[s0::STATS_STRIDE, s0::STATS_STRIDE]] * self._stats_vignette
        settle = not self._settled or dt_s is None
        iterations = 20 if settle else 1
        a_ae = 1.0 if settle or p.ae_time_constant_s == 0 else 1.0 - math.exp(-dt_s / p.ae_time_constant_s)
        a_wb = 1.0 if settle or p.awb_time_constant_s == 0 else 1.0 - math.exp(-dt_s / p.awb_time_constant_s)
        lo, hi = p.gain_limits
        for _ in range(iterations):
            if p.awb_enabled:
                target = self._gray_world(linear)
                if target is not None:
                    self.wb_gains = np.exp(np.log(self.wb_gains) + a_wb * (np.log(target) - np.log(self.wb_gains)))
            if p.ae_enabled:
                metered = self._meter(linear, self.gain, self.wb_gains)
                if metered > 0.0:
                    step = a_ae * (math.log(p.ae_target) - math.log(metered))
                    self.gain = float(np.clip(self.gain * math.exp(step), lo, hi))
        self._settled = True
        if p.ae_enabled:
            self.metered = self._meter(linear, self.gain, self.wb_gains)

    # ------------------------------------------------------------------ sensor and tone
    def _tables(self) -> tuple[np.ndarray, np.ndarray]:
        """Per channel, for each (vignetted) input DN: the noiseless output DN and the noise's std in output DN."""
        p = self.params
        analog = self.analog_gain
        linear = SRGB_DN_TO_LINEAR[:, None]  # (256, 1)
        photons = np.minimum(linear * (self.gain / analog) * p.full_well_e, p.full_well_e)  # e-, full-well clip
        sensor = np.minimum(photons * analog / p.full_well_e, 1.0)  # ADC full-scale clip
        out = np.minimum(sensor * self.wb_gains[None, :], 1.0)  # (256, 3)
        values = (255.0 * linear_to_srgb(out)).astype(np.float32)
        lsb_e = p.full_well_e / (2 ** p.adc_bits - 1) / analog
        var_e = photons + p.read_noise_e ** 2 + lsb_e ** 2 / 12.0
        sigma_lin = analog * self.wb_gains[None, :] * np.sqrt(var_e) / p.full_well_e
        sigma = 255.0 * linear_to_srgb_slope(out) * sigma_lin
        sigma[(sensor >= 1.0).repeat(3, axis=1) | (out >= 1.0)] = 0.0
        return values.reshape(256, 1, 3), sigma.astype(np.float32).reshape(256, 1, 3)

    def _photometric(self, image: np.ndarray) -> np.ndarray:
        """Vignetting (an 8-bit multiply by the map), the gains' and tone's table, the noise (its table times the
        bank's deviates), rounded to 8 bits: one compiled pass (sim/webcam_kernels.py) with OpenCV's arithmetic."""
        p = self.params
        height, width = image.shape[:2]
        values, sigma = self._tables()
        vignette = self._vignette_u8 if p.vignette_corner != 1.0 else NO_PLANE_U8
        noise = self._noise(height, width) if p.noise_enabled else NO_PLANE_F32
        return photometric(image, vignette, product_table(VIGNETTE_SCALE), values.reshape(256, 3),
                           sigma.reshape(256, 3), noise, opencv_fuses_multiply_add(), np.empty_like(image))

    # ------------------------------------------------------------------ the frame
    def process(self, image: np.ndarray, dt_s: float | None = None, *, stamp_s: float | None = None,
                image_velocity_px_s=None) -> np.ndarray:
        """The webcam's frame of a rendered HxWx3 uint8 RGB `image`.

        dt_s: time since the previous frame (the AE/AWB loops' step); or give `stamp_s`, the frame's time, and the
            step is taken from the previous stamp. Neither, a negative step, or the first frame: the loops settle
            on this scene.
        image_velocity_px_s: (du/dt, dv/dt) of the image content, for the rolling shutter; None = still.
        """
        p = self.params
        if stamp_s is not None:
            dt_s = None if self._last_stamp is None else stamp_s - self._last_stamp
            self._last_stamp = stamp_s
        if dt_s is not None and dt_s < 0.0:  # time went back (a replay restarting): settle on this scene
            dt_s = None
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"webcam: expected an HxWx3 uint8 image, got {image.shape} {image.dtype}")
        out = image
        if image_velocity_px_s is not None and p.readout_s > 0.0:
            out = apply_rolling_shutter(out, image_velocity_px_s, p.readout_s)
        if not p.photometric_identity:
            out = np.ascontiguousarray(out)
            self._prepare(*out.shape[:2])
            self._step_loops(out, dt_s)
            out = self._photometric(out)
        if p.jpeg_quality is not None:
            out = jpeg_round_trip(out, p.jpeg_quality, p.jpeg_chroma)
        return out
