"""np.sum's order in compiled code: a kernel that must give numpy's sum bit for bit sums as numpy does.

numpy sums a contiguous float64 run pairwise: below 8 values one after another from 0.0, up to 128 values in eight
running sums (every eighth value each) added as ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)) before the rest
one by one, beyond that in halves. tests/test_contact_kernels.py checks it against np.sum.
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, nogil=True, error_model="numpy")
def numpy_sum(values, start, n):
    """np.sum of the contiguous values[start:start + n], in its order; n <= 128 (a pad's contacts or a cone's
    edges: a dozen)."""
    if n < 8:
        total = 0.0
        for i in range(n):
            total += values[start + i]
        return total
    r0, r1, r2, r3 = values[start], values[start + 1], values[start + 2], values[start + 3]
    r4, r5, r6, r7 = values[start + 4], values[start + 5], values[start + 6], values[start + 7]
    i = 8
    while i < n - n % 8:
        b = start + i
        r0, r1, r2, r3 = r0 + values[b], r1 + values[b + 1], r2 + values[b + 2], r3 + values[b + 3]
        r4, r5, r6, r7 = r4 + values[b + 4], r5 + values[b + 5], r6 + values[b + 6], r7 + values[b + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        total += values[start + i]
        i += 1
    return total
