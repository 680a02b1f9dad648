"""The iiwa 14 R820 model against the public numbers of shared/FACTS.md."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wiper_sim.geometry import make_pose, rot_x, rot_y, rot_z
from wiper_sim.sim.assets import asset_path

JOINTS = [f"iiwa_joint_{i}" for i in range(1, 8)]
# FACTS.md table: parent-to-child xyz (m) and rpy (rad) of each joint's child frame; every axis is local z.
TABLE = [
    ((0, 0, 0.1575), (0, 0, 0)),
    ((0, 0, 0.2025), (np.pi / 2, 0, np.pi)),
    ((0, 0.2045, 0), (np.pi / 2, 0, np.pi)),
    ((0, 0, 0.2155), (np.pi / 2, 0, 0)),
    ((0, 0.1845, 0), (-np.pi / 2, np.pi, 0)),
    ((0, 0, 0.2155), (np.pi / 2, 0, 0)),
    ((0, 0.081, 0), (-np.pi / 2, np.pi, 0)),
]
FLANGE_OFFSET = 0.045
LIMITS_DEG = [170, 120, 170, 120, 170, 120, 175]
VELOCITY_DEG_S = [85, 85, 100, 75, 130, 135, 135]
TORQUE_NM = [320, 320, 176, 176, 110, 40, 40]
LINK_MASSES = [5.0, 5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2]


@pytest.fixture(scope="module")
def arm():
    model = mujoco.MjModel.from_xml_path(str(asset_path("iiwa14.xml")))
    return model, mujoco.MjData(model)


def reference_flange(q) -> np.ndarray:
    """world_T_flange from the FACTS.md table (URDF rpy: R = Rz(yaw) Ry(pitch) Rx(roll)), plain numpy."""
    pose = np.eye(4)
    for (xyz, (r, p, y)), angle in zip(TABLE, q):
        pose = pose @ make_pose(rot_z(y) @ rot_y(p) @ rot_x(r), xyz) @ make_pose(rot_z(angle))
    return pose @ make_pose(translation=(0, 0, FLANGE_OFFSET))


def site_pose(model, data, name) -> np.ndarray:
    site = data.site(name)
    return make_pose(site.xmat.reshape(3, 3), site.xpos)


def test_heights_at_zero(arm):
    model, data = arm
    data.qpos[:] = 0
    mujoco.mj_forward(model, data)
    z = {i: data.xanchor[model.joint(JOINTS[i - 1]).id][2] for i in range(1, 8)}
    assert z[2] == pytest.approx(0.36, abs=1e-3)
    assert z[4] == pytest.approx(0.78, abs=1e-3)
    assert z[6] == pytest.approx(1.18, abs=1e-3)
    flange = data.site("flange")
    np.testing.assert_allclose(flange.xpos, [0, 0, 1.306], atol=1e-3)
    np.testing.assert_allclose(flange.xmat.reshape(3, 3)[:, 2], [0, 0, 1], atol=1e-9)  # z out of the flange


def test_world_axes_at_zero(arm):
    model, data = arm
    data.qpos[:] = 0
    mujoco.mj_forward(model, data)
    expected = [(0, 0, 1), (0, 1, 0), (0, 0, 1), (0, -1, 0), (0, 0, 1), (0, 1, 0), (0, 0, 1)]
    for name, axis in zip(JOINTS, expected):
        np.testing.assert_allclose(data.xaxis[model.joint(name).id], axis, atol=1e-9, err_msg=name)


def test_forward_kinematics_matches_the_table(arm):
    model, data = arm
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-2.0, 2.0, 7)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        np.testing.assert_allclose(site_pose(model, data, "flange"), reference_flange(q), atol=1e-9)


def test_joints_are_hinges_about_local_z(arm):
    model, _ = arm
    for name in JOINTS:
        joint = model.joint(name)
        assert joint.type[0] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_allclose(joint.axis, [0, 0, 1])


def test_joint_ranges_in_degrees(arm):
    model, _ = arm
    for name, limit in zip(JOINTS, LIMITS_DEG):
        joint = model.joint(name)
        assert joint.limited[0]
        np.testing.assert_allclose(np.rad2deg(joint.range), [-limit, limit], atol=1e-8, err_msg=name)


def test_torque_limits(arm):
    model, _ = arm
    for i, (name, limit) in enumerate(zip(JOINTS, TORQUE_NM), start=1):
        actuator = model.actuator(f"iiwa_act_{i}")
        assert actuator.trnid[0] == model.joint(name).id
        assert model.actuator_forcelimited[actuator.id]
        np.testing.assert_allclose(actuator.forcerange, [-limit, limit])
        # the joint-level clamp also covers the gravity compensation routed through the actuators
        joint = model.joint(name)
        assert model.jnt_actfrclimited[joint.id] and model.jnt_actgravcomp[joint.id]
        np.testing.assert_allclose(model.jnt_actfrcrange[joint.id], [-limit, limit])
    np.testing.assert_allclose(model.numeric("iiwa_torque_limits_nm").data, TORQUE_NM)


def test_velocity_limits_recorded(arm):
    model, _ = arm
    np.testing.assert_allclose(model.numeric("iiwa_velocity_limits_rad_s").data, np.deg2rad(VELOCITY_DEG_S),
                               rtol=1e-9)


def test_impedance_actuators(arm):
    model, _ = arm
    for i in range(1, 8):
        act = model.actuator(f"iiwa_act_{i}")
        kp = act.gainprm[0]
        assert kp == pytest.approx(1500)
        assert act.biasprm[1] == pytest.approx(-kp) and act.biasprm[2] < 0
        assert model.actuator_biastype[act.id] == mujoco.mjtBias.mjBIAS_AFFINE


def test_masses(arm):
    model, _ = arm
    masses = [model.body(f"iiwa_link_{i}").mass[0] for i in range(8)]
    np.testing.assert_allclose(masses, LINK_MASSES)
    assert sum(masses) == pytest.approx(30.61)  # Drake's numbers; KUKA quotes 29.9 kg
    for i in range(8):
        body = model.body(f"iiwa_link_{i}")
        assert np.all(body.inertia > 0) and model.body_gravcomp[body.id] == 1.0
        assert np.linalg.norm(body.ipos) < 0.15  # centre of mass inside the link


def test_torque_sensors(arm):
    model, _ = arm
    for i in range(1, 8):
        sensor = model.sensor(f"iiwa_torque_{i}")
        assert sensor.type[0] == mujoco.mjtSensor.mjSENS_JOINTACTFRC
        assert sensor.objid[0] == model.joint(f"iiwa_joint_{i}").id


def test_geom_groups(arm):
    model, _ = arm
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            assert model.geom_group[g] == 3
            assert model.geom_contype[g] & model.geom_conaffinity[g] == 0  # no arm-arm contacts
        else:
            assert model.geom_group[g] == 2
