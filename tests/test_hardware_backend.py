"""The cell from its YAML against the fake rosbridge (iiwa_stack) and the fake humidifier MCU; the explicit flag;
the dry run (a plan JSON and PNG, nothing moved)."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")
pytest.importorskip("serial")
cv2 = pytest.importorskip("cv2")

from fakes.fake_humidifier_mcu import FakeMcu  # noqa: E402
from fakes.fake_rosbridge import FakeIiwaRosbridge  # noqa: E402
from wiper_sim import cli  # noqa: E402
from wiper_sim.config import load_scenario  # noqa: E402
from wiper_sim.app.dry_run import dry_run_plan  # noqa: E402
from wiper_sim.hardware.backend import hardware_devices  # noqa: E402
from wiper_sim.hardware.cell import CellConfig, CellConfigError, nominal_flange_T_tcp  # noqa: E402
from wiper_sim.hardware.safety import HardwareNotEnabledError, SafeArm, SafetyError  # noqa: E402
from wiper_sim.robot.interfaces import Arm, Camera, Humidifier  # noqa: E402

W, H = 64, 48


@pytest.fixture
def bridge():
    with FakeIiwaRosbridge(rate_hz=100.0, max_speed_m_per_s=0.5) as fake:
        yield fake


@pytest.fixture
def mcu(tmp_path):
    with FakeMcu(tmp_path, wdt_ms=1000, max_runtime_s=30) as fake:
        yield fake


@pytest.fixture
def images(tmp_path):
    for k in range(6):
        assert cv2.imwrite(str(tmp_path / f"img_{k:04d}.png"), np.full((H, W, 3), 20 * k, np.uint8))
    return str(tmp_path / "img_%04d.png")


def _cell_yaml(tmp_path, bridge_port: int, serial_port: str, camera_device: str) -> str:
    path = tmp_path / "cell.yaml"
    path.write_text(f"""
robot: {{host: 127.0.0.1, port: {bridge_port}, namespace: /iiwa, timeout_s: 2.0}}
humidifier: {{port: {serial_port}, watchdog_ms: 1000}}
camera: {{device: "{camera_device}", width: {W}, height: {H}, fps: 30, intrinsics: {{fx: 60.0, fy: 60.0, cx: 31.5, cy: 23.5}}}}
safety: {{workspace_min_m: [0.2, -0.6, 0.05], workspace_max_m: [1.0, 0.6, 1.2], max_speed_m_per_s: 0.25,
         force_limit_n: 25.0}}
""")
    return str(path)


def test_default_tools_are_the_gripper_models_sites(scenarios_dir):
    """The hardware's nominal flange_T_tcp (the mount drawing) equals the twin's gripper model, tool by tool."""
    from wiper_sim.geometry import invert
    from wiper_sim.sim.arm import SimArm
    from wiper_sim.sim.world import SimWorld

    arm = SimArm(SimWorld(load_scenario(scenarios_dir / "paper_mirror.yaml")))
    world_T_flange = arm.tool_pose("flange")
    nominal = nominal_flange_T_tcp()
    assert set(nominal) == {"nozzle", "camera", "wiper"}
    for name, flange_T_tcp in nominal.items():
        np.testing.assert_allclose(invert(world_T_flange) @ arm.tool_pose(name), flange_T_tcp, atol=1e-5,
                                   err_msg=name)
    np.testing.assert_allclose(nominal["wiper"][:3, 3], [0.0, 0.0, 0.210], atol=1e-9)


def test_refused_without_the_explicit_flag(tmp_path, bridge, mcu, images):
    cell = _cell_yaml(tmp_path, bridge.port, mcu.port, images)
    for enable in (False, None, "yes", 1):
        with pytest.raises(HardwareNotEnabledError, match="--i-have-checked-the-cell"):
            hardware_devices(cell, enable=enable, dry_run=False)
    assert bridge.connections == 0 and not bridge.commands  # nothing was even connected
    assert not mcu.state()["disc_on"]


def test_backend_assembles_the_cell(tmp_path, bridge, mcu, images):
    cell = _cell_yaml(tmp_path, bridge.port, mcu.port, images)
    devices = hardware_devices(cell, enable=True, dry_run=False)
    try:
        assert isinstance(devices.arm, SafeArm) and isinstance(devices.arm, Arm)
        assert isinstance(devices.humidifier, Humidifier) and isinstance(devices.camera, Camera)
        start = devices.arm.tool_pose("flange")
        np.testing.assert_allclose(start[:3, 3], [0.5, 0.0, 0.6], atol=1e-6)
        # the TCPs are the gripper's: the wiper face 210 mm along the flange's z
        wiper = devices.arm.tool_pose("wiper")
        np.testing.assert_allclose(wiper[:3, 3], start[:3, 3] + start[:3, 2] * 0.210, atol=1e-6)
        devices.humidifier.on(0.5)
        assert mcu.state()["disc_on"] and devices.humidifier.is_on
        devices.humidifier.off()
        assert not mcu.state()["disc_on"]
        frame = devices.camera.frame()
        assert frame.image.shape == (H, W, 3) and frame.intrinsics.fx == 60.0
        expected = devices.arm.tool_pose("camera")
        np.testing.assert_allclose(frame.world_T_cam[:3, 3], expected[:3, 3], atol=2e-3)
        # the safety wrapper: a target outside the box never reaches the robot
        n_commands = len(bridge.commands)
        outside = start.copy()
        outside[2, 3] = 0.0
        with pytest.raises(SafetyError, match="workspace box"):
            devices.arm.servo(outside, 1.0, "flange")
        too_fast = start.copy()
        too_fast[0, 3] += 0.2
        with pytest.raises(SafetyError, match="above the limit"):
            devices.arm.servo(too_fast, 0.1, "flange")
        assert len(bridge.commands) == n_commands
        t0 = devices.clock.now()
        devices.clock.wait(0.05)
        assert devices.clock.now() - t0 >= 0.05
    finally:
        devices.backend.close()
    assert not mcu.state()["disc_on"]


def test_bad_cell_yaml_names_the_file_and_key(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("robot: {hots: x}\n")
    with pytest.raises(CellConfigError, match=r"cell.yaml: robot.hots"):
        CellConfig.load(path)
    path.write_text("tools: {wiper: [[1, 0, 0], [0, 1, 0]]}\n")
    with pytest.raises(CellConfigError, match=r"tools.wiper.*4x4"):
        CellConfig.load(path)
    path.write_text("safety: {max_speed_m_per_s: -1}\n")
    with pytest.raises(CellConfigError, match=r"safety"):
        CellConfig.load(path)
    with pytest.raises(CellConfigError, match="no such cell"):
        CellConfig.load(tmp_path / "missing.yaml")


def test_dry_run_plans_and_moves_nothing(tmp_path, bridge, mcu, images, scenarios_dir):
    cell = _cell_yaml(tmp_path, bridge.port, mcu.port, images)
    scenario = load_scenario(scenarios_dir / "paper_mirror.yaml")
    out = tmp_path / "plan"
    result = dry_run_plan(scenario, out, cell)
    assert result["status"].startswith("ok") and "before perception" in result["status"]
    plan = json.loads((out / "plan.json").read_text())
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    phases = [p["phase"] for p in plan["phases"]]
    assert phases[:4] == ["approach", "reference scan", "spray", "scan"]
    assert plan["n_setpoints"] == len(plan["setpoints"]) > 1000
    assert [e["event"] for e in plan["humidifier"]] == ["humidifier_on", "humidifier_off"]
    # the planned spray stays at r = 100 mm in front of the stage (x = 0.9 m): the nozzle near x = 0.8 m
    nozzle = np.array([np.asarray(sp["world_T_tcp"])[:3, 3] for sp in plan["setpoints"] if sp["tcp"] == "nozzle"])
    assert np.all(np.abs(nozzle[-50:, 0] - 0.8) < 0.01)
    # nothing moved, nothing misted, nothing even connected
    assert bridge.connections == 0 and not bridge.commands
    assert not mcu.state()["disc_on"]
    with pytest.raises(FileExistsError):
        dry_run_plan(scenario, out, cell)


def _run_parser():
    return cli.build_parser()


def test_cli_dry_run_and_refusal(tmp_path, bridge, mcu, images, scenarios_dir, capsys):
    cell = _cell_yaml(tmp_path, bridge.port, mcu.port, images)
    scenario = str(scenarios_dir / "paper_mirror.yaml")
    args = _run_parser().parse_args(["run", scenario, "--dry-run", "--out", str(tmp_path / "dry")])
    assert args.func(args) == 0
    assert (tmp_path / "dry" / "plan.json").exists() and (tmp_path / "dry" / "plan.png").exists()
    args = _run_parser().parse_args(["run", scenario, "--hardware", cell, "--out", str(tmp_path / "real")])
    assert args.func(args) == 2
    assert "--i-have-checked-the-cell" in capsys.readouterr().err
    assert bridge.connections == 0 and not (tmp_path / "real").exists()
