"""One stored frame as WebDataset members (`<key>.<field>.<ext>`), and back.

Members of a sample (the job's store.fields choose which):
  meta.json              route id, step, time_s, the executed command (null when SUMO drove)
  bev_<preset>.npy.zst   the BEV raster (C, H, W) uint8, lossless: an .npy compressed with zstd
  measurements.npy       the expert's measurement vector (11,) float32 (priboot.expert.features)
  expert.json            the expert's waypoints_m (K, 2, ego frame), target_speed_mps and command
  boxes.npy              every actor in the frame, ego frame, (N, 9) float32: BOX_COLUMNS
  signals.json           traffic-light links in range: tls_ids, link_index, state (SignalState)
  frame.bin              the full Frame (logs.codec JSON), as a log stores it
  camera_labels.png      the front semantic camera (H, W) uint8 labels (priboot.camera), PNG
  camera_depth.png       its depth, (H, W) uint16 centimetres, PNG (read back as float32 metres)
  lidar.npy              the range scan (beams,) float32 metres

zstd-compressed .npy was chosen for the BEV by measurement (BENCHMARKS.md): on `default`
rasters it is 1.9 KB a frame and decodes in 0.18 ms, against 3.6 KB and 0.6 ms for a PNG
mosaic of the channels.
"""

from __future__ import annotations

import io
import math
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import orjson
import zstandard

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
BEV_PREFIX = "bev_"
BEV_SUFFIX = ".npy.zst"
_ZSTD_LEVEL = 3
_compressor = zstandard.ZstdCompressor(level=_ZSTD_LEVEL)
_decompressor = zstandard.ZstdDecompressor()


def bev_member(preset: str) -> str:
    return f"{BEV_PREFIX}{preset}{BEV_SUFFIX}"


_npy_headers: dict[tuple[str, tuple[int, ...]], bytes] = {}


def _npy(array: np.ndarray) -> bytes:
    """The .npy file of an array (its header made once per dtype and shape: numpy's writer
    costs ~90 us a call)."""
    array = np.ascontiguousarray(array)
    key = (array.dtype.str, array.shape)
    header = _npy_headers.get(key)
    if header is None:
        buffer = io.BytesIO()
        np.lib.format.write_array_header_1_0(buffer, np.lib.format.header_data_from_array_1_0(array))
        header = _npy_headers[key] = buffer.getvalue()
    return header + array.tobytes()


def _json(value: Any) -> bytes:
    return orjson.dumps(value, option=orjson.OPT_SORT_KEYS | orjson.OPT_SERIALIZE_NUMPY)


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
    """The members of one sample (field name -> bytes, in a fixed order). `scenario`: the kind of
    the scenario under way at this frame ("" for none); `camera`, `ranges`: what the semantic
    camera and the range scan saw (priboot.camera)."""
    members = {"meta.json": _json({"route": route_id, "step": frame.step, "time_s": frame.time_s,
                                   "command": _command(command), "scenario": scenario})}  # fmt: skip
    if "bev" in fields:
        for preset, raster in bev.items():
            members[bev_member(preset)] = _compressor.compress(_npy(raster))
    if "measurements" in fields and measurement is not None:
        members["measurements.npy"] = _npy(np.asarray(measurement, np.float32))
    if "expert" in fields and expert is not None:
        waypoints, target_speed, expert_command = expert
        members["expert.json"] = _json({"waypoints_m": np.asarray(waypoints, np.float64),
                                        "target_speed_mps": float(target_speed),
                                        "command": _command(expert_command)})  # fmt: skip
    if "boxes" in fields:
        members["boxes.npy"] = _npy(ego_frame_boxes(frame))
    if "signals" in fields:
        s = frame.signals
        members["signals.json"] = _json({"tls_ids": s.tls_ids.tolist(), "link_index": s.link_index.tolist(),
                                         "state": s.state.tolist()})  # fmt: skip
    if "frame" in fields:
        members["frame.bin"] = encode_frame(frame)
    if "camera" in fields and camera is not None:
        members[CAMERA_LABELS] = _png(camera.labels)
        depth_cm = np.round(np.minimum(camera.depth_m, DEPTH_MAX_M) * 100.0).astype(np.uint16)
        members[CAMERA_DEPTH] = _png(depth_cm)
    if "lidar" in fields and ranges is not None:
        members["lidar.npy"] = _npy(np.asarray(ranges, np.float32))
    return members


def _png(image: np.ndarray) -> bytes:
    ok, encoded = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise PribootError("a camera image could not be encoded as PNG")
    return encoded.tobytes()


def decode_member(name: str, data: bytes) -> Any:
    """A member's value: arrays for .npy (BEV included), dicts for .json, a Frame for frame.bin."""
    try:
        if name.endswith(BEV_SUFFIX):
            return np.load(io.BytesIO(_decompressor.decompress(data)), allow_pickle=False)
        if name.endswith(".npy"):
            return np.load(io.BytesIO(data), allow_pickle=False)
        if name.endswith(".json"):
            return orjson.loads(data)
        if name == "frame.bin":
            return decode_frame(data)
        if name.endswith(".png"):
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise ValueError("not a PNG")
            return image.astype(np.float32) / 100.0 if name == CAMERA_DEPTH else image
    except (ValueError, OSError, zstandard.ZstdError, orjson.JSONDecodeError) as exc:
        raise PribootError(f"member {name}: cannot be decoded ({exc})") from None
    raise PribootError(f"member {name}: unknown kind")
