"""What only the twin has: the scene and its assets, the MuJoCo world, the arm and its IK, the rendered camera,
the mist and the ink, and the backend that bundles them behind the robot interfaces.

Every module here that touches MuJoCo is imported through this package, so this is the one place that chooses
the OpenGL back end before MuJoCo is first imported: EGL (headless; Mesa on a CPU, the driver on a GPU) unless
the user set MUJOCO_GL. Processes that render must be started with the spawn method (FACTS.md).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
