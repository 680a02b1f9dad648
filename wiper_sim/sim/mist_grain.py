"""The mist's grain: how the deposited film's thickness varies across the plate, and the appearance settings.

Pure numpy (no MuJoCo). `mist.MistField` multiplies its deposition rate by a grain field (n, n), mean about 1, drawn
once per trial from the mist's own generator. Two models (`reality.mist_grain`, docs/reality.md "The mist's
appearance"):

- static (the twin as it was; `mist.speckle_field`): white noise on the film grid's cells, box-blurred over
  `mist.grain_size_mm`, relative std `mist.grain_std`, times the slow unevenness. Its scale is a number of cells,
  and the decal adds a fixed colour shade that follows it (mist_decal.py).
- physical (`physical_grain`): the deposit is the time integral of a turbulent plume's droplet flux. At the plate
  the plume's concentration fluctuates at its eddy (integral) scale ℓ with an intensity I_c; the nozzle passes
  over a point for a dwell time T, and the eddies there live T_L = ℓ / u', so the deposit keeps a relative
  fluctuation A ≈ I_c sqrt(2 T_L / T) (the variance of a time average over T of a process with integral time T_L).
  Small eddies live shorter (T_L(k) ∝ k^(-2/3) in the inertial range), so the time average damps them more: the
  concentration's Kolmogorov spectrum (1-D k^(-5/3)) becomes k^(-7/3) in the deposit, a 2-D von Kármán spectrum
  P(k) ∝ (1 + k²ℓ²)^(-(ν + 1)) with ν = 2/3, cut at the plume's Kolmogorov scale η (no power above k = 1/η).
  With the defaults: ℓ = 0.4 × the plume's half-width (6.7 mm at r = 100 mm) = 2.7 mm, η = 0.4 mm, A = 0.03
  (I_c 0.22, u' 0.075 m/s, T 4 s: docs/reality.md). Droplet shot noise is negligible beside it (~10⁵ droplets of
  ~3 µm per mm² of a 1 µm film: 0.3 % per mm²).

The physical field is continuous in plate millimetres: a sum of `GRAIN_MODES` random Fourier modes
sqrt(2/K) Σ cos(k·x + φ) with wave vectors drawn from P(k), evaluated at the cell centres, so a finer film grid
samples the very same field (its spectrum in cycles/mm does not depend on `mist.grid_mm`). cos(kx x + ky y + φ)
factorises into row and column terms, so the field is two (n, K) @ (K, n) matrix products.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wiper_sim.config import HumidifierConfig, MistConfig

GRAIN_MODES = 1024  # random Fourier modes of the physical grain (its statistics are Gaussian to a few %)
GRAIN_SPECTRUM_NU = 2.0 / 3.0  # von Kármán order of the deposit's spectrum: Kolmogorov's 1/3 plus the eddies' lifetime
HALF_MAX = math.sqrt(2.0 * math.log(2.0))  # a Gaussian's half width at half maximum, in sigmas
PAPER_DISTANCE_MM = 100.0  # spray.distance_mm's default (the paper's r), for a field built without a scenario
GLASS_REFLECTANCE = 0.08  # glass's two faces at near-normal incidence (Fresnel, n = 1.5: 4 % each)
GRAINS = ("static", "physical")


@dataclass(frozen=True)
class MistAppearance:
    """How the mist looks (the resolved `reality.mist_*` keys, with what the plate and the spray add to them).

    grain: "static" (the twin as it was) or "physical" (see the module docstring).
    grain_amplitude: relative std of the physical grain's film thickness (0: no eddy grain).
    forward_scattering_g: Henyey-Greenstein asymmetry of the decal's brightness (0: isotropic, no view dependence).
    spray_distance_mm: nozzle-to-plate distance, which sets the plume's width, hence the eddy scale, at the plate.
    plate_reflectance: share of the light the plate reflects back through the film (mirror: its reflectance;
        glass: its two faces' Fresnel reflection), for the scattering paths that meet the plate's reflection.
    """

    grain: str = "static"
    grain_amplitude: float = 0.03
    forward_scattering_g: float = 0.0
    spray_distance_mm: float = PAPER_DISTANCE_MM
    plate_reflectance: float = 0.0

    def __post_init__(self):
        if self.grain not in GRAINS:
            raise ValueError(f"mist grain = {self.grain!r}: allowed: {', '.join(GRAINS)}")
        for name, lo, hi in (("grain_amplitude", 0.0, 0.5), ("forward_scattering_g", 0.0, 0.95),
                             ("plate_reflectance", 0.0, 1.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and lo <= value <= hi):
                raise ValueError(f"mist {name} = {value!r}: allowed: [{lo:g}, {hi:g}]")
        if not (isinstance(self.spray_distance_mm, (int, float)) and self.spray_distance_mm > 0.0):
            raise ValueError(f"mist spray_distance_mm = {self.spray_distance_mm!r}: allowed: > 0 mm")

    @property
    def view_dependent(self) -> bool:
        return self.forward_scattering_g > 0.0

    @classmethod
    def from_scenario(cls, scenario) -> MistAppearance:
        """The appearance of a scenario's mist: its resolved reality keys, spray distance and plate."""
        from wiper_sim.config import resolve_reality

        reality = resolve_reality(scenario.reality, scenario.camera)
        plate = scenario.plate
        reflectance = plate.mirror_reflectance if plate.material == "mirror" else GLASS_REFLECTANCE
        return cls(grain=reality.mist_grain, grain_amplitude=float(reality.mist_grain_amplitude),
                   forward_scattering_g=float(reality.mist_forward_scattering_g),
                   spray_distance_mm=float(scenario.spray.distance_mm), plate_reflectance=float(reflectance))


# --------------------------------------------------------------------------------------------- scales


def plume_half_width_mm(humidifier: HumidifierConfig, distance_mm: float) -> float:
    """The plume's half width at half maximum (mm) at `distance_mm` along its axis: ring radius + 1.18 σ(s)."""
    sigma = humidifier.ring_blur_mm + distance_mm * 0.5 * math.tan(math.radians(humidifier.spread_half_angle_deg))
    return 0.5 * humidifier.ring_diameter_mm + HALF_MAX * sigma


def eddy_scale_mm(mist: MistConfig, humidifier: HumidifierConfig, distance_mm: float) -> float:
    """The physical grain's correlation length ℓ (mm): `eddy_scale_fraction` × the plume's half-width there."""
    return mist.eddy_scale_fraction * plume_half_width_mm(humidifier, distance_mm)


def grain_spectrum(k_rad_mm: np.ndarray, scale_mm: float, cutoff_mm: float) -> np.ndarray:
    """The physical grain's 2-D power spectral density at wavenumbers |k| (rad/mm), up to a constant:
    (1 + k²ℓ²)^(-(ν + 1)), ν = 2/3, zero above 1/cutoff."""
    k = np.asarray(k_rad_mm, float)
    return np.where(k <= 1.0 / cutoff_mm, (1.0 + (k * scale_mm) ** 2) ** (-(GRAIN_SPECTRUM_NU + 1.0)), 0.0)


def _draw_wavenumbers(rng: np.random.Generator, count: int, scale_mm: float, cutoff_mm: float) -> np.ndarray:
    """|k| (rad/mm) from the radial density 2π k P(k): its CDF is 1 - (1 + k²ℓ²)^(-ν), truncated at k = 1/cutoff."""
    nu = GRAIN_SPECTRUM_NU
    top = 1.0 - (1.0 + (scale_mm / cutoff_mm) ** 2) ** (-nu)
    u = rng.uniform(0.0, top, count)
    return np.sqrt(np.maximum((1.0 - u) ** (-1.0 / nu) - 1.0, 0.0)) / scale_mm


# --------------------------------------------------------------------------------------------- the fields


def unevenness_field(n: int, cell_mm: float, cfg: MistConfig, rng: np.random.Generator) -> np.ndarray:
    """The deposit's slow unevenness (n, n) float64, mean 1 before clipping: a coarse Gaussian field at
    `unevenness_scale_mm` (the humidifier's output wandering over a sweep), bilinearly upsampled, relative std
    `unevenness_std`, clipped at 0.2."""
    coarse_n = max(2, int(math.ceil(n * cell_mm / cfg.unevenness_scale_mm)) + 1)
    coarse = rng.standard_normal((coarse_n, coarse_n))
    pos = np.linspace(0.0, coarse_n - 1.0, n)
    k = np.minimum(pos.astype(int), coarse_n - 2)
    w = pos - k
    rows = coarse[k] * (1 - w)[:, None] + coarse[k + 1] * w[:, None]
    smooth = rows[:, k] * (1 - w)[None, :] + rows[:, k + 1] * w[None, :]
    smooth = (smooth - smooth.mean()) / max(smooth.std(), 1e-12)
    return np.clip(1.0 + cfg.unevenness_std * smooth, 0.2, None)


def eddy_field(x_mm: np.ndarray, y_mm: np.ndarray, scale_mm: float, cutoff_mm: float, rng: np.random.Generator,
               modes: int = GRAIN_MODES) -> np.ndarray:
    """A zero-mean, unit-variance random field (len(y), len(x)) float64 with the grain's spectrum, evaluated at
    plate coordinates x (columns) and y (rows), mm: sqrt(2/K) Σ_k cos(kx x + ky y + φ_k). The draws (K wave
    numbers, directions and phases) do not depend on the points, so any grid samples the same field."""
    k = _draw_wavenumbers(rng, modes, scale_mm, cutoff_mm)
    direction = rng.uniform(0.0, 2.0 * math.pi, modes)
    phase = rng.uniform(0.0, 2.0 * math.pi, modes)
    kx, ky = k * np.cos(direction), k * np.sin(direction)
    cols = np.outer(np.asarray(x_mm, float), kx) + phase  # (nx, K)
    rows = np.outer(np.asarray(y_mm, float), ky)  # (ny, K)
    # cos(a + b) = cos a cos b - sin a sin b, summed over the modes
    field = np.cos(rows) @ np.cos(cols).T
    field -= np.sin(rows) @ np.sin(cols).T
    field *= math.sqrt(2.0 / modes)
    return field


def physical_grain(x_mm: np.ndarray, y_mm: np.ndarray, cell_mm: float, mist: MistConfig,
                   humidifier: HumidifierConfig, appearance: MistAppearance, rng: np.random.Generator) -> np.ndarray:
    """The physical grain (n, n) float32 at the film's cell centres: (1 + A f) × unevenness, f the eddy field.

    The eddy field is drawn whatever A is (0 included), so the grain at A and at A' differ only in its amplitude,
    and the unevenness is the same field for every A. A = 0 leaves the unevenness alone (no eddy grain at all)."""
    scale = eddy_scale_mm(mist, humidifier, appearance.spray_distance_mm)
    eddies = eddy_field(x_mm, y_mm, scale, mist.grain_cutoff_mm, rng)
    uneven = unevenness_field(len(y_mm), cell_mm, mist, rng)
    grain = np.clip(1.0 + appearance.grain_amplitude * eddies, 0.05, None) if appearance.grain_amplitude > 0.0 \
        else np.ones_like(eddies)
    grain *= uneven
    return grain.astype(np.float32)


# --------------------------------------------------------------------------------------------- measuring it


def radial_spectrum(field: np.ndarray, cell_mm: float, bins_cyc_mm: np.ndarray) -> np.ndarray:
    """Radially averaged power spectral density (per (cycles/mm)², of a mean-removed, Hann-windowed square field
    sampled at `cell_mm`) in the frequency bins with edges `bins_cyc_mm` (cycles/mm); NaN for an empty bin. For
    tests and benchmarks: the same physical field on two grids gives the same curve."""
    f = np.asarray(field, float)
    f = f - f.mean()
    ny, nx = f.shape
    window = np.outer(np.hanning(ny), np.hanning(nx))
    f = f * window
    power = np.abs(np.fft.fft2(f)) ** 2 * cell_mm**2 / (window**2).sum()  # PSD in (unit² · mm²)
    fy = np.fft.fftfreq(ny, cell_mm)[:, None]
    fx = np.fft.fftfreq(nx, cell_mm)[None, :]
    radius = np.sqrt(fx * fx + fy * fy).ravel()
    which = np.digitize(radius, bins_cyc_mm) - 1
    out = np.full(len(bins_cyc_mm) - 1, np.nan)
    for b in range(len(out)):
        sel = which == b
        if sel.any():
            out[b] = power.ravel()[sel].mean()
    return out
