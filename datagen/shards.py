"""Shards: WebDataset-style tar files of samples, written so that a half-written one is never
mistaken for a whole one, and byte-identical for the same samples.

A route's shards are written as `<name>.tar.part` and renamed to `<name>.tar` only when the
route is complete (and kept), so a worker killed at any instant leaves only `.part` files,
which the next run of the job deletes. Tar headers carry no time, owner or host.

Beside each shard, `<name>.tar.idx` (JSON) says where every member lies, so that a reader
opens a dataset without scanning the tars (measured: 280 us a sample to scan the headers with
tarfile; a dataset of a million frames would take minutes to open). A missing or stale index
(its byte count differs from the tar's) falls back to the scan.
"""

from __future__ import annotations

import hashlib
import io
import os
import tarfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import orjson

from logs.atomic import file_sha256, write_atomically
from logs.errors import PribootError

SHARD_SUFFIX = ".tar"
PART_SUFFIX = ".part"
INDEX_SUFFIX = ".idx"
INDEX_FORMAT = "priboot-shard-index/1"

SHARDS_DIR = "shards"  # a dataset directory's shards, beside manifest.json


_BLOCK = 512
_RECORD = 20 * _BLOCK  # tar's record size: archives end on a multiple of it


def _octal(value: int, width: int) -> bytes:
    return f"{value:0{width - 1}o}".encode() + b"\0"


def tar_header(name: str, size: int) -> bytes:
    """The ustar header of a regular file: mode 644, owner 0, time 0 (as tarfile writes it; the
    stdlib's TarInfo.tobuf costs ~80 us a member, this ~3 us)."""
    encoded = name.encode()
    if len(encoded) > 100:
        raise PribootError(f"tar member name longer than 100 bytes: {name}")
    header = bytearray(_BLOCK)
    header[0 : len(encoded)] = encoded
    header[100:108] = _octal(0o644, 8)
    header[108:116] = _octal(0, 8)
    header[116:124] = _octal(0, 8)
    header[124:136] = _octal(size, 12)
    header[136:148] = _octal(0, 12)
    header[148:156] = b" " * 8
    header[156:157] = b"0"
    header[257:265] = b"ustar\x0000"
    header[148:155] = f"{sum(header):06o}".encode() + b"\0"
    return bytes(header)


@dataclass(frozen=True)
class ShardDigest:
    """What a whole shard is: a route record keeps it, so resume and `dataset verify` can tell
    a shard that was cut short or overwritten from the one the route wrote."""

    name: str
    bytes: int
    sha256: str

    def to_dict(self) -> dict[str, str | int]:
        return {"name": self.name, "bytes": self.bytes, "sha256": self.sha256}


def shard_problem(path: Path, expected: dict) -> str | None:
    """Why the shard at `path` is not the one a record describes (`ShardDigest.to_dict`), or None."""
    problem = shard_size_problem(path, expected.get("bytes"))
    if problem:
        return problem
    if file_sha256(path) != expected.get("sha256"):
        return f"{path.name} does not have the sha256 its route wrote"
    return None


def shard_size_problem(path: Path, expected_bytes: int | None) -> str | None:
    """What a stat alone tells of a shard: missing, or not the size its record says (None: unknown)."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return f"{path.name} is missing"
    if expected_bytes is not None and size != expected_bytes:
        return f"{path.name} has {size} bytes, its route wrote {expected_bytes}"
    return None


class RouteShardWriter:
    """Samples of one route into `<prefix>-NNN.tar` shards of at most `frames_per_shard`."""

    def __init__(self, directory: Path, prefix: str, frames_per_shard: int) -> None:
        self.directory, self.prefix, self.frames_per_shard = directory, prefix, frames_per_shard
        self.names: list[str] = []
        self.frames = 0
        self.bytes = 0
        self._file: io.BufferedWriter | None = None
        self._in_shard = 0
        self._indexes: list[dict] = []  # per shard: layouts, samples, bytes
        self._hash = hashlib.sha256()
        self.digests: list[ShardDigest] = []  # of each closed shard, in order
        directory.mkdir(parents=True, exist_ok=True)

    def _part(self, name: str) -> Path:
        return self.directory / f"{name}{PART_SUFFIX}"

    def _open_next(self) -> None:
        self._close_current()
        name = f"{self.prefix}-{len(self.names):03d}{SHARD_SUFFIX}"
        self.names.append(name)
        self._file = open(self._part(name), "wb")  # noqa: SIM115 (closed in _close_current)
        self._in_shard = 0
        self._hash = hashlib.sha256()
        self._indexes.append({"format": INDEX_FORMAT, "bytes": 0, "layouts": [], "samples": []})

    def _write(self, data: bytes) -> None:
        assert self._file is not None
        self._file.write(data)
        self._hash.update(data)

    def _close_current(self) -> None:
        if self._file is not None:
            end = self._file.tell() + 2 * _BLOCK  # two zero blocks end the archive
            self._write(bytes(2 * _BLOCK + (-end) % _RECORD))
            self._file.flush()
            os.fsync(self._file.fileno())
            size = self._file.tell()
            self.bytes += size
            self._indexes[-1]["bytes"] = size
            self.digests.append(ShardDigest(self.names[-1], size, self._hash.hexdigest()))
            self._file.close()
        self._file = None

    def add(self, key: str, members: dict[str, bytes]) -> None:
        if self._file is None or self._in_shard >= self.frames_per_shard:
            self._open_next()
        assert self._file is not None
        index = self._indexes[-1]
        layout = list(members)
        if layout not in index["layouts"]:
            index["layouts"].append(layout)
        offsets, sizes = [], []
        for field_name, data in members.items():
            self._write(tar_header(f"{key}.{field_name}", len(data)))
            offsets.append(self._file.tell())
            sizes.append(len(data))
            self._write(data)
            self._write(bytes(-len(data) % _BLOCK))
        index["samples"].append([key, index["layouts"].index(layout), offsets, sizes])
        self._in_shard += 1
        self.frames += 1

    def commit(self) -> list[str]:
        """Rename the route's shards into place; returns their names."""
        self._close_current()
        for name, index in zip(self.names, self._indexes, strict=True):
            index["crc32"] = _index_crc(index)
            write_atomically(self.directory / f"{name}{INDEX_SUFFIX}", orjson.dumps(index))
            os.replace(self._part(name), self.directory / name)
        return list(self.names)

    def abort(self) -> None:
        """Drop what was written (a failed or filtered route)."""
        if self._file is not None:
            self._file.close()
        self._file = None
        for name in self.names:
            self._part(name).unlink(missing_ok=True)


@dataclass(frozen=True)
class SampleIndex:
    """Where one sample's members lie in its shard: member field -> (offset, size)."""

    key: str
    members: dict[str, tuple[int, int]]


def _index_crc(index: dict) -> int:
    """The CRC-32 an index carries of its own layouts and samples (indexes written before it
    carry none and are read as they are)."""
    return zlib.crc32(orjson.dumps([index["bytes"], index["layouts"], index["samples"]]))


def _read_index(path: Path) -> list[SampleIndex] | None:
    """The shard's sidecar index, or None when it is missing, damaged (its CRC-32) or does not
    match the tar: the reader then scans the tar's headers instead."""
    try:
        index_path = path.parent / f"{path.name}{INDEX_SUFFIX}"
        tar_bytes = path.stat().st_size
        if index_path.stat().st_size > tar_bytes + _BLOCK:  # an index is far smaller than its tar: read no more
            return None
        index = orjson.loads(index_path.read_bytes())
        if index.get("format") != INDEX_FORMAT or index.get("bytes") != tar_bytes:
            return None
        if "crc32" in index and index["crc32"] != _index_crc(index):
            return None
        layouts = index["layouts"]
        samples = [SampleIndex(key, {m: (o, n) for m, o, n in zip(layouts[layout], offsets, sizes, strict=True)})
                   for key, layout, offsets, sizes in index["samples"]]  # fmt: skip
        if not all(_member_fits(o, n, tar_bytes) for sample in samples for o, n in sample.members.values()):
            return None  # an index that points outside its tar is not believed (the scan then reads the headers)
        with open(path, "rb") as f:  # the first and last samples' headers must name what the index says
            for sample in (samples[0], samples[-1]) if samples else ():
                member, (offset, _) = next(iter(sample.members.items()))
                f.seek(offset - _BLOCK)
                if f.read(100).rstrip(b"\0") != f"{sample.key}.{member}".encode():
                    return None
        return samples
    except (OSError, orjson.JSONDecodeError, KeyError, TypeError, ValueError, IndexError, AttributeError):
        return None


def _member_fits(offset: object, size: object, file_bytes: int) -> bool:
    """Whether a member at `offset` of `size` bytes lies after a header, inside the file."""
    plain = all(isinstance(v, int) and not isinstance(v, bool) for v in (offset, size))
    return plain and offset >= _BLOCK and size >= 0 and offset + size <= file_bytes  # type: ignore[operator]


def index_shard(path: Path) -> list[SampleIndex]:
    """The samples of a shard, in order: from its index, else from its tar headers."""
    indexed = _read_index(path)
    if indexed is not None:
        return indexed
    return scan_shard(path)


def scan_shard(path: Path) -> list[SampleIndex]:
    """The samples of a shard, in order, from its tar headers (no member is read)."""
    samples: list[SampleIndex] = []
    try:
        size = path.stat().st_size
        with tarfile.open(path, mode="r:") as tar:
            for info in tar:
                if not info.isfile():
                    continue
                key, _, field_name = info.name.partition(".")
                if not _member_fits(info.offset_data, info.size, size):
                    raise PribootError(f"shard {path}: member {info.name} runs past the end of the file")
                if not samples or samples[-1].key != key:
                    samples.append(SampleIndex(key, {}))
                samples[-1].members[field_name] = (info.offset_data, info.size)
    except (tarfile.TarError, OSError) as exc:
        raise PribootError(f"shard {path}: not a readable tar ({exc})") from None
    return samples


def iter_shard(path: Path) -> Iterator[tuple[str, dict[str, bytes]]]:
    """(key, {field: bytes}) for each sample of a shard, read front to back."""
    with open(path, "rb") as f:
        for sample in index_shard(path):
            members = {}
            for name, (offset, size) in sample.members.items():
                f.seek(offset)
                members[name] = f.read(size)
            yield sample.key, members
