"""The expert server's wire protocol: msgpack maps over ZeroMQ (the client a DEALER, the server
a ROUTER). Published in priboot/serve/protocol.md; nothing is ever pickled.

Requests carry "v" (SCHEMA_VERSION), "id" (any int, echoed) and "op":
  "info"       -> model hash, BEV config, measurement size, batching settings and statistics
  "act"        "bev": bin (C*H*W uint8, C order), "bev_shape": [C, H, W],
               "measurements": bin (M float32, little-endian); since version 2, instead of "bev",
               "bev_bits" (the BEV's nonzero pixels, np.packbits in C order: 8x fewer bytes) and
               "bev_levels" {channel index as str: its H*W bytes}, the channels with values
               other than 0 and 255 (`pack_bev` writes both; what ExpertClient.act sends)
  "act_frame"  "session": str, "town": str, "route": {"edges": [str], "start_offset_m": float},
               "frame": bin (a logs.codec Frame: JSON). The server rasterises with a history
               per session (send a session's frames in order; a new session per episode).
  "end_session" "session": str
Replies carry "v", "id", "ok"; on error "error" (one line); act replies "command"
{"target_speed_mps", "steer"}, "waypoints_m": bin (K*2 float32), "waypoints_shape": [K, 2],
"target_speed_mps" (the network's, before the stop floor), "model", "batch_size"; since version 3
"spread": [target speed m/s, path m], the expert's uncertainty, or nil where its checkpoint has no
spread heads (`info`'s "spread" says which).
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from logs.errors import PribootError

SCHEMA_VERSION = 3  # 2 added act's bit-packed BEV, 3 the expert's spread; older requests are served as before
ACCEPTED_VERSIONS = (1, 2, 3)
SPREAD_VERSION = 3  # act replies to requests of this version or later carry "spread"
DEFAULT_PORT = 7701
DEFAULT_MAX_BATCH = 32  # observations per network call at most
DEFAULT_MAX_WAIT_MS = 2.0  # longest a request waits for a batch
MAX_REQUEST_BYTES = 4 * 1024 * 1024  # the most any server answers; the client refuses to send more than ...
MAX_MESSAGE_BYTES = 4 * MAX_REQUEST_BYTES  # ... this. A server's own limits (`info`) follow its model:
REQUEST_MARGIN_BYTES = 256 * 1024  # beside the raw BEV: the other fields, a frame of ~4,000 actors
MAX_ERROR_CHARS = 300
MAX_QUEUED_REPLIES = 64  # per client; replies are at most a few KB, so a queue is bounded in bytes
QUEUED_REQUESTS = 2  # whole requests buffered per client (a trainer has one out at a time; then TCP waits)
DEFAULT_MAX_CLIENTS = 64  # connections at once; more are refused at their handshake


def request_limit_bytes(bev_shape: tuple[int, int, int]) -> int:
    """The largest request a server of a model with this BEV answers: the raw BEV and a margin,
    within MAX_REQUEST_BYTES (up to twice it, an error reply; beyond, the connection is dropped)."""
    return min(MAX_REQUEST_BYTES, bev_shape[0] * bev_shape[1] * bev_shape[2] + REQUEST_MARGIN_BYTES)
OPS = ("info", "act", "act_frame", "end_session")


class ProtocolError(PribootError):
    """A request the server cannot take; the reply says why."""


def pack(message: dict[str, Any]) -> bytes:
    return msgpack.packb(message, use_bin_type=True)


def unpack(data: bytes, max_bytes: int = MAX_REQUEST_BYTES) -> dict[str, Any]:
    if len(data) > max_bytes:
        raise ProtocolError(f"request of {len(data)} bytes is over the limit of {max_bytes}")
    try:
        message = msgpack.unpackb(data, raw=False, strict_map_key=True, max_bin_len=max_bytes, max_str_len=1 << 16)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, TypeError) as exc:
        raise ProtocolError(f"not a msgpack message ({type(exc).__name__})") from None
    if not isinstance(message, dict):
        raise ProtocolError("a message must be a msgpack map")
    return message


def peek_id(data: bytes, max_keys: int = 16) -> int | None:
    """The request's `id`, read from the first keys of a msgpack map without unpacking the rest:
    what an error reply to a request too large, or with a field too long, to unpack still
    carries, so that its client can match it. None where even that cannot be read."""
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=max(len(data), 1), max_str_len=len(data),
                                max_bin_len=len(data), strict_map_key=False)  # fmt: skip
    try:
        unpacker.feed(data)
        for _ in range(min(unpacker.read_map_header(), max_keys)):
            if unpacker.unpack() == "id":
                value = unpacker.unpack()
                return value if isinstance(value, int) and not isinstance(value, bool) else None
            unpacker.skip()
    except Exception:  # noqa: BLE001 - whatever the bytes are, the answer is "no id"
        return None
    return None


def field(message: dict[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    value = message.get(key)
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise ProtocolError(f"field {key!r} is missing or not {getattr(kind, '__name__', kind)}")
    return value


def check_header(message: dict[str, Any]) -> tuple[int, str]:
    version = message.get("v")
    if version not in ACCEPTED_VERSIONS or isinstance(version, bool):
        raise ProtocolError(f"schema version {shown(version)} is not one of {', '.join(map(str, ACCEPTED_VERSIONS))}")
    request_id = field(message, "id", int)
    op = message.get("op")
    if op not in OPS:
        raise ProtocolError(f"unknown op {shown(op)}; known: {', '.join(OPS)}")
    return request_id, op


def observation(
    message: dict[str, Any], shape: tuple[int, int, int], measurement_size: int
) -> tuple[np.ndarray, np.ndarray]:
    """The BEV (C, H, W) uint8 and measurements (M,) float32 of an act request, checked
    against the model's input."""
    bev_shape = field(message, "bev_shape", list)
    if tuple(bev_shape) != shape:
        raise ProtocolError(f"bev_shape {shown(bev_shape)} is not the model's {list(shape)}")
    if "bev_bits" in message and message.get("v") != 1:
        bev = unpack_bev(message, shape)
    else:
        raw = field(message, "bev", bytes)
        if len(raw) != shape[0] * shape[1] * shape[2]:
            raise ProtocolError(f"bev has {len(raw)} bytes, expected {shape[0] * shape[1] * shape[2]}")
        bev = np.frombuffer(raw, np.uint8).reshape(shape)
    meas = field(message, "measurements", bytes)
    if len(meas) != 4 * measurement_size:
        raise ProtocolError(
            f"measurements has {len(meas)} bytes, expected {4 * measurement_size} ({measurement_size} float32)"
        )
    m = np.frombuffer(meas, "<f4")
    if not np.all(np.isfinite(m)):
        raise ProtocolError("measurements must be finite")
    return bev, m


def pack_bev(bev: np.ndarray) -> dict[str, Any]:
    """The act fields of a (C, H, W) uint8 BEV, bit-packed: every channel's nonzero pixels as
    bits, and the few channels whose values are not only 0 and 255 (the traffic-light states,
    a preset's graded channels) as they are. Lossless: `unpack_bev` gives the same array."""
    graded = np.flatnonzero(((bev != 0) & (bev != 255)).any(axis=(1, 2)))
    return {"bev_bits": np.packbits(bev != 0).tobytes(), "bev_shape": list(bev.shape),
            "bev_levels": {str(c): bev[c].tobytes() for c in graded.tolist()}}  # fmt: skip


def unpack_bev(message: dict[str, Any], shape: tuple[int, int, int]) -> np.ndarray:
    """The BEV of `pack_bev`'s fields, checked against the model's shape."""
    c, h, w = shape
    bits = field(message, "bev_bits", bytes)
    if len(bits) != (c * h * w + 7) // 8:
        raise ProtocolError(f"bev_bits has {len(bits)} bytes, expected {(c * h * w + 7) // 8} for {list(shape)}")
    bev = np.unpackbits(np.frombuffer(bits, np.uint8), count=c * h * w).reshape(shape)
    bev *= 255
    for key, plane in field(message, "bev_levels", dict).items():
        if not (isinstance(key, str) and key.isdigit() and int(key) < c and isinstance(plane, bytes)):
            raise ProtocolError(f"bev_levels: {shown(key)} is not a channel index below {c} with bytes")
        if len(plane) != h * w:
            raise ProtocolError(f"bev_levels[{key}] has {len(plane)} bytes, expected {h * w}")
        bev[int(key)] = np.frombuffer(plane, np.uint8).reshape(h, w)
    return bev


def error_reply(request_id: int | None, message: str) -> bytes:
    """An error reply of bounded size, whatever the request held: a message that quotes a
    client's field is cut to MAX_ERROR_CHARS (replies that echoed a 4 MiB field grew a
    client's send queue by 16 MB a request)."""
    if len(message) > MAX_ERROR_CHARS:
        message = message[: MAX_ERROR_CHARS - 3] + "..."
    return pack({"v": SCHEMA_VERSION, "id": request_id, "ok": False, "error": message})


def shown(value: Any) -> str:
    """A client's value as an error message quotes it: a short repr."""
    text = repr(value)
    return text if len(text) <= 60 else f"{text[:57]}..."
