"""wiper_sim.sim.indexing: a model's rows as slices where they are contiguous, and the same values either way."""

import numpy as np

from wiper_sim.sim.indexing import as_slice


def test_consecutive_rows_become_a_slice_reading_the_same_values():
    rows = np.array([3, 4, 5, 6])
    assert as_slice(rows) == slice(3, 7)
    data = np.arange(10.0) ** 2
    np.testing.assert_array_equal(data[as_slice(rows)], data[rows])


def test_gapped_unordered_or_empty_rows_stay_an_index_array():
    for rows in ([0, 2, 3], [5, 4, 3], [1, 1, 2], []):
        kept = as_slice(rows)
        assert isinstance(kept, np.ndarray) and kept.tolist() == list(rows)


def test_the_cells_arm_rows_are_slices():
    """The arm comes first in the cell's model, so the controller's per-step reads are views, not copies."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from wiper_sim.config import load_scenario
    from wiper_sim.sim.backend import SimBackend

    backend = SimBackend(load_scenario(None, []), with_ink=False)
    try:
        arm = backend.arm
        for rows in (arm._dofs, arm._qpos_rows, arm._act_rows, arm._torque_rows, arm.ik._qpos_rows):
            assert isinstance(rows, slice) and rows.stop - rows.start == 7
        assert (arm._dof0, arm._qpos0, arm._act0, arm._torque0) == (arm._dofs.start, arm._qpos_rows.start,
                                                                     arm._act_rows.start, arm._torque_rows.start)
    finally:
        backend.close()
