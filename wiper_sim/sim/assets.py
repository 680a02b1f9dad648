"""The MJCF assets of the cell and their assembly with MjSpec.

`load_cell_spec()` loads assets/scene.xml (floor, lights, options) and attaches, with no name prefix:
- iiwa14.xml at the world origin (the iiwa's base frame is the world frame);
- ezgripper.xml at the iiwa's `flange` site (the gripper's root body `ezgripper` frame = the flange frame);
- stage.xml at `world_T_stage`: by default position (0.75, 0, 0.55) and the stage frame of docs/CONTRACTS.md
  (x = world -x, y = world -y, z = world z: a half turn about z).
The spec comes back assembled but not compiled, for the scene builder to edit (materials, textures, targets).
"""

from __future__ import annotations

import contextlib
import sys
import warnings
from pathlib import Path

import mujoco
import numpy as np

# The four files' names are unique, so attaching with an empty prefix is safe; MuJoCo warns that such a spec may not
# round-trip through to_xml(): once in C at attach time (printed, and appended to ./MUJOCO_LOG.TXT) and again as a
# Python UserWarning at compile time. Both are silenced for this one message.
_EMPTY_PREFIX_WARNING = "Attaching a spec with an empty prefix"
warnings.filterwarnings("ignore", message=_EMPTY_PREFIX_WARNING, category=UserWarning)


@contextlib.contextmanager
def _without_empty_prefix_warning():
    previous = mujoco.get_mju_user_warning()

    def handler(message: str) -> None:
        if _EMPTY_PREFIX_WARNING in message:
            return
        if previous is not None:
            previous(message)
        else:
            print(f"WARNING: {message}", file=sys.stderr)

    mujoco.set_mju_user_warning(handler)
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)

# One folder per model (assets/iiwa14/iiwa14.xml, assets/ezgripper/ezgripper.xml, assets/stage/stage.xml), each with
# its README and generated meshes; assets/scene.xml is the base world they are attached to.
ASSET_DIR = Path(__file__).resolve().parents[2] / "assets"

# Default stage placement: the plate's front-face centre 0.75 m in front of the robot base, 0.55 m above the floor.
DEFAULT_STAGE_POS = (0.75, 0.0, 0.55)
# The stage frame's orientation in the world (w, x, y, z): a half turn about world z.
STAGE_QUAT = (0.0, 0.0, 0.0, 1.0)


def asset_path(name: str) -> Path:
    """The path of an asset under assets/ (e.g. 'scene.xml', 'iiwa14/meshes/link_1.obj'); a model file may be
    named alone ('iiwa14.xml' is assets/iiwa14/iiwa14.xml). Raises FileNotFoundError if missing."""
    path = ASSET_DIR / name
    if not path.is_file() and "/" not in name:
        path = ASSET_DIR / Path(name).stem / name
    if not path.is_file():
        raise FileNotFoundError(f"no asset {name!r} under {ASSET_DIR}")
    return path


def world_T_stage(stage_pos=DEFAULT_STAGE_POS) -> np.ndarray:
    """The stage frame in the world as a 4x4 pose (a half turn about z at `stage_pos`)."""
    pose = np.diag([-1.0, -1.0, 1.0, 1.0])
    pose[:3, 3] = stage_pos
    return pose


def load_cell_spec(stage_pos=DEFAULT_STAGE_POS) -> mujoco.MjSpec:
    """scene.xml with the iiwa, the gripper on its flange and the stage at `stage_pos` (metres); not compiled."""
    spec = mujoco.MjSpec.from_file(str(asset_path("scene.xml")))
    arm = mujoco.MjSpec.from_file(str(asset_path("iiwa14.xml")))
    gripper = mujoco.MjSpec.from_file(str(asset_path("ezgripper.xml")))
    stage = mujoco.MjSpec.from_file(str(asset_path("stage.xml")))

    arm_frame = spec.worldbody.add_frame(name="iiwa_base_frame", pos=[0.0, 0.0, 0.0], quat=[1.0, 0.0, 0.0, 0.0])
    stage_frame = spec.worldbody.add_frame(name="stage_frame", pos=[float(v) for v in stage_pos],
                                           quat=list(STAGE_QUAT))
    with _without_empty_prefix_warning():
        spec.attach(arm, frame=arm_frame, prefix="")
        spec.attach(gripper, site=spec.site("flange"), prefix="")
        spec.attach(stage, frame=stage_frame, prefix="")
    _fit_stand_to_floor(spec, float(stage_pos[2]))
    return spec


def _fit_stand_to_floor(spec: mujoco.MjSpec, height: float) -> None:
    """Fit the tripod (feet, legs, hub, post) and the wall to the floor `height` below the stage origin.

    stage.xml is drawn for a plate centre 0.55 m above the floor; the moving parts (the drives at z = -0.29 and
    above, in the stage frame) do not depend on the height.
    """
    floor_z = -height
    post_top = -0.28  # bottom of the azimuth drive housing
    hub_z = min(floor_z + 0.08, post_top - 0.04)
    foot_z = floor_z + 0.006
    for i, (x, y) in enumerate(((0.16, 0.277128), (-0.32, 0.0), (0.16, -0.277128)), start=1):
        spec.geom(f"stage_leg_{i}").fromto = [0.0, 0.0, hub_z, x, y, floor_z + 0.014]
        spec.geom(f"stage_foot_{i}").pos = [x, y, foot_z]
    spec.geom("stage_hub").pos = [0.0, 0.0, hub_z]
    post = spec.geom("stage_post")
    post.size = [0.022, (post_top - hub_z) / 2.0, 0.0]
    post.pos = [0.0, 0.0, (post_top + hub_z) / 2.0]
    wall = spec.geom("background_wall")
    wall_height = max(1.0, height + 0.45)
    wall.size = [wall.size[0], wall_height / 2.0, wall.size[2]]
    wall.pos = [wall.pos[0], wall.pos[1], floor_z + wall_height / 2.0]


def load_cell_model(stage_pos=DEFAULT_STAGE_POS) -> mujoco.MjModel:
    """The assembled cell, compiled (for tests and quick looks; the scene builder edits the spec first)."""
    return load_cell_spec(stage_pos).compile()
