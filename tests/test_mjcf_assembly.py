"""The assembled cell: scene.xml + iiwa14.xml + ezgripper.xml at the flange + stage.xml at world_T_stage."""

from __future__ import annotations

import warnings

import mujoco
import numpy as np
import pytest

from wiper_sim.geometry import make_pose, normal_from_angles
from wiper_sim.sim.assets import DEFAULT_STAGE_POS, asset_path, load_cell_spec, world_T_stage
from wiper_sim.sim.assets import _without_empty_prefix_warning

HELD_Q = np.array([0.0, 0.6, 0.0, -1.4, 0.0, 0.9, 0.0])
# Tool level, pointing at the plate centre, nozzle 100 mm from the plate (default stage), camera image upright.
SPRAY_Q = np.array([0.0, -0.068, 0.0, -2.0751, 0.0, -0.4363, -np.pi / 2])


def compile_quietly(spec: mujoco.MjSpec) -> mujoco.MjModel:
    with warnings.catch_warnings():  # MuJoCo warns that an empty-prefix attach may not round-trip to XML
        warnings.filterwarnings("ignore", message="Attaching a spec with an empty prefix")
        return spec.compile()


@pytest.fixture(scope="module")
def cell():
    model = compile_quietly(load_cell_spec())
    return model, mujoco.MjData(model)


def fresh(model, q=HELD_Q):
    data = mujoco.MjData(model)
    data.qpos[:7] = q
    data.ctrl[:7] = q
    mujoco.mj_forward(model, data)
    return data


def pose_of(obj) -> np.ndarray:
    return make_pose(obj.xmat.reshape(3, 3), obj.xpos)


def test_assembly_with_mjspec_attach():
    """The assembly as load_cell_spec() does it, spelled out with the MjSpec attach API."""
    spec = mujoco.MjSpec.from_file(str(asset_path("scene.xml")))
    arm = mujoco.MjSpec.from_file(str(asset_path("iiwa14.xml")))
    gripper = mujoco.MjSpec.from_file(str(asset_path("ezgripper.xml")))
    stage = mujoco.MjSpec.from_file(str(asset_path("stage.xml")))
    with _without_empty_prefix_warning():  # else MuJoCo appends a warning to ./MUJOCO_LOG.TXT
        spec.attach(arm, frame=spec.worldbody.add_frame(), prefix="")
        spec.attach(gripper, site=spec.site("flange"), prefix="")
        spec.attach(stage, frame=spec.worldbody.add_frame(pos=[0.75, 0, 0.55], quat=[0, 0, 0, 1]), prefix="")
    model = compile_quietly(spec)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert model.opt.timestep == pytest.approx(0.002)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert (model.vis.global_.offwidth, model.vis.global_.offheight) == (1920, 1080)
    # the gripper hangs on the flange: its root frame is the flange frame
    np.testing.assert_allclose(pose_of(data.body("ezgripper")), pose_of(data.site("flange")), atol=1e-12)
    assert model.body_parentid[model.body("ezgripper").id] == model.body("iiwa_link_7").id
    np.testing.assert_allclose(pose_of(data.body("stage_base")), world_T_stage(), atol=1e-12)


def test_contract_names(cell):
    model, _ = cell
    names = {
        mujoco.mjtObj.mjOBJ_BODY: [f"iiwa_link_{i}" for i in range(8)]
        + ["ezgripper", "stage_base", "stage_azimuth", "stage_elevation", "plate"],
        mujoco.mjtObj.mjOBJ_JOINT: [f"iiwa_joint_{i}" for i in range(1, 8)]
        + ["ezgripper_knuckle_1", "ezgripper_knuckle_2", "ezgripper_tip_1", "ezgripper_tip_2",
           "stage_azimuth", "stage_elevation"],
        mujoco.mjtObj.mjOBJ_ACTUATOR: [f"iiwa_act_{i}" for i in range(1, 8)]
        + ["ezgripper_act_1", "ezgripper_act_2", "stage_azimuth_act", "stage_elevation_act"],
        mujoco.mjtObj.mjOBJ_SENSOR: [f"iiwa_torque_{i}" for i in range(1, 8)] + ["wrist_force", "wrist_torque"],
        mujoco.mjtObj.mjOBJ_SITE: ["flange", "nozzle", "camera_site", "wiper", "ft_site"],
        mujoco.mjtObj.mjOBJ_GEOM: ["wiper_pad", "plate_face", "background_wall", "floor"],
        mujoco.mjtObj.mjOBJ_CAMERA: ["gripper_camera", "overview_camera"],
        mujoco.mjtObj.mjOBJ_MATERIAL: ["plate_mirror", "wall_material"],
    }
    for kind, wanted in names.items():
        for name in wanted:
            assert mujoco.mj_name2id(model, kind, name) >= 0, (kind, name)
    # the arm's joints come first in qpos (the gripper and stage joints follow)
    assert [model.jnt_qposadr[model.joint(f"iiwa_joint_{i}").id] for i in range(1, 8)] == list(range(7))
    assert model.nq == model.nv  # no free or ball joints
    assert model.material("plate_mirror").reflectance[0] == pytest.approx(0.9)


def test_plate_frame_follows_the_stage_joints(cell):
    model, _ = cell
    data = mujoco.MjData(model)
    az_adr = model.jnt_qposadr[model.joint("stage_azimuth").id]
    el_adr = model.jnt_qposadr[model.joint("stage_elevation").id]
    np.testing.assert_allclose(np.rad2deg(model.joint("stage_azimuth").range), [-60, 60], atol=1e-8)
    np.testing.assert_allclose(np.rad2deg(model.joint("stage_elevation").range), [-30, 30], atol=1e-8)
    stage_T_world = np.linalg.inv(world_T_stage())
    for az_deg in (-60, -20, 0, 20, 45, 60):
        for el_deg in (-30, -10, 0, 15, 30):
            az, el = np.deg2rad(az_deg), np.deg2rad(el_deg)
            data.qpos[az_adr], data.qpos[el_adr] = az, el
            mujoco.mj_forward(model, data)
            stage_T_plate = stage_T_world @ pose_of(data.body("plate"))
            stage_T_face = stage_T_world @ pose_of(data.geom("plate_face"))
            normal = normal_from_angles(az, el)
            np.testing.assert_allclose(stage_T_face[:3, 2], normal, atol=1e-9)
            np.testing.assert_allclose(stage_T_plate[:3, 2], normal, atol=1e-9)
            np.testing.assert_allclose(stage_T_plate[:3, 3], 0, atol=1e-12)  # the origin stays put
            # the +Z face of the plate box lies on the plate frame's origin plane
            front = stage_T_face[:3, 3] + model.geom("plate_face").size[2] * stage_T_face[:3, 2]
            np.testing.assert_allclose(front, 0, atol=1e-12)
            assert stage_T_plate[2, 0] == pytest.approx(0, abs=1e-12)  # plate x stays horizontal
            assert stage_T_plate[2, 1] > 0  # plate y points up
    # at az = el = 0: plate x = world -y, y = world z, z = world -x
    data.qpos[az_adr] = data.qpos[el_adr] = 0
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.body("plate").xmat.reshape(3, 3), [[0, 0, -1], [-1, 0, 0], [0, 1, 0]],
                               atol=1e-12)
    np.testing.assert_allclose(data.body("plate").xpos, DEFAULT_STAGE_POS, atol=1e-12)
    np.testing.assert_allclose(model.geom("plate_face").size, [0.15, 0.15, 0.0015])


def test_tool_sites(cell):
    model, _ = cell
    data = fresh(model)
    flange_T = np.linalg.inv(pose_of(data.site("flange")))
    nozzle = flange_T @ pose_of(data.site("nozzle"))
    wiper = flange_T @ pose_of(data.site("wiper"))
    camera = flange_T @ pose_of(data.site("camera_site"))
    np.testing.assert_allclose(nozzle[:3, 3], [0, 0.06, 0.19], atol=1e-9)
    np.testing.assert_allclose(nozzle[:3, :3], np.eye(3), atol=1e-9)  # spray along the approach
    np.testing.assert_allclose(wiper[:3, 3], [0, 0, 0.21], atol=1e-9)
    np.testing.assert_allclose(wiper[:3, :3], np.eye(3), atol=1e-9)
    assert 0.20 <= wiper[2, 3] <= 0.21
    assert wiper[2, 3] - nozzle[2, 3] >= 0.015  # the humidifier stays clear while the pad presses the plate
    # the camera: at the bottom (+y, y down in its image), x right = tool x
    np.testing.assert_allclose(camera[:3, 3], [0, 0.09, 0.18], atol=1e-9)
    np.testing.assert_allclose(camera[:3, 0], [1, 0, 0], atol=1e-9)
    assert camera[1, 1] > 0.9
    # the pad's front face is the wiper site
    pad = data.geom("wiper_pad")
    face = pad.xpos + model.geom("wiper_pad").size[2] * pad.xmat.reshape(3, 3)[:, 2]
    np.testing.assert_allclose(face, data.site("wiper").xpos, atol=1e-9)


def test_camera_axis_meets_the_nozzle_axis_at_100_mm(cell):
    model, _ = cell
    data = fresh(model)
    cam = data.cam("gripper_camera")
    site = data.site("camera_site")
    # gripper_camera is camera_site turned by diag(1, -1, -1): it looks along its -z
    np.testing.assert_allclose(cam.xmat.reshape(3, 3), site.xmat.reshape(3, 3) @ np.diag([1, -1, -1]), atol=1e-9)
    np.testing.assert_allclose(cam.xpos, site.xpos, atol=1e-12)
    assert model.cam_fovy[model.camera("gripper_camera").id] == pytest.approx(43.3)
    nozzle = data.site("nozzle")
    target = nozzle.xpos + 0.100 * nozzle.xmat.reshape(3, 3)[:, 2]
    axis = site.xmat.reshape(3, 3)[:, 2]
    offset = target - site.xpos
    miss = np.linalg.norm(offset - np.dot(offset, axis) * axis)
    assert np.dot(offset, axis) > 0 and miss < 0.002


def test_held_pose_drifts_less_than_1_mm_in_5_s(cell):
    model, _ = cell
    data = fresh(model)
    start = {name: data.site(name).xpos.copy() for name in ("flange", "wiper")}
    for _ in range(int(round(5.0 / model.opt.timestep))):
        mujoco.mj_step(model, data)
    for name, p0 in start.items():
        assert np.linalg.norm(data.site(name).xpos - p0) < 1e-3, name
    np.testing.assert_allclose(data.qpos[:7], HELD_Q, atol=1e-3)
    # gravity compensation flows through the actuators: the torque sensors read the gravity torques
    torques = np.array([data.sensor(f"iiwa_torque_{i}").data[0] for i in range(1, 8)])
    np.testing.assert_allclose(torques, data.qfrc_gravcomp[:7], atol=0.05)
    assert abs(torques[1]) > 10  # A2 carries the arm


@pytest.mark.parametrize("q", [HELD_Q, np.zeros(7), SPRAY_Q])
def test_no_initial_contacts(cell, q):
    model, _ = cell
    data = fresh(model, q)
    pairs = [(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[: data.ncon]]
    assert data.ncon == 0, pairs


def test_spray_pose(cell):
    """At SPRAY_Q the nozzle is 100 mm in front of the plate centre, spraying along the plate's -normal."""
    model, _ = cell
    data = fresh(model, SPRAY_Q)
    nozzle = data.site("nozzle")
    np.testing.assert_allclose(nozzle.xpos, [0.65, 0.0, 0.55], atol=1e-3)
    np.testing.assert_allclose(nozzle.xmat.reshape(3, 3)[:, 2], [1, 0, 0], atol=1e-3)
    np.testing.assert_allclose(data.site("camera_site").xmat.reshape(3, 3)[:, 1] @ [0, 0, -1], 1, atol=0.05)
    assert data.site("wiper").xpos[0] == pytest.approx(0.67, abs=1e-3)  # the pad 80 mm from the plate


def test_contacts_only_where_needed(cell):
    """Tool geoms touch the environment, arm geoms touch the environment, nothing else collides."""
    model, _ = cell
    def collides(a, b):
        return bool(model.geom_contype[a] & model.geom_conaffinity[b] or model.geom_contype[b] & model.geom_conaffinity[a])
    # the pad touches through its 12 sprung tufts (the sponge box `wiper_pad` itself has no contact)
    pad, plate, wall = model.geom("wiper_tuft_1").id, model.geom("plate_face").id, model.geom("background_wall").id
    floor, link4 = model.geom("floor").id, model.geom("iiwa_link_4_collision").id
    tip = model.geom("ezgripper_finger_1_tip_collision").id
    humidifier = model.geom("ezgripper_humidifier_collision").id
    assert collides(pad, plate) and collides(tip, plate) and collides(humidifier, plate)
    assert collides(link4, plate) and collides(pad, wall)
    assert not collides(pad, tip) and not collides(pad, link4) and not collides(plate, floor)
    assert not collides(link4, model.geom("iiwa_link_6_collision").id)
    colliding = [g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]]
    assert len(colliding) < 25 + 12  # + the pad's tufts


def test_pad_is_compliant(cell):
    """5 N pushing the sponge's tufts back squeeze it 2.5 mm (2000 N/m flat), and it cannot move sideways."""
    model, _ = cell
    data = fresh(model)
    tufts = [model.body(f"wiper_tuft_{k}").id for k in range(1, 13)]
    approach = data.site("wiper").xmat.reshape(3, 3)[:, 2]
    slides = [model.jnt_qposadr[model.joint(f"wiper_tuft_{k}_slide").id] for k in range(1, 13)]
    backing = model.jnt_qposadr[model.joint("wiper_pad_slide").id]
    data.xfrc_applied[tufts, :3] = -5.0 / 12 * approach
    for _ in range(1000):
        mujoco.mj_step(model, data)
    # the squeeze of the face relative to the tool: each tuft's slide plus the backing's
    assert float(np.mean(data.qpos[slides]) + data.qpos[backing]) == pytest.approx(-0.0025, abs=2e-4)
    assert all(model.jnt_type[model.joint(f"wiper_tuft_{k}_slide").id] == mujoco.mjtJoint.mjJNT_SLIDE
               for k in range(1, 13))  # along z only: no sideways give


def test_stage_holds_under_a_15_N_push(cell):
    model, _ = cell
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    plate = model.body("plate").id
    corner = data.body("plate").xpos + data.body("plate").xmat.reshape(3, 3) @ [0.15, 0.15, 0.0]
    push = -15.0 * data.body("plate").xmat.reshape(3, 3)[:, 2]
    for _ in range(1000):
        data.qfrc_applied[:] = 0
        mujoco.mj_applyFT(model, data, push, np.zeros(3), corner, plate, data.qfrc_applied)
        mujoco.mj_step(model, data)
    for joint in ("stage_azimuth", "stage_elevation"):
        assert abs(data.qpos[model.jnt_qposadr[model.joint(joint).id]]) < 1e-3  # rad


def test_gripper_holds_the_tool_at_default_ctrl(cell):
    model, _ = cell
    data = fresh(model)
    for _ in range(500):
        mujoco.mj_step(model, data)
    for joint in ("ezgripper_knuckle_1", "ezgripper_knuckle_2", "ezgripper_tip_1", "ezgripper_tip_2"):
        assert abs(data.qpos[model.jnt_qposadr[model.joint(joint).id]]) < 0.01
    for joint in ("ezgripper_knuckle_1", "ezgripper_tip_1"):
        np.testing.assert_allclose(model.joint(joint).range, [0, 1.94])


HINGE, SLIDE = mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE
# What each file must hold on its own, every list complete and in the file's order (so the counts are exact):
# bodies -> parent body; joints -> (type, body); sites and cameras -> body; actuators -> the joint they drive;
# sensors -> (type, target); the named geoms and the lights.
FILE_STRUCTURE = {
    "scene.xml": dict(
        bodies={}, joints={}, sites={}, cameras={}, actuators={}, sensors={},
        named_geoms=["floor"], lights=["key_light", "fill_light"],
    ),
    "iiwa14.xml": dict(
        bodies={"iiwa_link_0": "world", **{f"iiwa_link_{i}": f"iiwa_link_{i - 1}" for i in range(1, 8)}},
        joints={f"iiwa_joint_{i}": (HINGE, f"iiwa_link_{i}") for i in range(1, 8)},
        sites={"flange": "iiwa_link_7"},
        cameras={},
        actuators={f"iiwa_act_{i}": f"iiwa_joint_{i}" for i in range(1, 8)},
        sensors={f"iiwa_torque_{i}": (mujoco.mjtSensor.mjSENS_JOINTACTFRC, f"iiwa_joint_{i}") for i in range(1, 8)},
        named_geoms=[f"iiwa_link_{i}_{kind}" for i in range(8) for kind in ("visual", "collision")],
        lights=[],
    ),
    "ezgripper.xml": dict(
        bodies={
            "ezgripper": "world",
            "ezgripper_finger_1_link_1": "ezgripper",
            "ezgripper_finger_1_link_2": "ezgripper_finger_1_link_1",
            "ezgripper_finger_2_link_1": "ezgripper",
            "ezgripper_finger_2_link_2": "ezgripper_finger_2_link_1",
            "wiper_tool": "ezgripper",
            "wiper_pad_body": "wiper_tool",
            **{f"wiper_tuft_{k}": "wiper_pad_body" for k in range(1, 13)},
            "ezgripper_humidifier": "ezgripper",
            "ezgripper_camera_mount": "ezgripper",
        },
        joints={
            "ezgripper_knuckle_1": (HINGE, "ezgripper_finger_1_link_1"),
            "ezgripper_tip_1": (HINGE, "ezgripper_finger_1_link_2"),
            "ezgripper_knuckle_2": (HINGE, "ezgripper_finger_2_link_1"),
            "ezgripper_tip_2": (HINGE, "ezgripper_finger_2_link_2"),
            "wiper_pad_slide": (SLIDE, "wiper_pad_body"),
            **{f"wiper_tuft_{k}_slide": (SLIDE, f"wiper_tuft_{k}") for k in range(1, 13)},
        },
        sites={"ft_site": "ezgripper", "wiper": "wiper_tool", "nozzle": "ezgripper_humidifier",
               "camera_site": "ezgripper_camera_mount"},
        cameras={"gripper_camera": "ezgripper_camera_mount"},
        actuators={"ezgripper_act_1": "ezgripper_knuckle_1", "ezgripper_act_2": "ezgripper_knuckle_2"},
        sensors={"wrist_force": (mujoco.mjtSensor.mjSENS_FORCE, "ft_site"),
                 "wrist_torque": (mujoco.mjtSensor.mjSENS_TORQUE, "ft_site")},
        named_geoms=["ezgripper_palm_collision", "ezgripper_finger_1_link_1_collision", "ezgripper_finger_1_tip_collision",
                     "ezgripper_finger_2_link_1_collision", "ezgripper_finger_2_tip_collision", "wiper_pad",
                     *[f"wiper_tuft_{k}" for k in range(1, 13)],
                     "ezgripper_humidifier_collision", "ezgripper_camera_collision"],
        lights=[],
    ),
    "stage.xml": dict(
        bodies={"stage_base": "world", "stage_azimuth": "stage_base", "stage_elevation": "stage_azimuth",
                "plate": "stage_elevation"},
        joints={"stage_azimuth": (HINGE, "stage_azimuth"), "stage_elevation": (HINGE, "stage_elevation")},
        sites={},
        cameras={"overview_camera": "stage_base"},
        actuators={"stage_azimuth_act": "stage_azimuth", "stage_elevation_act": "stage_elevation"},
        sensors={},
        named_geoms=["stage_leg_1", "stage_leg_2", "stage_leg_3", "stage_foot_1", "stage_foot_2", "stage_foot_3",
                     "stage_hub", "stage_post", "background_wall", "plate_face"],
        lights=[],
    ),
}


def _ordered(table):
    return list(table.items()) if isinstance(table, dict) else list(table)


def _structure(model: mujoco.MjModel) -> dict:
    """The same table as FILE_STRUCTURE, read back from a compiled model."""
    obj = mujoco.mjtObj

    def name(kind, i):
        return mujoco.mj_id2name(model, kind, int(i))

    def sensor_target(i):
        kind = {int(obj.mjOBJ_JOINT): obj.mjOBJ_JOINT, int(obj.mjOBJ_SITE): obj.mjOBJ_SITE}[int(model.sensor_objtype[i])]
        return name(kind, model.sensor_objid[i])

    assert all(model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT for i in range(model.nu))
    return dict(
        bodies={name(obj.mjOBJ_BODY, i): name(obj.mjOBJ_BODY, model.body_parentid[i]) for i in range(1, model.nbody)},
        joints={name(obj.mjOBJ_JOINT, i): (mujoco.mjtJoint(model.jnt_type[i]), name(obj.mjOBJ_BODY, model.jnt_bodyid[i]))
                for i in range(model.njnt)},
        sites={name(obj.mjOBJ_SITE, i): name(obj.mjOBJ_BODY, model.site_bodyid[i]) for i in range(model.nsite)},
        cameras={name(obj.mjOBJ_CAMERA, i): name(obj.mjOBJ_BODY, model.cam_bodyid[i]) for i in range(model.ncam)},
        actuators={name(obj.mjOBJ_ACTUATOR, i): name(obj.mjOBJ_JOINT, model.actuator_trnid[i, 0]) for i in range(model.nu)},
        sensors={name(obj.mjOBJ_SENSOR, i): (mujoco.mjtSensor(model.sensor_type[i]), sensor_target(i))
                 for i in range(model.nsensor)},
        named_geoms=[n for n in (name(obj.mjOBJ_GEOM, i) for i in range(model.ngeom)) if n],
        lights=[name(obj.mjOBJ_LIGHT, i) for i in range(model.nlight)],
    )


@pytest.mark.parametrize("name", list(FILE_STRUCTURE))
def test_each_file_compiles_alone(name):
    """Each file compiles on its own and holds exactly its part of the cell (names, tree, what drives what)."""
    model = mujoco.MjModel.from_xml_path(str(asset_path(name)))
    expected = FILE_STRUCTURE[name]
    got = _structure(model)
    for key in expected:  # as lists of items, so that the file's order counts too
        assert _ordered(got[key]) == _ordered(expected[key]), (name, key)
    # The exact counts follow from the complete lists above (+1: the world body).
    assert (model.nbody, model.njnt, model.nu, model.nsensor, model.nsite, model.ncam, model.nlight) == (
        len(expected["bodies"]) + 1, len(expected["joints"]), len(expected["actuators"]), len(expected["sensors"]),
        len(expected["sites"]), len(expected["cameras"]), len(expected["lights"]))
    # One qpos and one dof per hinge or slide: no free or ball joint slipped in.
    assert model.nq == model.nv == len(expected["joints"])


@pytest.mark.parametrize("stage_pos", [(0.6, 0.0, 0.3), (0.9, 0.1, 0.9)])
def test_stage_elsewhere_stands_on_the_floor(stage_pos):
    model = compile_quietly(load_cell_spec(stage_pos))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.body("plate").xpos, stage_pos, atol=1e-12)
    for i in range(1, 4):
        foot = data.geom(f"stage_foot_{i}")
        assert foot.xpos[2] - model.geom(f"stage_foot_{i}").size[1] == pytest.approx(0.0, abs=1e-9)
    wall = data.geom("background_wall")
    half_height = model.geom("background_wall").size[1]
    assert wall.xpos[2] - half_height == pytest.approx(0.0, abs=1e-9)
    assert wall.xpos[2] + half_height >= stage_pos[2] + 0.3  # it covers the plate and above
    assert model.geom("stage_post").size[1] > 0
