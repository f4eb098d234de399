"""What a dataset's samples hold, field by field: each array's dtype and shape, so that a reader
refuses a sample that is not what the job wrote before it allocates or decompresses anything.

The job that writes a dataset puts its schema in the manifest (`job_schema`); a manifest
written before schemas were kept gets one learned from its first sample (`learned_schema`),
within the dtypes and sizes every priboot dataset has (`STATIC`). A sample's own word for its
dtype or shape is never trusted beyond that: a `>f4` measurement, a permuted BEV, a zstd frame
that would expand past its declared size or a PNG whose header claims a larger image is a
one-line error naming the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import zstandard

from logs.errors import PribootError
from priboot.bev.config import preset
from priboot.camera.config import CameraConfig
from priboot.expert.features import MEASUREMENT_SIZE
from priboot.expert.path import PATH_POINTS

MAX_ARRAY_BYTES = 64 << 20  # no field of a priboot sample comes near (a 512x512x16 BEV is 4 MiB)
BEV_PREFIX = "bev_"
WAYPOINTS = "expert.waypoints_m"  # the schema's key for the expert label's path


@dataclass(frozen=True)
class ArraySpec:
    """An array field: numpy's `dtype.str` ("|u1", "<f4", ...), its shape (None: any length
    on that axis, as the boxes' actor count), and whether every value must be finite."""

    dtype: str
    shape: tuple[int | None, ...]
    finite: bool = False

    def __post_init__(self) -> None:
        if any(d is not None and (isinstance(d, bool) or not isinstance(d, int) or d < 0) for d in self.shape):
            raise PribootError(f"array shape {list(self.shape)} must hold lengths >= 0 (or null)")
        fixed = math.prod(d for d in self.shape if d is not None) * np.dtype(self.dtype).itemsize
        if fixed > MAX_ARRAY_BYTES:
            raise PribootError(f"array of shape {list(self.shape)} is over {MAX_ARRAY_BYTES >> 20} MiB")

    def to_dict(self) -> dict[str, Any]:
        return {"dtype": self.dtype, "shape": list(self.shape), "finite": self.finite}

    def byte_count(self, dtype: Any, shape: Any) -> int:
        """The bytes of an array a sample declares as (`dtype`, `shape`), checked against this
        spec before anything is allocated; ValueError naming what differs."""
        if dtype != self.dtype:
            raise ValueError(f"dtype {dtype!r}, the dataset stores {self.dtype!r}")
        if not isinstance(shape, list | tuple) or not all(isinstance(d, int) and not isinstance(d, bool)
                                                          for d in shape):  # fmt: skip
            raise ValueError(f"shape {shape!r} is not a list of lengths")
        if len(shape) != len(self.shape) or any(
            d < 0 or (e is not None and d != e) for d, e in zip(shape, self.shape, strict=True)
        ):
            raise ValueError(f"shape {list(shape)}, the dataset stores {list(self.shape)}")
        size = math.prod(shape) * np.dtype(self.dtype).itemsize
        if size > MAX_ARRAY_BYTES:
            raise ValueError(f"shape {list(shape)} is over {MAX_ARRAY_BYTES >> 20} MiB")
        return size


def _spec_from_dict(key: str, value: Any, where: str) -> ArraySpec:
    if not isinstance(value, dict) or not isinstance(value.get("shape"), list):
        raise PribootError(f"{where}: schema of {key} must be an object with dtype and shape, got {value!r}")
    spec = ArraySpec(str(value.get("dtype")), tuple(value["shape"]), bool(value.get("finite", False)))
    static = static_spec(key)
    if static is None or spec.dtype != static.dtype or len(spec.shape) != len(static.shape):
        raise PribootError(f"{where}: schema of {key} ({spec.dtype}, {len(spec.shape)} axes) is not what priboot "
                           "stores there")  # fmt: skip
    return replace(spec, finite=static.finite)  # (a manifest cannot switch the NaN check off)


# Every field priboot stores: its dtype, its axes (lengths not fixed here) and the finiteness check.
STATIC: dict[str, ArraySpec] = {
    "measurements": ArraySpec("<f4", (None,), finite=True),
    WAYPOINTS: ArraySpec("<f8", (None, 2), finite=True),
    "boxes": ArraySpec("<f4", (None, None), finite=True),
    "lidar": ArraySpec("<f4", (None,), finite=True),
    "camera_labels": ArraySpec("|u1", (None, None)),
    "camera_depth": ArraySpec("<u2", (None, None)),
}
BEV_STATIC = ArraySpec("|u1", (None, None, None))


def static_spec(key: str) -> ArraySpec | None:
    """What every priboot dataset's field `key` is, its lengths left open (None: not a field of ours)."""
    return BEV_STATIC if key.startswith(BEV_PREFIX) else STATIC.get(key)


@dataclass(frozen=True)
class SampleSchema:
    """Field key -> ArraySpec; fields it does not name are checked against `static_spec`."""

    arrays: dict[str, ArraySpec]

    def spec(self, key: str) -> ArraySpec | None:
        return self.arrays.get(key) or static_spec(key)

    def to_dict(self) -> dict[str, Any]:
        return {key: spec.to_dict() for key, spec in sorted(self.arrays.items())}

    @classmethod
    def from_dict(cls, data: Any, where: str) -> SampleSchema:
        if not isinstance(data, dict):
            raise PribootError(f"{where}: the sample schema must be an object, got {type(data).__name__}")
        return cls({str(k): _spec_from_dict(str(k), v, where) for k, v in data.items()})


OPEN = SampleSchema({})  # only what every priboot dataset is: for samples read without their manifest


def job_schema(fields: tuple[str, ...], bev_presets: tuple[str, ...], box_columns: int) -> SampleSchema:
    """The schema of the samples a job storing `fields` (and `bev_presets`) writes."""
    arrays: dict[str, ArraySpec] = {}
    if "bev" in fields:
        for name in bev_presets:
            config = preset(name)
            arrays[BEV_PREFIX + name] = ArraySpec("|u1", (len(config.channels), *config.size_px))
    if "measurements" in fields:
        arrays["measurements"] = ArraySpec("<f4", (MEASUREMENT_SIZE,), finite=True)
    if "expert" in fields:
        arrays[WAYPOINTS] = ArraySpec("<f8", (PATH_POINTS, 2), finite=True)
    if "boxes" in fields:
        arrays["boxes"] = ArraySpec("<f4", (None, box_columns), finite=True)
    camera = CameraConfig()
    if "camera" in fields:
        arrays["camera_labels"] = ArraySpec("|u1", (camera.height_px, camera.width_px))
        arrays["camera_depth"] = ArraySpec("<u2", (camera.height_px, camera.width_px))
    if "lidar" in fields:
        arrays["lidar"] = ArraySpec("<f4", (camera.lidar_beams,), finite=True)
    return SampleSchema(arrays)


def learned_schema(sample: dict[str, Any]) -> SampleSchema:
    """The schema of a dataset written before manifests kept one: the lengths its first sample
    has (decoded against OPEN), kept open where they vary (the boxes' actor count)."""
    arrays: dict[str, ArraySpec] = {}
    for key, value in sample.items():
        if key == "expert" and isinstance(value, dict):
            key, value = WAYPOINTS, value.get("waypoints_m")
        static = static_spec(key)
        if static is None or not isinstance(value, np.ndarray):
            continue
        shape = (None, *value.shape[1:]) if key == "boxes" else value.shape
        arrays[key] = ArraySpec(static.dtype, tuple(shape), static.finite)
    return SampleSchema(arrays)


def bounded_zstd(data: bytes, size: int) -> bytes:
    """A zstd frame that must expand to exactly `size` bytes, decompressed without ever holding
    more (a small frame can claim gigabytes)."""
    declared = zstandard.frame_content_size(data)
    if declared not in (-1, size):  # -1: the frame does not say
        raise ValueError(f"its zstd frame expands to {declared} bytes, the array has {size}")
    with zstandard.ZstdDecompressor().stream_reader(data) as reader:
        out = reader.read(size + 1)
    if len(out) != size:
        raise ValueError(f"its zstd frame expands to {'more' if len(out) > size else len(out)} bytes, "
                         f"the array has {size}")  # fmt: skip
    return out


def checked_array(value: Any, spec: ArraySpec) -> np.ndarray:
    """A sample's {"dtype", "shape", "data" | "zstd"} map as an array, checked against `spec`
    before it is decompressed or allocated; ValueError naming what is wrong."""
    if not isinstance(value, dict):
        raise ValueError(f"an array field must be a map, got {type(value).__name__}")
    size = spec.byte_count(value.get("dtype"), value.get("shape"))
    if "zstd" in value:
        if not isinstance(value["zstd"], bytes):
            raise ValueError("its zstd data is not bytes")
        data = bounded_zstd(value["zstd"], size)
    else:
        data = value.get("data")
        if not isinstance(data, bytes) or len(data) != size:
            raise ValueError(f"it holds {len(data) if isinstance(data, bytes) else 'no'} bytes, its shape {size}")
    array = np.frombuffer(data, np.dtype(spec.dtype)).reshape(value["shape"]).copy()  # writable, as np.load's
    check_finite(array, spec)
    return array


def check_finite(array: np.ndarray, spec: ArraySpec) -> None:
    if spec.finite and not np.isfinite(array).all():
        raise ValueError("it holds NaN or infinite values")


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_PNG_KIND = {"|u1": (8, 0), "<u2": (16, 0)}  # dtype -> (bit depth, colour type 0: grey)


def check_png_header(data: Any, spec: ArraySpec) -> None:
    """A PNG's header (IHDR) against `spec` before it is decoded: a header may claim any size."""
    if not isinstance(data, bytes) or len(data) < 33 or data[:8] != _PNG_MAGIC or data[12:16] != b"IHDR":
        raise ValueError("not a PNG")
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    spec.byte_count(spec.dtype, [height, width])
    if (data[24], data[25]) != _PNG_KIND[spec.dtype]:
        raise ValueError(f"a PNG of bit depth {data[24]}, colour type {data[25]}: not a {spec.dtype} grey image")
