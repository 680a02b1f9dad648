"""Physics steps run from compiled code: MuJoCo's own mj_step called in a numba loop, with the arm's torque sensing
between the steps, for the steps in which nothing touches.

A control tick is five 2 ms physics steps, and each step is followed by the arm's sensing (sim/arm.py: the mass
matrix, the momentum observer, the low-pass). Called from Python, every step pays the bindings' call and the hook's
Python (~10 µs a step beside mj_step's ~25). Here the same C functions (mj_step, mj_fullM, from the libmujoco the
bindings loaded) and the same compiled sensing (sim/step_kernels.observe_step) run in one call a tick, so the
results are the Python path's bit for bit (tests/test_native_steps.py).

The loop stops after the first step that leaves a contact (mjData.ncon > 0): what a step with contacts does (the
pad's true force, the ink's wear) stays in Python, in the hooks' own code. It reads ncon from the mjData struct at
an offset found once a process by probing a small model (`field_offsets`); where the probe cannot find it
unambiguously, the native path is off and every step runs through the bindings.

One thing the bindings do that this path does not: they turn a MuJoCo error (mju_error) into a Python exception.
Called from here, MuJoCo's default handler prints the error and ends the process. In a step the error that can
arise is running out of the arena's memory, so the world runs its first tick through the bindings, a tick runs
natively only from a state without contacts and stops at the first step that makes one, and only while the most
memory any step has used (mjData.maxuse_arena + maxuse_stack) is under a quarter of the arena (`MEMORY_SHARE`;
the default cell uses ~7 kB of 14 MB without contacts). It is never used while a MuJoCo callback (mjcb_*) is
installed (checked when the arm is made).
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os

import llvmlite.binding as llvm_binding
import mujoco
import numba
import numpy as np
from numba import types

from wiper_sim.sim.step_kernels import ik_iteration, limited_step, observe_step


def _library_path() -> str:
    """The libmujoco shipped beside the bindings (the one their extension modules link to)."""
    candidates = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
    if not candidates:
        raise NativeUnavailable(f"no libmujoco.so* in {os.path.dirname(mujoco.__file__)}")
    return candidates[-1]


class NativeUnavailable(RuntimeError):
    """The native step path cannot be used here (the reason in the message); the bindings' path runs instead."""


def _load() -> str | None:
    """Load the library for compiled code; returns why not, or None. The dynamic loader hands back the library the
    bindings already hold, so the symbols below are the bindings' own functions, with MuJoCo's global state
    (callbacks, log handler) shared; its version must be the bindings' (the struct layouts are)."""
    try:
        path = _library_path()
        version = ctypes.CDLL(path).mj_version()
        if version != mujoco.mj_version():
            return f"{path} is MuJoCo {version}, the bindings are {mujoco.mj_version()}"
        llvm_binding.load_library_permanently(path)
    except (NativeUnavailable, RuntimeError, OSError, AttributeError) as error:
        return str(error)
    return None


_UNAVAILABLE: str | None = _load()

# Pointers pass as 64-bit integers (the MjModel's and MjData's `_address`, an array's .ctypes.data).
_mj_step = types.ExternalFunction("mj_step", types.void(types.uint64, types.uint64))
_mj_fullM = types.ExternalFunction("mj_fullM", types.void(types.uint64, types.uint64, types.uint64))
_mj_kinematics = types.ExternalFunction("mj_kinematics", types.void(types.uint64, types.uint64))
_mj_comPos = types.ExternalFunction("mj_comPos", types.void(types.uint64, types.uint64))
_mj_jacSite = types.ExternalFunction("mj_jacSite", types.void(types.uint64, types.uint64, types.uint64, types.uint64,
                                                              types.int32))

# Three spheres resting on a plane: a small model with contacts (pyramidal cones, condim 3 and 1).
PROBE_XML = """
<mujoco>
  <worldbody>
    <geom type="plane" size="1 1 0.1"/>
    <body pos="0 0 0.09"><freejoint/><geom type="sphere" size="0.1"/></body>
    <body pos="0.5 0 0.09"><freejoint/><geom type="sphere" size="0.1"/></body>
    <body pos="-0.5 0 0.09"><freejoint/><geom type="sphere" size="0.1" condim="1"/></body>
  </worldbody>
</mujoco>
"""
_CHUNK = 1024  # bytes read at a time while looking for the end of mjData's scalar header
MEMORY_SHARE = 0.25  # of the arena: a state whose steps have used more than this is stepped through the bindings


def memory_headroom(data: mujoco.MjData) -> bool:
    """Whether every step so far used under MEMORY_SHARE of the arena (stack and arena allocations together)."""
    return data.maxuse_arena + data.maxuse_stack < MEMORY_SHARE * data.narena


@functools.lru_cache(maxsize=1)
def field_offsets() -> tuple[int, int]:
    """Byte offsets in mjData of `ncon` (int32) and `time` (float64), found on a probe model: ncon is where the
    five int32 values ncon, ne, nf, nl, nefc lie in a row, time where a set value lies; each must be found exactly
    once before the first array pointer (qpos). Raises NativeUnavailable otherwise."""
    if _UNAVAILABLE is not None:
        raise NativeUnavailable(_UNAVAILABLE)
    model = mujoco.MjModel.from_xml_string(PROBE_XML)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    data.time = 1234.5678901234567
    sizes = (data.ncon, data.ne, data.nf, data.nl, data.nefc)
    if sizes[0] < 2 or len(set(sizes)) < 3:
        raise NativeUnavailable(f"the probe model gave sizes {sizes}: not distinctive enough to find ncon")
    qpos_pointer = np.uint64(data.qpos.ctypes.data).tobytes()
    header = b""
    while qpos_pointer not in header:
        if len(header) > 4 * 1024 * 1024:
            raise NativeUnavailable("mjData's qpos pointer not found in its first 4 MiB")
        header += ctypes.string_at(data._address + len(header), _CHUNK)
    header = header[:header.index(qpos_pointer)]
    ints = np.frombuffer(header[:len(header) // 4 * 4], dtype=np.int32)
    pattern = np.array(sizes, dtype=np.int32)
    runs = [i for i in np.flatnonzero(ints == pattern[0]) if np.array_equal(ints[i:i + 5], pattern)]
    doubles = np.frombuffer(header[:len(header) // 8 * 8], dtype=np.float64)
    times = np.flatnonzero(doubles == data.time)
    if len(runs) != 1 or len(times) != 1:
        raise NativeUnavailable(f"mjData's ncon / time not found once each in its header ({len(runs)} / "
                                f"{len(times)} candidates)")
    return int(runs[0]) * 4, int(times[0]) * 8


def library_loaded() -> bool:
    """Whether MuJoCo's functions can be called from compiled code here (the kinematics need no more)."""
    return _UNAVAILABLE is None


def available() -> tuple[bool, str]:
    """(whether the native path can run, why not)."""
    try:
        field_offsets()
    except NativeUnavailable as error:
        return False, str(error)
    return True, ""


def callbacks_installed() -> bool:
    """A MuJoCo callback would be entered from compiled code without the GIL: the native path stays off."""
    getters = (mujoco.get_mjcb_control, mujoco.get_mjcb_passive, mujoco.get_mjcb_sensor, mujoco.get_mjcb_time,
               mujoco.get_mjcb_act_bias, mujoco.get_mjcb_act_gain, mujoco.get_mjcb_act_dyn,
               mujoco.get_mjcb_contactfilter)
    return any(get() is not None for get in getters)


class DataFields:
    """Live numpy views of one MjData's `ncon` and `time` (its struct's own memory)."""

    def __init__(self, data: mujoco.MjData):
        ncon_offset, time_offset = field_offsets()
        self.data = data  # the views borrow its memory: kept alive with them
        self.ncon = np.ctypeslib.as_array((ctypes.c_int32 * 1).from_address(data._address + ncon_offset))
        self.time = np.ctypeslib.as_array((ctypes.c_double * 1).from_address(data._address + time_offset))
        if int(self.ncon[0]) != data.ncon or float(self.time[0]) != data.time:
            raise NativeUnavailable(f"the probed offsets read ncon {self.ncon[0]}, time {self.time[0]} where the "
                                    f"bindings read {data.ncon}, {data.time}")


@numba.njit(cache=True, nogil=True, error_model="numpy")
def sensed_steps(model_address, data_address, ncon, time, mass, state, mass_prev, dof0, qvel, sensordata, torque0,
                 qacc, qfrc_bias, neg_damping, n, times, kv_dt, noise_rows, dt, gain, alpha):
    """Up to `n` physics steps, each followed by the arm's torque sensing (observe_step with noise_rows[k]);
    times[k] gets step k's new sim time. Stops after the first step that leaves ncon[0] > 0, without sensing it.
    Returns the steps run; the sensed ones are that less one where ncon[0] > 0 on return."""
    mass_address = mass.ctypes.data
    for k in range(n):
        _mj_step(model_address, data_address)
        times[k] = time[0]
        if ncon[0] != 0:
            return k + 1
        _mj_fullM(model_address, data_address, mass_address)
        observe_step(state, mass_prev, mass, dof0, qvel, sensordata, torque0, qacc, kv_dt, noise_rows[k], qfrc_bias,
                     neg_damping, dt, gain, alpha)
    return n


@numba.njit(cache=True, nogil=True, error_model="numpy")
def ik_servo_step(model_address, data_address, qpos_full, qpos0, site_xpos, site_xmat, jacp, jacr, dof0, e1_weight,
                  e1_rest, damping_sq, velocity_limits, q_min, q_max, start, site, target, iterations, dt):
    """sim/ik.DifferentialIK.step in one call, on the IK's own MjData: per iteration the arm's joints (7,) set in
    qpos_full from qpos0, mj_kinematics, mj_comPos, mj_jacSite into jacp, jacr (3, nv), then ik_iteration; the
    step limited as limited_step limits it. Returns the new (7,) set-point."""
    q = start
    for _ in range(iterations):
        for j in range(7):
            qpos_full[qpos0 + j] = q[j]
        _mj_kinematics(model_address, data_address)
        _mj_comPos(model_address, data_address)
        _mj_jacSite(model_address, data_address, jacp.ctypes.data, jacr.ctypes.data, site)
        q = ik_iteration(q, site_xpos[site], site_xmat[site], target, jacp, jacr, dof0, e1_weight, e1_rest,
                         damping_sq)
    return limited_step(start, q, velocity_limits, dt, q_min, q_max)


def warm_up() -> float:
    """Load (on a machine's first run: compile) both kernels for the argument types the arm and the IK pass, on the
    probe model, so that a timed loop does not pay it. Returns wall s; 0.0 where the native path is unavailable."""
    import time

    start = time.perf_counter()
    if not available()[0]:
        return 0.0
    model = mujoco.MjModel.from_xml_string(PROBE_XML)
    data = mujoco.MjData(model)
    fields = DataFields(data)
    nv, z7 = model.nv, np.zeros(7)
    qvel_like = np.zeros(max(nv, 7))
    sensed_steps(model._address, data._address, fields.ncon, fields.time, np.zeros((nv, nv)), np.zeros((5, 7)),
                 np.zeros((7, 7)), 0, qvel_like, qvel_like, 0, qvel_like, qvel_like, z7, 0, np.zeros(1), z7,
                 np.zeros((1, 7)), 0.002, 60.0, 0.1)
    ik_servo_step(model._address, data._address, data.qpos, 0, data.site_xpos, data.site_xmat, np.zeros((3, nv)),
                  np.zeros((3, nv)), 0, 0.3, 0.0, 4e-4, np.ones(7), -np.ones(7), np.ones(7), z7, 0, np.eye(4), 0, 0.01)
    return time.perf_counter() - start
