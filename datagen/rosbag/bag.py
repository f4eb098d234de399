"""One bag in any of the three formats, appearing whole or not at all.

A bag is written inside a hidden `.NAME.part` directory beside its target and moved into place
when closed cleanly; an error or interrupt removes the partial bag, so no reader ever meets
a half-written one. rosbag2 bags are directories (`metadata.yaml` plus one `.mcap` or `.db3`
file); ROS 1 bags are single `.bag` files. rosbag2-mcap chunks are zstd-compressed and ROS 1
chunks lz4-compressed (both readable by the standard tools); sqlite3 stores messages as they are.
"""

from __future__ import annotations

import contextlib
import shutil
from enum import StrEnum
from pathlib import Path
from typing import Any

from rosbags.rosbag1 import Writer as Rosbag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from datagen.rosbag.types import typestore
from logs.errors import PribootError

ROSBAG2_VERSION = 9  # rosbag2 metadata version (ROS 2 Jazzy and later read it; Humble reads 8)


class BagFormat(StrEnum):
    ROSBAG2_MCAP = "rosbag2-mcap"
    ROSBAG2_SQLITE3 = "rosbag2-sqlite3"
    ROSBAG1 = "rosbag1"

    @property
    def ros1(self) -> bool:
        return self is BagFormat.ROSBAG1

    def bag_name(self, stem: str) -> str:
        """The file or directory name of a bag called `stem`."""
        return f"{stem}.bag" if self.ros1 else stem


def bag_format(name: str) -> BagFormat:
    try:
        return BagFormat(name)
    except ValueError:
        raise PribootError(f"unknown bag format {name!r}; known: {', '.join(f.value for f in BagFormat)}") from None


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_ROSBAG2_FILES = (".mcap", ".db3", ".yaml", ".zstd")


def is_bag(path: Path) -> bool:
    """A ROS 1 bag file, or a rosbag2 directory (metadata.yaml beside storage files only)."""
    if path.is_symlink():
        return False
    if path.is_file():
        with open(path, "rb") as f:
            return f.read(len(_ROS1_MAGIC)) == _ROS1_MAGIC
    if path.is_dir():
        entries = list(path.iterdir())
        return (path / "metadata.yaml").is_file() and all(
            e.is_file() and not e.is_symlink() and e.name.endswith(_ROSBAG2_FILES) for e in entries
        )
    return False


def check_replaceable(path: Path) -> None:
    """--overwrite replaces bags, never anything else a path may name (a directory of the
    user's, a file, a link)."""
    if not is_bag(path):
        raise PribootError(
            f"{path} exists and is not a ROS bag; --overwrite replaces only bags: move or remove it yourself"
        )


def check_bag_paths(paths: list[Path], overwrite: bool) -> None:
    """Before the first bag is written: none exists, or (with --overwrite) each that exists is a bag."""
    for path in paths:
        if path.exists() or path.is_symlink():
            if not overwrite:
                raise PribootError(f"{path} already exists; pass --overwrite to replace it")
            check_replaceable(path)


class BagWriter:
    """Use as a context manager; `topic` registers a topic, `write` adds a message to it."""

    def __init__(self, path: Path, fmt: BagFormat, overwrite: bool = False) -> None:
        self.path, self.fmt, self.overwrite = Path(path), fmt, overwrite
        check_bag_paths([self.path], overwrite)
        self.store = typestore(fmt.ros1)
        self._serialize = self.store.serialize_ros1 if fmt.ros1 else self.store.serialize_cdr
        self._work = self.path.with_name(f".{self.path.name}.part")
        _remove(self._work)
        self._work.mkdir(parents=True)
        self._staged = self._work / self.path.name
        self._writer: Any
        if fmt.ros1:
            self._writer = Rosbag1Writer(self._staged)
            self._writer.set_compression(Rosbag1Writer.CompressionFormat.LZ4)
        else:
            plugin = StoragePlugin.MCAP if fmt is BagFormat.ROSBAG2_MCAP else StoragePlugin.SQLITE3
            self._writer = Rosbag2Writer(self._staged, version=ROSBAG2_VERSION, storage_plugin=plugin)
            if plugin is StoragePlugin.MCAP:
                self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        self.counts: dict[str, int] = {}

    def topic(self, name: str, msgtype: str) -> Any:
        self.counts[name] = 0
        return self._writer.add_connection(name, msgtype, typestore=self.store)

    def write(self, connection: Any, t_ns: int, message: Any) -> None:
        self.write_serialized(connection, t_ns, self._serialize(message, connection.msgtype))

    def write_serialized(self, connection: Any, t_ns: int, data: bytes | memoryview) -> None:
        """A message already serialised for this bag's dialect (CDR for rosbag2, ROS 1 otherwise)."""
        self._writer.write(connection, t_ns, data)
        self.counts[connection.topic] += 1

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is not None:
            self._discard()
            return
        try:
            self._writer.close()
            if self.path.exists() or self.path.is_symlink():  # only with overwrite: checked at construction
                self.path.replace(self._work / ".replaced")  # moved aside, not deleted, until the new bag is in place
            self._staged.replace(self.path)
        finally:
            _remove(self._work)

    def _discard(self) -> None:
        with contextlib.suppress(Exception):  # the bag is thrown away; the first error is what matters
            self._writer.close()
        _remove(self._work)
