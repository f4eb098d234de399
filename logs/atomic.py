"""Files appear whole or not at all: written under a temporary name, then renamed; and the
hash that tells a whole file from another."""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
import zipfile
from pathlib import Path


def write_atomically(path: Path, data: bytes) -> None:
    """Write under a temporary name in the same directory, then rename over `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    umask = os.umask(0)
    os.umask(umask)
    os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes files private; a written file gets the usual mode
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# mkstemp's names: prefix, 8 characters of its alphabet, suffix (CPython's tempfile)
_TEMPORARY = re.compile(r"\.(?P<target>.+)\.[a-z0-9_]{8}\.part")


def temporary_target(name: str) -> str | None:
    """The file name a `write_atomically` temporary called `name` was writing, or None when
    `name` is not one: a resume deletes only temporaries of the names it writes itself."""
    match = _TEMPORARY.fullmatch(name)
    return match["target"] if match else None


def file_sha256(path: Path) -> str:
    """The SHA-256 (hex) of a file's bytes, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def zip_damage(path: Path) -> str | None:
    """Why a zip archive (a torch checkpoint, an .npz) fails its own CRC-32s, or None. torch and
    numpy read members without checking them, so a flipped byte would load as other weights."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (OSError, zipfile.BadZipFile, EOFError) as exc:
        return f"not a whole zip archive ({exc})"
    return None if bad is None else f"its member {bad} fails its CRC-32"
