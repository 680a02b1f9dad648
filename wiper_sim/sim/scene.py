"""Build the MuJoCo cell for a scenario: arm, gripper, stage, plate material, decals, background and cameras.

`build_cell(scenario)` assembles the models of assets/ with MjSpec, then applies the scenario:
- the stage stands where `plate.distance_mm` / `plate.height_mm` say, turned to azimuth θ and elevation φ;
- the plate is a mirror (the scene's one reflective geom) or transparent glass (showing the wall behind);
- two decals lie on the plate's front face, each a textured quad whose texture the simulator rewrites at run
  time: the ink stain (on the face) and the mist film (just in front of it);
- the wall behind the plate is plain or carries one of the photos that ship inside scikit-image;
- the gripper camera's field of view, the offscreen framebuffer and the render profile.
The ground-truth pose of the plate is in the model; only the simulator and scoring read it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import mujoco
import numpy as np

from wiper_sim.config import Scenario, ScenarioError
from wiper_sim.robot.layout import world_T_stage_for
from wiper_sim.sim.assets import load_cell_spec

DECAL_GAP_M = {"ink": 0.0001, "mist": 0.0003}  # in front of the plate face; ink under the mist
MAX_FRAMEBUFFER = (1920, 1080)
RENDER_PROFILES = {
    # FACTS.md: on Mesa llvmpipe multisampling and shadows decide the cost of a frame.
    "fast": {"shadowsize": 0, "offsamples": 0},
    "quality": {"shadowsize": 2048, "offsamples": 4},
}
WALL_DISTANCE_BEHIND_PLATE_M = 0.30
PHOTO_TEXTURE_MAX_PX = 1024


@dataclass
class Cell:
    """The compiled cell and the handles the simulator needs."""

    model: mujoco.MjModel
    scenario: Scenario
    world_T_stage: np.ndarray
    ids: dict[str, int] = field(default_factory=dict)
    decal_textures: dict[str, int] = field(default_factory=dict)
    decal_meshes: dict[str, int] = field(default_factory=dict)  # each decal's quad (sim/decal_culling.DecalQuad)
    decal_cells: int = 0


def _add_quad_mesh(spec: mujoco.MjSpec, name: str, half_x: float, half_y: float) -> None:
    """A flat quad in its local xy plane, facing +z, with texture coordinates laid out like an image:
    texture row 0 at +y (the top edge), column 0 at -x (the left edge)."""
    mesh = spec.add_mesh(name=name)
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    mesh.uservert = [-half_x, -half_y, 0, half_x, -half_y, 0, half_x, half_y, 0, -half_x, half_y, 0]
    mesh.usertexcoord = [0, 1, 1, 1, 1, 0, 0, 0]
    mesh.userface = [0, 1, 2, 0, 2, 3]
    mesh.userfacetexcoord = [0, 1, 2, 0, 2, 3]


def _add_texture(spec: mujoco.MjSpec, name: str, image: np.ndarray) -> None:
    image = np.ascontiguousarray(image, dtype=np.uint8)
    tex = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=image.shape[1],
                           height=image.shape[0], nchannel=image.shape[2])
    tex.data = image.tobytes()


def _add_decal(spec: mujoco.MjSpec, body, name: str, half_x: float, half_y: float, z: float,
               image: np.ndarray) -> None:
    _add_texture(spec, f"{name}_texture", image)
    mat = spec.add_material(name=f"{name}_material")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{name}_texture"
    # Below 0.995 alpha MuJoCo blends the texture's own alpha (FACTS.md).
    mat.rgba = [1.0, 1.0, 1.0, 0.99] if image.shape[2] == 4 else [1.0, 1.0, 1.0, 1.0]
    mat.specular = 0.0
    mat.shininess = 0.0
    _add_quad_mesh(spec, f"{name}_quad", half_x, half_y)
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_quad", material=f"{name}_material",
                  pos=[0.0, 0.0, z], contype=0, conaffinity=0, group=1, mass=0.0)


def background_image(name: str) -> np.ndarray:
    """An RGB uint8 photo for the wall (from scikit-image's bundled data), or a plain light grey."""
    if name == "none":
        return np.full((8, 8, 3), 140, dtype=np.uint8)  # a plain mid-grey lab wall
    import skimage.data

    image = getattr(skimage.data, name)()
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    image = image[..., :3]
    scale = PHOTO_TEXTURE_MAX_PX / max(image.shape[:2])
    if scale < 1.0:
        import cv2

        image = cv2.resize(image, (int(image.shape[1] * scale), int(image.shape[0] * scale)),
                           interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(image)


def _configure_plate(spec: mujoco.MjSpec, scenario: Scenario) -> None:
    p = scenario.plate
    half = p.size_mm / 2000.0
    half_thickness = p.thickness_mm / 2000.0
    plate_geom = spec.geom("plate_face")
    plate_geom.size = [half, half, half_thickness]
    plate_geom.pos = [0.0, 0.0, -half_thickness]  # the +Z face at the plate-frame origin
    if p.material == "mirror":
        mat = spec.add_material(name="plate_mirror_scenario")
        mat.rgba = [0.55, 0.57, 0.6, 1.0]
        mat.reflectance = p.mirror_reflectance
        mat.specular = 0.9
        mat.shininess = 0.9
    else:
        mat = spec.add_material(name="plate_glass_scenario")
        mat.rgba = [0.85, 0.92, 0.95, p.glass_alpha]
        mat.reflectance = 0.0  # transparent geoms do not reflect in MuJoCo anyway (FACTS.md)
        mat.specular = 0.6
        mat.shininess = 0.8
    plate_geom.material = mat.name


def _configure_wall(spec: mujoco.MjSpec, scenario: Scenario) -> None:
    wall = spec.geom("background_wall")
    image = background_image(scenario.background)
    half_w, half_h = wall.size[0], wall.size[1]
    aspect = image.shape[1] / image.shape[0]
    # Fit the photo on the wall without distortion.
    if aspect >= half_w / half_h:
        quad = (half_w, half_w / aspect)
    else:
        quad = (half_h * aspect, half_h)
    body = wall.parent
    # The picture hangs on the wall's face toward the robot (the wall geom's +z face).
    name = "background_picture"
    _add_texture(spec, f"{name}_texture", image)
    mat = spec.add_material(name=f"{name}_material")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{name}_texture"
    mat.specular = 0.1
    _add_quad_mesh(spec, f"{name}_quad", *quad)
    wall_quat = _geom_quat(wall)
    offset = np.zeros(3)
    mujoco.mju_rotVecQuat(offset, np.array([0.0, 0.0, wall.size[2] + 0.0005]), wall_quat)
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"{name}_quad", material=f"{name}_material",
                  pos=np.asarray(wall.pos, dtype=float) + offset, quat=wall_quat, contype=0, conaffinity=0,
                  group=1, mass=0.0)


def _geom_quat(geom) -> np.ndarray:
    """A geom's orientation as a quaternion, whether the MJCF gave it as quat or as xyaxes."""
    if geom.alt.type == mujoco.mjtOrientation.mjORIENTATION_XYAXES:
        x = np.asarray(geom.alt.xyaxes[:3], dtype=float)
        y = np.asarray(geom.alt.xyaxes[3:], dtype=float)
        x /= np.linalg.norm(x)
        y -= np.dot(x, y) * x
        y /= np.linalg.norm(y)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.column_stack([x, y, np.cross(x, y)]).reshape(-1))
        return quat
    if geom.alt.type != mujoco.mjtOrientation.mjORIENTATION_QUAT:
        raise ValueError(f"geom {geom.name!r}: orientation type {geom.alt.type} is not supported here; use quat "
                         "or xyaxes")
    return np.asarray(geom.quat, dtype=float)


def check_camera(scenario: Scenario) -> None:
    c = scenario.camera
    if c.width > MAX_FRAMEBUFFER[0] or c.height > MAX_FRAMEBUFFER[1]:
        raise ScenarioError(scenario.source, "camera.width" if c.width > MAX_FRAMEBUFFER[0] else "camera.height",
                            f"{c.width}x{c.height}",
                            f"the offscreen framebuffer is {MAX_FRAMEBUFFER[0]}x{MAX_FRAMEBUFFER[1]}")


def build_spec(scenario: Scenario) -> mujoco.MjSpec:
    """The assembled and configured cell, not yet compiled."""
    check_camera(scenario)
    world_T_stage = world_T_stage_for(scenario)
    spec = load_cell_spec(stage_pos=tuple(world_T_stage[:3, 3]))
    spec.option.timestep = scenario.physics.timestep_s
    spec.visual.global_.offwidth = MAX_FRAMEBUFFER[0]
    spec.visual.global_.offheight = MAX_FRAMEBUFFER[1]
    for key, value in RENDER_PROFILES[scenario.render.profile].items():
        setattr(spec.visual.quality, key, value)

    spec.camera("gripper_camera").fovy = scenario.camera.fovy_deg
    _configure_plate(spec, scenario)
    _configure_wall(spec, scenario)

    n = int(round(scenario.plate.size_mm / scenario.mist.grid_mm))
    half = scenario.plate.size_mm / 2000.0
    plate = spec.body("plate")
    blank = np.zeros((n, n, 4), dtype=np.uint8)
    _add_decal(spec, plate, "ink_decal", half, half, DECAL_GAP_M["ink"], blank)
    _add_decal(spec, plate, "mist_decal", half, half, DECAL_GAP_M["mist"], blank)
    return spec


def build_cell(scenario: Scenario) -> Cell:
    """Compile the cell for a scenario and set the stage to its azimuth and elevation."""
    spec = build_spec(scenario)
    with warnings.catch_warnings():
        # Attaching with an empty prefix keeps the contract's names; we never save the assembled XML.
        warnings.filterwarnings("ignore", message="Attaching a spec with an empty prefix")
        model = spec.compile()
    cell = Cell(model=model, scenario=scenario, world_T_stage=world_T_stage_for(scenario))
    names = {
        "body": ["plate", "ezgripper", "stage_base"],
        "geom": ["plate_face", "mist_decal", "ink_decal", "wiper_pad", "background_wall", "background_picture"],
        "site": ["flange", "nozzle", "camera_site", "wiper", "ft_site"],
        "camera": ["gripper_camera", "overview_camera"],
        "joint": ["stage_azimuth", "stage_elevation"],
        "actuator": ["stage_azimuth_act", "stage_elevation_act"],
        "sensor": ["wrist_force", "wrist_torque"],
    }
    for kind, kind_names in names.items():
        for name in kind_names:
            cell.ids[f"{kind}:{name}"] = model.__getattribute__(kind)(name).id
    for name in ("ink_decal", "mist_decal"):
        cell.decal_textures[name] = model.texture(f"{name}_texture").id
        cell.decal_meshes[name] = model.mesh(f"{name}_quad").id
    cell.decal_cells = int(round(scenario.plate.size_mm / scenario.mist.grid_mm))
    return cell


def stage_targets_rad(scenario: Scenario) -> tuple[float, float]:
    return np.deg2rad(scenario.plate.azimuth_deg), np.deg2rad(scenario.plate.elevation_deg)
