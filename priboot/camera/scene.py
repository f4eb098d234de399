"""What the camera sees of the map, prepared once per town: the ground as flat polygons, each of
one semantic class, in painting order, flattened into arrays (vertices, each polygon's first
vertex and its bounding box) so that a frame culls and transforms them in a few numpy calls; and
where the traffic-light heads hang."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from priboot.camera.config import Semantic
from priboot.map.geometry import dashes
from priboot.map.town import Town, lane_polygon

MARKING_WIDTH_M = 0.15
DASH_M = 3.0  # broken markings: 3 m painted, 3 m gap (as the BEV draws them)
STOP_LINE_WIDTH_M = 0.4
HEAD_SIZE_M = (0.35, 0.35, 0.9)  # a traffic-light head: depth, width, height
HEAD_BOTTOM_M = 2.6
HEAD_OUT_M = 0.8  # beside the stop line's kerb end
HEAD_SPACING_M = 0.45  # the heads of one lane's links side by side
SIGN_SIZE_M = (0.05, 0.75, 0.75)  # a stop sign's plate: depth, width, height
SIGN_BOTTOM_M = 1.5


def _dashes(polyline: np.ndarray) -> list[np.ndarray]:
    return [p for p in dashes(polyline, DASH_M, 3) if np.ptp(p, axis=0).max() > 0.05]  # no specks


@dataclass(frozen=True)
class GroundPolygons:
    """Polygons in painting order. vertices_m: (V, 2); start: (P + 1,) each polygon's first
    vertex (and the end); semantic: (P,) uint8; box_m: (P, 4) x0, y0, x1, y1."""

    vertices_m: np.ndarray
    start: np.ndarray
    semantic: np.ndarray
    box_m: np.ndarray

    @classmethod
    def of(cls, layers: list[tuple[Semantic, list[np.ndarray]]]) -> GroundPolygons:
        polys = [(s, np.asarray(p, float)) for s, group in layers for p in group if len(p) >= 3]
        vertices = np.concatenate([p for _, p in polys]) if polys else np.zeros((0, 2))
        start = np.concatenate([[0], np.cumsum([len(p) for _, p in polys])]).astype(np.int64)
        semantic = np.array([int(s) for s, _ in polys], np.uint8)
        box = np.array([[*p.min(axis=0), *p.max(axis=0)] for _, p in polys]).reshape(-1, 4)
        return cls(vertices, start, semantic, box)


@dataclass(frozen=True)
class SignalHeads:
    """One head per signal link: centre (H, 3) with its bottom at HEAD_BOTTOM_M, yaw (H,) facing
    the approaching lane, and its (tls id, link index) -> row."""

    centre_m: np.ndarray
    yaw_rad: np.ndarray
    row: dict[tuple[str, int], int]


def ground_polygons(town: Town) -> GroundPolygons:
    """The town's ground, in the order it is painted (a later class covers an earlier one)."""
    lanes = list(town.lanes.values())
    walking = [ln.shape_m for ln in lanes if ln.function == "walkingarea" and len(ln.shape_m) >= 3]
    sidewalks = walking + [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_sidewalk]
    drivable = town.drivable_layers()
    markings = town.lane_markings()
    solid = [lane_polygon(m, MARKING_WIDTH_M) for m, broken in markings if not broken]
    dashed = [lane_polygon(d, MARKING_WIDTH_M) for m, broken in markings if broken for d in _dashes(m)]
    crossings = [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.function == "crossing"]
    stop_segments = [*town.stop_sign_lines.segment_m, *_unique_lane_segments(town)]
    stop_lines = [lane_polygon(np.asarray(seg, float), STOP_LINE_WIDTH_M) for seg in stop_segments]
    return GroundPolygons.of([
        (Semantic.SIDEWALK, sidewalks),
        (Semantic.ROAD, list(drivable.fill)),
        (Semantic.SIDEWALK, list(drivable.cut)),
        (Semantic.ROAD, list(drivable.fill_after)),
        (Semantic.CROSSING, crossings),
        (Semantic.LANE_MARKING, solid + dashed),
        (Semantic.STOP_LINE, stop_lines),
    ])  # fmt: skip


def _unique_lane_segments(town: Town) -> list[np.ndarray]:
    lines = town.signal_stop_lines
    _, first = np.unique(lines.lane_ids, return_index=True) if len(lines) else (None, np.zeros(0, int))
    return [lines.segment_m[i] for i in sorted(first.tolist())]


def _kerb_end(town: Town, lane_id: str, segment: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """A stop line's end on its lane's right as the lane runs, the lane's heading there, and the
    unit vector to its right."""
    a, b = np.asarray(segment, float)
    shape = town.lanes[lane_id].shape_m
    d = shape[-1] - shape[-2]
    heading = float(np.arctan2(d[1], d[0]))
    right = np.array([np.sin(heading), -np.cos(heading)])
    return (a if float((a - b) @ right) > 0 else b), heading, right


def signal_heads(town: Town) -> SignalHeads:
    """Where each signal link's head hangs: beyond the kerb end of its stop line (the line's
    right end as the lane runs), the links of one lane side by side."""
    lines = town.signal_stop_lines
    centres, yaws, rows = [], [], {}
    per_lane: dict[str, int] = {}
    for i in range(len(lines)):
        lane = town.lanes[str(lines.lane_ids[i])]
        kerb, heading, right = _kerb_end(town, lane.id, lines.segment_m[i])
        k = per_lane.get(lane.id, 0)
        per_lane[lane.id] = k + 1
        xy = kerb + right * (HEAD_OUT_M + k * HEAD_SPACING_M)
        centres.append((xy[0], xy[1], HEAD_BOTTOM_M + 0.5 * HEAD_SIZE_M[2]))
        yaws.append(heading + np.pi)  # facing the lane's traffic
        rows[(str(lines.tls_ids[i]), int(lines.link_index[i]))] = i
    return SignalHeads(np.array(centres, float).reshape(-1, 3), np.array(yaws, float), rows)


def stop_signs(town: Town) -> tuple[np.ndarray, np.ndarray]:
    """Each stop-controlled approach's sign, beside the kerb end of its rightmost car lane's stop
    line and facing its traffic: centres (S, 3) and yaws (S,)."""
    lines = town.stop_sign_lines
    rightmost: dict[str, tuple[int, int]] = {}  # edge -> (lane index, row) of its lane nearest the kerb
    for i, lane_id in enumerate(lines.lane_ids.tolist()):
        edge, index = town.lanes[lane_id].edge_id, int(lane_id.rsplit("_", 1)[1])  # SUMO's index 0: the kerb's
        rightmost[edge] = min(rightmost.get(edge, (index, i)), (index, i))
    centres, yaws = [], []
    for i in sorted(row for _, row in rightmost.values()):
        kerb, heading, right = _kerb_end(town, str(lines.lane_ids[i]), lines.segment_m[i])
        xy = kerb + right * HEAD_OUT_M
        centres.append((xy[0], xy[1], SIGN_BOTTOM_M + 0.5 * SIGN_SIZE_M[2]))
        yaws.append(heading + np.pi)
    return np.array(centres, float).reshape(-1, 3), np.array(yaws, float)
