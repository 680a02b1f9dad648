"""Index arrays of a MuJoCo model's rows (qpos, dofs, actuators, sensors) as slices where they can be.

The controller reads and writes the arm's rows at every physics step; a fancy index (an int array) copies and costs
microseconds each time, a slice is a view. The cell's arm comes first in the model, so its rows are contiguous.
"""

from __future__ import annotations

import numpy as np


def as_slice(indices) -> slice | np.ndarray:
    """`indices` as the slice they span when they are consecutive and ascending, else as an int array unchanged.

    Reading through either gives the same values; only a read through the slice is a view (copy it to keep it)."""
    indices = np.asarray(indices, dtype=int)
    if indices.ndim == 1 and indices.size and np.array_equal(indices, np.arange(indices[0], indices[0] + indices.size)):
        return slice(int(indices[0]), int(indices[0]) + indices.size)
    return indices
