"""The compiled ink removal (sim/ink_kernels.py) gives the numpy forms' values bit for bit: the rectangles' paint
and sums, the tiles' cell ranges, Preston's depth, the tiles of a tick's stored steps and a whole removal with its
smear. The numpy forms below are the arithmetic the kernels replaced, kept here as their specification."""

from __future__ import annotations

import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.sim import ink_kernels
from wiper_sim.sim.ink import KPA_PER_N_PER_MM2, InkField


def _paint_numpy(shape, r0, r1, c0, c1, values):
    h, w = shape
    ok = (r0 <= r1) & (c0 <= c1)
    r0, r1, c0, c1, values = r0[ok], r1[ok], c0[ok], c1[ok], values[ok]
    idx = np.concatenate([r0 * (w + 1) + c0, r0 * (w + 1) + c1 + 1, (r1 + 1) * (w + 1) + c0,
                          (r1 + 1) * (w + 1) + c1 + 1])
    diff = np.bincount(idx, weights=np.concatenate([values, -values, -values, values]), minlength=(h + 1) * (w + 1))
    return diff.reshape(h + 1, w + 1).cumsum(0).cumsum(1)[:h, :w]


def _rect_sums_numpy(a, r0, r1, c0, c1):
    table = np.zeros((a.shape[0] + 1, a.shape[1] + 1))
    table[1:, 1:] = a.cumsum(0).cumsum(1)
    return table[r1 + 1, c1 + 1] - table[r0, c1 + 1] - table[r1 + 1, c0] + table[r0, c0]


def _bounds_numpy(lo_x, hi_x, lo_y, hi_y, n, cell, size):
    half = size / 2
    c0 = np.ceil((lo_x + half) / cell - 0.5 - 1e-9).astype(int)
    c1 = np.maximum(np.floor((hi_x + half) / cell - 0.5 + 1e-9).astype(int), c0)
    r0 = np.ceil((half - hi_y) / cell - 0.5 - 1e-9).astype(int)
    r1 = np.maximum(np.floor((half - lo_y) / cell - 0.5 + 1e-9).astype(int), r0)
    return (np.minimum(np.maximum(r0, 0), n), np.minimum(np.maximum(r1, -1), n - 1),
            np.minimum(np.maximum(c0, 0), n), np.minimum(np.maximum(c1, -1), n - 1))


def _tile_bounds_numpy(points, half, n, cell, size):
    size2 = size / 2
    lo = np.ceil(np.column_stack([points[:, 0] - half[:, 0] + size2, size2 - points[:, 1] - half[:, 1]]) / cell
                 - 0.5 - 1e-9).astype(int)
    hi = np.floor(np.column_stack([points[:, 0] + half[:, 0] + size2, size2 - points[:, 1] + half[:, 1]]) / cell
                  - 0.5 + 1e-9).astype(int)
    hi = np.maximum(hi, lo)
    cells = np.prod(hi - lo + 1, axis=1).astype(float)
    lo, hi = np.minimum(np.maximum(lo, 0), n), np.maximum(np.minimum(hi, n - 1), -1)
    return lo[:, 1], hi[:, 1], lo[:, 0], hi[:, 0], cells, (lo <= hi).all(axis=1)


def _preston_numpy(cfg, cell, force, cells, sliding):
    pressure = force / (cells * cell ** 2) * KPA_PER_N_PER_MM2
    return cfg.preston_k_um_per_kpa_mm * np.maximum(pressure - cfg.pickup_pressure_kpa, 0.0) * sliding


def _remove_tiles_numpy(field, r0, r1, c0, c1, depth, direction):
    """InkField.remove_tiles as numpy: (lifted mm³, smeared mm³), the field's grids changed in place."""
    cfg, cell, size, n = field.config, field.cell_mm, field.plate_size_mm, field.n
    keep = (depth > 0) & (r0 <= r1) & (c0 <= c1)
    if not keep.any():
        return 0.0, 0.0
    r0, r1, c0, c1, depth, direction = r0[keep], r1[keep], c0[keep], c1[keep], depth[keep], direction[keep]
    centres = np.column_stack([(c0 + c1 + 1) / 2.0 * cell - size / 2, size / 2 - (r0 + r1 + 1) / 2.0 * cell])
    half = np.column_stack([(c1 - c0 + 1), (r1 - r0 + 1)]) * cell / 2.0
    width, along = cfg.smear_width_mm, np.abs(direction)
    centre = centres - direction * (half + width / 2.0)
    strip_half = (1.0 - along) * half + along * (width / 2.0)
    strip = _bounds_numpy(centre[:, 0] - strip_half[:, 0], centre[:, 0] + strip_half[:, 0],
                          centre[:, 1] - strip_half[:, 1], centre[:, 1] + strip_half[:, 1], n, cell, size)
    live = (strip[0] <= strip[1]) & (strip[2] <= strip[3])
    wr0, wr1 = min(r0.min(), strip[0][live].min(initial=r0.min())), max(r1.max(), strip[1][live].max(initial=0))
    wc0, wc1 = min(c0.min(), strip[2][live].min(initial=c0.min())), max(c1.max(), strip[3][live].max(initial=0))
    shape = (wr1 - wr0 + 1, wc1 - wc0 + 1)
    local = (r0 - wr0, r1 - wr0, c0 - wc0, c1 - wc0)
    budget = _paint_numpy(shape, *local, depth)
    window = (slice(wr0, wr1 + 1), slice(wc0, wc1 + 1))
    loose, dried = field.loose_um[window], field.dried_um[window]
    from_loose = np.minimum(loose, budget)
    from_dried = np.minimum(dried, (budget - from_loose) * cfg.dried_removal_ratio)
    loose -= from_loose
    dried -= from_dried
    lifted_um = from_loose + from_dried
    lifted = float(lifted_um.sum()) * 1e-3 * cell ** 2
    if not (cfg.smear_fraction > 0 and lifted > 0):
        return lifted, 0.0
    share = np.divide(lifted_um, budget, out=np.zeros(shape), where=budget > 0)
    per_tile = _rect_sums_numpy(share, *local) * depth
    s0, s1, t0, t1 = strip
    cells = np.maximum(s1 - s0 + 1, 0) * np.maximum(t1 - t0 + 1, 0)
    deposit = np.where(cells > 0, cfg.smear_fraction * per_tile / np.maximum(cells, 1), 0.0)
    layer = _paint_numpy(shape, s0 - wr0, s1 - wr0, t0 - wc0, t1 - wc0, deposit)
    field.loose_um[window] += layer
    return lifted, float(layer.sum()) * 1e-3 * cell ** 2


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def _field(scenario):
    return InkField(scenario.plate.size_mm, scenario.mist.grid_mm, scenario.ink, np.random.default_rng(3))


def _tiles(field, rng, k):
    """k tiles around the stain, some off the plate, with depths (some 0) and unit directions (some axis-aligned)."""
    cfg = field.config
    points = np.column_stack([rng.normal(cfg.centre_x_mm, 0.4 * field.plate_size_mm, k),
                              rng.normal(cfg.centre_y_mm, 30.0, k)])
    r0, r1, c0, c1, cells, on = field.tile_bounds(points, [6.67, 7.5])
    depth = np.where(on, rng.exponential(0.3, k) * (rng.uniform(size=k) > 0.2), 0.0)
    angle = rng.uniform(0.0, 2.0 * np.pi, k)
    direction = np.column_stack([np.cos(angle), np.sin(angle)])
    direction[::4] = np.round(direction[::4])
    direction[::4] /= np.maximum(np.linalg.norm(direction[::4], axis=1), 1e-12)[:, None]
    return r0, r1, c0, c1, depth, direction


def test_paint_and_sums_of_rectangles_equal_numpy_bit_for_bit():
    rng = np.random.default_rng(0)
    for _ in range(200):
        h, w, k = rng.integers(1, 40), rng.integers(1, 40), rng.integers(0, 30)
        r0, c0 = rng.integers(0, h, k), rng.integers(0, w, k)
        r1, c1 = r0 + rng.integers(-2, 10, k), c0 + rng.integers(-2, 10, k)  # some empty
        r1, c1 = np.minimum(r1, h - 1), np.minimum(c1, w - 1)
        values = rng.normal(size=k)
        painted = ink_kernels.paint_rects_table(h, w, r0, r1, c0, c1, values)[:h, :w]
        expected = _paint_numpy((h, w), r0, r1, c0, c1, values)
        assert np.array_equal(painted, expected) and painted.sum() == expected.sum()
        live = (r0 <= r1) & (c0 <= c1)
        grid = rng.normal(size=(h, w))
        assert np.array_equal(ink_kernels.rect_sums(grid, r0[live], r1[live], c0[live], c1[live]),
                              _rect_sums_numpy(grid, r0[live], r1[live], c0[live], c1[live]))


def test_tile_bounds_and_preston_depth_equal_numpy_bit_for_bit(scenario):
    field, rng = _field(scenario), np.random.default_rng(1)
    for _ in range(300):
        k = rng.integers(0, 60)
        points = rng.normal(0.0, 0.6 * field.plate_size_mm, (k, 2))
        half = rng.uniform(0.1, 9.0, (k, 2))
        for got, expected in zip(field.tile_bounds(points, half),
                                 _tile_bounds_numpy(points, half, field.n, field.cell_mm, field.plate_size_mm)):
            assert got.dtype.kind == expected.dtype.kind and np.array_equal(got, expected)
        force, cells, sliding = rng.uniform(0, 3, k), rng.integers(1, 200, k).astype(float), rng.exponential(0.5, k)
        assert np.array_equal(field.preston_depth_um(force, cells, sliding),
                              _preston_numpy(field.config, field.cell_mm, force, cells, sliding))


def test_a_removal_with_its_smear_equals_numpy_bit_for_bit(scenario):
    compiled, plain, rng = _field(scenario), _field(scenario), np.random.default_rng(2)
    lifted_total = smeared_total = 0.0
    for call in range(400):
        tiles = _tiles(compiled, rng, rng.integers(0, 60))
        lifted, smeared = _remove_tiles_numpy(plain, *tiles)
        assert compiled.remove_tiles(*tiles) == lifted
        lifted_total, smeared_total = lifted_total + lifted, smeared_total + smeared
        assert np.array_equal(compiled.loose_um, plain.loose_um) and np.array_equal(compiled.dried_um, plain.dried_um)
    assert compiled.lifted_volume_mm3 == lifted_total > 1.0
    assert compiled.smeared_volume_mm3 == smeared_total > 0.1


def test_the_tiles_of_a_ticks_steps_equal_numpy_bit_for_bit(scenario):
    field, rng, cfg = _field(scenario), np.random.default_rng(4), scenario.ink
    steps, tufts, half = 5, 12, np.array([6.67, 7.5])
    for _ in range(200):
        xy = rng.normal(0.0, 60.0, (steps, tufts, 2))
        xy[rng.uniform(size=(steps, tufts)) < 0.3] = np.nan  # out of contact
        force = np.where(np.isnan(xy[..., 0]), 0.0, rng.uniform(0.0, 2.0, (steps, tufts)))
        force[rng.uniform(size=(steps, tufts)) < 0.1] = 0.0
        xy[1, 0] = xy[0, 0]  # a tuft that did not slide
        previous = rng.normal(0.0, 60.0, (tufts, 2))
        got = field.step_tiles(xy, force, previous, half)
        slide = xy - np.concatenate([previous[None], xy[:-1]])
        touching = (force > 0) & np.isfinite(slide).all(axis=2)
        slide, points, f = slide[touching], xy[touching], force[touching]
        dist = np.hypot(slide[:, 0], slide[:, 1])
        r0, r1, c0, c1, cells, on = _tile_bounds_numpy(points, np.broadcast_to(half, points.shape), field.n,
                                                       field.cell_mm, field.plate_size_mm)
        depth = np.where(on, _preston_numpy(cfg, field.cell_mm, f, cells, dist), 0.0)
        direction = np.divide(slide, dist[:, None], out=np.tile([1.0, 0.0], (len(dist), 1)), where=dist[:, None] > 0)
        for a, b in zip(got, (r0, r1, c0, c1, depth, direction)):
            assert np.array_equal(a, b)


def test_a_steps_tufts_are_stored_as_numpy_stores_them():
    rng = np.random.default_rng(5)
    steps, tufts = 5, 12
    compiled_xy, compiled_force = rng.normal(size=(steps, tufts, 2)), rng.normal(size=(steps, tufts))
    plain_xy, plain_force = compiled_xy.copy(), compiled_force.copy()
    for call in range(200):
        k, touching = call % steps, rng.integers(0, tufts + 1)
        idx = rng.permutation(tufts)[:touching]
        xy, force = rng.normal(0.0, 50.0, (touching, 2)), rng.uniform(0.0, 2.0, touching)
        total = ink_kernels.store_step(compiled_xy, compiled_force, k, idx, xy, force)
        plain_xy[k], plain_force[k] = np.nan, 0.0
        plain_xy[k, idx], plain_force[k, idx] = xy, force
        assert total == (float(force.sum()) if touching else 0.0)
        assert np.array_equal(compiled_xy, plain_xy, equal_nan=True) and np.array_equal(compiled_force, plain_force)


def test_tiles_off_the_grid_or_of_unequal_counts_are_refused_with_a_clear_error(scenario):
    field = _field(scenario)
    one = [np.array([v], dtype=np.int64) for v in (10, 12, 10, 12)]
    with pytest.raises(ValueError, match="off the plate's grid"):
        field.remove_tiles(one[0], np.array([field.n]), one[2], one[3], [0.5], [[1.0, 0.0]])
    with pytest.raises(ValueError, match="must hold K tiles each"):
        field.remove_tiles(*one, [0.5, 0.5], [[1.0, 0.0]])
    with pytest.raises(ValueError, match="tuft index"):
        ink_kernels.store_step(np.zeros((5, 12, 2)), np.zeros((5, 12)), 0, np.array([12]), np.ones((1, 2)),
                               np.ones(1))
