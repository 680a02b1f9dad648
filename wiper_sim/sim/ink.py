"""The ink stain on the plate face and its removal under the wiping pad (numpy, scipy and the compiled removal of
sim/ink_kernels.py; no MuJoCo).

Frames and layout (docs/CONTRACTS.md): every grid is an (n, n) array over the whole front face of the plate,
n = plate_size_mm / cell_mm, laid out like an image of the plate seen from the robot. Cell (row i, col j) has its
centre at plate x = -S/2 + (j + 0.5)·cell, y = +S/2 - (i + 0.5)·cell (mm); row 0 is the top edge, col 0 the left.
Points, velocities and patch sizes given to `InkField.wipe` are in the plate frame, in mm and mm/s (x right, y up).

The model (constants in `InkConfig`, wiper_sim/config.py):
- The stain is water-based blue ink hand-painted over about length_mm x width_mm, centred at
  (centre_x_mm, centre_y_mm): a few overlapping brush strokes along x with a log-normal thickness (bristle streaks
  along the stroke, grain), wobbly edges and rounded ends, all drawn from the generator given.
- Each cell holds two layers, in µm: a loose film (wet-wipeable) and, over `dried_fraction` of the stain (the
  thick brush-stroke cores), a dried-in layer that the cloth lifts `dried_removal_ratio` times slower. The loose
  film protects the dried layer: a cell's removal budget goes to the loose film first.
- Removal is Preston's law, dh/dt = -k · (p - p_pickup)+ · |v| (k in µm/(kPa·mm), p in kPa, v in mm/s): below
  the pickup pressure the cloth slips over the ink and lifts nothing. Integrated over one pass of a pad of length L
  and width W pressing with F, the depth removed is k·(F/(L·W) - p_pickup)·L, almost independent of L: it is the
  force per unit width that counts, so a tilted pad touching on an edge removes as much per pass as a flat one.
- A share `smear_fraction` of what a contact point lifts is laid back down (as loose film) over a strip
  `smear_width_mm` wide just behind it (opposite to its sliding velocity): real wipes smear, and ink collects where
  the pad turns round.
- Visibility: a cell is inked when its total thickness is >= visible_thickness_um. `true_coverage_mm2` counts those
  cells; `true_alpha_pct` is the paper's α computed from the field's own visible areas.

A_initial: the paper writes A_initial = 5000 mm² for a stain of about 150 mm x 20 mm = 3000 mm². The scenario keeps
5000 mm² (`InkConfig.area_initial_mm2`) for the paper's formulas (perception/ink.py `ink_scores`); since α there is
A_initial·(1 - N_final/N_initial)/A_initial, the number cancels and α depends only on the pixel-count ratio. The true
α here uses the field's own visible area before and after, about 3000 mm² for the default stain.

Calibration apart from validation (on the twin, benchmarks/wiping.py; the robot wipes 3 mm glass along the true
normal turned by 5.8°, three round trips, the camera's α as the paper scores it):
- the ink's constants, dried_fraction = 0.5 and dried_removal_ratio = 0.05 (the others as first set), were fitted
  once on seeds 0-2 with the box pad (true α about 51 % regulated, 45 % unregulated) and not refitted for the
  tufted pad (assets/ezgripper/): with it they give 52.2 % regulated on seeds 0-2 (paper 52.2 %);
- the tufted pad seldom loses contact, which raised the unregulated α to 47.7 % (seeds 0-2) at the old fixed press
  depth; the one constant refitted for it is WipeConfig.press_depth_mm (4.2 -> 3.8 mm, on seeds 0-2 only, to the
  paper's unregulated 45.2 %: 45.4 %); see WipeConfig's docstring for the fit;
- seeds 10-19 are the validation, touched by no fit (benchmarks/results/wiping.json `validation`).
Three round trips at 5 N lift the loose film and a part of the dried-in layer (which needs some 10-20 passes), so
more strokes keep cleaning: the closed loop reaches 95 % within 12 extra passes.
The kinematic stand-in `kinematic_round_trips` (a 60 x 40 mm pad, long side along the stroke, 3 x 2 contact points,
50 mm/s, stroke = stain length + pad length, dt 20 ms; mean of seeds 0-2): 5 N constant 62 %, 1 N 22 %, 2 N 47 %,
the regulated stand-in (F swinging over 3-8 N) 69 %, the unregulated stand-in (contact lost over the first 30 % of
the stroke, then a ramp to 12 N) 50 %; its pad is 1.5 times longer along the stroke than the twin's, so it lifts
more per pass. tests/test_ink.py checks these numbers.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy import ndimage

from wiper_sim.config import InkConfig
from wiper_sim.sim import ink_kernels

INK_RGB = (30, 60, 170)
"""Colour of the water-based blue ink as rendered (8-bit sRGB)."""

KPA_PER_N_PER_MM2 = 1000.0  # 1 N/mm² = 1 MPa = 1000 kPa


class InkField:
    """Ink film thickness over the plate face, its removal under the wiping pad, and its true coverage.

    Args:
        plate_size_mm: edge S of the square plate face (mm); S / cell_mm must be a whole number n.
        cell_mm: edge of a grid cell (mm).
        config: the scenario's `InkConfig` (stain geometry and removal constants).
        rng: the trial's generator; the stain pattern is drawn from it (same seed, same stain).

    Attributes:
        loose_um: (n, n) loose ink film thickness (µm), image layout of docs/CONTRACTS.md.
        dried_um: (n, n) dried-in ink thickness (µm).
        initial_coverage_mm2: visible area right after painting (mm²).
        lifted_volume_mm3: ink lifted by the pad so far, smeared share included (mm³).
        smeared_volume_mm3: ink laid back down behind the pad so far (mm³).
    """

    def __init__(self, plate_size_mm: float, cell_mm: float, config: InkConfig, rng: np.random.Generator):
        if not (np.isfinite(plate_size_mm) and plate_size_mm > 0):
            raise ValueError(f"plate_size_mm = {plate_size_mm!r}: must be a positive number of mm")
        if not (np.isfinite(cell_mm) and 0 < cell_mm <= plate_size_mm):
            raise ValueError(f"cell_mm = {cell_mm!r}: must be in (0, plate_size_mm = {plate_size_mm}] mm")
        n = int(round(plate_size_mm / cell_mm))
        if abs(n * cell_mm - plate_size_mm) > 1e-6 * plate_size_mm:
            raise ValueError(f"cell_mm = {cell_mm!r}: must divide plate_size_mm = {plate_size_mm} into whole cells")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng = {rng!r}: must be a numpy.random.Generator (np.random.default_rng(seed))")
        _check_stain_on_plate(config, plate_size_mm)
        self.plate_size_mm = float(plate_size_mm)
        self.cell_mm = float(cell_mm)
        self.n = n
        self.config = config
        self.loose_um, self.dried_um = paint_stain(n, self.cell_mm, config, rng)
        self.initial_coverage_mm2 = self.true_coverage_mm2()
        self.lifted_volume_mm3 = 0.0
        self.smeared_volume_mm3 = 0.0

    # ------------------------------------------------------------------------------------------ state

    @property
    def thickness_um(self) -> np.ndarray:
        """(n, n) total ink thickness, loose + dried (µm)."""
        return self.loose_um + self.dried_um

    def visible_mask(self) -> np.ndarray:
        """(n, n) bool: cells whose ink is at least `visible_thickness_um` thick (the true ink mask)."""
        return self.thickness_um >= self.config.visible_thickness_um

    def true_coverage_mm2(self) -> float:
        """Area of the plate face covered by visible ink (mm²)."""
        return float(np.count_nonzero(self.visible_mask())) * self.cell_mm ** 2

    def true_alpha_pct(self, initial: float | None = None) -> float:
        """The paper's wiped area α = 100 · (1 - area_now / area_initial) (%), from the field's visible areas.

        Args:
            initial: the visible area before wiping (mm²); None uses `initial_coverage_mm2`. Smearing can spread
                ink over clean glass, so α can be negative; it is not clipped.
        """
        area0 = self.initial_coverage_mm2 if initial is None else float(initial)
        if not (np.isfinite(area0) and area0 > 0):
            raise ValueError(f"initial = {initial!r}: must be a positive visible area in mm²")
        return 100.0 * (1.0 - self.true_coverage_mm2() / area0)

    def volume_mm3(self) -> float:
        """Ink on the plate, loose + dried (mm³)."""
        return float(self.thickness_um.sum()) * 1e-3 * self.cell_mm ** 2

    def copy(self) -> "InkField":
        """An independent copy (same stain, same removal state)."""
        other = object.__new__(InkField)
        other.__dict__.update(self.__dict__)
        other.loose_um = self.loose_um.copy()
        other.dried_um = self.dried_um.copy()
        return other

    def cell_centres_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """Plate x of each column and plate y of each row (mm), per docs/CONTRACTS.md."""
        idx = np.arange(self.n) + 0.5
        return -self.plate_size_mm / 2 + idx * self.cell_mm, self.plate_size_mm / 2 - idx * self.cell_mm

    # ------------------------------------------------------------------------------------------ rendering

    def opacity(self) -> np.ndarray:
        """(n, n) decal opacity 0..1: 1 - exp(-thickness / optical_thickness_um); exactly 0 where clean."""
        return 1.0 - np.exp(-self.thickness_um / self.config.optical_thickness_um)

    def rgba_texture(self) -> np.ndarray:
        """(n, n, 4) uint8 RGBA decal of the ink: INK_RGB, alpha = 255 · opacity (floored), 0 where clean.

        Row 0 is the plate's top edge, as docs/CONTRACTS.md asks of an uploaded texture. MuJoCo draws transparent
        geoms twice, so an alpha a shows as 1 - (1 - a)²; the scene may pre-compensate.
        """
        rgba = np.empty((self.n, self.n, 4), dtype=np.uint8)
        rgba[..., :3] = INK_RGB
        rgba[..., 3] = np.floor(255.0 * self.opacity()).astype(np.uint8)
        return rgba

    # ------------------------------------------------------------------------------------------ removal

    def wipe(self, contact_points_plate_mm, normal_forces_n, sliding_velocities_mm_s, patch_half_size_mm,
             dt_s: float) -> float:
        """Remove ink under the pad's contact points during one time step; return the volume lifted (mm³).

        Each contact point k presses a rectangle of the pad, axis-aligned in the plate frame, centred on it with
        half-sizes `patch_half_size_mm`, at the uniform pressure F_k / area (the rectangles of several points may
        overlap; their pressures add, so the total force is kept). A cell under the union loses
        k · (p - p_pickup)+ / p · Σ_k p_k |v_k| · dt of ink (Preston), loose film first; a share
        `smear_fraction` of what each point lifts is laid back down over a strip `smear_width_mm` wide behind its
        rectangle (opposite to v_k). Only the bounding window of the rectangles is touched.

        Args:
            contact_points_plate_mm: (K, 2) contact positions, plate x, y (mm).
            normal_forces_n: (K,) normal force at each point (N, >= 0).
            sliding_velocities_mm_s: (K, 2) velocity of the pad relative to the plate at each point, plate x, y
                (mm/s); the normal component is dropped by the caller.
            patch_half_size_mm: (2,) half-sizes of each point's pad rectangle along plate x and y (mm, > 0).
            dt_s: the time step (s, >= 0).
        """
        points, forces, vel, half = _check_wipe_args(contact_points_plate_mm, normal_forces_n,
                                                     sliding_velocities_mm_s, patch_half_size_mm, dt_s)
        speed = np.hypot(vel[:, 0], vel[:, 1])
        keep = (forces > 0) & (speed > 0)
        if dt_s == 0 or not keep.any():
            return 0.0
        r0, r1, c0, c1, cells, on = self._rects(points, half)
        keep &= on
        if not keep.any():
            return 0.0
        points, forces, vel, speed = points[keep], forces[keep], vel[keep], speed[keep]
        r0, r1, c0, c1, cells = r0[keep], r1[keep], c0[keep], c1[keep], cells[keep]
        pressure_kpa = forces / (cells * self.cell_mm ** 2) * KPA_PER_N_PER_MM2
        direction = vel / speed[:, None]
        strip = ink_kernels.smear_strips(points, np.ascontiguousarray(np.broadcast_to(half, points.shape)), direction,
                                         self.n, self.cell_mm, self.plate_size_mm, self.config.smear_width_mm)
        live = (strip[0] <= strip[1]) & (strip[2] <= strip[3])
        wr0, wr1 = min(r0.min(), strip[0][live].min(initial=r0.min())), max(r1.max(), strip[1][live].max(initial=0))
        wc0, wc1 = min(c0.min(), strip[2][live].min(initial=c0.min())), max(c1.max(), strip[3][live].max(initial=0))
        shape = (wr1 - wr0 + 1, wc1 - wc0 + 1)
        local = (r0 - wr0, r1 - wr0, c0 - wc0, c1 - wc0)
        p_map = _paint_rects(shape, *local, pressure_kpa)
        pv_map = _paint_rects(shape, *local, pressure_kpa * speed)
        window = (slice(wr0, wr1 + 1), slice(wc0, wc1 + 1))
        lifted_um = self._remove(window, p_map, pv_map, dt_s)
        lifted_mm3 = float(lifted_um.sum()) * 1e-3 * self.cell_mm ** 2
        self.lifted_volume_mm3 += lifted_mm3
        if self.config.smear_fraction > 0 and lifted_mm3 > 0:
            share = np.divide(lifted_um, pv_map, out=np.zeros(shape), where=pv_map > 0)
            per_point_um_cells = _rect_sums(share, *local) * pressure_kpa * speed  # µm · cells lifted per point
            self._smear(strip, (wr0, wc0), window, shape, per_point_um_cells)
        return lifted_mm3

    # ------------------------------------------------------------------------------------------ tiles

    def tile_bounds(self, centres_plate_mm, patch_half_size_mm):
        """Cell ranges of axis-aligned tiles (clipped to the plate, inclusive; empty: lo > hi), their unclipped cell
        counts and whether they touch the plate: (r0, r1, c0, c1, cells, on), each (K,).

        Args:
            centres_plate_mm: (K, 2) tile centres, plate x, y (mm).
            patch_half_size_mm: (2,) or (K, 2) half-sizes along plate x and y (mm, > 0).
        """
        points = np.ascontiguousarray(np.asarray(centres_plate_mm, dtype=float).reshape(-1, 2))
        half = np.ascontiguousarray(np.broadcast_to(np.asarray(patch_half_size_mm, dtype=float), points.shape))
        return ink_kernels.tile_bounds(points, half, self.n, self.cell_mm, self.plate_size_mm)  # compiled

    def preston_depth_um(self, normal_forces_n, cells, sliding_mm) -> np.ndarray:
        """Preston's removal depth (µm of loose film) of tiles over one step: k (p - p_pickup)+ · s.

        Args:
            normal_forces_n: (K,) normal force carried by each tile (N, >= 0).
            cells: (K,) the tiles' unclipped cell counts (tile_bounds), so p = F / (cells · cell²).
            sliding_mm: (K,) sliding distance of each tile on the plate during the step (mm, >= 0).
        """
        cfg = self.config
        return ink_kernels.preston_depth(np.asarray(normal_forces_n, dtype=float), np.asarray(cells, dtype=float),
                                         np.asarray(sliding_mm, dtype=float), self.cell_mm ** 2,
                                         cfg.preston_k_um_per_kpa_mm, cfg.pickup_pressure_kpa, KPA_PER_N_PER_MM2)

    def step_tiles(self, xy_steps_mm, forces_n, previous_xy_mm, tile_half_mm):
        """The tiles a tick's physics steps remove under (InkLayer's store): every tuft that presses and slid from
        where it touched at the step before, in (step, tuft) order: their cell ranges r0, r1, c0, c1 (K,), Preston
        depths (K,) µm (0 off the plate) and unit sliding directions (K, 2), for `remove_tiles`. Compiled
        (sim/ink_kernels.step_tiles): tile_bounds' and preston_depth_um's values bit for bit.

        Args:
            xy_steps_mm: (S, T, 2) each step's tuft contact points, plate x, y (mm; NaN out of contact).
            forces_n: (S, T) their normal forces (N; 0 out of contact).
            previous_xy_mm: (T, 2) the points at the step before the first (NaN out of contact).
            tile_half_mm: (2,) a tuft's tile half-sizes along plate x and y (mm).
        """
        cfg = self.config
        return ink_kernels.step_tiles(xy_steps_mm, forces_n, previous_xy_mm, tile_half_mm, self.n, self.cell_mm,
                                      self.plate_size_mm, self.cell_mm ** 2, cfg.preston_k_um_per_kpa_mm,
                                      cfg.pickup_pressure_kpa, KPA_PER_N_PER_MM2)

    def remove_tiles(self, r0, r1, c0, c1, depth_um, directions) -> float:
        """Lift a Preston budget `depth_um` (µm, per tile, summed over any number of steps) under each tile, loose
        film first, the dried layer `dried_removal_ratio` times slower; lay `smear_fraction` of what each tile lifts
        behind it (opposite to its unit sliding `directions` (K, 2), plate frame). Returns the volume lifted (mm³).

        Budgets add: removing b1 then b2 under a cell lifts exactly what b1 + b2 at once does, so a caller may sum a
        tile's per-physics-step depths while it covers the same cells and slides the same way, and apply them once.
        """
        r0, r1, c0, c1 = (np.asarray(v, dtype=np.int64).reshape(-1) for v in (r0, r1, c0, c1))
        depth = np.asarray(depth_um, dtype=float).reshape(-1)
        direction = np.asarray(directions, dtype=float).reshape(-1, 2)
        cfg = self.config
        # Compiled (sim/ink_kernels.py): every control tick in contact, the numpy form's values bit for bit.
        kept, window, local, depth_k, strip, budget, lifted_um = ink_kernels.lift_tiles(
            r0, r1, c0, c1, depth, direction, self.loose_um, self.dried_um, self.n, self.cell_mm, self.plate_size_mm,
            cfg.smear_width_mm, cfg.dried_removal_ratio)
        if kept == 0:
            return 0.0
        lifted_mm3 = float(lifted_um.sum()) * 1e-3 * self.cell_mm ** 2
        self.lifted_volume_mm3 += lifted_mm3
        if cfg.smear_fraction > 0 and lifted_mm3 > 0:
            layer = ink_kernels.smear_tiles(self.loose_um, window, local, depth_k, strip, budget, lifted_um,
                                            cfg.smear_fraction)
            h, w = lifted_um.shape
            self.smeared_volume_mm3 += float(layer[:h, :w].sum()) * 1e-3 * self.cell_mm ** 2
        return lifted_mm3

    def _remove(self, window, p_map, pv_map, dt_s) -> np.ndarray:
        """Apply Preston's law in the window; return the thickness lifted per cell (µm)."""
        cfg = self.config
        efficiency = np.divide(np.maximum(p_map - cfg.pickup_pressure_kpa, 0.0), p_map,
                               out=np.zeros_like(p_map), where=p_map > 0)
        return self._remove_budget(window, cfg.preston_k_um_per_kpa_mm * efficiency * pv_map * dt_s)

    def _remove_budget(self, window, budget) -> np.ndarray:
        """Lift a removal budget (µm per cell) in the window, loose film first; return what was lifted (µm)."""
        cfg = self.config
        loose = self.loose_um[window]
        dried = self.dried_um[window]
        from_loose = np.minimum(loose, budget)
        from_dried = np.minimum(dried, (budget - from_loose) * cfg.dried_removal_ratio)
        loose -= from_loose
        dried -= from_dried
        return from_loose + from_dried

    def _smear(self, strip, origin, window, shape, per_point_um_cells) -> None:
        """Lay `smear_fraction` of each point's lifted ink uniformly over its strip (loose film)."""
        s0, s1, t0, t1 = strip
        cells = np.maximum(s1 - s0 + 1, 0) * np.maximum(t1 - t0 + 1, 0)
        deposit = np.where(cells > 0, self.config.smear_fraction * per_point_um_cells / np.maximum(cells, 1), 0.0)
        wr0, wc0 = origin
        layer = _paint_rects(shape, s0 - wr0, s1 - wr0, t0 - wc0, t1 - wc0, deposit)
        self.loose_um[window] += layer
        self.smeared_volume_mm3 += float(layer.sum()) * 1e-3 * self.cell_mm ** 2

    def _index_bounds(self, lo_x, hi_x, lo_y, hi_y):
        """Inclusive row/col ranges of the cells whose centres lie in [lo_x, hi_x] x [lo_y, hi_y] (unclipped)."""
        half, cell = self.plate_size_mm / 2, self.cell_mm
        c0 = np.ceil((lo_x + half) / cell - 0.5 - 1e-9).astype(int)
        c1 = np.floor((hi_x + half) / cell - 0.5 + 1e-9).astype(int)
        r0 = np.ceil((half - hi_y) / cell - 0.5 - 1e-9).astype(int)
        r1 = np.floor((half - lo_y) / cell - 0.5 + 1e-9).astype(int)
        # A rectangle narrower than a cell still covers the cell under its centre.
        c1, r1 = np.maximum(c1, c0), np.maximum(r1, r0)
        return r0, r1, c0, c1

    def _rects(self, points, half):
        """Cell ranges of the pad rectangles clipped to the plate, their unclipped cell counts, and which touch it.

        A rectangle hanging over the plate's edge keeps its full area for the pressure: the overhang presses air.
        """
        r0, r1, c0, c1 = self._index_bounds(points[:, 0] - half[0], points[:, 0] + half[0],
                                            points[:, 1] - half[1], points[:, 1] + half[1])
        cells = ((r1 - r0 + 1) * (c1 - c0 + 1)).astype(float)
        clipped = self._clip(r0, r1, c0, c1)
        on = (clipped[0] <= clipped[1]) & (clipped[2] <= clipped[3])
        return (*clipped, cells, on)

    def _clip(self, r0, r1, c0, c1):
        """Clip inclusive ranges to the grid; a range wholly off it comes out empty (lo > hi)."""
        n = self.n
        # np.minimum/np.maximum: np.clip's values on ints, without its per-call overflow checks (every control tick)
        return (np.minimum(np.maximum(r0, 0), n), np.minimum(np.maximum(r1, -1), n - 1),
                np.minimum(np.maximum(c0, 0), n), np.minimum(np.maximum(c1, -1), n - 1))


# ---------------------------------------------------------------------------------------------- helpers


def _check_stain_on_plate(config: InkConfig, plate_size_mm: float) -> None:
    half = plate_size_mm / 2.0
    for name, centre, extent in (("centre_x_mm", config.centre_x_mm, config.length_mm),
                                 ("centre_y_mm", config.centre_y_mm, config.width_mm)):
        if abs(centre) + extent / 2.0 > half:
            raise ValueError(f"config.{name} = {centre!r}: the stain ({extent} mm across) must lie on the "
                             f"{plate_size_mm} mm plate: |centre| <= {half - extent / 2.0:g} mm")


def _check_wipe_args(points, forces, vel, half, dt_s):
    points = np.asarray(points, dtype=float).reshape(-1, 2) if np.size(points) else np.zeros((0, 2))
    forces = np.atleast_1d(np.asarray(forces, dtype=float))
    vel = np.asarray(vel, dtype=float).reshape(-1, 2) if np.size(vel) else np.zeros((0, 2))
    half = np.asarray(half, dtype=float)
    if np.size(forces) == 0:
        forces = np.zeros(0)
    if forces.ndim != 1 or forces.shape[0] != points.shape[0]:
        raise ValueError(f"normal_forces_n has shape {np.shape(forces)}: must be ({points.shape[0]},), "
                         f"one per contact point")
    if vel.shape != points.shape:
        raise ValueError(f"sliding_velocities_mm_s has shape {vel.shape}: must be {points.shape}, like the points")
    if not (np.isfinite(points).all() and np.isfinite(forces).all() and np.isfinite(vel).all()):
        raise ValueError("contact_points_plate_mm, normal_forces_n and sliding_velocities_mm_s must be finite")
    if (forces < 0).any():
        raise ValueError(f"normal_forces_n = {forces[forces < 0][:3]}...: a contact cannot pull (N >= 0)")
    if half.shape != (2,) or not (np.isfinite(half).all() and (half > 0).all()):
        raise ValueError(f"patch_half_size_mm = {half!r}: must be two positive half-sizes (x, y) in mm")
    if not (np.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s = {dt_s!r}: must be a time step >= 0 s")
    return points, forces, vel, half


def _paint_rects(shape, r0, r1, c0, c1, values) -> np.ndarray:
    """Sum of constant `values` over inclusive cell rectangles, by a 2D difference array (compiled)."""
    h, w = shape
    as_int = [np.asarray(v, dtype=np.int64).reshape(-1) for v in (r0, r1, c0, c1)]
    values = np.broadcast_to(np.asarray(values, dtype=float), as_int[0].shape)
    return ink_kernels.paint_rects_table(h, w, *as_int, np.ascontiguousarray(values))[:h, :w]


def _rect_sums(a, r0, r1, c0, c1) -> np.ndarray:
    """Sums of `a` over inclusive cell rectangles, by a summed-area table (compiled)."""
    return ink_kernels.rect_sums(np.ascontiguousarray(a, dtype=float),
                                 *(np.asarray(v, dtype=np.int64).reshape(-1) for v in (r0, r1, c0, c1)))


def _smooth_noise(rng: np.random.Generator, shape, sigma_cells) -> np.ndarray:
    """Zero-mean, unit-std Gaussian-filtered white noise (sigma per axis, in cells)."""
    field = ndimage.gaussian_filter(rng.standard_normal(shape), sigma_cells, mode="wrap")
    return (field - field.mean()) / max(field.std(), 1e-12)


def paint_stain(n: int, cell_mm: float, cfg: InkConfig, rng: np.random.Generator):
    """Draw a hand-painted stain: (loose_um, dried_um), each (n, n) in the plate-face layout.

    Only a window around the stain is drawn; the rest of the face is clean.
    """
    size = n * cell_mm
    margin = 4.0 * cfg.edge_roughness_mm + 4.0 * cell_mm
    x = -size / 2 + (np.arange(n) + 0.5) * cell_mm
    y = size / 2 - (np.arange(n) + 0.5) * cell_mm
    cols = np.flatnonzero(np.abs(x - cfg.centre_x_mm) <= cfg.length_mm / 2 + margin)
    rows = np.flatnonzero(np.abs(y - cfg.centre_y_mm) <= cfg.width_mm / 2 + margin)
    u = x[cols][None, :] - cfg.centre_x_mm   # along the stain (mm)
    w = y[rows][:, None] - cfg.centre_y_mm   # across it (mm)
    shape = (rows.size, cols.size)
    mask = _stain_outline(u, w, cfg, rng)
    loose = cfg.film_thickness_um * _stroke_density(u, w, shape, cell_mm, cfg, rng) * mask
    dried = _dried_layer(mask, shape, cell_mm, cfg, rng)
    loose_full, dried_full = np.zeros((n, n)), np.zeros((n, n))
    loose_full[np.ix_(rows, cols)] = loose
    dried_full[np.ix_(rows, cols)] = dried
    return loose_full, dried_full


def _wobble(rng, coord_mm, amplitude_mm, correlation_mm) -> np.ndarray:
    """A smooth random 1D offset along `coord_mm` (mm): a few sinusoids, std `amplitude_mm`."""
    freq = rng.uniform(0.25, 1.0, 6) / correlation_mm
    phase = rng.uniform(0, 2 * np.pi, 6)
    weight = rng.uniform(0.5, 1.0, 6)
    wave = (weight[:, None] * np.sin(2 * np.pi * freq[:, None] * coord_mm.ravel()[None, :] + phase[:, None])).sum(0)
    return amplitude_mm * wave / np.sqrt(0.5 * (weight ** 2).sum())


def _stain_outline(u, w, cfg: InkConfig, rng) -> np.ndarray:
    """The painted region: wobbly long edges, rounded wobbly ends, a few dry-brush nicks at the border."""
    a = cfg.edge_roughness_mm
    top = cfg.width_mm / 2 + _wobble(rng, u, a, 12.0).reshape(u.shape)
    bottom = -cfg.width_mm / 2 + _wobble(rng, u, a, 12.0).reshape(u.shape)
    left = -cfg.length_mm / 2 + _wobble(rng, w, 1.5 * a, 6.0).reshape(w.shape)
    right = cfg.length_mm / 2 + _wobble(rng, w, 1.5 * a, 6.0).reshape(w.shape)
    mid, half_w = (top + bottom) / 2, np.maximum((top - bottom) / 2, 0.5)
    along = np.where(u < 0, u / np.minimum(left, -1.0), u / np.maximum(right, 1.0))  # 1 at the ends
    across = (w - mid) / half_w
    inside = along ** 12 + across ** 2 <= 1.0
    nicks = _smooth_noise(rng, inside.shape, 1.0) > 1.5
    border = inside & ~ndimage.binary_erosion(inside, iterations=2)
    return inside & ~(border & nicks)


def _stroke_density(u, w, shape, cell_mm, cfg: InkConfig, rng) -> np.ndarray:
    """Relative film thickness (median about 1): overlapping strokes, bristle streaks along x, grain."""
    strokes = 3
    offsets = (np.arange(strokes) - (strokes - 1) / 2) * cfg.width_mm / strokes + rng.normal(0, 1.0, strokes)
    sigma_w = cfg.width_mm / strokes * 0.7
    direction = rng.choice([-1.0, 1.0], strokes)
    density = np.zeros(shape)
    for k in range(strokes):
        load = 1.25 - 0.5 * (direction[k] * u / cfg.length_mm + 0.5)          # brush unloads along the stroke
        density += load * np.exp(-0.5 * ((w - offsets[k]) / sigma_w) ** 2)
    density /= np.median(density)
    streaks = _smooth_noise(rng, shape, (0.6 / cell_mm, 15.0 / cell_mm))     # bristle lines along x
    grain = _smooth_noise(rng, shape, (1.0 / cell_mm, 1.0 / cell_mm))
    z = (0.8 * streaks + 0.6 * grain) / 1.0
    return np.clip(density, 0.35, None) * np.exp(cfg.density_variation * z)


def _dried_layer(mask, shape, cell_mm, cfg: InkConfig, rng) -> np.ndarray:
    """Dried-in ink (µm) over `dried_fraction` of the stain, in blobs and streaks (brush-stroke cores)."""
    if cfg.dried_fraction <= 0 or cfg.dried_thickness_um <= 0 or not mask.any():
        return np.zeros(shape)
    blobs = _smooth_noise(rng, shape, (2.0 / cell_mm, 6.0 / cell_mm))
    cut = np.quantile(blobs[mask], 1.0 - cfg.dried_fraction) if cfg.dried_fraction < 1 else -np.inf
    dried = mask & (blobs >= cut)
    variation = np.exp(0.2 * _smooth_noise(rng, shape, 1.0 / cell_mm))
    return cfg.dried_thickness_um * variation * dried


# ---------------------------------------------------------------------------------------------- the stand-in


def kinematic_round_trips(field: InkField, force_n: Callable[[np.ndarray], np.ndarray], *,
                          pad_mm=(60.0, 40.0), speed_mm_s: float = 50.0, round_trips: int = 3,
                          stroke_mm: float | None = None, line_y_mm: float | None = None,
                          dt_s: float = 0.02, points_per_axis=(3, 2)) -> None:
    """Wipe `field` with a flat pad driven kinematically along the stain's line (no robot, no MuJoCo).

    The pad (length along plate x, width along y, mm) slides at `speed_mm_s` back and forth over `stroke_mm`
    (default: stain length + pad length, so every stain cell is swept by the whole pad), centred on the stain at
    plate y = `line_y_mm` (default: the stain's centre line). Its normal force at stroke position s (mm, 0 at the
    start of the first forward pass) is `force_n(s)` (N), shared equally by a grid of points_per_axis contact
    points whose rectangles tile the pad, as MuJoCo's several contacts of a box pad would.
    """
    cfg = field.config
    if not (speed_mm_s > 0 and dt_s > 0 and round_trips >= 1):
        raise ValueError(f"speed_mm_s = {speed_mm_s}, dt_s = {dt_s}, round_trips = {round_trips}: must be > 0")
    length, width = pad_mm
    stroke = cfg.length_mm + length if stroke_mm is None else float(stroke_mm)
    y_line = cfg.centre_y_mm if line_y_mm is None else float(line_y_mm)
    nx, ny = points_per_axis
    half = np.array([length / (2 * nx), width / (2 * ny)])
    offsets = np.stack(np.meshgrid((np.arange(nx) + 0.5) * 2 * half[0] - length / 2,
                                   (np.arange(ny) + 0.5) * 2 * half[1] - width / 2), -1).reshape(-1, 2)
    steps = int(round(stroke / (speed_mm_s * dt_s)))
    s_pass = (np.arange(steps) + 0.5) * stroke / steps
    for _ in range(round_trips):
        for sign in (1.0, -1.0):
            s_all = s_pass if sign > 0 else stroke - s_pass
            forces = np.asarray(force_n(s_all), dtype=float) * np.ones_like(s_all)
            for s, f in zip(s_all, forces):
                centre = np.array([cfg.centre_x_mm - stroke / 2 + s, y_line])
                points = centre + offsets
                vel = np.tile([sign * speed_mm_s, 0.0], (len(offsets), 1))
                field.wipe(points, np.full(len(offsets), f / len(offsets)), vel, half, dt_s)


def unregulated_force_n(stroke_mm: float, lost_fraction: float = 0.3, peak_n: float = 12.0):
    """Stand-in force profile of an unregulated pad on a plane tilted against the line (e.g. by 5.8°).

    Moving along a straight line while the true plane recedes on one side, a compliant pad loses contact over the
    first `lost_fraction` of the stroke and then presses harder and harder: F rises linearly to `peak_n` at the
    far end. With tan(5.8°) = 0.10 and a 210 mm stroke the plane moves 15 mm over the contact stretch, so 12 N
    corresponds to an effective contact stiffness of about 0.8 N/mm.
    """
    start = lost_fraction * stroke_mm

    def force(s):
        s = np.asarray(s, dtype=float)
        return peak_n * np.clip((s - start) / max(stroke_mm - start, 1e-9), 0.0, 1.0) * (s >= start)

    return force


def regulated_force_n(band_n=(3.0, 8.0), period_mm: float = 40.0):
    """Stand-in force profile of the 3-8 N band regulator: F swings across the band (triangle wave in s)."""
    lo, hi = band_n

    def force(s):
        phase = np.abs(((np.asarray(s, dtype=float) / period_mm) % 1.0) * 2.0 - 1.0)
        return lo + (hi - lo) * phase

    return force
