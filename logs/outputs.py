"""The one overwrite policy for everything priboot writes where a user points it.

- An output that exists is refused unless the user gave `--overwrite`.
- `--overwrite` replaces only what the command itself writes: an existing file or directory
  must be recognised as one of its own kind (a PNG, a priboot log, a results file, a ROS bag, ...)
  before it is replaced; anything else is left alone, with a one-line error.
- An output is never one of the command's own inputs, nor a directory holding one.
- An output never lies under a file, and a link is never followed to replace what it points at.

Each kind of output says what it is and how to recognise one (`OutputKind`, defined beside the
format it names); `claim_output` applies the policy before any work is done, and the write itself
then goes through a temporary name (`logs.atomic`).
"""

from __future__ import annotations

import gzip
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from logs.errors import PribootError

MAX_NAME_BYTES = 100  # names become tar member and file names (tar's ustar name field is 100 bytes)
_NAME_FORBIDDEN = frozenset("/\\\0") | frozenset(chr(c) for c in range(32)) | {chr(127)}


def check_file_name(name: object, what: str) -> str:
    """A name read from a file or the command line that becomes a file name (a route id, a
    suite's condition, a dataset's shard): a non-empty string of at most 100 bytes, without path
    separators or control characters, not starting with a dot (".." or a hidden file), so it
    cannot lead outside the directory it is written in or read from. Raises PribootError naming
    `what` ("route id", "condition name", ...) and the name."""
    if not isinstance(name, str) or not name:
        raise PribootError(f"a {what} must be a non-empty string, got {name!r}")
    shown = name if len(name) <= 40 else f"{name[:40]}..."
    if len(name.encode()) > MAX_NAME_BYTES:
        raise PribootError(f"{what} {shown!r} is longer than {MAX_NAME_BYTES} bytes")
    if name.startswith(".") or any(c in _NAME_FORBIDDEN for c in name):
        raise PribootError(
            f"{what} {shown!r} cannot name a file: no path separators, control characters or leading dot"
        )
    return name


@dataclass(frozen=True)
class OutputKind:
    """What a command writes: `what` names it in errors ("a PNG picture"); `recognise` tells
    whether an existing path is one (it must not raise); `directory`: the output is a directory
    (None: either, as a ROS bag is a file or a directory by its format)."""

    what: str
    recognise: Callable[[Path], bool]
    directory: bool | None = False


def _covers(output: Path, given: Path) -> bool:
    """Whether writing `output` would replace the input `given`: the same file, or a directory
    that holds it (a bag or frames directory replaced whole)."""
    try:
        if output.exists() and given.exists() and os.path.samefile(output, given):
            return True
    except OSError:
        pass
    return given.resolve().is_relative_to(output.resolve())


def _file_above(path: Path) -> Path | None:
    """The first ancestor of `path` that exists and is not a directory (an output cannot go under it)."""
    for parent in path.absolute().parents:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def claim_output(
    path: Path, kind: OutputKind, overwrite: bool, inputs: Iterable[Path] = (), option: str = "--out"
) -> Path:
    """Check that `path` may be written as `kind` under the policy above; returns it. Raises a
    PribootError naming the path (and the option that gave it) otherwise. Nothing is written."""
    path = Path(path)
    for given in inputs:
        if _covers(path, Path(given)):
            what = "is" if _covers(Path(given), path) else "holds"
            raise PribootError(f"{option} {path} {what} this command's own input {given}; write the output to "
                               "another path")
    blocker = _file_above(path)
    if blocker is not None:
        raise PribootError(f"{option} {path}: {blocker} is a file, not a directory")
    if path.is_symlink():
        raise PribootError(f"{option} {path} is a link; priboot does not write through links: give another path")
    if not path.exists():
        return path
    if not overwrite:
        raise PribootError(f"{option} {path} already exists; pass --overwrite to replace it, or give another path")
    if kind.directory is not None and path.is_dir() != kind.directory:
        found = "a directory" if path.is_dir() else "a file"
        raise PribootError(f"{option} {path} is {found}, not {kind.what}; --overwrite replaces only {kind.what}")
    if not kind.recognise(path):
        raise PribootError(
            f"{option} {path} exists and is not {kind.what}; --overwrite replaces only {kind.what}: "
            "move or remove it yourself"
        )
    return path


def claim_outputs(
    paths: Iterable[Path], kind: OutputKind, overwrite: bool, inputs: Iterable[Path] = (), option: str = "--out"
) -> None:
    """`claim_output` for each of several outputs of one kind (all checked before any is written)."""
    given = list(inputs)
    for path in paths:
        claim_output(path, kind, overwrite, given, option)


# ---- recognisers shared by several kinds ---------------------------------------------------
TORCH_ZIP_MAGIC = b"PK\x03\x04"  # torch.save's zip archive


def torch_file_kind(what: str, load: Callable[[Path], object], errors: tuple[type[Exception], ...] = (ValueError,)
                    ) -> OutputKind:  # fmt: skip
    """The OutputKind of a file torch.save wrote that `load` reads without raising one of
    `errors` (a checkpoint of an example's own kind); anything else is not read at all."""

    def recognise(path: Path) -> bool:
        if not (path.is_file() and starts_with(path, TORCH_ZIP_MAGIC)):
            return False
        try:
            load(path)
        except errors:
            return False
        return True

    return OutputKind(what, recognise)


def starts_with(path: Path, magic: bytes, offset: int = 0) -> bool:
    """Whether the file's bytes at `offset` are `magic` (False for anything unreadable)."""
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            return f.read(len(magic)) == magic
    except OSError:
        return False


def head_text(path: Path, size: int = 4096) -> str:
    """The first `size` bytes of a file (gunzipped if it is gzip) as text, or "" if unreadable."""
    try:
        if starts_with(path, b"\x1f\x8b"):
            with gzip.open(path, "rb") as f:
                data = f.read(size)
        else:
            with open(path, "rb") as f:
                data = f.read(size)
    except (OSError, EOFError):
        return ""
    return data.decode("utf-8", errors="replace")


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
PNG = OutputKind("a PNG picture", lambda p: p.is_file() and starts_with(p, PNG_MAGIC))
