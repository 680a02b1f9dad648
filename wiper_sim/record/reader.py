"""RunLogReader: a run log read back, streaming.

Opening a log reads it once, one record at a time, through the mcap library (mcap_file.McapFile): every record,
CRC and JSON message is checked then, so a file that is not MCAP, not a wiper_sim run log, truncated (unless
`allow_truncated`), corrupted or holding malformed JSON raises LogError naming the file and the byte offset or
topic. What the reader keeps is small: an index (topic, log time, seq and position of every message) and the
samples of RunData; a frame's pixels stay in the file until they are asked for.

- messages(topic) reads the messages back from the file in log-time order, one at a time;
- data() gives every kind of sample in call order (RunData); its FrameSamples decode their frame when asked;
- frames(source) is a sequence of the recorded frames that decodes each one when it is reached: iterating it
  holds one frame at a time.
"""

from __future__ import annotations

import json
from array import array
from collections.abc import Sequence
from pathlib import Path
from typing import Iterator

import numpy as np

from wiper_sim.record.codec import from_json
from wiper_sim.record.decoders import (
    RUN_DATA_LISTS,
    SAMPLE_DECODERS,
    FrameSpec,
    base,
    decode_frame,
    frame_spec,
    image_payload,
    run_record,
)
from wiper_sim.record.errors import LogError
from wiper_sim.record.mcap_file import McapFile, Position
from wiper_sim.record.samples import (
    CommandSample,
    EventSample,
    FrameSample,
    HumidifierSample,
    JointSample,
    LogMessage,
    PoseSample,
    RunData,
    WrenchSample,
)
from wiper_sim.record.topics import LOG_FORMAT
from wiper_sim.robot.interfaces import Frame

_MALFORMED = (KeyError, TypeError, ValueError, IndexError)


class _Index:
    """Per message, in file order: topic id, log time (ns), seq, and Position; compact columns."""

    def __init__(self):
        self.topics: list[str] = []
        self._ids: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.topic, self.log_time, self.seq = array("H"), array("Q"), array("q")
        self.offset, self.index = array("q"), array("q")

    def add(self, topic: str, log_time: int, seq: int, offset: int, index: int) -> None:
        if topic not in self._ids:
            self._ids[topic] = len(self.topics)
            self.topics.append(topic)
        self.topic.append(self._ids[topic])
        self.log_time.append(log_time)
        self.seq.append(seq)
        self.offset.append(offset)
        self.index.append(index)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def order(self, topic: str | None) -> np.ndarray:
        """Rows of `topic` (all if None) in log-time order, ties in call order."""
        rows = np.arange(len(self.seq))
        if topic is not None:
            if topic not in self._ids:
                return rows[:0]
            rows = rows[np.frombuffer(self.topic, np.uint16) == self._ids[topic]]
        log_time, seq = np.frombuffer(self.log_time, np.uint64)[rows], np.frombuffer(self.seq, np.int64)[rows]
        return rows[np.lexsort((seq, log_time))]

    def position(self, row: int) -> Position:
        return self.offset[row], self.index[row]


class _DataBuilder:
    """RunData from the messages of a scan, in file order; the first malformed sample is kept as the error that
    data() raises."""

    def __init__(self, path: Path):
        self.path = path
        self.error: LogError | None = None
        self.lists: dict[str, list] = {name: [] for name in set(RUN_DATA_LISTS.values()) - {"frames"}}
        self.records: dict[str, tuple[int, dict]] = {}  # "scenario"/"result" -> (seq, value), the latest call
        self.frames: list[tuple[FrameSpec, int]] = []  # with the offset of the /camera/frame message
        self.images: dict[int, tuple[Position, int]] = {}  # frame index -> position and offset on /camera/image

    def add(self, m: LogMessage, position: Position) -> None:
        if self.error is not None:
            return
        try:
            if m.topic in ("/run/scenario", "/run/result"):
                key = m.topic.rsplit("/", 1)[1]
                value = run_record(m.data, key)
                if key not in self.records or self.records[key][0] <= m.data["seq"]:
                    self.records[key] = (m.data["seq"], value)
            elif m.topic == "/camera/frame":
                self.frames.append((frame_spec(m.data), m.offset))
            elif m.topic == "/camera/image":
                self.images[image_payload(m.data)[0]] = (position, m.offset)
            elif m.topic in SAMPLE_DECODERS:
                self.lists[RUN_DATA_LISTS[m.topic]].append(SAMPLE_DECODERS[m.topic](m.data))
        except _MALFORMED as exc:
            what = "image" if m.topic == "/camera/image" else "message"
            self.error = LogError(f"{self.path}: malformed {what} on {m.topic} at byte {m.offset}: "
                                  f"{type(exc).__name__}: {exc}")

    def finish(self, reader: RunLogReader, truncated: bool) -> RunData:
        """The RunData (LogError where a sample is malformed); frames load through `reader`."""
        if self.error is not None:
            raise self.error
        data = RunData(source=str(self.path), meta={"metadata": reader.metadata, "truncated_at": reader.truncated_at},
                       scenario=self.records.get("scenario", (0, None))[1],
                       result=self.records.get("result", (0, None))[1])
        for name, samples in self.lists.items():
            setattr(data, name, sorted(samples, key=lambda s: s.seq))
        for spec, offset in sorted(self.frames, key=lambda f: f[0].sample["seq"]):
            loader = None
            if spec.has_image:
                if spec.frame_index not in self.images:
                    if truncated:
                        continue  # its image is past the cut
                    raise LogError(f"{self.path}: malformed message on /camera/frame at byte {offset}: ValueError: "
                                   f"frame {spec.frame_index} has no image on /camera/image")
                loader = reader._frame_loader(spec, *self.images[spec.frame_index])
            data.frames.append(FrameSample(**spec.sample, loader=loader))
        if not truncated:
            for s in data.streams:
                if s.command == "stop" and s.n_frames is not None:
                    got = sum(1 for f in data.frames if f.source == "stream" and f.call_index == s.call_index)
                    if got != s.n_frames:
                        raise LogError(f"{self.path}: /camera/stream stop call {s.call_index} returned {s.n_frames} "
                                       f"frames but /camera/frame holds {got}")
        return data


class RunLogReader:
    """Reads a run log written by RunLog (see the module docstring). `truncated_at` is the byte offset where a
    log read with `allow_truncated` was cut (None for a complete log), `truncation` says what was cut there,
    `size` is the file's size when opened, and last_message() is the last complete message.

    messages(topic) iterates in log-time order; data() gives every kind of sample in call order (RunData);
    scenario(), result(), frames(), wrenches(), tool_poses(), ... are shortcuts into it.
    """

    def __init__(self, path: str | Path, *, allow_truncated: bool = False):
        self.path = Path(path)
        self._file = McapFile(self.path)
        self._index = _Index()
        self._builder = _DataBuilder(self.path)
        self._message_error: LogError | None = None
        self._file.scan(self._visit, allow_truncated)
        self.size: int = self._file.size  # bytes, when the log was opened
        self.truncated_at: int | None = self._file.truncated_at
        self.truncation: str | None = self._file.truncation
        self.metadata = self._file.metadata
        info = self.metadata.get("wiper_sim", {})
        if info.get("format") != LOG_FORMAT:
            topics = sorted({t for t, _ in self._file.channels.values()})
            cut = "" if self.truncated_at is None else (f"; the file is cut short at byte {self.truncated_at}: a run "
                                                        f"log cut before its metadata looks like this")
            raise LogError(f"{self.path}: an MCAP file but not a wiper_sim run log (no 'wiper_sim' metadata with "
                           f"format {LOG_FORMAT!r}; its topics: {topics}){cut}")
        if self._message_error is not None:
            raise self._message_error
        self._data: RunData | None = None

    def _visit(self, topic: str, encoding: str, log_time: int, offset: int, index: int, raw: bytes) -> None:
        if self._message_error is not None:
            return
        try:
            m = self._decode(topic, encoding, log_time, offset, raw)
        except LogError as exc:
            self._message_error = exc
            return
        self._index.add(topic, log_time, m.data["seq"], offset, index)
        self._builder.add(m, (offset, index))

    def _decode(self, topic: str, encoding: str, log_time: int, offset: int, raw: bytes) -> LogMessage:
        where = f"{self.path}: message on {topic} at byte {offset}"
        if encoding != "json":
            raise LogError(f"{where}: message encoding {encoding!r}, expected 'json'")
        try:
            data = from_json(json.loads(raw))
        except (UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise LogError(f"{where}: not valid JSON ({exc}): {raw[:60]!r}") from None
        if not isinstance(data, dict):
            raise LogError(f"{where}: expected a JSON object, got {raw[:60]!r}")
        try:
            base(data)
        except (KeyError, ValueError) as exc:
            raise LogError(f"{where}: no valid seq and t_s ({type(exc).__name__}: {exc})") from None
        return LogMessage(topic, log_time, offset, data)

    @property
    def topics(self) -> dict[str, int]:
        """Message count per topic."""
        return dict(self._index.counts)

    def messages(self, topic: str | None = None) -> Iterator[LogMessage]:
        """Messages on `topic` (all topics if None) in log-time order (ties in call order), read from the file
        one at a time."""
        index = self._index
        rows = index.order(topic)
        if not len(rows):
            return
        with self._file.session() as session:
            for row in rows:
                position = index.position(int(row))
                name, _, record = session.message(position)
                yield self._decode(name, "json", record.log_time, position[0], record.data)

    def last_message(self) -> LogMessage | None:
        """The last complete message in the file, read back (of a log read with `allow_truncated`: the last one
        before the cut); None for a log without messages."""
        rows = len(self._index.seq)
        if not rows:
            return None
        position = self._index.position(rows - 1)
        with self._file.session() as session:
            name, _, record = session.message(position)
        return self._decode(name, "json", record.log_time, position[0], record.data)

    def require(self, *topics: str) -> None:
        """LogError naming the first of `topics` that has no message."""
        present = self.topics
        for topic in topics:
            if topic not in present:
                raise LogError(f"{self.path}: topic {topic} is missing (the log has {sorted(present)})")

    def data(self) -> RunData:
        """Every sample in the log, decoded and in call order (frames decode when asked; see FrameSample)."""
        if self._data is None:
            self._data = self._builder.finish(self, self.truncated_at is not None)
            self._builder = None  # RunData holds the samples now
        return self._data

    # Frames ----------------------------------------------------------------------------------------------------

    def _frame_loader(self, spec: FrameSpec, position: Position, offset: int):
        def load(session=None) -> Frame:
            if session is None:
                with self._file.session() as own:
                    return self._load_frame(spec, position, offset, own)
            return self._load_frame(spec, position, offset, session)

        return load

    def _load_frame(self, spec: FrameSpec, position: Position, offset: int, session) -> Frame:
        _, _, record = session.message(position)
        try:
            d = json.loads(record.data)
            return decode_frame(spec, image_payload(d)[1])
        except _MALFORMED as exc:
            raise LogError(f"{self.path}: frame {spec.frame_index} on /camera/image at byte {offset} does not "
                           f"decode: {type(exc).__name__}: {exc}") from None

    def frames(self, source: str | None = None) -> FrameSequence:
        """The recorded frames (bit-exact images where the log is PNG), in call order; `source` "frame" or
        "stream" to pick one kind. A sequence that decodes each frame when it is reached (list() it to hold
        them all)."""
        return FrameSequence([f for f in self.data().frames if f.has_frame and source in (None, f.source)], self)

    # Shortcuts -------------------------------------------------------------------------------------------------

    def scenario(self) -> dict:
        """The logged scenario; LogError if /run/scenario is missing."""
        self.require("/run/scenario")
        return self.data().scenario

    def result(self) -> dict:
        """The logged result record; LogError if /run/result is missing."""
        self.require("/run/result")
        return self.data().result

    def wrenches(self) -> list[WrenchSample]:
        return self.data().wrenches

    def tool_poses(self) -> list[PoseSample]:
        return self.data().tool_poses

    def joint_states(self) -> list[JointSample]:
        return self.data().joint_states

    def commands(self) -> list[CommandSample]:
        return self.data().commands

    def humidifier_states(self) -> list[HumidifierSample]:
        return self.data().humidifier

    def events(self) -> list[EventSample]:
        return self.data().events


class FrameSequence(Sequence):
    """Frames of a log, decoded one at a time: `seq[i]` decodes frame i; iterating reads the log once, in file
    order, holding one frame (and one chunk) at a time; each frame given is a new object the caller owns."""

    def __init__(self, samples: list[FrameSample], reader: RunLogReader):
        self._samples, self._reader = samples, reader

    def __len__(self) -> int:
        return len(self._samples)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return FrameSequence(self._samples[i], self._reader)
        return self._samples[i].frame

    def __iter__(self) -> Iterator[Frame]:
        lazy = [s for s in self._samples if s._loader is not None]
        if not lazy:
            yield from (s.frame for s in self._samples)
            return
        with self._reader._file.session() as session:
            for s in self._samples:
                yield s._loader(session) if s._loader is not None else s.frame


def read_run_log(path: str | Path, *, allow_truncated: bool = False) -> RunData:
    """Every sample of the run log at `path` (see RunLogReader)."""
    return RunLogReader(path, allow_truncated=allow_truncated).data()
