"""A drive as a Foxglove scene, in channels beside a log's frames.

    /foxglove/map      SceneUpdate, once: lane edges and markings, sidewalks, junction outlines, stop signs
    /foxglove/route    SceneUpdate, once: the route's centre line
    /foxglove/actors   SceneUpdate per frame: the ego and every actor as boxes coloured by class
    /foxglove/signals  SceneUpdate per frame: signal stop lines coloured by their light's state
    /foxglove/tf       FrameTransform per frame: map -> ego
    /foxglove/bev      CompressedImage (PNG) per frame: the BEV of one preset, in colour

Frames: `map` is SUMO's network frame (x east, y north, metres); `ego` is the ego's centre,
x forward. JSON messages with JSON Schemas (`schemas.py`): Foxglove shows them without plugins.
"""

from __future__ import annotations

import base64
import math
from typing import Any

import cv2
import numpy as np
import orjson

from logs.frame import ACTOR_HEIGHT_M, EGO_HEIGHT_M, ActorClass, Frame, SignalState
from logs.mcap_log import LogWriter
from priboot.bev.config import BevConfig
from priboot.bev.render import BevDrive, BevRenderer
from priboot.bev.visual import composite
from priboot.foxglove import schemas
from priboot.map.route_path import RoutePath
from priboot.map.town import Town, lane_polygon

MAP_FRAME = "map"
EGO_FRAME = "ego"
TOPICS = {
    "map": "/foxglove/map",
    "route": "/foxglove/route",
    "actors": "/foxglove/actors",
    "signals": "/foxglove/signals",
    "tf": "/foxglove/tf",
    "bev": "/foxglove/bev",
}
_SCHEMAS = {
    "map": schemas.SCENE_UPDATE,
    "route": schemas.SCENE_UPDATE,
    "actors": schemas.SCENE_UPDATE,
    "signals": schemas.SCENE_UPDATE,
    "tf": schemas.FRAME_TRANSFORM,
    "bev": schemas.COMPRESSED_IMAGE,
}
Rgba = tuple[float, float, float, float]
EGO_COLOUR: Rgba = (0.1, 0.85, 0.35, 1.0)
CLASS_COLOURS: dict[ActorClass, Rgba] = {
    ActorClass.CAR: (0.27, 0.52, 0.96, 1.0),
    ActorClass.TRUCK: (0.38, 0.36, 0.85, 1.0),
    ActorClass.BUS: (0.55, 0.35, 0.85, 1.0),
    ActorClass.BICYCLE: (1.0, 0.6, 0.1, 1.0),
    ActorClass.MOTORCYCLE: (0.95, 0.45, 0.2, 1.0),
    ActorClass.EMERGENCY: (0.95, 0.15, 0.15, 1.0),
    ActorClass.PEDESTRIAN: (0.98, 0.88, 0.15, 1.0),
    ActorClass.STATIC: (1.0, 0.45, 0.0, 1.0),
}
_GREEN, _YELLOW, _RED, _DARK = (0.1, 0.85, 0.2, 1.0), (1.0, 0.8, 0.0, 1.0), (0.95, 0.1, 0.1, 1.0), (0.5, 0.5, 0.5, 1.0)
SIGNAL_COLOURS: dict[SignalState, Rgba] = {
    SignalState.GREEN_PRIORITY: _GREEN, SignalState.GREEN_YIELD: _GREEN, SignalState.GREEN_STOP: _GREEN,
    SignalState.YELLOW: _YELLOW, SignalState.RED: _RED, SignalState.RED_YELLOW: _RED,
}  # fmt: skip


def _time(time_s: float) -> dict[str, int]:
    ns = int(round(time_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _colour(rgba: Rgba) -> dict[str, float]:
    return {"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]}


def _yaw_quaternion(yaw_rad: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw_rad), "w": math.cos(0.5 * yaw_rad)}


def _pose(x_m: float, y_m: float, z_m: float = 0.0, yaw_rad: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": x_m, "y": y_m, "z": z_m}, "orientation": _yaw_quaternion(yaw_rad)}


_ORIGIN = _pose(0.0, 0.0)


def _points(xy_m: np.ndarray, z_m: float) -> list[dict[str, float]]:
    return [{"x": x, "y": y, "z": z_m} for x, y in np.asarray(xy_m, float).reshape(-1, 2).tolist()]


def _line_list(segments_m: np.ndarray, rgba: Rgba, thickness_m: float, z_m: float = 0.02,
               colours: list[Rgba] | None = None) -> dict[str, Any]:  # fmt: skip
    """A LINE_LIST primitive: segments (N, 2, 2), one colour, or one per segment."""
    per_point = [] if colours is None else [_colour(c) for c in colours for _ in (0, 1)]
    return {"type": 2, "pose": _ORIGIN, "thickness": thickness_m, "scale_invariant": False,
            "points": _points(segments_m, z_m), "color": _colour(rgba), "colors": per_point, "indices": []}  # fmt: skip


def _outline_segments(polygons: list[np.ndarray]) -> np.ndarray:
    """The closed outlines of polygons as (N, 2, 2) segments."""
    parts = [np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in polygons if len(p) >= 2]
    return np.concatenate(parts) if parts else np.zeros((0, 2, 2))


def _polyline_segments(polylines: list[np.ndarray]) -> np.ndarray:
    parts = [np.stack([p[:-1], p[1:]], axis=1) for p in polylines if len(p) >= 2]
    return np.concatenate(parts) if parts else np.zeros((0, 2, 2))


def _entity(time_s: float, entity_id: str, cubes: list | None = None, lines: list | None = None,
            texts: list | None = None, metadata: dict[str, str] | None = None) -> dict[str, Any]:  # fmt: skip
    return {
        "timestamp": _time(time_s), "frame_id": MAP_FRAME, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False, "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
        "arrows": [], "cubes": cubes or [], "spheres": [], "cylinders": [], "lines": lines or [], "triangles": [],
        "texts": texts or [], "models": [],
    }  # fmt: skip


def _update(*entities: dict[str, Any]) -> bytes:
    return orjson.dumps({"deletions": [], "entities": list(entities)})


def map_update(town: Town, time_s: float) -> bytes:
    """The town, drawn once: car lanes' edges, markings, sidewalks, junction outlines, stop signs."""
    lanes = [ln for ln in town.lanes.values() if ln.function == "normal"]
    car = [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_vehicle_lane]
    walk = [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_sidewalk]
    junctions = [j.polygon_m for j in town.junctions.values() if len(j.polygon_m) >= 3]
    broken = [m for m, dashed in town.lane_markings() if dashed]
    stops = town.stop_sign_lines.segment_m
    lines = [
        _line_list(_outline_segments(car), (0.55, 0.55, 0.6, 1.0), 0.08),
        _line_list(_outline_segments(walk), (0.35, 0.35, 0.38, 1.0), 0.05),
        _line_list(_outline_segments(junctions), (0.45, 0.45, 0.5, 1.0), 0.06),
        _line_list(_polyline_segments(broken), (0.9, 0.9, 0.9, 0.6), 0.1, z_m=0.03),
        _line_list(stops.reshape(-1, 2, 2), (1.0, 1.0, 1.0, 1.0), 0.5, z_m=0.04),
    ]
    return _update(_entity(time_s, "town", lines=lines, metadata={"town": town.name, "source": town.source}))


def route_update(path: RoutePath, time_s: float) -> bytes:
    strip = {"type": 0, "pose": _ORIGIN, "thickness": 1.0, "scale_invariant": False,
             "points": _points(path.polyline_m, 0.05), "color": _colour((0.2, 0.6, 1.0, 0.45)), "colors": [],
             "indices": []}  # fmt: skip
    return _update(_entity(time_s, "route", lines=[strip]))


def _box(x_m: float, y_m: float, yaw_rad: float, length_m: float, width_m: float, height_m: float,
         rgba: Rgba) -> dict[str, Any]:  # fmt: skip
    return {"pose": _pose(x_m, y_m, 0.5 * height_m, yaw_rad), "size": {"x": length_m, "y": width_m, "z": height_m},
            "color": _colour(rgba)}  # fmt: skip


def actors_update(frame: Frame) -> bytes:
    """The ego (green, with its speed above it) and every actor, as boxes coloured by class."""
    ego = frame.ego
    cubes = [_box(ego.x_m, ego.y_m, ego.yaw_rad, ego.length_m, ego.width_m, EGO_HEIGHT_M, EGO_COLOUR)]
    actors = frame.actors
    for (x, y, yaw), (length, width), cls in zip(actors.pose.tolist(), actors.extent_m.tolist(),
                                                 actors.actor_class.tolist(), strict=True):  # fmt: skip
        kind = ActorClass(cls)
        cubes.append(_box(x, y, yaw, length, width, ACTOR_HEIGHT_M[kind], CLASS_COLOURS[kind]))
    label = {"pose": _pose(ego.x_m, ego.y_m, EGO_HEIGHT_M + 1.5), "billboard": True, "font_size": 14.0,
             "scale_invariant": True, "color": _colour((1.0, 1.0, 1.0, 1.0)),
             "text": f"ego {ego.speed_mps:.1f} m/s"}  # fmt: skip
    return _update(_entity(frame.time_s, "actors", cubes=cubes, texts=[label]))


class _SignalLines:
    """The town's signal stop lines by (light, link): each frame colours those its signals list."""

    def __init__(self, town: Town) -> None:
        self.segments_m = town.signal_stop_lines.segment_m.reshape(-1, 2, 2)
        self.rows = town.signal_rows_by_link

    def update(self, frame: Frame) -> bytes:
        rows, colours = [], []
        signals = frame.signals
        for key, state in zip(zip(signals.tls_ids.tolist(), signals.link_index.tolist(), strict=True),
                              signals.state.tolist(), strict=True):  # fmt: skip
            for row in self.rows.get((str(key[0]), int(key[1])), ()):
                rows.append(row)
                colours.append(SIGNAL_COLOURS.get(SignalState(state), _DARK))
        line = _line_list(self.segments_m[rows] if rows else np.zeros((0, 2, 2)), _DARK, 0.6, 0.05, colours)
        return _update(_entity(frame.time_s, "signals", lines=[line]))


def transform(frame: Frame) -> bytes:
    ego = frame.ego
    return orjson.dumps({
        "timestamp": _time(frame.time_s), "parent_frame_id": MAP_FRAME, "child_frame_id": EGO_FRAME,
        "translation": {"x": ego.x_m, "y": ego.y_m, "z": 0.0}, "rotation": _yaw_quaternion(ego.yaw_rad),
    })  # fmt: skip


def bev_image(raster: np.ndarray, config: BevConfig, time_s: float) -> bytes:
    ok, png = cv2.imencode(".png", composite(raster, config))
    assert ok
    return orjson.dumps({"timestamp": _time(time_s), "frame_id": EGO_FRAME,
                         "data": base64.b64encode(png.tobytes()).decode(), "format": "png"})  # fmt: skip


class SceneChannels:
    """Foxglove channels on `writer`, beside its frames: call `write(frame)` after each frame is
    written. `bev` is the preset drawn into /foxglove/bev (None: no image channel)."""

    def __init__(self, writer: LogWriter, town: Town, path: RoutePath, bev: BevConfig | None) -> None:
        self.writer, self.town, self.path, self.bev = writer, town, path, bev
        kinds = [k for k in TOPICS if k != "bev" or bev is not None]
        self.channels = {
            k: writer.add_channel(TOPICS[k], _SCHEMAS[k]["title"], schemas.SCHEMA_ENCODING,
                                  schemas.schema_bytes(_SCHEMAS[k]), schemas.MESSAGE_ENCODING)
            for k in kinds
        }  # fmt: skip
        self._signals = _SignalLines(town)
        self._drive: BevDrive | None = None if bev is None else BevRenderer(town, bev).start_drive(path)
        self.frames = 0

    def write(self, frame: Frame) -> None:
        t, put = frame.time_s, self.writer.write_message
        if self.frames == 0:
            put(self.channels["map"], t, map_update(self.town, t))
            put(self.channels["route"], t, route_update(self.path, t))
        put(self.channels["tf"], t, transform(frame))
        put(self.channels["actors"], t, actors_update(frame))
        put(self.channels["signals"], t, self._signals.update(frame))
        if self._drive is not None and self.bev is not None:
            put(self.channels["bev"], t, bev_image(self._drive.push(frame), self.bev, t))
        self.frames += 1
