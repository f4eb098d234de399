"""Logs as MCAP files: one `/priboot/frame` channel plus a `priboot.log` metadata record.

Logs are written with schema version 2 (binary column frames) and read in versions 1 (JSON
frames) and 2: `decode_frame` tells each message's version by its first bytes.

A log is the ordered Frames of one drive plus its metadata. Files are written under a
temporary name beside the target and renamed when complete, so a killed writer never leaves a
file that looks whole; chunks are zstd-compressed and indexed, so a reader seeks to a time
without reading the whole file.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import sys
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.records import Channel, DataEnd, Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from logs.codec import COLUMNS_ENCODING, COLUMNS_LAYOUT, SCHEMA_NAME, SCHEMA_VERSION, decode_frame, encode_frame
from logs.errors import PribootError
from logs.frame import Frame
from logs.outputs import OutputKind

FRAME_TOPIC = "/priboot/frame"
METADATA_NAME = "priboot.log"
END_METADATA_NAME = "priboot.log.end"
LOG_SUFFIX = ".mcap"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_PROFILE = b"priboot"  # the MCAP header's profile of every priboot log
_FOOTER_OPCODE = 0x02
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, record length, summary start, summary offsets start, summary CRC
_CHUNK_BYTES = 256 * 1024  # small enough that seeking decompresses little, big enough to compress well


METADATA_DIGEST = "sha256"  # in the metadata record: of the other keys and values


def _record_digest(record: dict[str, str]) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class LogMetadata:
    """What a log says about its drive. `route` is the route-set entry (see priboot.sim.routes)."""

    town: str
    network_hash: str
    route: dict[str, Any]
    density: str
    seed: int
    step_length_s: float
    agent: str
    priboot_version: str
    driver_profile: dict[str, float] = field(default_factory=dict)
    source: str = "recorded"  # recorded | fcd-import | closed-loop
    schema_version: int = SCHEMA_VERSION

    def to_record(self) -> dict[str, str]:
        """MCAP metadata values are strings: scalars as text, mappings as JSON; and the sha256
        of them all, which a reader checks (MCAP's CRCs do not cover metadata a tool rewrites)."""
        record = {k: json.dumps(v) if isinstance(v, dict) else str(v) for k, v in asdict(self).items()}
        return {**record, METADATA_DIGEST: _record_digest(record)}

    @classmethod
    def from_record(cls, record: dict[str, str], path: Path) -> LogMetadata:
        digest = record.get(METADATA_DIGEST)  # logs written before it carry none and are read as they are
        if digest is not None and digest != _record_digest({k: v for k, v in record.items() if k != METADATA_DIGEST}):
            raise PribootError(f"{path}: the log's metadata is not what was written (its sha256 does not match: "
                               "edited or damaged); priboot does not score, render or export it")  # fmt: skip
        try:
            return cls(
                town=record["town"],
                network_hash=record["network_hash"],
                route=json.loads(record["route"]),
                density=record["density"],
                seed=int(record["seed"]),
                step_length_s=float(record["step_length_s"]),
                agent=record["agent"],
                priboot_version=record["priboot_version"],
                driver_profile=json.loads(record.get("driver_profile", "{}")),
                source=record.get("source", "recorded"),
                schema_version=int(record.get("schema_version", SCHEMA_VERSION)),
            )
        except (KeyError, ValueError) as exc:
            raise PribootError(f"{path}: log metadata is incomplete or malformed ({exc})") from None


def _written_frames(metadata: dict[str, dict[str, str]], path: Path) -> int | None:
    """The frame count the writer stored (None in logs written before it did)."""
    if END_METADATA_NAME not in metadata:
        return None
    try:
        return int(metadata[END_METADATA_NAME]["frames"])
    except (KeyError, ValueError):
        raise PribootError(f"log {path} is corrupt: its '{END_METADATA_NAME}' record is damaged") from None


def _ns(time_s: float) -> int:
    return int(round(time_s * 1e9))


class LogWriter:
    """Write one log. Use as a context manager: an exception discards the partial file."""

    def __init__(self, path: Path | str, metadata: LogMetadata) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.part")
        self._file = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()/abort()
        self._writer = Writer(self._file, chunk_size=_CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._writer.start(profile=_PROFILE.decode(), library=f"priboot {metadata.priboot_version}")
        # Version 2 frames: binary columns (logs/codec.py); the schema record carries their layout as text.
        schema = self._writer.register_schema(SCHEMA_NAME, COLUMNS_ENCODING, COLUMNS_LAYOUT.encode())
        self._channel = self._writer.register_channel(FRAME_TOPIC, COLUMNS_ENCODING, schema)
        self._writer.add_metadata(METADATA_NAME, metadata.to_record())
        self.frames = 0

    def write(self, frame: Frame) -> None:
        t = _ns(frame.time_s)
        self._writer.add_message(
            self._channel, log_time=t, data=encode_frame(frame), publish_time=t, sequence=frame.step
        )
        self.frames += 1

    def add_channel(self, topic: str, schema_name: str, schema_encoding: str, schema: bytes, encoding: str) -> int:
        """A channel beside the frames (a viewer's scene, say); readers of the log skip it."""
        schema_id = self._writer.register_schema(schema_name, schema_encoding, schema)
        return self._writer.register_channel(topic, encoding, schema_id)

    def write_message(self, channel: int, time_s: float, data: bytes) -> None:
        t = _ns(time_s)
        self._writer.add_message(channel, log_time=t, data=data, publish_time=t)

    def close(self) -> Path:
        # The frame count, at the end of the data section: the reader checks the summary against it.
        self._writer.add_metadata(END_METADATA_NAME, {"frames": str(self.frames)})
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        try:
            os.replace(self._tmp, self.path)
        except OSError:
            self._tmp.unlink(missing_ok=True)  # no partial file is left behind, whatever blocked the rename
            raise
        return self.path

    def abort(self) -> None:
        self._file.close()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def is_priboot_log(path: Path) -> bool:
    """Whether `path` is a file that begins as a priboot log does: MCAP's magic, then a header
    record with the profile "priboot" (what `--overwrite` may replace)."""
    expected = _MCAP_MAGIC + b"\x01"
    try:
        with open(path, "rb") as f:
            head = f.read(len(expected) + 8 + 4 + len(_PROFILE))
    except OSError:
        return False
    at = len(expected) + 8
    return (
        head.startswith(expected)
        and int.from_bytes(head[at : at + 4], "little") == len(_PROFILE)
        and head[at + 4 :] == _PROFILE
    )


LOG = OutputKind("a priboot log (.mcap)", is_priboot_log)


def write_log(path: Path | str, metadata: LogMetadata, frames: list[Frame]) -> Path:
    with LogWriter(path, metadata) as writer:
        for frame in frames:
            writer.write(frame)
    return Path(path)


class LogReader:
    """Read one log: metadata, frame count, frames in order, frames from a time on.

    The MCAP summary (indexes, statistics) is what makes seeking fast, but nothing in a chunk's
    CRC covers it: a flipped byte there read as 0 frames or 736 of 845, without error. So the
    summary's own CRC is checked and its statistics are cross-checked against the frame count
    the writer stores at the end of the data section; a summary that fails either is not used:
    the frames are read from the data section (whose CRC is checked), with a warning."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise PribootError(f"log {self.path} cannot be opened: {exc.strerror}") from None
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        self._file.seek(0, os.SEEK_END)
        size = self._file.tell()
        self._file.seek(max(0, size - len(_MCAP_MAGIC)))
        if self._file.read() != _MCAP_MAGIC:
            raise PribootError(
                f"log {self.path} is truncated or not an MCAP file (no MCAP end marker): not closed properly?"
            )
        self.summary_damage = self._summary_damage(size)
        if self.summary_damage is None:
            self._file.seek(0)
            try:
                self._reader = make_reader(self._file, validate_crcs=True)  # damaged chunks are errors, not frames
                summary = self._reader.get_summary()
                metadata = {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}
            except Exception as exc:  # noqa: BLE001 - mcap raises many types for damaged bytes
                raise PribootError(
                    f"log {self.path} is corrupt or not an MCAP file ({type(exc).__name__}: {exc})"
                ) from None
            if summary is None or summary.statistics is None:
                raise PribootError(f"log {self.path} is truncated (no MCAP summary): it was not closed properly")
            channel_ids = [c.id for c in summary.channels.values() if c.topic == FRAME_TOPIC]
            counts = summary.statistics.channel_message_counts
            self.frame_count = sum(counts.get(i, 0) for i in channel_ids)
            self.start_time_s = summary.statistics.message_start_time / 1e9 if self.frame_count else 0.0
            self.end_time_s = summary.statistics.message_end_time / 1e9 if self.frame_count else 0.0
            written = _written_frames(metadata, self.path)
            if written is not None and written != self.frame_count:
                self.summary_damage = f"its summary counts {self.frame_count} frames, its writer wrote {written}"
        if self.summary_damage is not None:
            metadata = self._scan_data_section()
            written = _written_frames(metadata, self.path)
            if written is not None and written != self.frame_count:
                raise PribootError(f"log {self.path} is corrupt: its data section holds {self.frame_count} frames, "
                                   f"its writer wrote {written}")  # fmt: skip
            print(f"priboot: warning: log {self.path}: {self.summary_damage}; its {self.frame_count} frames are read "
                  "from the data section instead", file=sys.stderr)  # fmt: skip
        if METADATA_NAME not in metadata:
            raise PribootError(f"log {self.path} is not a priboot log (no '{METADATA_NAME}' metadata)")
        self.metadata = LogMetadata.from_record(metadata[METADATA_NAME], self.path)
        if self.metadata.schema_version > SCHEMA_VERSION:
            raise PribootError(
                f"log {self.path} has schema version {self.metadata.schema_version}; this priboot reads up to "
                f"{SCHEMA_VERSION}: upgrade priboot"
            )

    def _summary_damage(self, size: int) -> str | None:
        """Why the summary section cannot be trusted (its CRC, as the footer states it), or None."""
        footer_at = size - len(_MCAP_MAGIC) - _FOOTER_BYTES
        if footer_at < len(_MCAP_MAGIC):
            return "its footer is missing"
        self._file.seek(footer_at)
        opcode, length, summary_start, _, crc = struct.unpack("<BQQQI", self._file.read(_FOOTER_BYTES))
        if opcode != _FOOTER_OPCODE or length != _FOOTER_BYTES - 9:
            return "its footer is damaged"
        if summary_start == 0 or crc == 0:  # no summary, or written without CRCs: nothing to check
            return None
        if not len(_MCAP_MAGIC) <= summary_start <= footer_at:
            return "its footer points outside the file"
        self._file.seek(summary_start)
        if zlib.crc32(self._file.read(size - len(_MCAP_MAGIC) - 4 - summary_start)) != crc:
            return "its summary section is damaged (CRC mismatch)"
        return None

    def _scan_data_section(self) -> dict[str, dict[str, str]]:
        """Count the frames and read the metadata from the data section alone."""
        metadata: dict[str, dict[str, str]] = {}
        self.frame_count, first, last = 0, None, None
        for message in self._data_section(metadata):
            self.frame_count += 1
            first = message.log_time if first is None else min(first, message.log_time)
            last = message.log_time if last is None else max(last, message.log_time)
        self.start_time_s = first / 1e9 if first is not None else 0.0
        self.end_time_s = last / 1e9 if last is not None else 0.0
        return metadata

    def _data_section(self, metadata: dict[str, dict[str, str]] | None = None) -> Iterator[Message]:
        """The frame messages in file order, read record by record up to the data section's end
        (its CRC checked there), and the metadata records met on the way into `metadata`."""
        self._file.seek(0)
        topics: dict[int, str] = {}
        try:
            for record in StreamReader(self._file, validate_crcs=True, record_size_limit=1 << 30).records:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    if topics.get(record.channel_id) == FRAME_TOPIC:
                        yield record
                elif isinstance(record, Metadata) and metadata is not None:
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, DataEnd):
                    return
        except Exception as exc:  # noqa: BLE001 - mcap raises many types for damaged bytes
            raise PribootError(f"log {self.path} is corrupt ({type(exc).__name__}: {exc})") from None
        raise PribootError(f"log {self.path} is corrupt: its data section has no end")

    @property
    def duration_s(self) -> float:
        return self.end_time_s - self.start_time_s

    def frames(self, start_time_s: float | None = None, end_time_s: float | None = None) -> Iterator[Frame]:
        """Frames in time order, optionally from start_time_s (inclusive) to end_time_s (exclusive).

        Seeking uses the MCAP chunk index: only chunks that overlap the window are read."""
        start = None if start_time_s is None else _ns(start_time_s)
        end = None if end_time_s is None else _ns(end_time_s)
        if self.summary_damage is not None:
            for message in self._data_section():
                if (start is None or message.log_time >= start) and (end is None or message.log_time < end):
                    yield decode_frame(message.data)
            return
        read = 0
        try:
            for _, _, message in self._reader.iter_messages(
                topics=[FRAME_TOPIC], starting_at=start, ending_before=end, log_time_order=False
            ):
                read += 1
                yield decode_frame(message.data)
        except PribootError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise PribootError(f"log {self.path} is corrupt ({type(exc).__name__}: {exc})") from None
        if start is None and end is None and read != self.frame_count:  # a damaged index read past chunks
            raise PribootError(f"log {self.path} is corrupt: read {read} of its {self.frame_count} frames")

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(path: Path | str) -> tuple[LogMetadata, list[Frame]]:
    with LogReader(path) as reader:
        return reader.metadata, list(reader)


def log_files(path: Path | str) -> list[Path]:
    """A log file, or every log in a directory (sorted)."""
    path = Path(path)
    if path.is_dir():
        return sorted(p for p in path.glob(f"*{LOG_SUFFIX}") if not p.name.startswith("."))
    if not path.exists():
        raise PribootError(f"log {path} does not exist")
    return [path]


def named_log_files(paths: Sequence[Path]) -> list[tuple[Path, bool]]:
    """(log, named by the user) for log files and directories of logs. A named log that fails
    should stop a command; one found in a directory may be skipped with a warning."""
    found: list[tuple[Path, bool]] = []
    for path in map(Path, paths):
        if path.is_dir():
            logs = log_files(path)
            if not logs:
                raise PribootError(f"{path} holds no logs (*{LOG_SUFFIX})")
            found += [(log, False) for log in logs]
        elif not path.exists():
            raise PribootError(f"log {path} does not exist")
        else:
            found.append((path, True))
    return found
