"""Small dense solves for the loops that run at every physics step, bit for bit as numpy.linalg.solve.

`numpy.linalg.solve` spends 4-9 µs of a 6x6 solve in Python (shape checks, type promotion, an error-state context)
around one LAPACK gesv call; the controller and the IK solve several such systems every 2 ms step. `solve` calls the
gufunc numpy.linalg.solve itself calls, with the same arguments, so the result is the same to the last bit.

The one difference: a singular matrix gives NaN (numpy warns) instead of raising LinAlgError. Every caller here
solves a damped system (J Jᵀ + λ² I, λ > 0), which is never singular. Where numpy does not expose the gufunc
(a future numpy may move it), `solve` is numpy.linalg.solve.
"""

from __future__ import annotations

import numpy as np

try:  # the gufuncs behind numpy.linalg.solve (numpy >= 1.8 keeps them here)
    from numpy.linalg import _umath_linalg

    _SOLVE_VECTOR = _umath_linalg.solve1
    _SOLVE_MATRIX = _umath_linalg.solve
except (ImportError, AttributeError):  # pragma: no cover - depends on numpy's private layout
    _SOLVE_VECTOR = _SOLVE_MATRIX = None


def solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with a @ x = b, for a float64 (n, n) `a` and a float64 (n,) or (n, k) `b` (what numpy.linalg.solve gives)."""
    if _SOLVE_VECTOR is None or a.dtype != np.float64 or b.dtype != np.float64 or a.ndim != 2:
        return np.linalg.solve(a, b)
    if b.ndim == 1:
        return _SOLVE_VECTOR(a, b, signature="dd->d")
    return _SOLVE_MATRIX(a, b, signature="dd->d")
