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
from collections.abc import Sequence
from enum import StrEnum
from pathlib import Path
from typing import Any

from rosbags.rosbag1 import Writer as Rosbag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from datagen.rosbag.types import typestore
from logs.errors import PribootError
from logs.outputs import OutputKind, claim_outputs, starts_with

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
_METADATA = "metadata.yaml"


def _rosbag2_files(directory: Path) -> set[str] | None:
    """The storage files a rosbag2 directory's metadata.yaml lists, or None if that file is not
    rosbag2 metadata (read with rosbags' own YAML library, safely)."""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    try:
        info = YAML(typ="safe").load((directory / _METADATA).read_text())["rosbag2_bagfile_information"]
        files = info["relative_file_paths"]
        if not isinstance(info["version"], int) or not isinstance(info["storage_identifier"], str):
            return None
    except (OSError, UnicodeDecodeError, YAMLError, KeyError, TypeError):
        return None
    if not isinstance(files, list) or not all(isinstance(f, str) and "/" not in f for f in files):
        return None
    return set(files)


def is_bag(path: Path) -> bool:
    """A ROS 1 bag file, or a rosbag2 directory: its metadata.yaml reads as rosbag2 metadata, and
    the directory holds that file and the storage files it lists, nothing else (what
    `--overwrite` may replace)."""
    if path.is_symlink():
        return False
    if path.is_file():
        return starts_with(path, _ROS1_MAGIC)
    if path.is_dir():
        listed = _rosbag2_files(path)
        entries = list(path.iterdir())
        return listed is not None and all(
            e.is_file() and not e.is_symlink() and e.name in listed | {_METADATA} for e in entries
        )
    return False


BAG = OutputKind("a ROS bag", is_bag, directory=None)


def check_bag_paths(paths: list[Path], overwrite: bool, inputs: Sequence[Path] = ()) -> None:
    """Before the first bag is written: none exists, or (with --overwrite) each that exists is a
    bag (`logs.outputs`, the one overwrite policy); none is an input."""
    claim_outputs(paths, BAG, overwrite, inputs)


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
