"""Shards: WebDataset-style tar files of samples, written so that a half-written one is never
mistaken for a whole one, and byte-identical for the same samples.

A route's shards are written as `<name>.tar.part` and renamed to `<name>.tar` only when the
route is complete (and kept), so a worker killed at any instant leaves only `.part` files,
which the next run of the job deletes. Tar headers carry no time, owner or host.
"""

from __future__ import annotations

import io
import os
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from logs.errors import PribootError

SHARD_SUFFIX = ".tar"
PART_SUFFIX = ".part"


def _member(name: str, size: int) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.size, info.mtime, info.mode = size, 0, 0o644
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    return info


class RouteShardWriter:
    """Samples of one route into `<prefix>-NNN.tar` shards of at most `frames_per_shard`."""

    def __init__(self, directory: Path, prefix: str, frames_per_shard: int) -> None:
        self.directory, self.prefix, self.frames_per_shard = directory, prefix, frames_per_shard
        self.names: list[str] = []
        self.frames = 0
        self.bytes = 0
        self._tar: tarfile.TarFile | None = None
        self._file: io.BufferedWriter | None = None
        self._in_shard = 0
        directory.mkdir(parents=True, exist_ok=True)

    def _part(self, name: str) -> Path:
        return self.directory / f"{name}{PART_SUFFIX}"

    def _open_next(self) -> None:
        self._close_current()
        name = f"{self.prefix}-{len(self.names):03d}{SHARD_SUFFIX}"
        self.names.append(name)
        self._file = open(self._part(name), "wb")  # noqa: SIM115 (closed in _close_current)
        self._tar = tarfile.TarFile(fileobj=self._file, mode="w", format=tarfile.USTAR_FORMAT)
        self._in_shard = 0

    def _close_current(self) -> None:
        if self._tar is not None and self._file is not None:
            self._tar.close()
            self._file.flush()
            os.fsync(self._file.fileno())
            self.bytes += self._file.tell()
            self._file.close()
        self._tar = self._file = None

    def add(self, key: str, members: dict[str, bytes]) -> None:
        if self._tar is None or self._in_shard >= self.frames_per_shard:
            self._open_next()
        assert self._tar is not None
        for field_name, data in members.items():
            self._tar.addfile(_member(f"{key}.{field_name}", len(data)), io.BytesIO(data))
        self._in_shard += 1
        self.frames += 1

    def commit(self) -> list[str]:
        """Rename the route's shards into place; returns their names."""
        self._close_current()
        for name in self.names:
            os.replace(self._part(name), self.directory / name)
        return list(self.names)

    def abort(self) -> None:
        """Drop what was written (a failed or filtered route)."""
        if self._file is not None:
            self._file.close()
        self._tar = self._file = None
        for name in self.names:
            self._part(name).unlink(missing_ok=True)


def remove_parts(directory: Path) -> int:
    """Delete the `.part` files a killed run left; returns how many there were."""
    parts = list(directory.glob(f"*{PART_SUFFIX}")) if directory.is_dir() else []
    for path in parts:
        path.unlink(missing_ok=True)
    return len(parts)


@dataclass(frozen=True)
class SampleIndex:
    """Where one sample's members lie in its shard: member field -> (offset, size)."""

    key: str
    members: dict[str, tuple[int, int]]


def index_shard(path: Path) -> list[SampleIndex]:
    """The samples of a shard, in order, from its tar headers (no member is read)."""
    samples: list[SampleIndex] = []
    try:
        with tarfile.open(path, mode="r:") as tar:
            for info in tar:
                if not info.isfile():
                    continue
                key, _, field_name = info.name.partition(".")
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
