""".npz archives that anyone could have written (a training state, int8 calibration observations,
a cache file): every member's .npy header is checked against the bytes the zip holds for it, and
all of them against a bound, before numpy allocates what the header claims. No pickles."""

from __future__ import annotations

import math
import zipfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

NPZ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile)  # what read_npz raises for bad bytes


def read_npz(
    path: Path | str, names: Iterable[str], max_bytes: int, optional: Iterable[str] = ()
) -> dict[str, np.ndarray]:
    """The arrays `names` of the .npz at `path` (and those of `optional` it holds), at most
    `max_bytes` of them in all. Raises one of NPZ_ERRORS (KeyError: a member is missing) for a
    file that is not such an archive."""
    out: dict[str, np.ndarray] = {}
    total = 0
    with zipfile.ZipFile(path) as archive:
        present = set(archive.namelist())
        for name in [*names, *(n for n in optional if f"{n}.npy" in present)]:
            info = archive.getinfo(f"{name}.npy")
            total += info.file_size
            if total > max_bytes:
                raise ValueError(f"its arrays are over {max_bytes} bytes")
            with archive.open(info) as member:
                version = np.lib.format.read_magic(member)
                read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                               else np.lib.format.read_array_header_2_0)  # fmt: skip
                shape, fortran, dtype = read_header(member)
                if dtype.hasobject:
                    raise ValueError(f"member {name} holds Python objects")
                size = math.prod(shape) * dtype.itemsize
                if size != info.file_size - member.tell():
                    raise ValueError(f"member {name}'s header claims {size} bytes, it holds "
                                     f"{info.file_size - member.tell()}")  # fmt: skip
                data = member.read(size)
                member.read(1)  # at its end: zipfile checks the member's CRC-32
            out[name] = np.frombuffer(data, dtype).reshape(shape, order="F" if fortran else "C").copy()
    return out
