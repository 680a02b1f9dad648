"""The cross's angle search's inner loop, compiled (numba, cached beside this file): for each trial direction, how
concentrated the mask points' offsets normal to it are.

`cross._best_angle` tries ~150 directions a frame on up to 12 000 points. As numpy each direction took six passes
over the points (the projection, its minimum, the shift and scale, the integer cast, the bincount) and three small
array calls on its histogram; here it is two passes, for all the directions in one call. The histograms are integer
counts and the concentration is an exact integer of them, so the chosen direction is the numpy form's unless a
point's offset falls within a few ulps of a bin edge (a continuous dither puts one there about once in 10^13) or two
directions tie exactly: `np.argmax` then takes the first, where the numpy form's float sums broke the tie by their
rounding (ties came in 2 of the default trial's 864 searches, both broken alike; in the paper's 18-trial sweep one
tie went the other way and moved one frame's arm length by 0.2 px).
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, nogil=True, error_model="numpy")
def offset_concentrations(points, normals, bin_px):
    """(k,) float64, one per direction normals[a] (2,; unit length in the angle search): the sum of squares of the
    3-bin moving sum of the points' (n, 2) px histogram of offsets w = points @ normals[a], binned by bin_px from the
    smallest offset (the bins np.bincount(((w - w.min()) / bin_px).astype(int64)) gives; 9x the sum of squares of
    the histogram's 3-bin moving average, "same" size, zero beyond its ends). Exact: integer counts, below 2^53.
    bin_px > 0."""
    n, k = points.shape[0], normals.shape[0]
    extent = np.sqrt((points[:, 0].max() - points[:, 0].min()) ** 2 + (points[:, 1].max() - points[:, 1].min()) ** 2)
    longest = 0.0
    for a in range(k):
        longest = max(longest, np.sqrt(normals[a, 0] ** 2 + normals[a, 1] ** 2))
    # |w - w.min()| <= the points' diagonal times the longest normal (the loop below does not check its bounds); a
    # zero bin on each side, and a margin for rounding.
    counts = np.zeros(int(extent * longest / bin_px) + 4, np.int64)
    offsets = np.empty(n)
    out = np.empty(k)
    # Dividing by a power of two is multiplying by its inverse, exactly; the multiply is several times cheaper.
    exact_inverse = math.frexp(bin_px)[0] == 0.5
    per_px = 1.0 / bin_px
    for a in range(k):
        nx, ny = normals[a, 0], normals[a, 1]
        lo = np.inf
        for i in range(n):
            w = points[i, 0] * nx + points[i, 1] * ny
            offsets[i] = w
            if w < lo:
                lo = w
        counts[:] = 0
        top = 0
        for i in range(n):
            shifted = offsets[i] - lo
            b = int(shifted * per_px if exact_inverse else shifted / bin_px) + 1  # counts[0]: the zero before
            counts[b] += 1
            if b > top:
                top = b
        total = 0
        for b in range(1, top + 1):  # counts[top + 1] is 0: the zero after the last bin
            s = counts[b - 1] + counts[b] + counts[b + 1]
            total += s * s
        out[a] = total
    return out


def warm_up() -> float:
    """Load the concentrations for the argument types the angle search passes (compiling them on a machine's first
    run, a few seconds; from numba's cache after that). Returns wall s."""
    import time

    start = time.perf_counter()
    offset_concentrations(np.array([[0.0, 0.0], [3.0, 4.0]]), np.array([[0.0, 1.0]]), 2.0)
    return time.perf_counter() - start
