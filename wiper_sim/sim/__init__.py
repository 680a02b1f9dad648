"""What only the twin has: the scene and its assets, the MuJoCo world, the arm and its IK, the rendered camera,
the mist and the ink, and the backend that bundles them behind the robot interfaces.

Every module here that touches MuJoCo is imported through this package, so this is the one place that chooses
the OpenGL back end before MuJoCo is first imported: EGL (headless; Mesa on a CPU, the driver on a GPU) unless
the user set MUJOCO_GL. Processes that render must be started with the spawn method (FACTS.md).

Mesa's software renderer (llvmpipe) starts one render thread per online CPU, whatever cores the process may run
on; a process pinned to fewer cores (taskset, a sweep worker) gets that many threads instead (LP_NUM_THREADS,
unless the user set it): on one pinned core a 1280x720 frame took 81 ms instead of 105 ms, pixel for pixel the
same image. A GPU driver ignores the variable.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")


def _render_threads() -> int | None:
    """The cores this process may run on, where that is fewer than the machine's online CPUs; else None."""
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # no affinity on this platform
        return None
    return usable if usable < (os.cpu_count() or usable) else None


if "LP_NUM_THREADS" not in os.environ and _render_threads() is not None:
    os.environ["LP_NUM_THREADS"] = str(_render_threads())
