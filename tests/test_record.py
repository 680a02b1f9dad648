"""Run logs: record a scripted trial over fake devices, replay it, import ROS bags, and the errors."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("rosbags")

from wiper_sim.geometry import CameraIntrinsics, make_pose, rot_x, rot_z  # noqa: E402
from wiper_sim.record import (  # noqa: E402
    LogError,
    LogExistsError,
    RecordingArm,
    RecordingCamera,
    RecordingClock,
    RecordingHumidifier,
    ReplayCamera,
    ReplayDivergence,
    ReplayedDeviceError,
    RunLog,
    RunLogReader,
    iiwa_typestore,
    open_replay,
    read_ros_bag,
)
from wiper_sim.robot.interfaces import Arm, CartesianStiffness, ControlMode, Frame  # noqa: E402

# ---------------------------------------------------------------------------------------------------------------
# Fake devices: deterministic, tiny, implementing the protocols.

TCP_OFFSETS = {"flange": np.eye(4), "nozzle": make_pose(translation=(0, 0, 0.05)),
               "camera": make_pose(rot_x(0.1), (0, 0.03, 0.04)), "wiper": make_pose(translation=(0, 0, 0.12))}


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def wait(self, duration_s: float) -> None:
        self.t += duration_s


class FakeArm:
    def __init__(self, clock: FakeClock):
        self.clock = clock
        self.world_T_flange = make_pose(rot_z(0.3), (0.5, 0.0, 0.6))
        self.rng = np.random.default_rng(7)
        self.mode = ControlMode.POSITION

    def tool_pose(self, tcp: str = "flange") -> np.ndarray:
        return self.world_T_flange @ TCP_OFFSETS[tcp]

    def servo(self, world_T_tcp, duration_s, tcp="flange") -> None:
        self.world_T_flange = world_T_tcp @ np.linalg.inv(TCP_OFFSETS[tcp])
        self.clock.wait(duration_s)

    def wrench(self, tcp: str = "wiper") -> np.ndarray:
        return np.concatenate([[0.1, -0.2, -4.0 - self.world_T_flange[0, 3]], [0.0, 0.0, 0.0]]) + \
            self.rng.normal(0.0, 0.3, 6)

    def joint_positions(self) -> np.ndarray:
        return np.linspace(-0.5, 0.5, 7) + self.world_T_flange[:3, 3].sum()

    def set_control_mode(self, mode, stiffness=None) -> None:
        if stiffness is not None and max(stiffness.translational_n_per_m) > 5000:
            raise ValueError(f"refused: translational stiffness {stiffness.translational_n_per_m} above 5000 N/m")
        self.mode = mode

    def stop(self) -> None:
        pass


class FakeHumidifier:
    def __init__(self):
        self._on = False

    def on(self, intensity: float = 1.0) -> None:
        self._on = True

    def off(self) -> None:
        self._on = False

    @property
    def is_on(self) -> bool:
        return self._on


class FakeCamera:
    """Noisy images (PNG must keep them bit-exact) that depend on the arm's pose and the frame count."""

    def __init__(self, arm: FakeArm, clock: FakeClock):
        self.arm, self.clock = arm, clock
        self._intrinsics = CameraIntrinsics.from_fovy(64, 48, 60.0)
        self.count = 0
        self.stream_from = None

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self._intrinsics

    @property
    def fps(self) -> float:
        return 10.0

    def _grab(self, stamp_s: float) -> Frame:
        rng = np.random.default_rng(self.count)
        self.count += 1
        image = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
        image[:, : int(20 + 100 * self.arm.world_T_flange[1, 3]) % 64] //= 2
        return Frame(image=image, stamp_s=stamp_s, world_T_cam=self.arm.tool_pose("camera"),
                     intrinsics=self._intrinsics, exposure_s=0.01, meta={"gain": 1.5, "index": self.count})

    def frame(self) -> Frame:
        return self._grab(self.clock.now())

    def start_stream(self) -> None:
        self.stream_from = self.clock.now()

    def stop_stream(self) -> list[Frame]:
        n = int(round((self.clock.now() - self.stream_from) * self.fps))
        return [self._grab(self.stream_from + i / self.fps) for i in range(min(n, 4))]


def fake_devices():
    clock = FakeClock()
    arm = FakeArm(clock)
    return clock, arm, FakeHumidifier(), FakeCamera(arm, clock)


# ---------------------------------------------------------------------------------------------------------------
# A scripted trial over the interfaces, with closed loops so that replayed inputs drive the commands.


def trial(arm, camera, humidifier, clock, *, nudge_mm: float = 0.0, wrench_first: bool = False) -> dict:
    out = {"t": [clock.now()]}
    arm.set_control_mode(ControlMode.POSITION)
    start = arm.tool_pose("nozzle")
    humidifier.on(0.8)
    for k in range(3):
        target = start.copy()
        target[2, 3] += 0.01 * (k + 1) + (nudge_mm * 1e-3 if k == 1 else 0.0)
        arm.servo(target, 0.25, "nozzle")
    humidifier.off()
    out["mist_off"] = not humidifier.is_on
    camera.start_stream()
    for k in range(2):
        arm.servo(arm.tool_pose("camera") @ make_pose(rot_x(0.05)), 0.2, "camera")
    out["stream"] = camera.stop_stream()
    out["still"] = camera.frame()
    arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, CartesianStiffness())
    forces = []
    for _ in range(3):
        if wrench_first:
            forces.append(arm.wrench("wiper"))
        pose = arm.tool_pose("wiper")
        fz = forces[-1][2] if wrench_first else arm.wrench("wiper")[2]
        forces.append(fz)
        pose[0, 3] += 1e-3 * (-fz - 5.0)  # push until -f_z is 5 N
        arm.servo(pose, 0.1, "wiper")
    clock.wait(0.5)
    arm.stop()
    out["forces"] = forces
    out["q"] = arm.joint_positions()
    out["t"].append(clock.now())
    out["intensity"] = [float(f.image.mean()) for f in [*out["stream"], out["still"]]]
    out["digest"] = hashlib.sha256(b"".join(f.image.tobytes() for f in [*out["stream"], out["still"]])).hexdigest()
    out["intrinsics"] = camera.intrinsics
    return out


def record_trial(path, **log_options) -> dict:
    clock, arm, humidifier, camera = fake_devices()
    with RunLog(path, clock, **log_options) as log:
        log.scenario({"name": "round_trip", "seed": 3, "plate": {"azimuth_deg": 20.0}, "bad": float("nan")})
        log.event("phase_start", phase="trial")
        out = trial(RecordingArm(arm, log), RecordingCamera(camera, log), RecordingHumidifier(humidifier, log),
                    RecordingClock(clock, log))
        log.event("phase_end", phase="trial")
        log.result({"forces": out["forces"], "digest": out["digest"]})
    return out


def assert_same_outputs(live: dict, replay: dict) -> None:
    assert live.keys() == replay.keys()
    for a, b in zip([*live["stream"], live["still"]], [*replay["stream"], replay["still"]]):
        assert a.image.dtype == b.image.dtype and np.array_equal(a.image, b.image)
        assert np.array_equal(a.world_T_cam, b.world_T_cam) and a.stamp_s == b.stamp_s
        assert a.intrinsics == b.intrinsics and a.meta == b.meta and a.exposure_s == b.exposure_s
    for key in ("t", "forces", "intensity", "digest", "mist_off", "intrinsics"):
        assert live[key] == replay[key], key
    assert np.array_equal(live["q"], replay["q"])


@pytest.fixture
def recorded(tmp_path):
    path = tmp_path / "run.mcap"
    return path, record_trial(path)


# ---------------------------------------------------------------------------------------------------------------
# Round trip and replay


def test_recording_wrappers_are_the_same_protocols(tmp_path):
    clock, arm, humidifier, camera = fake_devices()
    with RunLog(tmp_path / "p.mcap", clock) as log:
        assert isinstance(RecordingArm(arm, log), Arm)


def test_replay_reproduces_the_live_trial_bit_exact(recorded):
    path, live = recorded
    session = open_replay(path)
    replayed = trial(session.arm, session.camera, session.humidifier, session.clock)
    assert_same_outputs(live, replayed)
    session.assert_finished()


def test_reader_serves_what_was_recorded(recorded):
    path, live = recorded
    reader = RunLogReader(path)
    assert reader.scenario()["plate"] == {"azimuth_deg": 20.0} and np.isnan(reader.scenario()["bad"])
    assert reader.result()["digest"] == live["digest"]
    frames = reader.frames()
    assert len(frames) == len(live["stream"]) + 1 == len(reader.frames("stream")) + 1
    assert all(np.array_equal(a.image, b.image) for a, b in zip(frames, [*live["stream"], live["still"]]))
    assert [e.data["phase"] for e in reader.events()] == ["trial", "trial"]
    assert [w.tcp for w in reader.wrenches()] == ["wiper"] * 3
    assert [c.kind for c in reader.commands()] == ["servo"] * 8 + ["stop"]
    assert [h.command for h in reader.humidifier_states()] == ["on", "off", "query"]
    assert reader.humidifier_states()[-1].is_on is False
    t = [m.log_time_ns for m in reader.messages()]
    assert t == sorted(t) and reader.topics["/camera/image"] == len(frames)
    seqs = [m.data["seq"] for m in reader.messages("/arm/command")]
    assert seqs == sorted(seqs)


def test_log_opens_with_the_official_mcap_reader(recorded):
    from mcap.reader import make_reader

    path, _ = recorded
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        assert {c.message_encoding for c in summary.channels.values()} == {"json"}
        names = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert names["/camera/image"] == "foxglove.CompressedImage"
        assert names["/camera/info"] == "foxglove.CameraCalibration"
        for schema in summary.schemas.values():
            assert json.loads(schema.data)["type"] == "object"
        for _, channel, message in reader.iter_messages(topics=["/camera/image"]):
            body = json.loads(message.data)
            assert body["format"] == "png" and set(body["timestamp"]) == {"sec", "nsec"}


def test_jpeg_option_is_close_but_lossy(tmp_path):
    live = record_trial(tmp_path / "j.mcap", image_format="jpeg", jpeg_quality=90)
    frames = RunLogReader(tmp_path / "j.mcap").frames()
    errors = [np.abs(a.image.astype(int) - b.image.astype(int)).mean() for a, b in
              zip(frames, [*live["stream"], live["still"]])]
    assert all(0 < e < 40 for e in errors)


# ---------------------------------------------------------------------------------------------------------------
# Divergence


def test_a_different_set_point_diverges_with_a_clear_message(recorded):
    path, _ = recorded
    session = open_replay(path)
    with pytest.raises(ReplayDivergence, match=r"/arm/command call #1: .*position differs by 2 mm") as info:
        trial(session.arm, session.camera, session.humidifier, session.clock, nudge_mm=2.0)
    assert info.value.topic == "/arm/command" and info.value.index == 1


def test_a_set_point_within_tolerance_replays(recorded):
    path, live = recorded
    session = open_replay(path, pos_tol_m=1e-3)
    replayed = trial(session.arm, session.camera, session.humidifier, session.clock, nudge_mm=0.5)
    assert_same_outputs(live, replayed)  # the nudged set-point is accepted and the recorded measurements served
    session.assert_finished()
    with pytest.raises(ReplayDivergence, match=r"position differs by 2 mm > 1 mm"):  # and the tolerance holds
        tight = open_replay(path, pos_tol_m=1e-3)
        trial(tight.arm, tight.camera, tight.humidifier, tight.clock, nudge_mm=2.0)


def test_calls_in_another_order_diverge(recorded):
    path, _ = recorded
    session = open_replay(path)
    with pytest.raises(ReplayDivergence, match="different order"):
        trial(session.arm, session.camera, session.humidifier, session.clock, wrench_first=True)


def test_asking_more_than_was_recorded_or_stopping_early_diverges(recorded):
    path, _ = recorded
    session = open_replay(path, strict_order=False)
    session.arm.joint_positions()
    with pytest.raises(ReplayDivergence, match=r"/arm/joint_state call #1: .*only 1 such calls"):
        session.arm.joint_positions()
    early = open_replay(path, strict_order=False)
    early.arm.set_control_mode(ControlMode.POSITION)
    with pytest.raises(ReplayDivergence, match="stopped early"):
        early.assert_finished()


def test_wrong_tcp_diverges(recorded):
    path, _ = recorded
    session = open_replay(path, strict_order=False)
    with pytest.raises(ReplayDivergence, match="tcp='flange'"):
        session.arm.tool_pose("flange")  # the trial first asked for the nozzle


def test_a_refused_switch_is_replayed_as_refused(tmp_path):
    clock, arm, *_ = fake_devices()
    stiff = CartesianStiffness(translational_n_per_m=(9000.0, 9000.0, 9000.0))
    with RunLog(tmp_path / "r.mcap", clock) as log:
        with pytest.raises(ValueError, match="refused"):
            RecordingArm(arm, log).set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, stiff)
    session = open_replay(tmp_path / "r.mcap")
    with pytest.raises(ReplayedDeviceError, match="refused") as raised:
        session.arm.set_control_mode(ControlMode.CARTESIAN_IMPEDANCE, stiff)
    # named like the recorded exception, so a trial's "error: ValueError: ..." status comes out the same
    assert type(raised.value).__name__ == "ValueError" and raised.value.topic == "/arm/control_mode"


# ---------------------------------------------------------------------------------------------------------------
# Errors and overwrite protection


def test_an_existing_log_is_never_overwritten_unless_asked(recorded):
    path, _ = recorded
    before = path.read_bytes()
    with pytest.raises(LogExistsError, match="overwrite=True"):
        RunLog(path, FakeClock())
    assert path.read_bytes() == before
    with RunLog(path, FakeClock(), overwrite=True) as log:
        log.event("again")
    assert [e.name for e in RunLogReader(path).events()] == ["again"]


@pytest.mark.parametrize("content, expected", [
    (b"", "empty"),
    (b"\x89PNG\r\n\x1a\n" + bytes(40), "PNG"),
    (b"name: default\nseed: 3\n", "text"),
    (b"#ROSBAG V2.0\n" + bytes(20), "read_ros_bag"),
])
def test_files_of_other_formats_are_refused(tmp_path, content, expected):
    path = tmp_path / "fake.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match=expected) as info:
        RunLogReader(path)
    assert str(path) in str(info.value)


def test_a_missing_file_is_a_log_error(tmp_path):
    with pytest.raises(LogError, match="cannot read"):
        RunLogReader(tmp_path / "nope.mcap")


def test_a_truncated_log_names_the_offset_and_what_was_read(recorded):
    path, _ = recorded
    data = path.read_bytes()
    cut = path.with_name("cut.mcap")
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(LogError, match=r"truncated log\?.*at byte \d+ of \d+; read so far: \d+ messages"):
        RunLogReader(cut)
    partial = RunLogReader(cut, allow_truncated=True)
    assert partial.truncated_at is not None
    assert 0 < len(list(partial.messages())) < len(list(RunLogReader(path).messages()))
    assert partial.events()[0].data == {"phase": "trial"}  # events flush, so the first one survives


def test_a_flipped_bit_is_caught_by_the_crc(recorded):
    path, _ = recorded
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(LogError, match="CRC|malformed|corrupted|decompress"):
        RunLogReader(path)


def test_a_missing_topic_is_named(tmp_path):
    with RunLog(tmp_path / "e.mcap", FakeClock()) as log:
        log.event("only an event")
    reader = RunLogReader(tmp_path / "e.mcap")
    with pytest.raises(LogError, match="/run/scenario is missing"):
        reader.scenario()
    with pytest.raises(LogError, match="/run/result is missing"):
        reader.result()


def test_an_mcap_file_that_is_not_a_run_log_is_refused(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("x", "jsonschema", b"{}")
        channel = writer.register_channel("/chatter", "json", schema)
        writer.add_message(channel, log_time=0, data=b"{}", publish_time=0)
        writer.finish()
    with pytest.raises(LogError, match=r"not a wiper_sim run log.*/chatter"):
        RunLogReader(path)


def test_unloggable_values_fail_at_record_time(tmp_path):
    with RunLog(tmp_path / "u.mcap", FakeClock()) as log:
        with pytest.raises(TypeError, match=r"/run/scenario.scenario.thing"):
            log.scenario({"thing": object()})


# ---------------------------------------------------------------------------------------------------------------
# ROS bag import

FLANGE_T_CAM = make_pose(rot_x(0.2), (0.0, 0.05, 0.02))
INFO_K = (300.0, 0.0, 31.5, 0.0, 310.0, 23.5, 0.0, 0.0, 1.0)


def _quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    w = np.sqrt(max(0.0, 1 + np.trace(rotation))) / 2
    return ((rotation[2, 1] - rotation[1, 2]) / (4 * w), (rotation[0, 2] - rotation[2, 0]) / (4 * w),
            (rotation[1, 0] - rotation[0, 1]) / (4 * w), w)


def _poses():
    return [make_pose(rot_z(0.1 * k), (0.5 + 0.01 * k, 0.0, 0.6)) for k in range(3)]


def _image(k: int) -> np.ndarray:
    return np.random.default_rng(100 + k).integers(0, 256, (48, 64, 3), dtype=np.uint8)


def _bag_messages(ts, ros_version: int, compressed: bool):
    """(topic, msgtype, stamp ns, message) for a 3-sample iiwa session with two camera images."""
    T = ts.types
    time = T["builtin_interfaces/msg/Time"]

    def header(ns):
        stamp = time(sec=ns // 10**9, nanosec=ns % 10**9)
        return T["std_msgs/msg/Header"](**({"seq": 0} if ros_version == 1 else {}), stamp=stamp, frame_id="world")

    vec, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    out = []
    base = 1_700_000_000 * 10**9
    for k, pose in enumerate(_poses()):
        ns = base + k * 100_000_000
        x, y, z, w = _quaternion(pose[:3, :3])
        p = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
                                        orientation=quat(x=x, y=y, z=z, w=w))
        out.append(("/iiwa/state/CartesianPose", "geometry_msgs/msg/PoseStamped", ns,
                    T["geometry_msgs/msg/PoseStamped"](header=header(ns), pose=p)))
        wrench = T["geometry_msgs/msg/Wrench"](force=vec(x=0.1 * k, y=0.0, z=-5.0 - k),
                                               torque=vec(x=0.0, y=0.01, z=0.0))
        zero = T["geometry_msgs/msg/Wrench"](force=vec(x=0.0, y=0.0, z=0.0), torque=vec(x=0.0, y=0.0, z=0.0))
        out.append(("/iiwa/state/CartesianWrench", "iiwa_msgs/msg/CartesianWrench", ns + 1000,
                    T["iiwa_msgs/msg/CartesianWrench"](header=header(ns + 1000), wrench=wrench, inaccuracy=zero)))
        joints = T["iiwa_msgs/msg/JointQuantity"](**{f"a{i}": 0.1 * i + 0.01 * k for i in range(1, 8)})
        out.append(("/iiwa/state/JointPosition", "iiwa_msgs/msg/JointPosition", ns + 2000,
                    T["iiwa_msgs/msg/JointPosition"](header=header(ns + 2000), position=joints)))
    info_fields = {"D" if ros_version == 1 else "d": np.zeros(5), "K" if ros_version == 1 else "k": np.array(INFO_K),
                   "R" if ros_version == 1 else "r": np.eye(3).ravel(),
                   "P" if ros_version == 1 else "p": np.zeros(12)}
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    out.append(("/camera/camera_info", "sensor_msgs/msg/CameraInfo", base, T["sensor_msgs/msg/CameraInfo"](
        header=header(base), height=48, width=64, distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi,
        **info_fields)))
    for k in range(2):
        ns = base + 50_000_000 + k * 100_000_000  # half-way between two poses
        if compressed:
            import cv2

            data = cv2.imencode(".png", cv2.cvtColor(_image(k), cv2.COLOR_RGB2BGR))[1].ravel()
            msg = T["sensor_msgs/msg/CompressedImage"](header=header(ns), format="png", data=data)
            out.append(("/camera/image_raw/compressed", "sensor_msgs/msg/CompressedImage", ns, msg))
        else:
            bgr = np.ascontiguousarray(_image(k)[:, :, ::-1])
            msg = T["sensor_msgs/msg/Image"](header=header(ns), height=48, width=64, encoding="bgr8", is_bigendian=0,
                                             step=64 * 3, data=bgr.ravel())
            out.append(("/camera/image_raw", "sensor_msgs/msg/Image", ns, msg))
    return out


def write_ros1_bag(path, skip_topic=None):
    from rosbags.rosbag1 import Writer

    ts = iiwa_typestore(1)
    with Writer(path) as writer:
        connections = {}
        for topic, msgtype, ns, msg in _bag_messages(ts, 1, compressed=False):
            if topic == skip_topic:
                continue
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(connections[topic], ns, ts.serialize_ros1(msg, msgtype))


def write_ros2_bag(path, storage: str):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = iiwa_typestore(2)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connections = {}
        for topic, msgtype, ns, msg in _bag_messages(ts, 2, compressed=True):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(connections[topic], ns, ts.serialize_cdr(msg, msgtype))


def check_bag_data(data):
    poses = _poses()
    assert [p.tcp for p in data.tool_poses] == ["flange"] * 3
    for sample, pose in zip(data.tool_poses, poses):
        np.testing.assert_allclose(sample.world_T_tcp, pose, atol=1e-12)
    assert [round(s.t_s, 6) for s in data.tool_poses] == [0.0, 0.1, 0.2]
    np.testing.assert_allclose([w.wrench for w in data.wrenches],
                               [[0.1 * k, 0, -5.0 - k, 0, 0.01, 0] for k in range(3)])
    np.testing.assert_allclose(data.joint_states[2].positions_rad, [0.1 * i + 0.02 for i in range(1, 8)], rtol=1e-6)
    assert len(data.frames) == 2
    for k, sample in enumerate(data.frames):
        frame = sample.frame
        assert np.array_equal(frame.image, _image(k)) and frame.image.dtype == np.uint8
        assert frame.intrinsics == CameraIntrinsics(64, 48, 300.0, 310.0, 31.5, 23.5)
        assert abs(frame.stamp_s - (0.05 + 0.1 * k)) < 1e-9
        midway = poses[k].copy()
        midway[:3, 3] = (poses[k][:3, 3] + poses[k + 1][:3, 3]) / 2
        midway[:3, :3] = rot_z(0.1 * k + 0.05)
        np.testing.assert_allclose(frame.world_T_cam, midway @ FLANGE_T_CAM, atol=1e-9)


def test_ros1_bag_import(tmp_path):
    path = tmp_path / "session.bag"
    write_ros1_bag(path)
    data = read_ros_bag(path, flange_T_cam=FLANGE_T_CAM)
    check_bag_data(data)
    assert data.meta["ros_version"] == 1
    assert np.array_equal(ReplayCamera(data).frame().image, _image(0))  # bag frames replay through a Camera


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_import(tmp_path, storage):
    path = tmp_path / f"session_{storage}"
    write_ros2_bag(path, storage)
    check_bag_data(read_ros_bag(path, flange_T_cam=FLANGE_T_CAM))


def test_bag_errors_are_log_errors(tmp_path):
    path = tmp_path / "partial.bag"
    write_ros1_bag(path, skip_topic="/iiwa/state/CartesianWrench")
    with pytest.raises(LogError, match=r"/iiwa/state/CartesianWrench is missing .*CartesianPose"):
        read_ros_bag(path, flange_T_cam=FLANGE_T_CAM)
    data = read_ros_bag(path, require=(), flange_T_cam=FLANGE_T_CAM)
    assert data.wrenches == [] and len(data.tool_poses) == 3
    with pytest.raises(LogError, match="flange_T_cam"):
        read_ros_bag(path, require=())
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + bytes(30))
    with pytest.raises(LogError, match="cannot read the bag"):
        read_ros_bag(broken)
    with pytest.raises(LogError, match="not a ROS bag"):
        read_ros_bag(tmp_path)
