"""One stored frame as one WebDataset member, `<key>.mp`: a msgpack map of its fields, and back.

Fields of a sample (the job's store.fields choose which):
  meta                   route id, step, time_s, the executed command (null when SUMO drove), scenario
  bev_<preset>           the BEV raster (C, H, W) uint8, lossless: zstd-compressed
  measurements           the expert's measurement vector (11,) float32 (priboot.expert.features)
  expert                 the expert's waypoints_m (K, 2, ego frame), target_speed_mps and command
  boxes                  every actor in the frame, ego frame, (N, 9) float32: BOX_COLUMNS
  signals                traffic-light links in range: tls_ids, link_index, state (SignalState)
  frame                  the full Frame (logs.codec JSON), as a log stores it
  camera_labels          the front semantic camera (H, W) uint8 labels (priboot.camera), PNG
  camera_depth           its depth, (H, W) uint16 centimetres, PNG (read back as float32 metres)
  lidar                  the range scan (beams,) float32 metres

In the map an array is {"dtype", "shape", "data"} (raw bytes, C order), or {"dtype", "shape",
"zstd"} for the BEV; `decode_sample` turns them back into numpy arrays. One member a sample,
not one a field, because each tar member costs a 512 B header and pads to 512 B: the default
job's frames went from 8.2 KB to ~3.4 KB (BENCHMARKS.md). Datasets written before (`meta.json`,
`bev_<preset>.npy.zst`, ... one member a field) still read: `decode_sample` takes both layouts.

zstd was chosen for the BEV by measurement (BENCHMARKS.md): on `default` rasters it is 1.9 KB a
frame and decodes in 0.18 ms, against 3.6 KB and 0.6 ms for a PNG mosaic of the channels.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import cv2
import msgpack
import numpy as np
import orjson
import zstandard

from datagen.schema import (
    BEV_PREFIX,
    MAX_ARRAY_BYTES,
    OPEN,
    WAYPOINTS,
    ArraySpec,
    SampleSchema,
    check_finite,
    check_png_header,
    checked_array,
)
from logs.codec import decode_frame, encode_frame
from logs.errors import PribootError
from logs.frame import Frame
from priboot.sim.vehicle import SpeedSteer

if TYPE_CHECKING:
    from priboot.camera.render import CameraImage

CAMERA_LABELS = "camera_labels.png"  # (H, W) uint8 priboot.camera.config.Semantic
CAMERA_DEPTH = "camera_depth.png"  # (H, W) uint16 centimetres; read back as float32 metres
DEPTH_MAX_M = 655.0  # what 16 bits of centimetres hold
BOX_COLUMNS = ("actor_class", "x_m", "y_m", "yaw_rad", "length_m", "width_m", "vx_mps", "vy_mps", "blue_light")
BEV_SUFFIX = ".npy.zst"  # the BEV member of the old layout, one member a field
SAMPLE_MEMBER = "mp"  # the one member of a sample: WebDataset's `mp` decoder unpacks it
SAMPLE_FORMAT = 2  # the map's "format"; the old layout had no map
_ZSTD_LEVEL = 3
_compressor = zstandard.ZstdCompressor(level=_ZSTD_LEVEL)
_decompressor = zstandard.ZstdDecompressor()


def _command(command: SpeedSteer | None) -> dict | None:
    if command is None:
        return None
    return {"target_speed_mps": float(command.target_speed_mps), "steer": float(command.steer)}


def ego_frame_boxes(frame: Frame) -> np.ndarray:
    """Every actor of the frame in the ego's frame (x forward, y left), (N, 9): BOX_COLUMNS."""
    a, ego = frame.actors, frame.ego
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    out = np.zeros((len(a), len(BOX_COLUMNS)), np.float32)
    if len(a) == 0:
        return out
    dx, dy = a.pose[:, 0] - ego.x_m, a.pose[:, 1] - ego.y_m
    vx, vy = a.velocity_mps[:, 0], a.velocity_mps[:, 1]
    out[:, 0] = a.actor_class
    out[:, 1], out[:, 2] = c * dx + s * dy, -s * dx + c * dy
    out[:, 3] = np.angle(np.exp(1j * (a.pose[:, 2] - ego.yaw_rad)))
    out[:, 4:6] = a.extent_m
    out[:, 6], out[:, 7] = c * vx + s * vy, -s * vx + c * vy
    out[:, 8] = a.blue_light
    return out


def _array(array: np.ndarray, dtype: str, compressed: bool = False) -> dict[str, Any]:
    array = np.ascontiguousarray(array, dtype)
    data = {"zstd": _compressor.compress(array.data)} if compressed else {"data": array.tobytes()}
    return {"dtype": array.dtype.str, "shape": list(array.shape), **data}


def encode_sample(
    route_id: str,
    frame: Frame,
    fields: tuple[str, ...],
    bev: dict[str, np.ndarray],
    measurement: np.ndarray | None,
    expert: tuple[np.ndarray, float, SpeedSteer] | None,
    command: SpeedSteer | None,
    scenario: str = "",
    camera: CameraImage | None = None,
    ranges: np.ndarray | None = None,
) -> dict[str, bytes]:
    """The one member of a sample ({SAMPLE_MEMBER: msgpack map}, fields in a fixed order).
    `scenario`: the kind of the scenario under way at this frame ("" for none); `camera`,
    `ranges`: what the semantic camera and the range scan saw (priboot.camera)."""
    sample: dict[str, Any] = {"format": SAMPLE_FORMAT,
                              "meta": {"route": route_id, "step": frame.step, "time_s": frame.time_s,
                                       "command": _command(command), "scenario": scenario}}  # fmt: skip
    if "bev" in fields:
        for preset, raster in bev.items():
            sample[BEV_PREFIX + preset] = _array(raster, np.uint8, compressed=True)
    if "measurements" in fields and measurement is not None:
        sample["measurements"] = _array(measurement, np.float32)
    if "expert" in fields and expert is not None:
        waypoints, target_speed, expert_command = expert
        sample["expert"] = {"waypoints_m": _array(waypoints, np.float64), "target_speed_mps": float(target_speed),
                            "command": _command(expert_command)}  # fmt: skip
    if "boxes" in fields:
        sample["boxes"] = _array(ego_frame_boxes(frame), np.float32)
    if "signals" in fields:
        s = frame.signals
        sample["signals"] = {"tls_ids": s.tls_ids.tolist(), "link_index": s.link_index.tolist(),
                             "state": s.state.tolist()}  # fmt: skip
    if "frame" in fields:
        sample["frame"] = encode_frame(frame)
    if "camera" in fields and camera is not None:
        sample["camera_labels"] = _png(camera.labels)
        depth_cm = np.round(np.minimum(camera.depth_m, DEPTH_MAX_M) * 100.0).astype(np.uint16)
        sample["camera_depth"] = _png(depth_cm)
    if "lidar" in fields and ranges is not None:
        sample["lidar"] = _array(ranges, np.float32)
    return {SAMPLE_MEMBER: msgpack.packb(sample, use_bin_type=True)}


def sample_fields(members: dict[str, bytes]) -> list[str]:
    """The field keys a sample's members hold (either layout), without decoding the fields."""
    if SAMPLE_MEMBER in members:
        return [k for k in _unpack(members[SAMPLE_MEMBER]) if k != "format"]
    return [member_field(m) for m in members]


def member_field(member: str) -> str:
    """The field key of an old-layout member: its name without the extension."""
    if member.endswith(BEV_SUFFIX):
        return member[: -len(BEV_SUFFIX)]
    return member.split(".", 1)[0]


def decode_sample(
    members: dict[str, bytes], fields: set[str] | None = None, schema: SampleSchema = OPEN
) -> dict[str, Any]:  # fmt: skip
    """A sample's fields (field key -> value: arrays, dicts, a Frame for "frame") from its
    members, in either layout; `fields` picks which ("meta" always comes). Every array is
    checked against `schema` (the manifest's: `datagen.schema`) before it is decompressed or
    allocated, label values for finiteness, and "meta" must be there. Raises PribootError
    naming the field that is not what the dataset stores."""
    if SAMPLE_MEMBER not in members:
        out = {member_field(m): decode_member(m, data, schema) for m, data in members.items()
               if fields is None or member_field(m) in fields or member_field(m) == "meta"}  # fmt: skip
        for key in ("meta", "expert"):
            if key in out:
                out[key] = _checked(key, out[key], lambda v, k=key: _DICT_FIELDS[k](v, schema))
    else:
        sample = _unpack(members[SAMPLE_MEMBER])
        if sample.get("format") != SAMPLE_FORMAT:
            raise PribootError(f"member {SAMPLE_MEMBER}: sample format {sample.get('format')!r}, "
                               f"this priboot reads {SAMPLE_FORMAT}")  # fmt: skip
        out = {}
        for key, value in sample.items():
            if key == "format" or (fields is not None and key not in fields and key != "meta"):
                continue
            out[key] = _checked(key, value, lambda v, k=key: _decode_field(k, v, schema))
    if "meta" not in out:
        raise PribootError("the sample has no meta (route, step, time_s): not a sample priboot wrote")
    return out


def _checked(key: str, value: Any, decode: Callable[[Any], Any]) -> Any:
    try:
        return decode(value)
    except (ValueError, TypeError, KeyError, AttributeError, zstandard.ZstdError) as exc:
        raise PribootError(f"{SAMPLE_MEMBER}: field {key} cannot be decoded ({exc})") from None


def _unpack(data: bytes) -> dict[str, Any]:
    try:
        sample = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, TypeError) as exc:
        raise PribootError(f"member {SAMPLE_MEMBER}: not a msgpack sample ({type(exc).__name__})") from None
    if not isinstance(sample, dict):
        raise PribootError(f"member {SAMPLE_MEMBER}: not a msgpack map")
    return sample


def _finite(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _checked_command(value: Any) -> dict | None:
    if value is None:
        return None
    if not isinstance(value, dict):
        raise ValueError(f"a command must be a map, got {type(value).__name__}")
    return {**value, **{k: _finite(value.get(k), k) for k in ("target_speed_mps", "steer")}}


def _checked_meta(value: Any, schema: SampleSchema) -> dict:
    if not isinstance(value, dict):
        raise ValueError(f"meta must be a map, got {type(value).__name__}")
    step = value.get("step")
    if not isinstance(value.get("route"), str) or isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ValueError(f"meta needs a route id and a step >= 0, got {value.get('route')!r}, {step!r}")
    time_s = _finite(value.get("time_s"), "time_s")
    return {**value, "time_s": time_s, "command": _checked_command(value.get("command"))}


def _checked_expert(value: Any, schema: SampleSchema) -> dict:
    """The expert's label: waypoints_m of the schema's shape, a finite target speed, a command."""
    if not isinstance(value, dict):
        raise ValueError(f"the expert label must be a map, got {type(value).__name__}")
    spec = schema.spec(WAYPOINTS)
    assert spec is not None
    waypoints = value.get("waypoints_m")
    if isinstance(waypoints, dict):
        array = checked_array(waypoints, spec)
    else:  # the old layout's JSON lists
        array = np.asarray(waypoints, np.float64)
        spec.byte_count(array.dtype.str, list(array.shape))
        check_finite(array, spec)
    return {**value, "waypoints_m": array, "target_speed_mps": _finite(value.get("target_speed_mps"), "target speed"),
            "command": _checked_command(value.get("command"))}  # fmt: skip


_DICT_FIELDS = {"meta": _checked_meta, "expert": _checked_expert}


def _decode_field(key: str, value: Any, schema: SampleSchema) -> Any:
    if key == "frame":
        if not isinstance(value, bytes):
            raise ValueError("a frame must be bytes")
        return decode_frame(value)
    if key in ("camera_labels", "camera_depth"):  # PNGs, as the old layout's members
        return decode_member(f"{key}.png", value, schema)
    if key in _DICT_FIELDS:
        return _DICT_FIELDS[key](value, schema)
    spec = schema.spec(key)
    if spec is not None:
        return checked_array(value, spec)
    if isinstance(value, dict) and "dtype" in value:
        raise ValueError("an array field this priboot does not store")
    return value


def _png(image: np.ndarray) -> bytes:
    ok, encoded = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise PribootError("a camera image could not be encoded as PNG")
    return encoded.tobytes()


def decode_member(name: str, data: bytes, schema: SampleSchema = OPEN) -> Any:
    """An old-layout member's value (and the camera's PNGs in either layout): arrays for .npy
    (BEV included), dicts for .json, a Frame for frame.bin; arrays checked against `schema`."""
    spec = schema.spec(member_field(name))
    try:
        if name.endswith(BEV_SUFFIX):
            assert spec is not None
            return _npy(_decompress_at_most(data, _most_bytes(spec) + _NPY_HEADER_MAX), spec)
        if name.endswith(".npy"):
            return _npy(data, spec)
        if name.endswith(".json"):
            return orjson.loads(data)
        if name == "frame.bin":
            return decode_frame(data)
        if name.endswith(".png"):
            if spec is None:
                raise ValueError("not a picture this priboot stores")
            check_png_header(data, spec)
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise ValueError("not a PNG")
            return image.astype(np.float32) / 100.0 if name == CAMERA_DEPTH else image
    except (ValueError, OSError, zstandard.ZstdError, orjson.JSONDecodeError) as exc:
        raise PribootError(f"member {name}: cannot be decoded ({exc})") from None
    raise PribootError(f"member {name}: unknown kind")


_NPY_HEADER_MAX = 1 << 16  # a .npy header is at most 64 KiB (format 2.0)


def _most_bytes(spec: ArraySpec) -> int:
    """The most bytes an array of `spec` can hold."""
    if None in spec.shape:
        return MAX_ARRAY_BYTES
    return math.prod(d for d in spec.shape if d is not None) * np.dtype(spec.dtype).itemsize


def _decompress_at_most(data: bytes, limit: int) -> bytes:
    with zstandard.ZstdDecompressor().stream_reader(data) as reader:
        out = reader.read(limit + 1)
    if len(out) > limit:
        raise ValueError(f"its zstd frame expands past {limit} bytes")
    return out


def _npy(data: bytes, spec: ArraySpec | None) -> np.ndarray:
    """A .npy file's array, its header checked against `spec` and against the bytes it holds
    before numpy allocates what the header claims."""
    f = io.BytesIO(data)
    version = np.lib.format.read_magic(f)
    read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, fortran, dtype = read_header(f)
    if dtype.hasobject or fortran:
        raise ValueError("not a plain C-order array")
    size = (spec or ArraySpec(dtype.str, (None,) * len(shape))).byte_count(dtype.str, list(shape))
    if len(data) - f.tell() != size:
        raise ValueError(f"it holds {len(data) - f.tell()} bytes of data, its header says {size}")
    array = np.frombuffer(data, dtype, offset=f.tell()).reshape(shape).copy()
    if spec is not None:
        check_finite(array, spec)
    return array
