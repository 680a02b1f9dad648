"""The ink field's per-tick removal arithmetic, compiled (numba, cached beside this file).

A control tick in which the pad touches hands InkField.remove_tiles up to 60 tiles (12 tufts, 5 physics steps).
As numpy, their removal is ~180 calls on arrays of a few dozen values: ~300 µs a tick, more than the tick's five
physics steps in contact. Here it is three calls. Every value is the numpy form's bit for bit: the same operations
in the same order (the rectangles' difference array adds its corners as np.bincount adds its weights, in input
order; the prefix sums run as np.cumsum runs), and the two pairwise float sums a removal reports stay numpy's
(the callers sum what these return). tests/test_ink_kernels.py compares them with the numpy forms.

Grids are (rows, cols) float64 in the ink field's layout (sim/ink.py); cell ranges are inclusive int64 (empty:
lo > hi).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from wiper_sim.sim.numpy_sums import numpy_sum

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def paint_rects_table(h, w, r0, r1, c0, c1, values):
    """The sum of constant `values` (K,) over the inclusive rectangles (K,) of an (h, w) grid, as its (h + 1, w + 1)
    summed difference array: the grid is its [:h, :w] (a view, as numpy's form returns, which sums alike)."""
    stride = w + 1
    diff = np.zeros((h + 1) * stride)
    for k in range(r0.size):
        if r0[k] <= r1[k] and c0[k] <= c1[k] and (r0[k] < 0 or c0[k] < 0 or r1[k] >= h or c1[k] >= w):
            raise ValueError("paint_rects_table: a rectangle lies off the grid")
    # np.bincount's order: the four corner sets one after another, each in rectangle order.
    for k in range(r0.size):
        if r0[k] <= r1[k] and c0[k] <= c1[k]:
            diff[r0[k] * stride + c0[k]] += values[k]
    for k in range(r0.size):
        if r0[k] <= r1[k] and c0[k] <= c1[k]:
            diff[r0[k] * stride + c1[k] + 1] += -values[k]
    for k in range(r0.size):
        if r0[k] <= r1[k] and c0[k] <= c1[k]:
            diff[(r1[k] + 1) * stride + c0[k]] += -values[k]
    for k in range(r0.size):
        if r0[k] <= r1[k] and c0[k] <= c1[k]:
            diff[(r1[k] + 1) * stride + c1[k] + 1] += values[k]
    table = diff.reshape(h + 1, stride)
    for i in range(1, h + 1):  # cumsum(0), then cumsum(1)
        for j in range(stride):
            table[i, j] = table[i - 1, j] + table[i, j]
    for i in range(h + 1):
        for j in range(1, stride):
            table[i, j] = table[i, j - 1] + table[i, j]
    return table


@_jit
def rect_sums(a, r0, r1, c0, c1):
    """Sums (K,) of the (h, w) grid `a` over the inclusive rectangles (K,), by a summed-area table."""
    h, w = a.shape
    table = np.zeros((h + 1, w + 1))
    for j in range(w):
        table[1, j + 1] = a[0, j]
    for i in range(1, h):
        for j in range(w):
            table[i + 1, j + 1] = table[i, j + 1] + a[i, j]
    for i in range(1, h + 1):
        for j in range(1, w):
            table[i, j + 1] = table[i, j] + table[i, j + 1]
    out = np.empty(r0.size)
    for k in range(r0.size):
        out[k] = table[r1[k] + 1, c1[k] + 1] - table[r0[k], c1[k] + 1] - table[r1[k] + 1, c0[k]] + table[r0[k], c0[k]]
    return out


@_jit
def _tile_bounds_into(out_r0, out_r1, out_c0, out_c1, cells, on, k, px, py, hx, hy, n, cell, plate_size):
    """Entry k of InkField.tile_bounds for a tile centred at (px, py) mm with half-sizes (hx, hy) mm."""
    size = plate_size / 2
    lo_c = int(math.ceil((px - hx + size) / cell - 0.5 - 1e-9))
    lo_r = int(math.ceil((size - py - hy) / cell - 0.5 - 1e-9))
    hi_c = max(int(math.floor((px + hx + size) / cell - 0.5 + 1e-9)), lo_c)
    hi_r = max(int(math.floor((size - py + hy) / cell - 0.5 + 1e-9)), lo_r)
    cells[k] = float((hi_c - lo_c + 1) * (hi_r - lo_r + 1))
    lo_c, lo_r = min(max(lo_c, 0), n), min(max(lo_r, 0), n)
    hi_c, hi_r = max(min(hi_c, n - 1), -1), max(min(hi_r, n - 1), -1)
    out_r0[k], out_r1[k], out_c0[k], out_c1[k] = lo_r, hi_r, lo_c, hi_c
    on[k] = lo_c <= hi_c and lo_r <= hi_r


@_jit
def tile_bounds(points, half, n, cell, plate_size):
    """InkField.tile_bounds: for tiles centred at `points` (K, 2) mm with half-sizes `half` (K, 2) mm, their
    clipped inclusive cell ranges r0, r1, c0, c1 (K,) int64, unclipped cell counts (K,) and whether each is on
    the plate (K,) bool."""
    k_n = points.shape[0]
    r0, r1 = np.empty(k_n, dtype=np.int64), np.empty(k_n, dtype=np.int64)
    c0, c1 = np.empty(k_n, dtype=np.int64), np.empty(k_n, dtype=np.int64)
    cells, on = np.empty(k_n), np.empty(k_n, dtype=np.bool_)
    for k in range(k_n):
        _tile_bounds_into(r0, r1, c0, c1, cells, on, k, points[k, 0], points[k, 1], half[k, 0], half[k, 1], n, cell,
                          plate_size)
    return r0, r1, c0, c1, cells, on


@numba.vectorize(["float64(float64, float64, float64, float64, float64, float64, float64)"], cache=True)
def preston_depth(force, cells, sliding, cell_area, preston_k, pickup_kpa, kpa_per_n_mm2):
    """InkField.preston_depth_um (a ufunc; a scalar call inside the kernels): k (F / (cells · cell_area) · kPa per
    N/mm² - p_pickup)+ · s (µm)."""
    pressure = force / (cells * cell_area) * kpa_per_n_mm2
    excess = pressure - pickup_kpa
    return preston_k * (excess if excess > 0.0 or excess != excess else 0.0) * sliding


@_jit
def step_tiles(xy, force, prev_xy, half, n, cell, plate_size, cell_area, preston_k, pickup_kpa, kpa_per_n_mm2):
    """InkLayer.flush's tiles: for the stored steps' tuft points `xy` (S, T, 2) plate mm (NaN: out of contact)
    and forces (S, T) N, after `prev_xy` (T, 2), every tuft that presses and slid from a point it touched at the
    step before, in (step, tuft) order: its tile's cell ranges r0, r1, c0, c1 (K,), Preston depth (K,) µm (0 off
    the plate) and unit sliding direction (K, 2) ((1, 0) where it did not move)."""
    steps, tufts = force.shape
    if xy.shape[0] != steps or xy.shape[1] != tufts or prev_xy.shape[0] != tufts:
        raise ValueError("step_tiles: xy (S, T, 2), force (S, T) and prev_xy (T, 2) disagree on S or T")
    slide = np.empty((steps * tufts, 2))
    picked = np.empty(steps * tufts, dtype=np.int64)
    k_n = 0
    for s in range(steps):
        for t in range(tufts):
            x0, y0 = (prev_xy[t, 0], prev_xy[t, 1]) if s == 0 else (xy[s - 1, t, 0], xy[s - 1, t, 1])
            dx, dy = xy[s, t, 0] - x0, xy[s, t, 1] - y0
            if force[s, t] > 0 and math.isfinite(dx) and math.isfinite(dy):
                slide[k_n, 0], slide[k_n, 1] = dx, dy
                picked[k_n] = s * tufts + t
                k_n += 1
    r0, r1 = np.empty(k_n, dtype=np.int64), np.empty(k_n, dtype=np.int64)
    c0, c1 = np.empty(k_n, dtype=np.int64), np.empty(k_n, dtype=np.int64)
    cells, on = np.empty(k_n), np.empty(k_n, dtype=np.bool_)
    depth, direction = np.empty(k_n), np.empty((k_n, 2))
    for k in range(k_n):
        s, t = picked[k] // tufts, picked[k] % tufts
        _tile_bounds_into(r0, r1, c0, c1, cells, on, k, xy[s, t, 0], xy[s, t, 1], half[0], half[1], n, cell,
                          plate_size)
        dist = np.hypot(slide[k, 0], slide[k, 1])
        depth[k] = preston_depth(force[s, t], cells[k], dist, cell_area, preston_k, pickup_kpa,
                                 kpa_per_n_mm2) if on[k] else 0.0
        if dist > 0:
            direction[k, 0], direction[k, 1] = slide[k, 0] / dist, slide[k, 1] / dist
        else:
            direction[k, 0], direction[k, 1] = 1.0, 0.0
    return r0, r1, c0, c1, depth, direction


@_jit
def _minimum(a, b):
    return a if a < b or a != a else b


@_jit
def _strip_bounds(px, py, hx, hy, dx, dy, n, cell, half_plate, smear_width):
    """The clipped cell range (r0, r1, c0, c1) of the smear strip behind a tile centred at (px, py) mm with
    half-sizes (hx, hy) mm, sliding along the unit (dx, dy): behind it by half its length along the slide
    and half the strip's width, as wide as the tile across the slide and `smear_width` along it."""
    ax, ay = abs(dx), abs(dy)
    cx = px - dx * (hx + smear_width / 2.0)
    cy = py - dy * (hy + smear_width / 2.0)
    sx = (1.0 - ax) * hx + ax * (smear_width / 2.0)
    sy = (1.0 - ay) * hy + ay * (smear_width / 2.0)
    c0 = int(math.ceil(((cx - sx) + half_plate) / cell - 0.5 - 1e-9))
    c1 = int(math.floor(((cx + sx) + half_plate) / cell - 0.5 + 1e-9))
    r0 = int(math.ceil((half_plate - (cy + sy)) / cell - 0.5 - 1e-9))
    r1 = int(math.floor((half_plate - (cy - sy)) / cell - 0.5 + 1e-9))
    c1, r1 = max(c1, c0), max(r1, r0)
    return (min(max(r0, 0), n), min(max(r1, -1), n - 1), min(max(c0, 0), n), min(max(c1, -1), n - 1))


@_jit
def smear_strips(points, half, direction, n, cell, plate_size, smear_width):
    """The clipped cell ranges s0, s1, t0, t1 (K,) int64 of the smear strips behind rectangles centred at `points`
    (K, 2) mm with half-sizes `half` (K, 2) mm, sliding along the unit `direction` (K, 2)."""
    k_n = points.shape[0]
    out = np.empty((4, k_n), dtype=np.int64)
    for k in range(k_n):
        bounds = _strip_bounds(points[k, 0], points[k, 1], half[k, 0], half[k, 1], direction[k, 0], direction[k, 1],
                               n, cell, plate_size / 2, smear_width)
        for row in range(4):
            out[row, k] = bounds[row]
    return out[0], out[1], out[2], out[3]


@_jit
def lift_tiles(r0, r1, c0, c1, depth, direction, loose, dried, n, cell, plate_size, smear_width, dried_ratio):
    """InkField.remove_tiles up to its sums: the tiles with depth > 0 on the plate lift their budgets from the
    (n, n) `loose` and `dried` grids (in place, loose first). Returns (the tiles kept, their window (wr0, wr1, wc0,
    wc1), their cell ranges in it (4, K), their depths (K,) and smear strips (4, K) in plate cells, the window's
    budget table (paint_rects_table), the lifted µm (h, w))."""
    if not (r1.size == c0.size == c1.size == depth.size == direction.shape[0] == r0.size) or direction.shape[1] != 2:
        raise ValueError("remove_tiles: r0, r1, c0, c1, depth_um (K,) and directions (K, 2) must hold K tiles each")
    kept = np.flatnonzero((depth > 0) & (r0 <= r1) & (c0 <= c1))
    k_n = kept.size
    for i in range(k_n):
        k = kept[i]
        if r0[k] < 0 or c0[k] < 0 or r1[k] >= n or c1[k] >= n:
            raise ValueError("remove_tiles: a tile's cell range lies off the plate's grid (clip it: tile_bounds)")
    local = np.empty((4, k_n), dtype=np.int64)
    strip = np.empty((4, k_n), dtype=np.int64)
    depth_k = np.empty(k_n)
    if k_n == 0:
        return 0, np.zeros(4, dtype=np.int64), local, depth_k, strip, np.zeros((1, 1)), np.zeros((0, 0))
    half_plate = plate_size / 2
    wr0, wr1, wc0, wc1 = r0[kept[0]], r1[kept[0]], c0[kept[0]], c1[kept[0]]
    for i in range(k_n):
        k = kept[i]
        wr0, wr1, wc0, wc1 = min(wr0, r0[k]), max(wr1, r1[k]), min(wc0, c0[k]), max(wc1, c1[k])
    # The strips widen the window, each where it is not empty (np.min(initial=) of numpy's form).
    s_r0, s_r1, s_c0, s_c1 = wr0, 0, wc0, 0
    for i in range(k_n):
        k = kept[i]
        px = (c0[k] + c1[k] + 1) / 2.0 * cell - half_plate
        py = half_plate - (r0[k] + r1[k] + 1) / 2.0 * cell
        hx = (c1[k] - c0[k] + 1) * cell / 2.0
        hy = (r1[k] - r0[k] + 1) * cell / 2.0
        bounds = _strip_bounds(px, py, hx, hy, direction[k, 0], direction[k, 1], n, cell, half_plate, smear_width)
        for row in range(4):
            strip[row, i] = bounds[row]
        if bounds[0] <= bounds[1] and bounds[2] <= bounds[3]:
            s_r0, s_r1 = min(s_r0, bounds[0]), max(s_r1, bounds[1])
            s_c0, s_c1 = min(s_c0, bounds[2]), max(s_c1, bounds[3])
        depth_k[i] = depth[k]
    wr0, wr1, wc0, wc1 = min(wr0, s_r0), max(wr1, s_r1), min(wc0, s_c0), max(wc1, s_c1)
    for i in range(k_n):
        k = kept[i]
        local[0, i], local[1, i] = r0[k] - wr0, r1[k] - wr0
        local[2, i], local[3, i] = c0[k] - wc0, c1[k] - wc0
    h, w = wr1 - wr0 + 1, wc1 - wc0 + 1
    table = paint_rects_table(h, w, local[0], local[1], local[2], local[3], depth_k)
    lifted = np.empty((h, w))
    for i in range(h):
        for j in range(w):
            budget = table[i, j]
            from_loose = _minimum(loose[wr0 + i, wc0 + j], budget)
            from_dried = _minimum(dried[wr0 + i, wc0 + j], (budget - from_loose) * dried_ratio)
            loose[wr0 + i, wc0 + j] -= from_loose
            dried[wr0 + i, wc0 + j] -= from_dried
            lifted[i, j] = from_loose + from_dried
    window = np.array([wr0, wr1, wc0, wc1], dtype=np.int64)
    return k_n, window, local, depth_k, strip, table, lifted


@_jit
def smear_tiles(loose, window, local, depth_k, strip, table, lifted, smear_fraction):
    """InkField.remove_tiles' smear after lift_tiles (its returns): each tile lays `smear_fraction` of what it
    lifted uniformly over its strip, added to `loose` in place. Returns the laid layer's table (paint_rects_table:
    the layer is its [:h, :w])."""
    wr0, wc0 = window[0], window[2]
    h, w = lifted.shape
    share = np.zeros((h, w))
    for i in range(h):
        for j in range(w):
            if table[i, j] > 0:
                share[i, j] = lifted[i, j] / table[i, j]
    per_tile = rect_sums(share, local[0], local[1], local[2], local[3])
    k_n = depth_k.size
    deposit = np.empty(k_n)
    for i in range(k_n):
        per = per_tile[i] * depth_k[i]
        cells = max(strip[1, i] - strip[0, i] + 1, 0) * max(strip[3, i] - strip[2, i] + 1, 0)
        deposit[i] = smear_fraction * per / max(cells, 1) if cells > 0 else 0.0
    layer = paint_rects_table(h, w, strip[0] - wr0, strip[1] - wr0, strip[2] - wc0, strip[3] - wc0, deposit)
    for i in range(h):
        for j in range(w):
            loose[wr0 + i, wc0 + j] += layer[i, j]
    return layer


@_jit
def store_step(xy_steps, force_steps, k, idx, xy, force):
    """InkLayer._store_step's bookkeeping: step k's row of the tick's tuft points (S, T, 2) plate mm and forces
    (S, T) N set to NaN and 0, then to the touching tufts' (their indices `idx` (K,), distinct) points `xy` (K, 2)
    and forces (K,). Returns the step's total force (N, np.sum's order; 0.0 when none touches)."""
    tufts = force_steps.shape[1]
    if not 0 <= k < force_steps.shape[0] or xy.shape[0] != idx.size or force.size != idx.size:
        raise ValueError("store_step: step k outside the tick's rows, or idx, xy and force of different lengths")
    for j in range(idx.size):
        if not 0 <= idx[j] < tufts:
            raise ValueError("store_step: a tuft index outside the pad's tufts")
    for t in range(tufts):
        xy_steps[k, t, 0] = np.nan
        xy_steps[k, t, 1] = np.nan
        force_steps[k, t] = 0.0
    for j in range(idx.size):
        xy_steps[k, idx[j], 0] = xy[j, 0]
        xy_steps[k, idx[j], 1] = xy[j, 1]
        force_steps[k, idx[j]] = force[j]
    return numpy_sum(force, 0, force.size) if idx.size else 0.0


def warm_up() -> float:
    """Load (on a machine's first run: compile) the kernels for the types the ink field passes. Returns wall s."""
    import time

    start = time.perf_counter()
    grid = np.ones((8, 8))
    ranges = [np.array([1, 2], dtype=np.int64), np.array([3, 4], dtype=np.int64)]
    plan = lift_tiles(ranges[0], ranges[1], ranges[0], ranges[1], np.ones(2), np.array([[1.0, 0.0], [0.0, 1.0]]),
                      grid, grid.copy(), 8, 1.0, 8.0, 2.0, 0.05)
    smear_tiles(grid, *plan[1:], 0.1)
    rect_sums(grid, *ranges, *ranges)
    tile_bounds(np.zeros((2, 2)), np.ones((2, 2)), 8, 1.0, 8.0)
    smear_strips(np.zeros((2, 2)), np.ones((2, 2)), np.array([[1.0, 0.0], [0.0, 1.0]]), 8, 1.0, 8.0, 2.0)
    store_step(np.zeros((2, 3, 2)), np.zeros((2, 3)), 1, np.array([0, 2]), np.ones((2, 2)), np.ones(2))
    step_tiles(np.zeros((2, 3, 2)), np.ones((2, 3)), np.zeros((3, 2)), np.ones(2), 8, 1.0, 8.0, 1.0, 0.1, 1.0, 1e3)
    return time.perf_counter() - start
