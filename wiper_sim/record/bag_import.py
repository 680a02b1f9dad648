"""Import a ROS bag recorded from a real iiwa_stack session into the same RunData as a run log.

ROS 1 `.bag` files and ROS 2 bag folders (sqlite3 or MCAP storage) are read with rosbags' AnyReader, without ROS.
iiwa_stack's own messages (iiwa_msgs/CartesianWrench, JointPosition, JointQuantity) are registered from their
.msg definitions for bags that do not embed them. Mapped topics:
  /iiwa/state/CartesianPose    geometry_msgs/PoseStamped (or iiwa_msgs/CartesianPose) -> tool_poses (tcp "flange")
  /iiwa/state/CartesianWrench  iiwa_msgs/CartesianWrench (or geometry_msgs/WrenchStamped) -> wrenches (tcp "wiper")
  /iiwa/state/JointPosition    iiwa_msgs/JointPosition a1..a7 (or sensor_msgs/JointState) -> joint_states (rad)
  every sensor_msgs/Image or CompressedImage topic (or `image_topics`) -> frames (RGB uint8), with the intrinsics
  from a sensor_msgs/CameraInfo topic (or `intrinsics`) and world_T_cam = world_T_flange(t) @ `flange_T_cam`,
  the flange pose interpolated at the image stamp.
Times are header stamps (the bag's receive time where a stamp is zero), as seconds since the earliest one.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from wiper_sim.geometry import CameraIntrinsics, slerp_rotation
from wiper_sim.record.errors import LogError
from wiper_sim.record.samples import FrameSample, JointSample, PoseSample, RunData, WrenchSample
from wiper_sim.robot.interfaces import Frame

POSE_TOPIC = "/iiwa/state/CartesianPose"
WRENCH_TOPIC = "/iiwa/state/CartesianWrench"
JOINT_TOPIC = "/iiwa/state/JointPosition"

IIWA_MSG_DEFINITIONS = {
    "iiwa_msgs/msg/JointQuantity": "\n".join(f"float32 a{i}" for i in range(1, 8)) + "\n",
    "iiwa_msgs/msg/JointPosition": "Header header\nJointQuantity position\n",
    "iiwa_msgs/msg/CartesianWrench": "Header header\ngeometry_msgs/Wrench wrench\ngeometry_msgs/Wrench inaccuracy\n",
}
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_CHANNELS = {"rgb8": (3, None), "bgr8": (3, cv2.COLOR_BGR2RGB), "rgba8": (4, cv2.COLOR_RGBA2RGB),
             "bgra8": (4, cv2.COLOR_BGRA2RGB), "mono8": (1, cv2.COLOR_GRAY2RGB), "8UC3": (3, None),
             "8UC1": (1, cv2.COLOR_GRAY2RGB)}


def iiwa_typestore(ros_version: int = 1):
    """A rosbags typestore (ROS 1 Noetic or ROS 2 Humble) with the iiwa_msgs types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
    types = {}
    for name, text in IIWA_MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation of a (normalised) quaternion (x, y, z, w), as in geometry_msgs/Quaternion."""
    q = np.array([w, x, y, z], dtype=float)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"quaternion {q.tolist()} has no rotation")
    w, x, y, z = q / norm
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _stamp_ns(msg, bag_ns: int) -> int:
    header = getattr(msg, "header", None)
    if header is None:
        return bag_ns
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns > 0 else bag_ns


def _pose_matrix(msg) -> np.ndarray:
    pose = msg.poseStamped.pose if hasattr(msg, "poseStamped") else msg.pose
    p, q = pose.position, pose.orientation
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(q.x, q.y, q.z, q.w)
    out[:3, 3] = (p.x, p.y, p.z)
    return out


def _wrench_vector(msg) -> np.ndarray:
    f, t = msg.wrench.force, msg.wrench.torque
    return np.array([f.x, f.y, f.z, t.x, t.y, t.z], dtype=float)


def _joint_vector(msg) -> np.ndarray:
    position = msg.position
    if hasattr(position, "a1"):
        return np.array([getattr(position, f"a{i}") for i in range(1, 8)], dtype=float)
    return np.asarray(position, dtype=float).copy()


def _raw_image(msg) -> np.ndarray:
    """An RGB uint8 image from a sensor_msgs/Image (ValueError on an encoding it cannot map)."""
    if msg.encoding not in _CHANNELS:
        raise ValueError(f"image encoding {msg.encoding!r} is not supported (supported: {sorted(_CHANNELS)})")
    channels, conversion = _CHANNELS[msg.encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * channels or data.size < h * step:
        raise ValueError(f"{msg.encoding} image {w}x{h} with step {step} needs {h * step} bytes, has {data.size}")
    image = data[:h * step].reshape(h, step)[:, :w * channels].reshape(h, w, channels)
    image = image[:, :, 0] if channels == 1 else image
    return np.ascontiguousarray(image if conversion is None else cv2.cvtColor(image, conversion))


def _compressed_image(msg) -> np.ndarray:
    image = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"cannot decode a {len(msg.data)}-byte {msg.format!r} compressed image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _intrinsics_from_info(msg) -> CameraIntrinsics:
    k = np.asarray(getattr(msg, "k", None) if hasattr(msg, "k") else msg.K, dtype=float)
    return CameraIntrinsics(int(msg.width), int(msg.height), float(k[0]), float(k[4]), float(k[2]), float(k[5]))


def _interpolate_pose(poses: list[tuple[int, np.ndarray]], stamp_ns: int) -> tuple[np.ndarray, float]:
    """world_T_flange at `stamp_ns` (linear position, geodesic rotation) and the gap (s) to the nearest sample."""
    stamps = np.array([s for s, _ in poses])
    i = int(np.searchsorted(stamps, stamp_ns))
    if i == 0 or i == len(poses):
        j = 0 if i == 0 else len(poses) - 1
        return poses[j][1].copy(), abs(stamp_ns - stamps[j]) / 1e9
    (s0, a), (s1, b) = poses[i - 1], poses[i]
    u = (stamp_ns - s0) / (s1 - s0) if s1 > s0 else 0.0
    out = np.eye(4)
    out[:3, :3] = slerp_rotation(a[:3, :3], b[:3, :3], u)
    out[:3, 3] = (1 - u) * a[:3, 3] + u * b[:3, 3]
    return out, min(stamp_ns - s0, s1 - stamp_ns) / 1e9


def _bag_paths(path: Path) -> tuple[list[Path], int]:
    if path.is_file() and path.suffix == ".bag":
        return [path], 1
    if path.is_dir() and (path / "metadata.yaml").exists():
        return [path], 2
    if path.is_file() and path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").exists():
        return [path.parent], 2
    if not path.exists():
        raise LogError(f"{path}: no such bag")
    raise LogError(f"{path}: not a ROS bag (expected a ROS 1 .bag file or a ROS 2 bag folder with metadata.yaml)")


def read_ros_bag(path: str | Path, *, pose_topic: str = POSE_TOPIC, wrench_topic: str = WRENCH_TOPIC,
                 joint_topic: str = JOINT_TOPIC, image_topics: tuple[str, ...] | None = None,
                 require: tuple[str, ...] | None = None, flange_T_cam: np.ndarray | None = None,
                 intrinsics: CameraIntrinsics | None = None, pose_tcp: str = "flange",
                 wrench_tcp: str = "wiper") -> RunData:
    """RunData from a ROS 1 or ROS 2 bag of an iiwa_stack session (see the module docstring for the mapping).

    `require` lists topics that must be present (default: the pose, wrench and joint topics); a missing one
    raises LogError naming it and the bag's topics. Images need `flange_T_cam` (4x4, the hand-eye calibration,
    metres) and intrinsics (from a CameraInfo topic, else `intrinsics`), else LogError.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    paths, ros_version = _bag_paths(path)
    require = (pose_topic, wrench_topic, joint_topic) if require is None else tuple(require)
    try:
        with AnyReader(paths, default_typestore=iiwa_typestore(ros_version)) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            missing = [t for t in require if t not in topics]
            if missing:
                raise LogError(f"{path}: topic {missing[0]} is missing (the bag has: {sorted(topics)})")
            chosen = _choose(topics, pose_topic, wrench_topic, joint_topic, image_topics)
            connections = [c for c in reader.connections if c.topic in chosen]
            records = []
            for order, (conn, bag_ns, raw) in enumerate(reader.messages(connections=connections)):
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception as exc:  # rosbags raises several types for damaged data
                    raise LogError(f"{path}: cannot decode a {conn.msgtype} message on {conn.topic} at bag time "
                                   f"{bag_ns} ns: {exc}") from None
                records.append((_stamp_ns(msg, bag_ns), order, chosen[conn.topic], conn.topic, msg))
    except LogError:
        raise
    except Exception as exc:  # rosbags' reader errors (missing files, bad headers, bad storage)
        raise LogError(f"{path}: cannot read the bag: {type(exc).__name__}: {exc}") from None
    return _build(path, ros_version, sorted(records, key=lambda r: (r[0], r[1])), flange_T_cam, intrinsics,
                  pose_tcp, wrench_tcp)


def _choose(topics: dict[str, str], pose_topic, wrench_topic, joint_topic, image_topics) -> dict[str, str]:
    """Topic -> kind ("pose", "wrench", "joints", "image", "info") for what the import reads."""
    chosen = {t: kind for t, kind in ((pose_topic, "pose"), (wrench_topic, "wrench"), (joint_topic, "joints"))
              if t in topics}
    images = [t for t, m in topics.items() if m in IMAGE_TYPES] if image_topics is None else list(image_topics)
    for topic in images:
        if topics.get(topic) not in IMAGE_TYPES:
            raise LogError(f"topic {topic} is {topics.get(topic, 'missing')}, not a sensor_msgs image")
        chosen[topic] = "image"
    chosen.update({t: "info" for t, m in topics.items() if m == "sensor_msgs/msg/CameraInfo"})
    return chosen


def _build(path: Path, ros_version: int, records: list, flange_T_cam, intrinsics, pose_tcp, wrench_tcp) -> RunData:
    data = RunData(source=str(path), meta={"ros_version": ros_version, "t0_ns": records[0][0] if records else 0})
    t0 = data.meta["t0_ns"]
    poses = [(r[0], _decode(path, r, _pose_matrix)) for r in records if r[2] == "pose"]
    infos = [(r[3], _decode(path, r, _intrinsics_from_info)) for r in records if r[2] == "info"]
    for seq, record in enumerate(records):
        stamp, _, kind, topic, msg = record
        t_s = (stamp - t0) / 1e9
        if kind == "pose":
            data.tool_poses.append(PoseSample(seq=seq, t_s=t_s, tcp=pose_tcp,
                                              world_T_tcp=_decode(path, record, _pose_matrix)))
        elif kind == "wrench":
            data.wrenches.append(WrenchSample(seq=seq, t_s=t_s, tcp=wrench_tcp,
                                              wrench=_decode(path, record, _wrench_vector)))
        elif kind == "joints":
            data.joint_states.append(JointSample(seq=seq, t_s=t_s, positions_rad=_decode(path, record, _joint_vector)))
        elif kind == "image":
            frame = _frame(path, topic, msg, stamp, t_s, poses, infos, flange_T_cam, intrinsics)
            index = len(data.frames)
            data.frames.append(FrameSample(seq=seq, t_s=t_s, source="frame", call_index=index, frame_index=index,
                                           frame=frame))
    return data


def _decode(path: Path, record, fn):
    try:
        return fn(record[4])
    except (ValueError, AttributeError, IndexError) as exc:
        raise LogError(f"{path}: bad message on {record[3]} at {record[0]} ns: {exc}") from None


def _frame(path, topic, msg, stamp, t_s, poses, infos, flange_T_cam, intrinsics) -> Frame:
    image = _decode(path, (stamp, 0, "image", topic, msg), _compressed_image if hasattr(msg, "format") else _raw_image)
    if flange_T_cam is None:
        raise LogError(f"{path}: images on {topic} need flange_T_cam (the hand-eye calibration) to place the camera")
    if not poses:
        raise LogError(f"{path}: images on {topic} but no flange poses to place the camera")
    namespace = topic.rsplit("/", 1)[0]
    same_ns = [k for t, k in infos if t.rsplit("/", 1)[0] == namespace]
    known = same_ns[0] if same_ns else (infos[0][1] if len(infos) == 1 else intrinsics)
    if known is None:
        raise LogError(f"{path}: images on {topic} but no sensor_msgs/CameraInfo for them; pass intrinsics=")
    world_T_flange, gap_s = _interpolate_pose(poses, stamp)
    return Frame(image=image, stamp_s=t_s, world_T_cam=world_T_flange @ np.asarray(flange_T_cam, float),
                 intrinsics=known, meta={"topic": topic, "pose_gap_s": gap_s})
