"""Frame <-> message bytes: the encodings of the `/priboot/frame` channel.

Version 2 (written): binary columns, `COLUMNS_LAYOUT` below. A header of fixed fields, then
each array as one contiguous little-endian column, so decoding is a few `np.frombuffer` calls a
frame whatever the number of actors (faster to read and write than version 1 and half its size
before compression, BENCHMARKS.md); strings (actor and light ids) are one NUL-joined UTF-8
column each. Values round-trip exactly.

Version 1 (read, and what logs before it hold): JSON (MCAP `json` message encoding with a
`jsonschema` schema), columnar lists per field, floats as shortest round-trip decimals.
`decode_frame` tells the two apart by their first bytes, so datasets and server requests of
either version decode.
"""

from __future__ import annotations

import struct

import numpy as np
import orjson

from logs.errors import PribootError
from logs.frame import Actors, EgoState, Frame, RouteProgress, SignalLinks

SCHEMA_NAME = "priboot.Frame"
SCHEMA_VERSION = 2  # the newest this priboot writes; it reads 1 and 2
COLUMNS_MAGIC = b"PBF\x02"
COLUMNS_ENCODING = "priboot.columns"  # the MCAP message (and schema) encoding of version 2
EGO_FIELDS = ("x_m", "y_m", "yaw_rad", "speed_mps", "accel_mps2", "yaw_rate_radps", "steer_rad", "length_m", "width_m")
ROUTE_FIELDS = ("distance_along_m", "route_length_m", "lateral_offset_m")


def encode_json_frame(frame: Frame) -> bytes:
    """Version 1 (JSON): kept so that tests and tools can write what older logs hold."""
    a, s = frame.actors, frame.signals
    message = {
        "step": int(frame.step),
        "time_s": float(frame.time_s),
        "ego": {f: float(getattr(frame.ego, f)) for f in EGO_FIELDS},
        "actors": {
            "ids": a.ids.tolist(),
            "actor_class": a.actor_class,
            "pose": np.ascontiguousarray(a.pose, float),
            "velocity_mps": np.ascontiguousarray(a.velocity_mps, float),
            "extent_m": np.ascontiguousarray(a.extent_m, float),
            "blue_light": a.blue_light,
        },
        "signals": {"tls_ids": s.tls_ids.tolist(), "link_index": s.link_index, "state": s.state},
        "route": {f: float(getattr(frame.route, f)) for f in ROUTE_FIELDS},
    }
    return orjson.dumps(message, option=orjson.OPT_SERIALIZE_NUMPY)


def decode_frame(data: bytes) -> Frame:
    """A Frame from message bytes of either version."""
    if data[:4] == COLUMNS_MAGIC:
        return _decode_columns(data)
    return _decode_json(data)


def _decode_json(data: bytes) -> Frame:
    m = orjson.loads(data)
    a, s = m["actors"], m["signals"]
    ego, route = m["ego"], m["route"]
    return Frame(
        step=int(m["step"]),
        time_s=float(m["time_s"]),
        ego=EgoState(*(float(ego[f]) for f in EGO_FIELDS)),
        actors=Actors(
            ids=np.array(a["ids"], dtype=str),
            actor_class=np.array(a["actor_class"], np.uint8),
            pose=np.array(a["pose"], float).reshape(-1, 3),
            velocity_mps=np.array(a["velocity_mps"], float).reshape(-1, 2),
            extent_m=np.array(a["extent_m"], float).reshape(-1, 2),
            blue_light=np.array(a["blue_light"], bool),
        ),
        signals=SignalLinks(
            tls_ids=np.array(s["tls_ids"], dtype=str),
            link_index=np.array(s["link_index"], np.int32),
            state=np.array(s["state"], np.uint8),
        ),
        route=RouteProgress(*(float(route[f]) for f in ROUTE_FIELDS)),
    )


# ---- version 2: binary columns ----------------------------------------------------------------
_HEADER = struct.Struct("<4sqd9d3dIIII")  # magic, step, time_s, ego, route, N actors, M links, id bytes, tls bytes
COLUMNS_LAYOUT = f"""priboot.Frame version 2, little-endian, in this order:
header {_HEADER.format}: magic {COLUMNS_MAGIC!r}, step, time_s, ego ({", ".join(EGO_FIELDS)}),
  route ({", ".join(ROUTE_FIELDS)}), N actors, M signal links, bytes of actor ids, bytes of light ids;
actor ids and light ids (UTF-8, NUL-joined each);
f8: pose [N,3] (x_m, y_m, yaw_rad of the centre), velocity_mps [N,2], extent_m [N,2] (length, width);
i4: link_index [M];
u1: actor_class [N], blue_light [N], state [M] (SignalState).
World frame: SUMO network x east, y north, metres; yaw counter-clockwise from +x."""


def _joined(ids: np.ndarray) -> bytes:
    return "\0".join(ids.tolist()).encode()


def encode_frame(frame: Frame) -> bytes:
    """Version 2 (binary columns)."""
    a, s, e, r = frame.actors, frame.signals, frame.ego, frame.route
    ids, tls = _joined(a.ids), _joined(s.tls_ids)
    header = _HEADER.pack(
        COLUMNS_MAGIC, int(frame.step), float(frame.time_s), *(float(getattr(e, f)) for f in EGO_FIELDS),
        *(float(getattr(r, f)) for f in ROUTE_FIELDS), len(a), len(s), len(ids), len(tls),
    )  # fmt: skip
    f8 = (np.ascontiguousarray(x, "<f8").tobytes() for x in (a.pose, a.velocity_mps, a.extent_m))
    u1 = (np.ascontiguousarray(x, "u1").tobytes() for x in (a.actor_class, a.blue_light, s.state))
    return b"".join((header, ids, tls, *f8, np.ascontiguousarray(s.link_index, "<i4").tobytes(), *u1))


def _ids(data: bytes, at: int, size: int, count: int) -> np.ndarray:
    if count == 0:
        return np.zeros(0, dtype=str)
    ids = data[at : at + size].decode().split("\0")
    if len(ids) != count:
        raise PribootError(f"frame message holds {len(ids)} ids where its header says {count}")
    return np.array(ids, dtype=str)


def _decode_columns(data: bytes) -> Frame:
    try:
        fields = _HEADER.unpack_from(data)
        n, m, id_bytes, tls_bytes = fields[15:19]
        at = _HEADER.size
        ids, tls_ids = _ids(data, at, id_bytes, n), _ids(data, at + id_bytes, tls_bytes, m)
        at += id_bytes + tls_bytes
        # one copy per column block: the Frame's arrays are its own, aligned and writable
        f8 = np.frombuffer(data, "<f8", 7 * n, at).astype(float)
        at += 56 * n
        link_index = np.frombuffer(data, "<i4", m, at).astype(np.int32)
        at += 4 * m
        u1 = np.frombuffer(data, "u1", 2 * n + m, at).copy()
        at += 2 * n + m
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        raise PribootError(f"frame message is truncated or damaged ({type(exc).__name__}: {exc})") from None
    if at != len(data):
        raise PribootError(f"frame message has {len(data) - at} bytes beyond its columns")
    actors = Actors(
        ids=ids, actor_class=u1[:n], pose=f8[: 3 * n].reshape(n, 3), velocity_mps=f8[3 * n : 5 * n].reshape(n, 2),
        extent_m=f8[5 * n :].reshape(n, 2), blue_light=u1[n : 2 * n].view(bool),
    )  # fmt: skip
    return Frame(
        step=int(fields[1]), time_s=float(fields[2]), ego=EgoState(*fields[3:12]), actors=actors,
        signals=SignalLinks(tls_ids=tls_ids, link_index=link_index, state=u1[2 * n :]),
        route=RouteProgress(*fields[12:15]),
    )  # fmt: skip
