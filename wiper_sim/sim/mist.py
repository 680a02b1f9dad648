"""The mist on the plate: deposition from the humidifier's plume, drying in the room air, visibility.

Pure numpy (no MuJoCo): the simulated backend calls `MistField.deposit` with the nozzle pose every physics tick
while the humidifier is on and `MistField.evaporate` every tick. What the field looks like lives beside it: the
decal texture the renderer uploads in mist_decal.py (`MistDecal`), the true mask perception is scored against in
mist_truth.py (`TrueMask`); `MistField.rgba_texture` and `MistField.true_mask` call them.

Frames and grid (docs/CONTRACTS.md): poses are 4x4 `plate_T_<frame>` in metres; the plate frame has its origin at
the front-face centre, z = outward normal (toward the robot), x right, y up as seen from the robot. The film is an
(n, n) float32 grid of thickness in µm over the whole front face: cell (i, j) has its centre at
x = -S/2 + (j + 0.5)·cell, y = +S/2 - (i + 0.5)·cell (row 0 = top edge, col 0 = left edge). Inside this module
lengths on the plate are in mm.

The model (constants in `HumidifierConfig` and `MistConfig`, calibrated once by `benchmarks/mist.py --calibrate`):

- Plume. The outlet is a ring of radius r0 (the donut tip). At axial distance s along the spray axis the plume's
  cross-section is that ring blurred by a Gaussian of width σ(s) = σ0 + s·tan(α)/2 (α: spread half-angle of the
  plume's 2σ edge; cut smoothly to zero at 3.5σ), so it is a donut near the nozzle and a bell farther away, and its flux density is
  Q · g(ρ; r0, σ(s)) with g normalised to 1 over the cross-section (ρ: distance from the axis).
- Deposition. A cell at distance d from the nozzle receives the plume's flux through its own surface,
  Q · f(d) · g(ρ, σ(s)) · (z_n / s), where f(d) = (1 - d/range)^k is the share of the droplets that still land at
  that distance (0 at and beyond the range), and z_n / s = (u·n)/(u·a) turns the flux through the plume's
  cross-section into the flux through the plate (u: droplet direction from the nozzle, n: plate normal,
  a: spray axis); on an oblique plate that elongates and weakens the footprint. Every quantity is evaluated from
  the cell's own position, so on a tilted plate the far side of the footprint is farther, weaker and beyond the
  range it gets nothing. The deposit is modulated by a fixed grain drawn from the trial's seed (mist_grain.py):
  the static speckle on the grid's cells, or the physical eddy grain, a continuous field in plate mm.
- Plume air. The plume is saturated air: near its footprint the film does not dry. A coarse field ψ (0..1) is set
  to saturation·exp(-|x - aim|²/2R²) under the live plume and decays with time constant τ once it moves on; the
  film dries at the room's rate times (1 - ψ).
- Drying. dh/dt = -(h_m(T) Δρ_v / ρ_w) (h / 1 µm)^m with the vapour-density deficit Δρ_v between the film at its
  (wet-bulb-cooled) surface temperature and the room air (see psychrometrics.py). The film is droplets, not a
  sheet: each droplet evaporates at a rate proportional to its radius, so for a given number of droplets the flux
  grows as h^(1/3) (m = 1/3); a thickly sprayed spot (the cross's centre, sprayed by both arms) therefore outlives
  a thinly sprayed one by less than its extra water alone would say.
- Visibility. Opacity = 1 - exp(-(h - h0)/h1) above the onset h0 (a thin film of small droplets scatters nothing);
  a cell is visible mist when its opacity >= `visible_opacity`.
"""

from __future__ import annotations

import math

import numpy as np

from wiper_sim.config import HumidifierConfig, MistConfig, RoomConfig
from wiper_sim.geometry import CameraIntrinsics, cross3
from wiper_sim.sim import psychrometrics
from wiper_sim.sim.mist_checks import MistError, check_grid, check_pose, check_section
from wiper_sim.sim.mist_decal import MistDecal
from wiper_sim.sim.mist_grain import MistAppearance, physical_grain, unevenness_field
from wiper_sim.sim.mist_truth import TrueMask

PLUME_CUTOFF_SIGMAS = 3.5  # the plume's profile is cut (smoothly, to 0) at 3.5 σ from its ring (0.2 % of it)
PLUME_FIELD_CELL_MM = 5.0  # cell of the coarse plume-humidity field
ENVELOPE_RAYS = 16  # rays that bound the footprint window on the plate


# --------------------------------------------------------------------------------------------- helpers


def _box_blur(field: np.ndarray, radius: int) -> np.ndarray:
    """Separable box blur of half-width `radius` cells (edges replicated), via cumulative sums."""
    if radius <= 0:
        return field
    out = field
    for axis in (0, 1):
        padded = np.pad(out, [(radius + 1, radius) if a == axis else (0, 0) for a in (0, 1)], mode="edge")
        c = np.cumsum(padded, axis=axis, dtype=np.float64)
        hi = np.take(c, np.arange(2 * radius + 1, c.shape[axis]), axis=axis)
        lo = np.take(c, np.arange(0, c.shape[axis] - 2 * radius - 1), axis=axis)
        out = (hi - lo) / (2 * radius + 1)
    return out


def speckle_field(n: int, cell_mm: float, cfg: MistConfig, rng: np.random.Generator) -> np.ndarray:
    """The static model's multiplicative grain (n, n), mean 1: droplet speckle times a slow unevenness
    (`reality.mist_grain = static`; the physical one is mist_grain.physical_grain).

    The speckle is white Gaussian noise box-blurred over `grain_size_mm`, rescaled to relative std `grain_std`; the unevenness
    is a coarse Gaussian field at `unevenness_scale_mm`, bilinearly upsampled, relative std `unevenness_std`.
    """
    radius = max(0, int(round(0.5 * cfg.grain_size_mm / cell_mm)))
    raw = _box_blur(rng.standard_normal((n, n)), radius)
    raw = (raw - raw.mean()) / max(raw.std(), 1e-12)
    speckle = np.clip(1.0 + cfg.grain_std * raw, 0.05, None)
    uneven = unevenness_field(n, cell_mm, cfg, rng)
    grain = speckle * uneven
    return (grain / grain.mean()).astype(np.float32)


_PROFILE_FLOOR = np.float32(math.exp(-0.5 * PLUME_CUTOFF_SIGMAS**2))
_RAY_COS = np.cos(np.linspace(0.0, 2 * math.pi, ENVELOPE_RAYS, endpoint=False))
_RAY_SIN = np.sin(np.linspace(0.0, 2 * math.pi, ENVELOPE_RAYS, endpoint=False))
_UP, _EAST = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])


# --------------------------------------------------------------------------------------------- the field


class MistField:
    """Film thickness (µm) of mist on the plate's front face, with deposition, drying and visibility.

    Build with `MistField(plate_size_mm, rng, mist=MistConfig(), humidifier=HumidifierConfig(), room=RoomConfig())`
    or `MistField.from_scenario(scenario, rng)`. `rng` (np.random.Generator, from the trial's seed) draws the
    grain once; everything after is deterministic. `appearance` (mist_grain.MistAppearance; default: the static
    grain, isotropic) chooses the grain model and how the decal shades the mist.
    """

    def __init__(self, plate_size_mm: float, rng: np.random.Generator, mist: MistConfig | None = None,
                 humidifier: HumidifierConfig | None = None, room: RoomConfig | None = None,
                 appearance: MistAppearance | None = None):
        self.mist = mist if mist is not None else MistConfig()
        self.humidifier = humidifier if humidifier is not None else HumidifierConfig()
        room = room if room is not None else RoomConfig()
        self.appearance = appearance if appearance is not None else MistAppearance()
        if not isinstance(self.appearance, MistAppearance):
            raise MistError(f"appearance = {appearance!r}: allowed: a mist_grain.MistAppearance")
        check_section(self.mist, "mist")
        check_section(self.humidifier, "humidifier")
        if not isinstance(rng, np.random.Generator):
            raise MistError(f"rng = {rng!r}: allowed: a numpy.random.Generator from the trial's seed")
        self.n = check_grid(plate_size_mm, self.mist.grid_mm)
        self.cell_mm = float(plate_size_mm) / self.n
        self.size_mm = float(plate_size_mm)
        self.set_room(room.temperature_c, room.humidity_pct)
        centres = (np.arange(self.n) + 0.5) * self.cell_mm
        self.x_mm = -self.size_mm / 2 + centres  # x of column j
        self.y_mm = self.size_mm / 2 - centres  # y of row i
        self.film_um = np.zeros((self.n, self.n), np.float32)
        if self.appearance.grain == "static":
            self.grain = speckle_field(self.n, self.cell_mm, self.mist, rng)
        else:
            self.grain = physical_grain(self.x_mm, self.y_mm, self.cell_mm, self.mist, self.humidifier,
                                        self.appearance, rng)
        self._wet = None  # (i0, i1, j0, j1): the window holding every wet cell
        self._init_plume_field()
        self._decal: MistDecal | None = None  # for rgba_texture(), made on its first call
        self._truth: TrueMask | None = None  # for true_mask(), likewise
        self.time_s = 0.0

    @classmethod
    def from_scenario(cls, scenario, rng: np.random.Generator) -> MistField:
        """The field for a scenario's plate, mist, humidifier and room sections, with the appearance its
        reality keys, spray distance and plate give (mist_grain.MistAppearance.from_scenario)."""
        return cls(scenario.plate.size_mm, rng, scenario.mist, scenario.humidifier, scenario.room,
                   MistAppearance.from_scenario(scenario))

    # ----------------------------------------------------------------------------------------- room

    def set_room(self, temperature_c: float, humidity_pct: float) -> None:
        """Room air for `step()`: temperature (°C) and relative humidity (%)."""
        try:
            psychrometrics.check_room(temperature_c, humidity_pct)
        except psychrometrics.PsychrometricsError as exc:
            raise MistError(f"room.{exc}") from None
        self.temperature_c, self.humidity_pct = float(temperature_c), float(humidity_pct)

    def drying_rate_um_s(self, temperature_c: float, humidity_pct: float) -> float:
        """Thinning rate (µm/s) of a 1 µm film in the open room air (no plume) at T (°C) and RH (%); a film of
        thickness h thins at this times (h / 1 µm)^drying_exponent."""
        key = (float(temperature_c), float(humidity_pct))
        cache = self.__dict__.setdefault("_rate_cache", {})
        if key not in cache:
            try:
                cache[key] = psychrometrics.evaporation_rate_um_s(
                    key[0], key[1], self.mist.mass_transfer_m_s, self.mist.wet_bulb_fraction)
            except psychrometrics.PsychrometricsError as exc:
                raise MistError(f"room.{exc}") from None
        return cache[key]

    # ----------------------------------------------------------------------------------------- deposition

    def plume_sigma_mm(self, axial_mm):
        """Gaussian width σ (mm) of the plume's cross-section at axial distance `axial_mm` from the nozzle."""
        h = self.humidifier
        return h.ring_blur_mm + np.asarray(axial_mm) * (0.5 * math.tan(math.radians(h.spread_half_angle_deg)))

    def deposit(self, plate_T_nozzle: np.ndarray, dt_s: float, intensity: float = 1.0,
                occluded: bool = False) -> float:
        """Land the plume's water on the plate for `dt_s` seconds; returns the volume deposited (µL = mm³).

        `plate_T_nozzle`: the nozzle pose in the plate frame (metres), z = spray direction. `intensity` in [0, 1]
        (0: off). `occluded`: the backend's ray from the nozzle to the plate is blocked. Nothing lands when the
        nozzle is behind the plate's plane, sprays away from it or parallel to it, or is out of range.
        """
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0):
            raise MistError(f"dt_s = {dt_s!r}: allowed: a finite number of seconds >= 0")
        if not (isinstance(intensity, (int, float)) and 0.0 <= intensity <= 1.0):
            raise MistError(f"intensity = {intensity!r}: allowed: [0, 1] (0 = off, 1 = full output)")
        pose = check_pose("plate_T_nozzle", plate_T_nozzle)
        if occluded or intensity == 0.0 or dt_s == 0.0:
            return 0.0
        nozzle = pose[:3, 3] * 1e3  # mm
        axis = pose[:3, 2] / np.linalg.norm(pose[:3, 2])
        if nozzle[2] <= 0.0 or axis[2] >= -1e-9:
            return 0.0  # behind the plate's plane, or spraying away from / along it
        window = self._footprint_window(nozzle, axis)
        if window is None:
            return 0.0
        self._mark_plume(nozzle, axis, intensity)
        i0, i1, j0, j1 = window
        rate = self._deposit_rate_um_s(nozzle, axis, window)
        rate *= np.float32(intensity * dt_s)
        self.film_um[i0:i1, j0:j1] += rate
        self._grow_wet(window)
        return float(rate.sum(dtype=np.float64)) * self.cell_mm**2 * 1e-3

    def _deposit_rate_um_s(self, nozzle: np.ndarray, axis: np.ndarray, window) -> np.ndarray:
        """Deposition rate (µm/s, float32) over the window at full intensity, speckle included.

        Per cell: s = (x - p)·a (axial distance), d = |x - p|, ρ = sqrt(d² - s²); rate = Q f(d) g(ρ, σ(s)) p_z / s.
        Row and column terms are formed in 1-D and broadcast; the 2-D work is done in place in float32.
        """
        h = self.humidifier
        i0, i1, j0, j1 = window
        f32 = np.float32
        vx = (self.x_mm[j0:j1] - nozzle[0]).astype(f32)
        vy = (self.y_mm[i0:i1] - nozzle[1]).astype(f32)
        vz = f32(-nozzle[2])
        grow = f32(0.5 * math.tan(math.radians(h.spread_half_angle_deg)))
        # the cross-section's integral ∫ exp(-(ρ - r0)²/2σ²) dA = 2π σ² n(r0/σ), n(u) = e^(-u²/2) + u √(π/2) (1 + erf(u/√2))
        axial = (vy * f32(axis[1]))[:, None] + (vx * f32(axis[0]) + vz * f32(axis[2]))[None, :]  # s, mm
        np.maximum(axial, f32(1e-3), out=axial)  # cells beside or behind the nozzle fall outside the plume below
        dist = np.sqrt((vy * vy)[:, None] + (vx * vx + vz * vz)[None, :])  # d, mm
        radial = dist * dist
        radial -= axial * axial
        np.maximum(radial, f32(0.0), out=radial)
        np.sqrt(radial, out=radial)  # ρ, mm
        ring = f32(0.5 * h.ring_diameter_mm)
        sigma = axial * grow
        sigma += f32(h.ring_blur_mm)  # σ(s), mm
        profile = radial
        profile -= ring
        profile /= sigma
        np.square(profile, out=profile)
        profile *= f32(-0.5)
        np.maximum(profile, f32(-30.0), out=profile)  # keep exp() out of the (slow) float32 denormals
        np.exp(profile, out=profile)  # exp(-(ρ - r0)²/2σ²) ...
        profile -= _PROFILE_FLOOR
        np.maximum(profile, f32(0.0), out=profile)  # ... minus its value at the cut-off: 0 outside the window
        # Through the plate per unit area: divide by the cross-section's normalisation 2π σ² n(r0/σ) and by s / p_z.
        # σ is linear in s, so 2π σ² n(r0/σ) is a smooth function of s: a quadratic through three exact values.
        c0, c1, c2 = self._norm_quadratic(float(axial.min()), float(axial.max()), float(grow), float(ring))
        norm = axial * f32(c2)
        norm += f32(c1)
        norm *= axial
        norm += f32(c0)
        norm *= axial
        profile *= f32(h.flow_ul_s * 1e3 * nozzle[2])  # µm/s (1 mm³/mm² = 1000 µm)
        profile /= norm
        reach = dist
        reach *= f32(-1.0 / h.range_mm)
        reach += f32(1.0)
        np.maximum(reach, f32(0.0), out=reach)  # 1 - d/range, 0 beyond
        if h.falloff_exponent == 2.0:
            np.square(reach, out=reach)
        elif h.falloff_exponent != 1.0:
            np.power(reach, f32(h.falloff_exponent), out=reach)
        profile *= reach
        profile *= self.grain[i0:i1, j0:j1]
        return profile

    def _norm_quadratic(self, s_lo: float, s_hi: float, grow: float, ring: float) -> tuple[float, float, float]:
        """Coefficients c0 + c1 s + c2 s² through 2π σ(s)² n(r0/σ(s)) at s_lo, the middle and s_hi (mm², s in mm)."""
        def norm(s):
            sigma = self.humidifier.ring_blur_mm + grow * s
            u = ring / sigma
            return 2.0 * math.pi * sigma * sigma * (
                math.exp(-u * u / 2) + u * math.sqrt(math.pi / 2) * (1.0 + math.erf(u / math.sqrt(2))))
        if s_hi - s_lo < 1e-3:  # a footprint this shallow has one normalisation
            return norm(0.5 * (s_lo + s_hi)), 0.0, 0.0
        xs = np.array([s_lo, 0.5 * (s_lo + s_hi), s_hi])
        # The quadratic through three points, exactly (a least-squares fit would warn on narrow spans).
        c2, c1, c0 = np.linalg.solve(np.vander(xs, 3), [norm(x) for x in xs])
        return float(c0), float(c1), float(c2)

    def _footprint_window(self, nozzle: np.ndarray, axis: np.ndarray):
        """Rows and columns (i0, i1, j0, j1) that bound the plume's deposit on the plate, or None if none.

        The plume lies inside a truncated cone (radius ring + 3.5σ(s), 0 <= s <= range); its intersection with the
        plate's plane is bounded by where the cone's edge rays hit the plane, or by its end cap, intersected with
        the circle the range sphere cuts from the plane.
        """
        h = self.humidifier
        reach = h.range_mm**2 - nozzle[2] ** 2
        if reach <= 0.0:
            return None
        reach = math.sqrt(reach)
        e1 = cross3(axis, _UP if abs(axis[2]) < 0.9 else _EAST)
        e1 /= math.sqrt(e1 @ e1)
        e2 = cross3(axis, e1)
        c = _RAY_COS[:, None] * e1 + _RAY_SIN[:, None] * e2  # (rays, 3) unit radial directions
        grow = PLUME_CUTOFF_SIGMAS * 0.5 * math.tan(math.radians(h.spread_half_angle_deg))
        base = 0.5 * h.ring_diameter_mm + PLUME_CUTOFF_SIGMAS * h.ring_blur_mm
        s_max = h.range_mm
        denom = axis[2] + grow * c[:, 2]
        hits = denom < 0.0
        s_hit = np.full(ENVELOPE_RAYS, np.inf)
        s_hit[hits] = -(nozzle[2] + base * c[hits, 2]) / denom[hits]
        far_cap = bool(np.any(s_hit > s_max))
        s_use = np.minimum(np.maximum(s_hit, 0.0), s_max)
        xy = nozzle[:2] + s_use[:, None] * axis[:2] + (base + grow * s_use)[:, None] * c[:, :2]
        if far_cap:  # the far cap cuts the plane: bound by its whole rim
            xy = np.vstack([xy, nozzle[:2] + s_max * axis[:2] + (base + grow * s_max) * c[:, :2]])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        pad = (hi - lo) * (0.5 * (1.0 / math.cos(math.pi / ENVELOPE_RAYS) - 1.0)) + self.cell_mm
        x_lo = max(lo[0] - pad[0], nozzle[0] - reach)
        x_hi = min(hi[0] + pad[0], nozzle[0] + reach)
        y_lo = max(lo[1] - pad[1], nozzle[1] - reach)
        y_hi = min(hi[1] + pad[1], nozzle[1] + reach)
        half, inv = 0.5 * self.size_mm, 1.0 / self.cell_mm
        j0 = max(int((x_lo + half) * inv), 0)
        j1 = min(int(math.ceil((x_hi + half) * inv)), self.n)
        i0 = max(int((half - y_hi) * inv), 0)
        i1 = min(int(math.ceil((half - y_lo) * inv)), self.n)
        if i0 >= i1 or j0 >= j1:
            return None
        return i0, i1, j0, j1

    @property
    def wet_window(self) -> tuple[int, int, int, int] | None:
        """Rows and columns (i0, i1, j0, j1) that hold every wet cell, or None for a dry plate."""
        return self._wet

    def _grow_wet(self, window) -> None:
        if self._wet is None:
            self._wet = tuple(window)
        else:
            a, b = self._wet, window
            self._wet = (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))

    # ----------------------------------------------------------------------------------------- plume air

    def _init_plume_field(self) -> None:
        m = max(1, int(math.ceil(self.size_mm / PLUME_FIELD_CELL_MM)))
        self._psi = np.zeros((m, m), np.float32)  # share of the room's vapour deficit the plume's air removes
        centres = (np.arange(m) + 0.5) * (self.size_mm / m)
        self._psi_x = -self.size_mm / 2 + centres
        self._psi_y = self.size_mm / 2 - centres
        self._psi_index = np.minimum((np.arange(self.n) * self.cell_mm / (self.size_mm / m)).astype(np.intp), m - 1)
        self._plume_source = None  # (aim x mm, aim y mm, intensity) of the live plume since the last evaporate

    def _mark_plume(self, nozzle: np.ndarray, axis: np.ndarray, intensity: float) -> None:
        """Remember where the live plume meets the plate (its axis' hit point), for the plume-air field."""
        t = -nozzle[2] / axis[2]
        if t > self.humidifier.range_mm:
            return
        aim = nozzle + t * axis
        self._plume_source = (aim[0], aim[1], intensity)

    def _advance_plume_field(self, dt_s: float) -> None:
        h = self.humidifier
        if self._psi.max() > 0.0:
            self._psi *= math.exp(-dt_s / h.plume_clear_time_s)
            if self._psi.max() < 1e-4:
                self._psi[:] = 0.0
        if self._plume_source is not None:
            ax, ay, intensity = self._plume_source
            gx = np.exp(-0.5 * ((self._psi_x - ax) / h.plume_radius_mm) ** 2)
            gy = np.exp(-0.5 * ((self._psi_y - ay) / h.plume_radius_mm) ** 2)
            np.maximum(self._psi, (h.plume_saturation * intensity) * gy[:, None] * gx[None, :], out=self._psi)
            self._plume_source = None

    # ----------------------------------------------------------------------------------------- drying

    def evaporate(self, dt_s: float, temperature_c: float | None = None, humidity_pct: float | None = None) -> None:
        """Dry the film for `dt_s` s in room air at `temperature_c` (°C) and `humidity_pct` (%), by default the
        room given to the constructor or `set_room`. Under the plume's saturated air the film dries less."""
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and dt_s >= 0):
            raise MistError(f"dt_s = {dt_s!r}: allowed: a finite number of seconds >= 0")
        t_c = self.temperature_c if temperature_c is None else temperature_c
        rh = self.humidity_pct if humidity_pct is None else humidity_pct
        rate = self.drying_rate_um_s(t_c, rh)
        self.time_s += dt_s
        self._advance_plume_field(dt_s)
        if self._wet is None or dt_s == 0.0:
            return
        i0, i1, j0, j1 = self._wet
        film = self.film_um[i0:i1, j0:j1]
        if not film.any():  # dried out: nothing to lose (the window stays, as it was, for whoever reads it)
            return
        loss = self._thickness_factor(film)  # (h / 1 µm)^m
        loss *= np.float32(rate * dt_s)
        if self._psi.max() > 0.0:
            # The plume-air field's coarse cells spread over the window (two takes: the np.ix_ gather's values, at
            # a quarter of its cost; this runs every tick while the film is wet).
            loss *= 1.0 - self._psi.take(self._psi_index[i0:i1], axis=0).take(self._psi_index[j0:j1], axis=1)
        film -= loss
        np.maximum(film, 0.0, out=film)

    def _thickness_factor(self, film: np.ndarray) -> np.ndarray:
        """(h / 1 µm)^m, m = `MistConfig.drying_exponent`: a droplet film dries faster the more water it holds."""
        m = self.mist.drying_exponent
        if m == 0.0:
            return np.ones_like(film)
        if abs(m - 1.0 / 3.0) < 1e-12:
            # On the wet cells only (34 % of the window on a sprayed cross): a dry cell's factor is cbrt(0) = 0.
            return np.cbrt(film, out=np.zeros_like(film), where=film > 0.0)
        if m == 0.5:
            return np.sqrt(film)
        return np.power(film, np.float32(m))

    def step(self, dt_s: float) -> None:
        """Dry the film for `dt_s` s in the room set at construction (or by `set_room`)."""
        self.evaporate(dt_s)

    def clear(self) -> None:
        """A dry plate: no film and no plume air."""
        self.film_um[:] = 0.0
        self._psi[:] = 0.0
        self._wet = None
        self._plume_source = None

    # ----------------------------------------------------------------------------------------- visibility

    @property
    def visible_thickness_um(self) -> float:
        """Film thickness (µm) at which the opacity reaches `visible_opacity`."""
        m = self.mist
        return m.opacity_onset_um - m.opacity_scale_um * math.log(1.0 - min(m.visible_opacity, 1.0 - 1e-9))

    def opacity(self) -> np.ndarray:
        """Opacity (n, n) float32 in [0, 1): 1 - exp(-(h - h0)/h1) above the onset h0, else 0."""
        m = self.mist
        excess = np.maximum(self.film_um - m.opacity_onset_um, 0.0)
        return (1.0 - np.exp(-excess / m.opacity_scale_um)).astype(np.float32)

    def visible_mask(self) -> np.ndarray:
        """Cells (n, n) bool whose opacity is at least `MistConfig.visible_opacity`."""
        return self.film_um >= self.visible_thickness_um

    def visible_area_mm2(self) -> float:
        """Area (mm²) of visible mist on the plate."""
        if self._wet is None:
            return 0.0
        i0, i1, j0, j1 = self._wet
        count = np.count_nonzero(self.film_um[i0:i1, j0:j1] >= self.visible_thickness_um)
        return float(count) * self.cell_mm**2

    def water_volume_ul(self) -> float:
        """Water on the plate (µL = mm³)."""
        return float(self.film_um.sum(dtype=np.float64)) * self.cell_mm**2 * 1e-3

    # ----------------------------------------------------------------------------------------- texture, true mask

    def rgba_texture(self, out: np.ndarray | None = None, double_draw_correction: bool = False) -> np.ndarray:
        """The decal texture (n, n, 4) uint8 of this field: `mist_decal.MistDecal.rgba` (see there), with one
        decal per field whose internal buffer is returned without `out`."""
        if self._decal is None:
            self._decal = MistDecal(self)
        return self._decal.rgba(out, double_draw_correction)

    def true_mask(self, plate_T_cam: np.ndarray, intrinsics: CameraIntrinsics, occluded: np.ndarray | None = None,
                  step: int = 1) -> np.ndarray:
        """Which pixels of a camera at `plate_T_cam` (metres, CV convention) see visible mist, bool (H/step, W/step):
        `mist_truth.TrueMask.project` (see there)."""
        if self._truth is None:
            self._truth = TrueMask(self)
        return self._truth.project(plate_T_cam, intrinsics, occluded, step)


# --------------------------------------------------------------------------------------------- kinematic spraying


def spray_path(field: MistField, path, world_T_plate: np.ndarray, dt_s: float = 0.002, intensity: float = 1.0,
               temperature_c: float | None = None, humidity_pct: float | None = None) -> float:
    """Move the nozzle kinematically along `path` (`pose_at(t)` -> world_T_nozzle, metres) with the humidifier on,
    depositing and drying every `dt_s` s; returns the time simulated (s). For calibration, tests and benchmarks
    without the physics: the backend does the same from the simulated arm's poses."""
    plate_T_world = np.linalg.inv(check_pose("world_T_plate", world_T_plate))
    steps = max(1, int(round(path.duration_s / dt_s)))
    for k in range(1, steps + 1):
        field.deposit(plate_T_world @ path.pose_at(min(k * dt_s, path.duration_s)), dt_s, intensity)
        field.evaporate(dt_s, temperature_c, humidity_pct)
    return steps * dt_s
