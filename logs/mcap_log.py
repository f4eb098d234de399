"""Logs as MCAP files: one `/priboot/frame` channel plus a `priboot.log` metadata record.

A log is the ordered Frames of one drive plus its metadata. Files are written under a
temporary name beside the target and renamed when complete, so a killed writer never leaves a
file that looks whole; chunks are zstd-compressed and indexed, so a reader seeks to a time
without reading the whole file.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from logs.codec import JSON_SCHEMA, SCHEMA_NAME, SCHEMA_VERSION, decode_frame, encode_frame
from logs.errors import PribootError
from logs.frame import Frame

FRAME_TOPIC = "/priboot/frame"
METADATA_NAME = "priboot.log"
LOG_SUFFIX = ".mcap"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_CHUNK_BYTES = 256 * 1024  # small enough that seeking decompresses little, big enough to compress well


@dataclass(frozen=True)
class LogMetadata:
    """What a log says about its drive. `route` is the route-set entry (see priboot.routes)."""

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
        """MCAP metadata values are strings: scalars as text, mappings as JSON."""
        return {k: json.dumps(v) if isinstance(v, dict) else str(v) for k, v in asdict(self).items()}

    @classmethod
    def from_record(cls, record: dict[str, str], path: Path) -> LogMetadata:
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
        self._writer.start(profile="priboot", library=f"priboot {metadata.priboot_version}")
        schema = self._writer.register_schema(SCHEMA_NAME, "jsonschema", json.dumps(JSON_SCHEMA).encode())
        self._channel = self._writer.register_channel(FRAME_TOPIC, "json", schema)
        self._writer.add_metadata(METADATA_NAME, metadata.to_record())
        self.frames = 0

    def write(self, frame: Frame) -> None:
        t = _ns(frame.time_s)
        self._writer.add_message(
            self._channel, log_time=t, data=encode_frame(frame), publish_time=t, sequence=frame.step
        )
        self.frames += 1

    def close(self) -> Path:
        self._writer.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        os.replace(self._tmp, self.path)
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


def write_log(path: Path | str, metadata: LogMetadata, frames: list[Frame]) -> Path:
    with LogWriter(path, metadata) as writer:
        for frame in frames:
            writer.write(frame)
    return Path(path)


class LogReader:
    """Read one log: metadata, frame count, frames in order, frames from a time on."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise PribootError(f"log {self.path} cannot be opened: {exc.strerror}") from None
        self._file.seek(0, os.SEEK_END)
        size = self._file.tell()
        self._file.seek(max(0, size - len(_MCAP_MAGIC)))
        if self._file.read() != _MCAP_MAGIC:
            self.close()
            raise PribootError(
                f"log {self.path} is truncated or not an MCAP file (no MCAP end marker): not closed properly?"
            )
        self._file.seek(0)
        try:
            self._reader = make_reader(self._file, validate_crcs=True)  # damaged chunks are errors, not frames
            summary = self._reader.get_summary()
            records = [m for m in self._reader.iter_metadata() if m.name == METADATA_NAME]
        except Exception as exc:  # noqa: BLE001 - mcap raises many types for damaged bytes
            self.close()
            raise PribootError(
                f"log {self.path} is corrupt or not an MCAP file ({type(exc).__name__}: {exc})"
            ) from None
        if summary is None or summary.statistics is None:
            self.close()
            raise PribootError(f"log {self.path} is truncated (no MCAP summary): it was not closed properly")
        if not records:
            self.close()
            raise PribootError(f"log {self.path} is not a priboot log (no '{METADATA_NAME}' metadata)")
        self.metadata = LogMetadata.from_record(dict(records[0].metadata), self.path)
        if self.metadata.schema_version > SCHEMA_VERSION:
            self.close()
            raise PribootError(
                f"log {self.path} has schema version {self.metadata.schema_version}; this priboot reads up to "
                f"{SCHEMA_VERSION}: upgrade priboot"
            )
        channel_ids = [c.id for c in summary.channels.values() if c.topic == FRAME_TOPIC]
        counts = summary.statistics.channel_message_counts
        self.frame_count = sum(counts.get(i, 0) for i in channel_ids)
        self.start_time_s = summary.statistics.message_start_time / 1e9 if self.frame_count else 0.0
        self.end_time_s = summary.statistics.message_end_time / 1e9 if self.frame_count else 0.0

    @property
    def duration_s(self) -> float:
        return self.end_time_s - self.start_time_s

    def frames(self, start_time_s: float | None = None, end_time_s: float | None = None) -> Iterator[Frame]:
        """Frames in time order, optionally from start_time_s (inclusive) to end_time_s (exclusive).

        Seeking uses the MCAP chunk index: only chunks that overlap the window are read."""
        start = None if start_time_s is None else _ns(start_time_s)
        end = None if end_time_s is None else _ns(end_time_s)
        try:
            for _, _, message in self._reader.iter_messages(
                topics=[FRAME_TOPIC], starting_at=start, ending_before=end, log_time_order=False
            ):
                yield decode_frame(message.data)
        except PribootError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise PribootError(f"log {self.path} is corrupt ({type(exc).__name__}: {exc})") from None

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
