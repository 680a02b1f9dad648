"""An MCAP file read through the mcap library, with byte offsets in every error.

The records are parsed by the mcap library (mcap.stream_reader.StreamReader, breakup_chunk and the record types
of mcap.records); this module feeds it the file through `_Source`, which knows the position of every record and
turns "the file ends here" into one exception, and says in LogErrors where the file is damaged.

- McapFile(path).scan(visit, allow_truncated) reads the file once, in order, one record at a time (a chunk is
  decompressed, checked against its CRC and dropped before the next one is read), and calls `visit` for every
  message. It checks the data section's CRC, the summary's CRC, that a footer and the closing magic end the file,
  and refuses a chunk that claims more than MAX_CHUNK_BYTES. A file cut short (a crash: no summary or footer, a
  partial record or chunk at the end) raises LogError, or with `allow_truncated` ends the scan there, after the
  complete messages of the cut chunk (those its compressed prefix holds), and sets `truncated_at`.
- McapFile.session() reads messages back by their position (`Position`: the offset of their record or chunk,
  and their index in the chunk), keeping one decompressed chunk at a time.
"""

from __future__ import annotations

import io
import os
import zlib
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from wiper_sim.record.errors import LogError
from wiper_sim.record.topics import MCAP_MAGIC

MAX_CHUNK_BYTES = 1 << 30  # refuse to inflate a chunk that claims more than 1 GiB
Position = tuple[int, int]  # (offset of the message record or of its chunk, index among the chunk's messages or -1)
Visit = Callable[[str, str, int, int, int, bytes], None]  # topic, message encoding, log time ns, offset, index, data


class _Cut(Exception):
    """The file ends before a read does: `needed` bytes asked at `pos`, `available` left."""

    def __init__(self, pos: int, needed: int, available: int):
        super().__init__(f"needs {needed} bytes at byte {pos}, {available} remain")
        self.pos, self.needed, self.available = pos, needed, available


class _Source:
    """The file as the mcap library reads it: read(n) gives exactly n bytes or raises _Cut (never a short read,
    never an allocation larger than what the file holds); `pos` is where the next read starts. With `lenient`,
    read(n) gives what is left instead of raising (for reading a cut chunk)."""

    def __init__(self, f, size: int, pos: int, lenient: bool = False):
        self.f, self.size, self.pos, self.lenient = f, size, pos, lenient
        f.seek(pos)

    def read(self, n: int) -> bytes:
        left = self.size - self.pos
        if n > left:
            if not self.lenient:
                raise _Cut(self.pos, n, left)
            n = left
        if self.f.tell() != self.pos:
            self.f.seek(self.pos)
        data = self.f.read(n)
        if len(data) != n:  # the file shrank while being read
            raise _Cut(self.pos + len(data), n, len(data))
        self.pos += n
        return data


def _sniff(head: bytes) -> str:
    """A guess at what a file that is not MCAP is, from its first bytes, for the error message."""
    signatures = [(b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
                  (b"#ROSBAG V2.0", "a ROS 1 bag (use read_ros_bag)"), (b"SQLite format 3\0", "an SQLite database"),
                  (b"PK\x03\x04", "a zip archive"), (b"\x1f\x8b", "a gzip file")]
    if not head:
        return "the file is empty"
    for magic, name in signatures:
        if head.startswith(magic):
            return f"it looks like {name}"
    try:
        text = head[:256].decode("utf-8")
        if all(c.isprintable() or c in "\r\n\t" for c in text):
            return f"it looks like text: {text[:40]!r}"
    except UnicodeDecodeError:
        pass
    return f"it starts with {head[:8].hex(' ')}"


class McapFile:
    """One MCAP file: what a scan found (schemas, channels, metadata, where the file was cut) and reads by
    position. Raises LogError naming the file when it cannot be opened."""

    def __init__(self, path: Path):
        self.path = path
        try:
            with open(path, "rb") as f:
                stat = os.fstat(f.fileno())
        except OSError as exc:
            raise LogError(f"{path}: cannot read the log: {exc}") from None
        self.size, self.mtime_ns = stat.st_size, stat.st_mtime_ns
        self.schemas: dict[int, tuple[str, str]] = {}  # id -> (name, encoding)
        self.channels: dict[int, tuple[str, str]] = {}  # id -> (topic, message encoding)
        self.metadata: dict[str, dict[str, str]] = {}
        self.n_messages = 0
        self.truncated_at: int | None = None  # offset of the record the file ends in
        self.truncation: str | None = None  # what was cut, and what of it was still read
        self._cut_chunk: int | None = None  # offset of the chunk the file ends in
        self._data_ended = False
        self._footer = False

    def fail(self, offset: int, what: str) -> LogError:
        return LogError(f"{self.path}: {what} (at byte {offset} of {self.size}; read so far: {self.n_messages} "
                        f"messages on {len(self.channels)} channels)")

    # Scan ------------------------------------------------------------------------------------------------------

    def scan(self, visit: Visit, allow_truncated: bool = False) -> None:
        """Read every record once, in file order, calling `visit` for each message (see the module docstring)."""
        with open(self.path, "rb") as f:
            head = f.read(256)
            if not head.startswith(MCAP_MAGIC):
                raise LogError(f"{self.path}: not an MCAP file: {_sniff(head)} (the MCAP magic is "
                               f"{MCAP_MAGIC.hex(' ')})")
            source = _Source(f, self.size, 0)
            records = StreamReader(source, emit_chunks=True, validate_crcs=True, record_size_limit=None).records
            start = len(MCAP_MAGIC)
            while True:
                try:
                    record = next(records)
                except StopIteration:
                    break
                except _Cut as cut:
                    self._cut(f, start, cut, allow_truncated, visit)
                    return
                except CRCValidationError as exc:
                    raise self.fail(start, f"{type(exc.record).__name__} CRC mismatch (stored {exc.expected:#010x}, "
                                           f"computed {exc.actual:#010x}): the log is corrupted") from None
                except Exception as exc:  # damaged bytes make the parser raise struct.error, UnicodeDecodeError, ...
                    what = f"{self._what(f, start)} is malformed: {type(exc).__name__}: {exc}"
                    raise self.fail(start, what) from None
                self._record(record, start, f, visit)
                start = source.pos
            if source.pos != self.size:
                raise self.fail(source.pos, f"{self.size - source.pos} bytes after the closing MCAP magic")

    def _what(self, f, offset: int) -> str:
        """'record 0x06 (CHUNK)': the record that starts at `offset`, for messages."""
        if self._footer:
            return "the closing magic"
        f.seek(offset)
        opcode = f.read(1)
        if not opcode:
            return "the record"
        try:
            name = Opcode(opcode[0]).name
        except ValueError:
            name = "unknown"
        return f"record 0x{opcode[0]:02x} ({name})"

    def _record(self, record: McapRecord, offset: int, f, visit: Visit) -> None:
        if offset == len(MCAP_MAGIC) and not isinstance(record, Header):
            raise self.fail(offset, f"the first record is a {type(record).__name__}, not an MCAP header")
        if isinstance(record, Footer):
            self._check_footer(record, offset, f)
        elif self._data_ended:
            return  # the summary repeats what the data section holds
        elif isinstance(record, Chunk):
            self._visit_all(self._chunk_records(record, offset), offset, visit, chunked=True)
        elif isinstance(record, Metadata):
            self.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, DataEnd):
            self._data_ended = True  # the library has checked the data section's CRC
        else:
            self._visit_all([record], offset, visit, chunked=False)

    def _visit_all(self, records, offset: int, visit: Visit, chunked: bool) -> None:
        """Schemas, channels and messages: one top-level record at `offset`, or those of the chunk at `offset`."""
        index = 0
        for record in records:
            if isinstance(record, Schema):
                self.schemas[record.id] = (record.name, record.encoding)
            elif isinstance(record, Channel):
                if record.schema_id and record.schema_id not in self.schemas:
                    raise self.fail(offset, f"channel {record.topic!r} refers to unknown schema id {record.schema_id}")
                self.channels[record.id] = (record.topic, record.message_encoding)
            elif isinstance(record, Message):
                if record.channel_id not in self.channels:
                    raise self.fail(offset, f"a message refers to unknown channel id {record.channel_id}")
                topic, encoding = self.channels[record.channel_id]
                visit(topic, encoding, record.log_time, offset, index if chunked else -1, record.data)
                self.n_messages += 1
                index += 1

    def _check_footer(self, footer: Footer, offset: int, f) -> None:
        if not self._data_ended:
            raise self.fail(offset, "a footer before the DataEnd record: the log is corrupted")
        if footer.summary_crc and footer.summary_start:
            # the CRC covers the summary section and the footer up to its CRC field
            end = offset + 1 + 8 + 8 + 8
            if footer.summary_start > offset:
                raise self.fail(offset, f"the footer puts the summary at byte {footer.summary_start}, after itself")
            crc, f_pos = 0, f.tell()
            f.seek(footer.summary_start)
            for start in range(footer.summary_start, end, 1 << 20):
                crc = zlib.crc32(f.read(min(1 << 20, end - start)), crc)
            f.seek(f_pos)
            if crc != footer.summary_crc:
                raise self.fail(offset, f"summary CRC mismatch (stored {footer.summary_crc:#010x}, computed "
                                        f"{crc:#010x}): the log is corrupted")
        self._footer = True

    # Chunks ----------------------------------------------------------------------------------------------------

    def _chunk_records(self, chunk: Chunk, offset: int) -> list[McapRecord]:
        """The records of a complete chunk, decompressed by the library and checked against the chunk's CRC."""
        size = chunk.uncompressed_size
        if size > MAX_CHUNK_BYTES:
            raise self.fail(offset, f"a chunk claims {size} bytes uncompressed (more than {MAX_CHUNK_BYTES})")
        try:
            self._check_frame_size(chunk)
            records = breakup_chunk(chunk, validate_crc=True)
        except CRCValidationError as exc:
            raise self.fail(offset, f"chunk CRC mismatch (stored {exc.expected:#010x}, computed {exc.actual:#010x}): "
                                    f"the log is corrupted") from None
        except Exception as exc:  # the codecs and the record parser raise their own types on damaged input
            raise self.fail(offset, f"cannot decompress a {chunk.compression or 'plain'} chunk: "
                                    f"{type(exc).__name__}: {exc}") from None
        return records

    @staticmethod
    def _check_frame_size(chunk: Chunk) -> None:
        """ValueError where the compressed frame says it inflates to another size than the chunk header (a
        damaged header must not make the codec allocate what it claims)."""
        size = chunk.uncompressed_size
        if chunk.compression == "zstd":
            import zstandard

            if zstandard.frame_content_size(chunk.data) not in (size, -1):
                raise ValueError("the zstd frame size disagrees with the chunk header")
        elif chunk.compression == "lz4":
            import lz4.frame

            if lz4.frame.get_frame_info(chunk.data)["content_size"] not in (size, 0):
                raise ValueError("the lz4 frame size disagrees with the chunk header")
        elif chunk.compression == "":
            if len(chunk.data) != size:
                raise ValueError(f"an uncompressed chunk of {len(chunk.data)} bytes, its header says {size}")
        else:
            raise ValueError(f"unknown compression {chunk.compression!r}")

    # A file cut short ------------------------------------------------------------------------------------------

    def _cut(self, f, start: int, cut: _Cut, allow_truncated: bool, visit: Visit) -> None:
        if self._footer:
            f.seek(start)
            tail = f.read(len(MCAP_MAGIC))
            if not MCAP_MAGIC.startswith(tail):
                raise self.fail(start, f"expected the closing MCAP magic after the footer, found {tail.hex(' ')}")
            what = "the closing magic is cut short (truncated log?)"
        elif start + 9 > self.size:
            what = "the file ends before the footer (truncated log?)"
        else:
            what = (f"{self._what(f, start)} is cut short: it {cut} (truncated log?)")
        if not allow_truncated:
            raise self.fail(start, what + "; RunLogReader(..., allow_truncated=True) reads what is complete")
        self.truncated_at = start
        self.truncation = f"{what}, at byte {start} of {self.size}"
        f.seek(start)
        if not self._data_ended and not self._footer and f.read(1) == bytes([Opcode.CHUNK]):
            self._cut_chunk = start
            before = self.n_messages
            records, note = self.cut_chunk_records(f, start)
            self._visit_all(records, start, visit, chunked=True)
            self.truncation += (f"; the cut chunk gave {self.n_messages - before} complete messages"
                                + (f" ({note})" if note else ""))

    def cut_chunk_records(self, f, start: int) -> tuple[list[McapRecord], str]:
        """The complete records of the chunk at `start` that the file ends in, and why they stop where they do
        before the cut ("" where they stop at the cut)."""
        records = []
        try:
            for record in self._cut_chunk_records(f, start):
                records.append(record)
        except _CutChunkError as exc:
            return records, str(exc)
        return records, ""

    def _cut_chunk_records(self, f, start: int) -> Iterator[McapRecord]:
        """The complete schema, channel and message records that the compressed prefix of the chunk that
        starts at `start` (and that the file ends in) holds, in order. Raises _CutChunkError where they stop
        for another reason than the cut."""
        try:
            chunk = Chunk.read(ReadDataStream(_Source(f, self.size, start + 9, lenient=True)))
        except Exception:  # struct.error or EndOfFile: the header itself is cut
            raise _CutChunkError("the file ends inside its header") from None
        size = min(chunk.uncompressed_size, MAX_CHUNK_BYTES)
        try:
            if chunk.compression == "zstd":
                import zstandard

                reader, parts, got = zstandard.ZstdDecompressor().stream_reader(chunk.data), [], 0
                while got < size:  # the complete blocks of the frame's prefix
                    part = reader.read(size - got)
                    if not part:
                        break
                    parts.append(part)
                    got += len(part)
                data = b"".join(parts)
            elif chunk.compression == "lz4":
                import lz4.frame

                data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=size)
            else:
                data = chunk.data[:size]
        except Exception as exc:
            raise _CutChunkError(f"its data does not decompress: {type(exc).__name__}: {exc}") from None
        stream, n = ReadDataStream(io.BytesIO(data)), len(data)
        parsers = {Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
                   Opcode.MESSAGE: lambda body: Message.read(body, length)}
        while n - stream.count >= 9:
            opcode, length = stream.read1(), stream.read8()
            if length > n - stream.count:
                return  # the record the cut goes through
            body = stream.read(length)
            if opcode in parsers:
                try:
                    yield parsers[opcode](ReadDataStream(io.BytesIO(body)))
                except Exception as exc:
                    raise _CutChunkError(f"a record in it is malformed: {type(exc).__name__}: {exc}") from None

    # Reading back ----------------------------------------------------------------------------------------------

    @contextmanager
    def session(self) -> Iterator[_Session]:
        """A reader of messages by Position over the file, open for the `with` block (LogError if the file has
        changed since the scan)."""
        try:
            f = open(self.path, "rb")
            stat = os.fstat(f.fileno())
        except OSError as exc:
            raise LogError(f"{self.path}: cannot read the log: {exc}") from None
        with f:
            if (stat.st_size, stat.st_mtime_ns) != (self.size, self.mtime_ns):
                raise LogError(f"{self.path}: the log has changed since it was opened ({self.size} bytes then, "
                               f"{stat.st_size} now); open it again")
            yield _Session(self, f)


class _CutChunkError(Exception):
    """Internal: the cut chunk's records stop before the cut."""


class _Session:
    """Messages by Position, with the last chunk read kept (so that reading in file order decompresses each chunk
    once)."""

    def __init__(self, mcap: McapFile, f):
        self.mcap, self.f = mcap, f
        self._chunk_offset: int | None = None
        self._chunk: list[Message] = []

    def message(self, position: Position) -> tuple[str, str, Message]:
        """(topic, message encoding, the Message record) at `position`."""
        offset, index = position
        if index < 0:
            record = self._record_at(offset)
            if not isinstance(record, Message):
                raise self._fail(offset, f"a {type(record).__name__} record where a message was")
        else:
            if offset != self._chunk_offset:
                self._chunk_offset, self._chunk = None, []
                self._chunk = [r for r in self._chunk_at(offset) if isinstance(r, Message)]
                self._chunk_offset = offset
            if index >= len(self._chunk):
                raise self._fail(offset, f"the chunk holds {len(self._chunk)} messages, not {index + 1}")
            record = self._chunk[index]
        topic, encoding = self.mcap.channels[record.channel_id]
        return topic, encoding, record

    def _chunk_at(self, offset: int) -> list[McapRecord]:
        if offset == self.mcap._cut_chunk:
            return self.mcap.cut_chunk_records(self.f, offset)[0]
        record = self._record_at(offset)
        if not isinstance(record, Chunk):
            raise self._fail(offset, f"a {type(record).__name__} record where a chunk was")
        return self.mcap._chunk_records(record, offset)

    def _record_at(self, offset: int) -> McapRecord:
        source = _Source(self.f, self.mcap.size, offset)
        try:
            return next(StreamReader(source, skip_magic=True, emit_chunks=True, record_size_limit=None).records)
        except Exception as exc:
            raise self._fail(offset, f"{type(exc).__name__}: {exc}") from None

    def _fail(self, offset: int, what: str) -> LogError:
        return LogError(f"{self.mcap.path}: cannot read back the record at byte {offset}: {what}")
