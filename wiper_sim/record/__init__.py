"""Logs of any run, and replay through the pipeline.

- Recording: wrap a backend's devices with RecordingArm / RecordingCamera / RecordingHumidifier / RecordingClock
  over one RunLog (an MCAP file of JSON messages with JSON schemas); the trial sees the same interfaces.
- Reading: RunLogReader(path) (messages by topic in log-time order, and every sample decoded into RunData),
  streaming: the file is read through the mcap library one record at a time, and frames decode when asked.
- Replay: open_replay(path) gives an arm, camera, humidifier and clock that serve back the recording in call
  order and raise ReplayDivergence where the trial asks something else.
- Truth: a recorded twin run also logs its scoring ground truth on /truth/* (RecordingTruth, write_truth);
  RecordedTruth reads it back for a replay that scores as the live run did.
- Bags: read_ros_bag(path) imports a ROS 1 or ROS 2 bag of an iiwa_stack session into RunData.

Every failure to read or write a log raises LogError naming the file and the byte offset or topic.

Modules: topics (the format: topics, JSON schemas), codec (JSON values, images), samples (RunData and its
samples), writer (RunLog), recording (the Recording* devices), mcap_file (MCAP records through the mcap
library), decoders (messages to samples), reader (RunLogReader), replay_devices, truth, bag_import.
"""

from wiper_sim.record.bag_import import iiwa_typestore, read_ros_bag
from wiper_sim.record.codec import decode_image, encode_image, from_json, to_json
from wiper_sim.record.errors import LogError, LogExistsError
from wiper_sim.record.reader import FrameSequence, RunLogReader, read_run_log
from wiper_sim.record.recording import RecordingArm, RecordingCamera, RecordingClock, RecordingHumidifier
from wiper_sim.record.samples import (
    CameraInfoSample,
    ClockSample,
    CommandSample,
    ControlModeSample,
    EventSample,
    FrameSample,
    HumidifierSample,
    JointSample,
    LogMessage,
    PoseSample,
    RunData,
    StreamSample,
    WrenchSample,
)
from wiper_sim.record.topics import MCAP_MAGIC, TOPIC_SCHEMAS, TOPICS
from wiper_sim.record.writer import RunLog
from wiper_sim.record.replay_devices import (
    ReplayArm,
    ReplayCamera,
    ReplayClock,
    ReplayDivergence,
    ReplayedDeviceError,
    ReplayHumidifier,
    ReplayScript,
    ReplaySession,
    open_replay,
    replayed_error,
)
from wiper_sim.record.truth import TRUTH_TOPICS, RecordedTruth, RecordedTruthError, RecordingTruth, write_truth

__all__ = [
    "TOPIC_SCHEMAS", "TOPICS", "CameraInfoSample", "ClockSample", "CommandSample", "ControlModeSample",
    "EventSample", "FrameSample", "HumidifierSample", "JointSample", "LogError", "LogExistsError", "LogMessage",
    "PoseSample", "RecordingArm", "RecordingCamera", "RecordingClock", "RecordingHumidifier", "ReplayArm",
    "ReplayCamera", "ReplayClock", "ReplayDivergence", "ReplayHumidifier", "ReplayScript", "ReplaySession",
    "ReplayedDeviceError", "RunData", "RunLog", "RunLogReader", "StreamSample", "WrenchSample", "decode_image",
    "encode_image", "iiwa_typestore", "open_replay", "read_ros_bag", "read_run_log", "replayed_error",
    "TRUTH_TOPICS", "RecordedTruth", "RecordedTruthError", "RecordingTruth", "write_truth",
    "FrameSequence", "MCAP_MAGIC", "from_json", "to_json",
]
