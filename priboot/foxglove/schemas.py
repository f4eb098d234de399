"""JSON Schemas of the Foxglove message types a scene log carries, registered with each channel.

Foxglove recognises a channel by its schema's name (`foxglove.SceneUpdate`, ...) with
schema encoding `jsonschema` and message encoding `json`. These schemas are written here from
Foxglove's published field tables for the fields priboot emits (every field those types
require); the test suite checks every message against Foxglove's own definitions
(`@foxglove/schemas` from npm) where Node.js is installed.
"""

from __future__ import annotations

import json
from typing import Any

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"


def _object(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties, "required": list(properties)}


def _numbers(title: str, *names: str) -> dict[str, Any]:
    return _object(title, {n: {"type": "number"} for n in names})


_TIME = _object("time", {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}})
_DURATION = _object("duration", {"sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0}})
_VECTOR3 = _numbers("foxglove.Vector3", "x", "y", "z")
_POINT3 = _numbers("foxglove.Point3", "x", "y", "z")
_QUATERNION = _numbers("foxglove.Quaternion", "x", "y", "z", "w")
_COLOR = _numbers("foxglove.Color", "r", "g", "b", "a")
_POSE = _object("foxglove.Pose", {"position": _VECTOR3, "orientation": _QUATERNION})


def _array(items: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": items}


_CUBE = _object("foxglove.CubePrimitive", {"pose": _POSE, "size": _VECTOR3, "color": _COLOR})
_LINE = _object(
    "foxglove.LinePrimitive",
    {
        "type": {"title": "foxglove.LineType", "enum": [0, 1, 2]},  # LINE_STRIP, LINE_LOOP, LINE_LIST
        "pose": _POSE,
        "thickness": {"type": "number", "minimum": 0},
        "scale_invariant": {"type": "boolean"},
        "points": _array(_POINT3),
        "color": _COLOR,
        "colors": _array(_COLOR),
        "indices": _array({"type": "integer", "minimum": 0}),
    },
)
_TEXT = _object(
    "foxglove.TextPrimitive",
    {
        "pose": _POSE,
        "billboard": {"type": "boolean"},
        "font_size": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "color": _COLOR,
        "text": {"type": "string"},
    },
)
_UNUSED = _array({"type": "object"})  # primitive kinds priboot never fills (always empty)
_ENTITY = _object(
    "foxglove.SceneEntity",
    {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _DURATION,
        "frame_locked": {"type": "boolean"},
        "metadata": _array(_object("foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}})),
        "arrows": _UNUSED,
        "cubes": _array(_CUBE),
        "spheres": _UNUSED,
        "cylinders": _UNUSED,
        "lines": _array(_LINE),
        "triangles": _UNUSED,
        "texts": _array(_TEXT),
        "models": _UNUSED,
    },
)
SCENE_UPDATE = _object("foxglove.SceneUpdate", {"deletions": _UNUSED, "entities": _array(_ENTITY)})
FRAME_TRANSFORM = _object(
    "foxglove.FrameTransform",
    {
        "timestamp": _TIME,
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": _VECTOR3,
        "rotation": _QUATERNION,
    },
)
COMPRESSED_IMAGE = _object(
    "foxglove.CompressedImage",
    {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
)


def schema_bytes(schema: dict[str, Any]) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
