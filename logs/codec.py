"""Frame <-> JSON message: the encoding of the `/priboot/frame` channel (schema version 1).

Why JSON (MCAP `json` message encoding with a `jsonschema` schema): it opens as-is in Foxglove
Studio and the `mcap` CLI, needs no generated code, and in zstd chunks it costs ~200 bytes a
frame at `regular` density (BENCHMARKS.md), far under the 3 KB budget, so a binary encoding
would buy little disk. orjson parses it 1.7x faster than the standard library (measured) and
writes numpy arrays directly; floats are written as shortest round-trip decimals, so a decoded
Frame equals the encoded one exactly. Arrays are columnar (one list per field), which keeps decoding to a few
numpy calls per frame.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson

from logs.frame import Actors, EgoState, Frame, RouteProgress, SignalLinks

SCHEMA_NAME = "priboot.Frame"
SCHEMA_VERSION = 1
EGO_FIELDS = ("x_m", "y_m", "yaw_rad", "speed_mps", "accel_mps2", "yaw_rate_radps", "steer_rad", "length_m", "width_m")
ROUTE_FIELDS = ("distance_along_m", "route_length_m", "lateral_offset_m")

_NUM = {"type": "number"}
_INT = {"type": "integer"}


def _list(items: dict, width: int | None = None) -> dict:
    if width is None:
        return {"type": "array", "items": items}
    return {"type": "array", "items": {"type": "array", "items": items, "minItems": width, "maxItems": width}}


JSON_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": SCHEMA_NAME,
    "description": "priboot Frame, schema version 1. World frame: SUMO network x east, y north, metres; "
    "yaw in radians counter-clockwise from +x; poses are actor centres.",
    "type": "object",
    "properties": {
        "step": _INT,
        "time_s": _NUM,
        "ego": {"type": "object", "properties": {f: _NUM for f in EGO_FIELDS}},
        "actors": {
            "type": "object",
            "properties": {
                "ids": _list({"type": "string"}),
                "actor_class": _list(_INT),
                "pose": _list(_NUM, 3),
                "velocity_mps": _list(_NUM, 2),
                "extent_m": _list(_NUM, 2),
                "blue_light": _list({"type": "boolean"}),
            },
        },
        "signals": {
            "type": "object",
            "properties": {
                "tls_ids": _list({"type": "string"}),
                "link_index": _list(_INT),
                "state": _list(_INT),
            },
        },
        "route": {"type": "object", "properties": {f: _NUM for f in ROUTE_FIELDS}},
    },
    "required": ["step", "time_s", "ego", "actors", "signals", "route"],
}


def encode_frame(frame: Frame) -> bytes:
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
