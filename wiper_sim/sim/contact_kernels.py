"""The pad's contacts and the tool's true contact wrench read from MuJoCo's contact array, compiled (numba, cached
beside this file).

While the pad touches, PadContacts (sim/arm.py) reads the pad-plate contacts at every physics step: as numpy, a
dozen small calls (~25 µs a step, twice that in the loop, where mj_step leaves the caches cold). Here it is one
call on the bindings' own views of mjData.contact (strided into the struct array: nothing is copied to pass them)
and of efc_force. The values are numpy's bit for bit: a contact's normal force sums its pyramid's edge forces in
the order np.sum does (sim/numpy_sums.py).

The tool's true contact wrench (ground truth, every control tick of a wipe) calls MuJoCo's own mj_contactForce
for each contact, from the libmujoco the bindings loaded (sim/native_steps.py), and sums in the Python loop's
order; where that library is not loaded, SimArm keeps the loop.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import types

from wiper_sim.sim import native_steps  # loads libmujoco for compiled code (when it can)
from wiper_sim.sim.numpy_sums import numpy_sum

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
_mj_contactForce = types.ExternalFunction("mj_contactForce", types.void(types.uint64, types.uint64, types.int32,
                                                                        types.uint64))


@_jit
def pad_plate_contacts(geom, pos, efc_address, dim, efc_force, pad_side, pyramidal):
    """The pad-plate contacts among MuJoCo's (K,): their pad geom ids (int32), positions (K, 3) world m and normal
    forces (K,) N (>= 0), in MuJoCo's order. `geom` (ncon, 2), `pos` (ncon, 3), `efc_address` and `dim` (ncon,)
    are mjData.contact's fields, `pad_side` (ngeom, ngeom) int8 which of a pair's geoms is the pad's (-1: not a
    pad-plate pair). A pyramidal cone's normal force is the sum of its 2 (condim - 1) edge forces, an elliptic
    one's its first row (mj_contactForce's); a contact without constraint rows carries none."""
    ncon = geom.shape[0]
    picked = np.empty(ncon, dtype=np.int64)
    k_n = 0
    for i in range(ncon):
        if pad_side[geom[i, 0], geom[i, 1]] >= 0:
            picked[k_n] = i
            k_n += 1
    geoms = np.empty(k_n, dtype=np.int32)  # MuJoCo's own geom ids' type, as the bindings' views give them
    positions = np.empty((k_n, 3))
    force = np.empty(k_n)
    for k in range(k_n):
        i = picked[k]
        geoms[k] = geom[i, pad_side[geom[i, 0], geom[i, 1]]]
        for axis in range(3):
            positions[k, axis] = pos[i, axis]
        adr = efc_address[i]
        if adr < 0:
            f = 0.0
        elif pyramidal:
            f = numpy_sum(efc_force, adr, max(2 * (dim[i] - 1), 1))
        else:
            f = efc_force[adr]
        force[k] = f if f > 0.0 or f != f else 0.0  # np.maximum(f, 0.0)
    return geoms, positions, force


@_jit
def tool_contact_wrench(model_address, data_address, picked, tool_is_first, frame, pos, origin):
    """The sum over the contacts `picked` (K,) of the force on the tool (world frame, N) and its moment about
    `origin` (3,) world m (N·m), (6,). mj_contactForce gives the force geom1 exerts on geom2 in the contact frame
    (`frame` (ncon, 9), rows the contact axes); `tool_is_first` (K,) flips it where the tool is geom1. `pos`
    (ncon, 3) world m. Summed contact by contact, as SimArm's loop over the bindings sums."""
    buf = np.zeros(6)
    total = np.zeros(6)
    for k in range(picked.size):
        i = picked[k]
        _mj_contactForce(model_address, data_address, i, buf.ctypes.data)
        f0 = frame[i, 0] * buf[0] + frame[i, 3] * buf[1] + frame[i, 6] * buf[2]  # frame.T @ buf[:3]
        f1 = frame[i, 1] * buf[0] + frame[i, 4] * buf[1] + frame[i, 7] * buf[2]
        f2 = frame[i, 2] * buf[0] + frame[i, 5] * buf[1] + frame[i, 8] * buf[2]
        if tool_is_first[k]:
            f0, f1, f2 = -f0, -f1, -f2
        a0, a1, a2 = pos[i, 0] - origin[0], pos[i, 1] - origin[1], pos[i, 2] - origin[2]
        total[0] += f0
        total[1] += f1
        total[2] += f2
        total[3] += a1 * f2 - a2 * f1
        total[4] += a2 * f0 - a0 * f2
        total[5] += a0 * f1 - a1 * f0
    return total


def warm_up() -> float:
    """Load (on a machine's first run: compile) the reader for the views the bindings hand out: strided ones, and
    the contiguous ones of a single contact. Returns wall s."""
    import time

    import mujoco

    start = time.perf_counter()
    model = mujoco.MjModel.from_xml_string(native_steps.PROBE_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    side = np.zeros((model.ngeom, model.ngeom), dtype=np.int8)
    con = data.contact
    for rows in (slice(None), slice(0, 1)):
        pad_plate_contacts(con.geom[rows], con.pos[rows], con.efc_address[rows], con.dim[rows], data.efc_force, side,
                           True)
        if native_steps.library_loaded():
            picked = np.arange(data.ncon)[rows]
            tool_contact_wrench(model._address, data._address, picked, np.zeros(picked.size, dtype=bool),
                                con.frame[rows], con.pos[rows], np.zeros(3))
    return time.perf_counter() - start
