"""The mist's brightness as seen from one camera: forward scattering by its droplets (Henyey-Greenstein).

Pure numpy (it reads the MuJoCo model's light arrays but imports no MuJoCo). The renderer lights the mist decal
as a Lambertian surface: each light's diffuse colour times cos(incidence), plus the ambient and the headlight.
Water droplets of a few µm scatter visible light mostly forward (Mie theory: asymmetry g ≈ 0.8 – 0.87 for radii of
1 – 10 µm; cloud droplets 0.85, Hansen & Travis 1974), so the mist's radiance toward the camera follows the phase
function p(θ) of the scattering angle θ between a light's direction of travel and the direction to the camera.
`ViewShading.factor` is, per texel of the wet window, the ratio F of that radiance to the Lambertian one the renderer
computes for the same lights, relative to a head-on view (below); the decal's colour is multiplied by it
(mist_decal.py), per rendered frame, for the camera being rendered (its true pose: the MJCF camera the renderer draws
from).

- Each scene light l (MuJoCo's `light_*`, spot cone and attenuation included) reaches a texel with the Lambertian
  weight w_l = diffuse_l cos(i_l) (what the renderer draws) and scatters toward the camera with 4π p(θ_l) (1 for an
  isotropic scatterer). Paths that meet the plate's reflection (light → plate → droplet → camera, and light →
  droplet → plate → camera) scatter at θ'_l, the angle between the mirrored direction of travel and the view, with
  the plate's reflectance ρ (mirror: its reflectance; glass: 0.08).
- The ambient light and MuJoCo's headlight stand for the room's diffuse light (the real cell has no lamp at the
  camera): light from every direction, whose phase average is that of an isotropic scatterer, factor 1.
- F = (A + Σ_l w_l 4π [p(θ_l) + ρ p(θ'_l)]) / (A + Σ_l w_l), with A the ambient and the headlight's weight.
- The decal's colour keeps its calibrated level where the plate is seen head-on: the factor is F(camera) /
  F(reference), the reference camera on the plate's normal through its centre at the spray distance. The absolute
  level of F alone would darken the mist below what the paper's photos show, because the light the droplets scatter
  forward from behind (the wall through the glass, the mirror's image of the room) is not a MuJoCo light; the
  phase function gives how the brightness changes with the viewing and lighting angles about that level.

4π p_HG(θ) = (1 - g²) / (1 + g² - 2 g cos θ)^(3/2): at g = 0.8, 2.8 at 30°, 0.17 at 90°, 0.06 at 180°.
"""

from __future__ import annotations

import math

import numpy as np


def hg_phase(cos_theta, g: float) -> np.ndarray:
    """Henyey-Greenstein phase function times 4π (1 for every angle when g = 0) at cos(scattering angle)."""
    c = np.asarray(cos_theta, np.float64)
    return (1.0 - g * g) / np.power(1.0 + g * g - 2.0 * g * c, 1.5)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def scatter_factor(points_world: np.ndarray, normal_world: np.ndarray, camera_world: np.ndarray, lights: list[dict],
                   ambient: float, headlight: float, g: float, reflectance: float) -> np.ndarray:
    """The brightness factor (the module docstring) at `points_world` (..., 3) m on a surface of unit normal
    `normal_world` (toward the camera's side), seen from `camera_world` (3,) m.

    `lights`: dicts with `directional` (bool), `pos` and `dir` (3,) world (dir: where it shines), `diffuse` (grey
    weight), `cutoff_deg` and `exponent` (a spot's cone; cutoff >= 90: none), `attenuation` (3,). `ambient`: the
    ambient weight; `headlight`: the headlight's diffuse weight (both isotropic here)."""
    p = np.asarray(points_world, np.float64)
    n = np.asarray(normal_world, np.float64)
    return seen_factor(p, n, camera_world, light_paths(p, n, lights), ambient, headlight, g, reflectance)


def light_paths(points_world: np.ndarray, normal_world: np.ndarray, lights: list[dict]) -> list[tuple]:
    """What of scatter_factor does not depend on the camera: per light, its direction of travel at each point
    (..., 3) and its Lambertian weight there (...)."""
    p = np.asarray(points_world, np.float64)
    n = np.asarray(normal_world, np.float64)
    paths = []
    for light in lights:
        if light["directional"]:
            travel = np.broadcast_to(_unit(np.asarray(light["dir"], np.float64)), p.shape)
            strength = np.ones(p.shape[:-1])
        else:
            offset = p - np.asarray(light["pos"], np.float64)
            dist = np.linalg.norm(offset, axis=-1)
            travel = offset / np.maximum(dist, 1e-12)[..., None]
            a0, a1, a2 = light["attenuation"]
            strength = 1.0 / np.maximum(a0 + a1 * dist + a2 * dist * dist, 1e-12)
            if light["cutoff_deg"] < 90.0:
                spot = travel @ _unit(np.asarray(light["dir"], np.float64))
                inside = spot >= math.cos(math.radians(light["cutoff_deg"]))
                strength = strength * np.where(inside, np.maximum(spot, 0.0) ** light["exponent"], 0.0)
        weight = light["diffuse"] * strength * np.maximum(-(travel @ n), 0.0)  # Lambert: lit from the front
        paths.append((travel, weight))
    return paths


def seen_factor(points_world: np.ndarray, normal_world: np.ndarray, camera_world: np.ndarray, paths: list[tuple],
                ambient: float, headlight: float, g: float, reflectance: float) -> np.ndarray:
    """scatter_factor from the lights' `light_paths` at the same points: the part that follows the camera."""
    p, n = points_world, normal_world
    view = _unit(np.asarray(camera_world, np.float64) - p)  # toward the camera
    iso = ambient + headlight * np.maximum(view @ n, 0.0)  # the headlight's Lambertian weight, counted as diffuse
    num = np.array(iso, np.float64, copy=True)
    den = np.array(iso, np.float64, copy=True)
    mirror_view = view - 2.0 * (view @ n)[..., None] * n  # the view direction reflected in the plate
    for travel, weight in paths:
        cos_direct = np.einsum("...k,...k->...", travel, view)
        cos_mirror = np.einsum("...k,...k->...", travel, mirror_view)
        num += weight * (hg_phase(cos_direct, g) + reflectance * hg_phase(cos_mirror, g))
        den += weight
    return (num / np.maximum(den, 1e-12)).astype(np.float32)


def model_lights(model, data) -> tuple[list[dict], float, float]:
    """The scene's lights from a MuJoCo model and data (world frame, current state), their total ambient grey
    weight, and the headlight's diffuse grey weight."""
    lights = []
    ambient = float(np.mean(model.vis.headlight.ambient)) if model.vis.headlight.active else 0.0
    headlight = float(np.mean(model.vis.headlight.diffuse)) if model.vis.headlight.active else 0.0
    for i in range(model.nlight):
        if hasattr(model, "light_active") and not model.light_active[i]:
            continue
        ambient += float(np.mean(model.light_ambient[i]))
        kind = int(model.light_type[i])  # mjtLightType: 0 spot, 1 directional, 2 point, 3 image
        if kind == 3:
            continue  # an image-based light has no single direction (the cell has none)
        directional = kind == 1
        lights.append({"directional": directional, "pos": np.array(data.light_xpos[i]),
                       "dir": np.array(data.light_xdir[i]), "diffuse": float(np.mean(model.light_diffuse[i])),
                       "cutoff_deg": float(model.light_cutoff[i]) if kind == 0 else 180.0,
                       "exponent": float(model.light_exponent[i]),
                       "attenuation": np.array(model.light_attenuation[i], float)})
    return lights, ambient, headlight


class ViewShading:
    """The brightness factor over a MistField's wet window, for a camera position, in a world's scene.

    `world`: a SimWorld (its model, data and `world_T_plate()`); `field`: the mist.MistField; `g` and
    `reflectance` from its `appearance`."""

    def __init__(self, world, field):
        self.world = world
        self.field = field
        self.g = float(field.appearance.forward_scattering_g)
        self.reflectance = float(field.appearance.plate_reflectance)
        self.reference_distance_m = float(field.appearance.spray_distance_mm) / 1000.0
        # What does not depend on the camera (the window's points, the lights' paths to them, the head-on factor)
        # depends on the window, the plate's pose and the lights: it is kept while they stay (the same values; a
        # scan or a video asks for the shading of every frame).
        self._kept: tuple[tuple, tuple] | None = None

    def factor(self, camera_world_m: np.ndarray) -> np.ndarray | None:
        """(h, w) float32 over `field.wet_window`, or None for a dry plate."""
        window = self.field.wet_window
        if window is None:
            return None
        world_T_plate = self.world.world_T_plate()
        lights, ambient, headlight = model_lights(self.world.model, self.world.data)
        points, normal, paths, head_on = self._camera_free(tuple(window), world_T_plate, lights, ambient,
                                                           headlight)
        seen = seen_factor(points, normal, np.asarray(camera_world_m, float), paths, ambient, headlight, self.g,
                           self.reflectance)
        return seen / head_on

    def _camera_free(self, window: tuple, world_T_plate: np.ndarray, lights: list[dict], ambient: float,
                     headlight: float) -> tuple:
        """(points (h, w, 3) m, the plate's normal, the lights' paths, the factor seen from the reference camera on
        the plate's normal at the spray distance), kept while the window, the plate and the lights stay."""
        key = (window, world_T_plate.tobytes(), ambient, headlight,
               tuple((light["directional"], light["pos"].tobytes(), light["dir"].tobytes(), light["diffuse"],
                      light["cutoff_deg"], light["exponent"], light["attenuation"].tobytes()) for light in lights))
        if self._kept is None or self._kept[0] != key:
            i0, i1, j0, j1 = window
            r, origin = world_T_plate[:3, :3], world_T_plate[:3, 3]
            x = self.field.x_mm[j0:j1] * 1e-3
            y = self.field.y_mm[i0:i1] * 1e-3
            points = origin + y[:, None, None] * r[:, 1] + x[None, :, None] * r[:, 0]
            normal = np.asarray(r[:, 2], np.float64)
            paths = light_paths(points, normal, lights)
            reference = origin + self.reference_distance_m * r[:, 2]
            head_on = seen_factor(points, normal, reference, paths, ambient, headlight, self.g, self.reflectance)
            self._kept = (key, (points, normal, paths, head_on))
        return self._kept[1]
