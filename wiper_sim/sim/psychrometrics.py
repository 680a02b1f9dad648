"""Moist-air relations for the drying of the mist film, in plain numpy (scalars in, scalars out).

The film dries by diffusion of water vapour from the wet surface into the room air. The flux is a mass-transfer
coefficient times the vapour-density deficit between the surface and the air:

    J = h_m(T) · (ρ_v,sat(T_s) − ρ_v(T, RH))            [kg m⁻² s⁻¹]
    dh/dt = −J / ρ_water                                 [m s⁻¹]

- saturation vapour pressure from the Magnus formula (Alduchov & Eskridge 1996 constants), kPa, T in °C;
- the surface temperature T_s: an evaporating film cools toward the wet-bulb temperature (the latent heat it
  loses is brought by the air); `wet_bulb_fraction` β puts it at T_s = T − β (T − T_wb) (β = 1: a thin film on
  glass at steady evaporation, 0: a surface held at room temperature);
- the mass-transfer coefficient grows weakly with temperature through the vapour diffusivity D ∝ T^1.75 and a
  laminar boundary layer (Sh ∝ Sc^(1/3), so h_m ∝ D^(2/3)).

With β = 1 the rates at 65 % RH stand 1 : 1.17 : 1.35 at 20, 25, 30 °C, which is the paper's 92, 74, 68 s drying
times (1 : 1.24 : 1.35) within 6 % with no fitted constant: the wet-bulb cooling is why hotter air dries the mist
only slightly faster than the vapour-pressure deficit alone (1 : 1.36 : 1.82) would predict.
"""

from __future__ import annotations

import math

MAGNUS_A_KPA = 0.61094  # Magnus formula: p_sat = A exp(B T / (T + C)), T in °C (Alduchov & Eskridge 1996)
MAGNUS_B = 17.625
MAGNUS_C_C = 243.04
WATER_MOLAR_MASS_KG_MOL = 0.018015
GAS_CONSTANT_J_MOL_K = 8.314462
WATER_DENSITY_KG_M3 = 997.0
PSYCHROMETER_CONSTANT_PER_K = 6.65e-4  # γ / P for a ventilated wet surface (c_p / (0.622 λ)), 1/K
STANDARD_PRESSURE_KPA = 101.325
REFERENCE_TEMPERATURE_K = 293.15  # the mass-transfer coefficient h_m is quoted at 20 °C
DIFFUSIVITY_EXPONENT = 1.75  # D_v ∝ T^1.75 (Fuller) ...
BOUNDARY_LAYER_EXPONENT = 2.0 / 3.0  # ... and h_m ∝ D^(2/3) for a laminar boundary layer

TEMPERATURE_RANGE_C = (-20.0, 60.0)  # the Magnus constants hold over about -40..60 °C over water


class PsychrometricsError(ValueError):
    """Room conditions outside what the drying model allows (names the quantity, the value and the range)."""


def check_room(temperature_c: float, humidity_pct: float) -> None:
    """Raise PsychrometricsError unless T is finite in TEMPERATURE_RANGE_C (°C) and RH is in [0, 100] %."""
    lo, hi = TEMPERATURE_RANGE_C
    if not isinstance(temperature_c, (int, float)) or not math.isfinite(temperature_c) or not lo <= temperature_c <= hi:
        raise PsychrometricsError(f"temperature_c = {temperature_c!r}: allowed: [{lo:g}, {hi:g}] °C "
                                  "(a room for liquid water; the Magnus formula holds there)")
    if not isinstance(humidity_pct, (int, float)) or not math.isfinite(humidity_pct) or not 0.0 <= humidity_pct <= 100.0:
        raise PsychrometricsError(f"humidity_pct = {humidity_pct!r}: allowed: [0, 100] % relative humidity")


def saturation_pressure_kpa(temperature_c: float) -> float:
    """Saturation vapour pressure over water (kPa) at `temperature_c` (°C), Magnus formula."""
    return MAGNUS_A_KPA * math.exp(MAGNUS_B * temperature_c / (temperature_c + MAGNUS_C_C))


def vapour_density_kg_m3(pressure_kpa: float, temperature_c: float) -> float:
    """Density of water vapour (kg/m³) at partial pressure `pressure_kpa` and `temperature_c` (ideal gas)."""
    return pressure_kpa * 1e3 * WATER_MOLAR_MASS_KG_MOL / (GAS_CONSTANT_J_MOL_K * (temperature_c + 273.15))


def wet_bulb_c(temperature_c: float, humidity_pct: float, pressure_kpa: float = STANDARD_PRESSURE_KPA) -> float:
    """Wet-bulb temperature (°C): the root of p_sat(T_wb) − γ P (T − T_wb) = RH · p_sat(T), by bisection."""
    check_room(temperature_c, humidity_pct)
    vapour_kpa = humidity_pct / 100.0 * saturation_pressure_kpa(temperature_c)
    gamma = PSYCHROMETER_CONSTANT_PER_K * pressure_kpa
    lo, hi = temperature_c - 60.0, temperature_c
    for _ in range(60):  # 60 halvings of 60 K: far below a µK
        mid = 0.5 * (lo + hi)
        if saturation_pressure_kpa(mid) - gamma * (temperature_c - mid) > vapour_kpa:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def surface_temperature_c(temperature_c: float, humidity_pct: float, wet_bulb_fraction: float) -> float:
    """Temperature (°C) of the evaporating film: T − β (T − T_wb), β = `wet_bulb_fraction` in [0, 1]."""
    if not 0.0 <= wet_bulb_fraction <= 1.0:
        raise PsychrometricsError(f"wet_bulb_fraction = {wet_bulb_fraction!r}: allowed: [0, 1]")
    return temperature_c - wet_bulb_fraction * (temperature_c - wet_bulb_c(temperature_c, humidity_pct))


def vapour_deficit_kg_m3(temperature_c: float, humidity_pct: float, wet_bulb_fraction: float = 1.0) -> float:
    """Vapour-density deficit (kg/m³) between the saturated film surface and the room air (≥ 0)."""
    surface_c = surface_temperature_c(temperature_c, humidity_pct, wet_bulb_fraction)
    at_surface = vapour_density_kg_m3(saturation_pressure_kpa(surface_c), surface_c)
    in_air = vapour_density_kg_m3(humidity_pct / 100.0 * saturation_pressure_kpa(temperature_c), temperature_c)
    return max(at_surface - in_air, 0.0)


def mass_transfer_coefficient_m_s(coefficient_20c_m_s: float, temperature_c: float) -> float:
    """h_m (m/s) at `temperature_c` from its value at 20 °C, through D ∝ T^1.75 and h_m ∝ D^(2/3)."""
    ratio = (temperature_c + 273.15) / REFERENCE_TEMPERATURE_K
    return coefficient_20c_m_s * ratio ** (DIFFUSIVITY_EXPONENT * BOUNDARY_LAYER_EXPONENT)


def evaporation_rate_um_s(temperature_c: float, humidity_pct: float, coefficient_20c_m_s: float,
                          wet_bulb_fraction: float = 1.0) -> float:
    """Thinning rate (µm/s) of a water film in still room air at `temperature_c` (°C) and `humidity_pct` (%)."""
    check_room(temperature_c, humidity_pct)
    flux = mass_transfer_coefficient_m_s(coefficient_20c_m_s, temperature_c) * vapour_deficit_kg_m3(
        temperature_c, humidity_pct, wet_bulb_fraction)
    return flux / WATER_DENSITY_KG_M3 * 1e6
