"""The BEV renderer: a Frame (plus its recent past) and the Town -> uint8 (C, H, W), heading up.

Raster geometry (l5kit style, composed right to left): `raster_from_world = raster_from_ego @
ego_from_world`. In the raster the ego's heading points up (towards row 0) and its left is on
the left (smaller column): no mirror image. Pixel centres sit at integer coordinates, as in
OpenCV.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import cv2
import numpy as np

from logs.errors import PribootError
from logs.frame import ActorClass, Frame, SignalState
from priboot.bev.config import STATIC_KINDS, BevConfig
from priboot.bev.polygon_fill import fill_convex, fill_polygons, on_image
from priboot.bev.static import PLANES_PER_GROUP, StaticLayers, TiledStaticLayers, static_layers
from priboot.map.geometry import footprint_corners
from priboot.map.route_path import RoutePath, route_movements
from priboot.map.stop_lines import StopSignMemory
from priboot.map.town import Town, lane_polygon

_SHIFT = 4
_SCALE = 1 << _SHIFT
_PEDESTRIAN = int(ActorClass.PEDESTRIAN)
_BICYCLE = int(ActorClass.BICYCLE)
_EMERGENCY = int(ActorClass.EMERGENCY)
_STATIC = int(ActorClass.STATIC)
_TL_VALUE = np.zeros(len(SignalState), np.uint8)  # tl_stop_lines: Roach's green 80, yellow 170, red 255
_TL_VALUE[[SignalState.GREEN_PRIORITY, SignalState.GREEN_YIELD, SignalState.GREEN_STOP]] = 80
_TL_VALUE[SignalState.YELLOW] = 170
_TL_VALUE[[SignalState.RED, SignalState.RED_YELLOW]] = 255
_TL_COLOUR_OF_KIND = {"tl_red": 255, "tl_yellow": 170, "tl_green": 80}
_TL_KINDS = ("tl_stop_lines", *_TL_COLOUR_OF_KIND)

Pose = tuple[float, float, float]


def _box_corners(pose: Pose, length_m: float, width_m: float) -> np.ndarray:
    """(4, 2) corners of one box; the per-box path of footprint_corners without its array setup."""
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = 0.5 * length_m, 0.5 * width_m
    return np.array(
        [
            (x + c * hl - s * hw, y + s * hl + c * hw),
            (x + c * hl + s * hw, y + s * hl - c * hw),
            (x - c * hl + s * hw, y - s * hl - c * hw),
            (x - c * hl - s * hw, y - s * hl + c * hw),
        ]
    )


def _line_quads(segment_m: np.ndarray, width_m: float) -> np.ndarray:
    """Stop lines (N, 2, 2) as thin rectangles (N, 4, 2): cv2 fills a small polygon faster than
    it strokes a thick line."""
    seg = segment_m.reshape(-1, 2, 2)
    along = seg[:, 1] - seg[:, 0]
    normal = np.stack([-along[:, 1], along[:, 0]], axis=1)
    normal *= (0.5 * width_m / np.maximum(np.linalg.norm(normal, axis=1), 1e-9))[:, None]
    return np.stack([seg[:, 0] + normal, seg[:, 1] + normal, seg[:, 1] - normal, seg[:, 0] - normal], 1)


_RIBBON_CHUNK = 8  # route polyline segments per ribbon polygon


def _ribbon(polyline_m: np.ndarray, width_m: float) -> tuple[list[np.ndarray], np.ndarray]:
    """The route as a ribbon width_m wide, cut into polygons of a few segments each (so a frame
    draws only the pieces in view). Returns the polygons and the index of each one's first vertex."""
    starts = np.arange(0, max(1, len(polyline_m) - 1), _RIBBON_CHUNK)
    pieces = [lane_polygon(polyline_m[i : i + _RIBBON_CHUNK + 1], width_m) for i in starts]
    return pieces, starts


class FrameHistory:
    """The recent Frames of one drive, for history channels. Push frames in time order."""

    def __init__(self, horizon_s: float) -> None:
        self.horizon_s = horizon_s
        self._frames: deque[Frame] = deque()

    def push(self, frame: Frame) -> bool:
        """Add `frame`; True when it begins a new drive (time went back), which clears the rest."""
        new_drive = bool(self._frames) and frame.time_s < self._frames[-1].time_s
        if new_drive:
            self._frames.clear()
        self._frames.append(frame)
        while self._frames and self._frames[0].time_s < frame.time_s - self.horizon_s - 1e-6:
            self._frames.popleft()
        return new_drive

    def at(self, time_s: float) -> Frame | None:
        """The first frame at or after time_s (the oldest one if the drive is younger than that)."""
        for frame in self._frames:
            if frame.time_s >= time_s - 1e-6:
                return frame
        return self._frames[-1] if self._frames else None


class BevDrive:
    """One drive as a renderer draws it: its route (the ribbon, and which lights show on it) and
    what has been seen of it so far (recent frames for history channels, stops made for the stop
    mask). Made by `BevRenderer.start_drive`; feed it the drive's frames in order with `observe`
    (or `push`, which also renders). Each drive is its own: one renderer can draw several."""

    def __init__(self, renderer: BevRenderer, path: RoutePath | None) -> None:
        self.renderer, self.route = renderer, path
        config = renderer.config
        self.history = FrameHistory(-min(config.history_s, default=0.0))
        self.stops = StopSignMemory(renderer.town) if renderer.draws_stop_mask else None
        self.ribbon_pieces, self.ribbon_starts = (
            ([], np.zeros(0, int)) if path is None else _ribbon(path.polyline_m, config.route_width_m)
        )
        self._vertex_progress_m = [] if path is None else path.vertex_progress_m.tolist()
        self._ribbon_start_list = self.ribbon_starts.tolist()
        skip = renderer.lights_off_route(path).tolist()
        self.tl_rows_drawn: dict[tuple[str, int], list[int]] = {}
        for key, rows in renderer.light_rows.items():
            kept = [r for r in rows if not skip[r]]
            if kept:
                self.tl_rows_drawn[key] = kept
        self.signal_lines: dict[tuple, tuple[np.ndarray, list[int], dict[int, tuple[int, int]]]] = {}
        # Per frame, by time; a frame is known by identity too (a client may send two at one time).
        self._geometry: dict[float, tuple[Frame, _FrameGeometry]] = {}

    def observe(self, frame: Frame) -> None:
        """Add `frame` to what the drive remembers (its history and stops) without rendering it."""
        new_drive = self.history.push(frame)  # time went back: a new drive fed to this one
        if self.stops is not None:
            if new_drive:
                self.stops.reset()
            self.stops.update(frame.ego)

    def push(self, frame: Frame, pose: Pose | None = None) -> np.ndarray:
        """Observe `frame`, then render it."""
        self.observe(frame)
        return self.renderer.render(frame, self, pose)

    def render(self, frame: Frame, pose: Pose | None = None) -> np.ndarray:
        return self.renderer.render(frame, self, pose)

    def geometry(self, frame: Frame) -> _FrameGeometry:
        cached = self._geometry.get(frame.time_s)
        if cached is not None and cached[0] is frame:
            return cached[1]
        if len(self._geometry) > 64:  # the oldest goes: the newest are the history channels' frames
            del self._geometry[next(iter(self._geometry))]
        geometry = _FrameGeometry(self.renderer, self, frame)
        self._geometry[frame.time_s] = (frame, geometry)
        return geometry

    def frame_at(self, frame: Frame, offset_s: float) -> Frame:
        """The frame offset_s before `frame`; `frame` itself when the history has nothing older."""
        if offset_s == 0:
            return frame
        past = self.history.at(frame.time_s + offset_s)
        return frame if past is None or past.time_s > frame.time_s + 1e-6 else past

    def route_pieces(self, now: Frame, reach_m: float) -> list[np.ndarray]:
        """Ribbon polygons of the route from a little behind the ego's progress to reach_m ahead."""
        path = self.route
        if path is None or not self.ribbon_pieces:
            return []
        progress_m = now.route.distance_along_m
        # bisect on lists: numpy's searchsorted costs microseconds a call for one value
        first = bisect.bisect_left(self._vertex_progress_m, progress_m - 2.0) - 1
        last = bisect.bisect_left(self._vertex_progress_m, progress_m + reach_m)
        lo = max(0, bisect.bisect_right(self._ribbon_start_list, first) - 1)
        hi = bisect.bisect_right(self._ribbon_start_list, last)
        return self.ribbon_pieces[lo:hi]

    def pending_stop_quads(self, pose: Pose) -> np.ndarray:
        """Quads of the stop-sign lines in reach of the view that the ego has not stopped at."""
        renderer, memory = self.renderer, self.stops
        if memory is None or not len(renderer.stop_sign_quads_m):
            return np.zeros((0, 4, 2))
        gap = memory.geometry.mid - np.array(pose[:2])
        near = np.einsum("ij,ij->i", gap, gap) <= renderer.reach_m**2
        near[memory.obeyed_or_behind()] = False
        return renderer.stop_sign_quads_m[near]


class _FrameGeometry:
    """What one Frame contributes in world coordinates, computed once however many renders
    (as the current frame, then as history) use it. Signal stop lines are ordered green, yellow,
    red, the order tl_stop_lines draws them in; `signal_runs` says where each colour's lines lie."""

    __slots__ = ("corners_m", "kind_rows", "signal_segments_m", "signal_values", "signal_runs")

    def __init__(self, renderer: BevRenderer, drive: BevDrive, frame: Frame) -> None:
        actors = frame.actors
        cls = actors.actor_class
        extent_m = actors.extent_m
        least_m = renderer.config.pedestrian_min_m
        if least_m > 0.0 and len(actors):
            extent_m = np.where((cls == _PEDESTRIAN)[:, None], np.maximum(extent_m, least_m), extent_m)
        self.corners_m = footprint_corners(actors.pose, extent_m) if len(actors) else _NO_QUADS
        self.kind_rows = {kind: np.flatnonzero(select(cls, actors)).tolist() for kind, select in renderer._actor_kinds}
        signals = frame.signals
        ids = signals.tls_ids
        # the lights in view change state every few seconds: their lines are looked up once a
        # state (keyed by the arrays' bytes, which name the ids only for a fixed-width str array)
        if ids.dtype.kind != "U":
            cached = _signal_lines(renderer, drive, frame)
        else:
            key = (ids.dtype.str, ids.tobytes(), signals.link_index.tobytes(), signals.state.tobytes())
            cached = drive.signal_lines.get(key)
            if cached is None:
                if len(drive.signal_lines) > 256:
                    drive.signal_lines.clear()
                cached = drive.signal_lines[key] = _signal_lines(renderer, drive, frame)
        self.signal_segments_m, self.signal_values, self.signal_runs = cached


def _signal_lines(
    renderer: BevRenderer, drive: BevDrive, frame: Frame
) -> tuple[np.ndarray, list[int], dict[int, tuple[int, int]]]:
    """The stop-line quads a Frame's lights paint, green, yellow then red; their values; and
    where each colour's run lies."""
    by_value: dict[int, list[int]] = {80: [], 170: [], 255: []}
    signals = frame.signals
    if len(signals):
        drawn = drive.tl_rows_drawn
        keys = zip(signals.tls_ids.tolist(), signals.link_index.tolist(), strict=True)
        for key, value in zip(keys, _TL_VALUE[signals.state].tolist(), strict=True):
            if value:
                rows = drawn.get(key)
                if rows:
                    by_value[value] += rows
    rows, values, runs = [], [], {}
    for value, value_rows in by_value.items():  # green, yellow, red
        runs[value] = (len(rows), len(rows) + len(value_rows))
        rows += value_rows
        values += [value] * len(value_rows)
    return (renderer._stop_quads_m[rows] if rows else _NO_QUADS), values, runs


_NO_QUADS = np.zeros((0, 4, 2))
# Which actors each actor channel draws (rows of Frame.actors).
_ACTOR_KINDS = {
    "vehicles": lambda cls, actors: cls != _PEDESTRIAN,
    "bicycles": lambda cls, actors: cls == _BICYCLE,
    "pedestrians": lambda cls, actors: cls == _PEDESTRIAN,
    "emergency": lambda cls, actors: (cls == _EMERGENCY) & actors.blue_light,
    "static_obstacles": lambda cls, actors: cls == _STATIC,
}


class BevRenderer:
    """Renders one town under one config. Static layers are built once and shared."""

    def __init__(self, town: Town, config: BevConfig, use_disk_cache: bool = True) -> None:
        self.town, self.config = town, config
        self.static: StaticLayers | TiledStaticLayers = static_layers(town, config, use_disk_cache)
        self._static_index = {k: i for i, k in enumerate(self.static.kinds)}
        lines = town.signal_stop_lines
        self.light_rows = town.signal_rows_by_link  # a light's link -> its stop-line rows
        self._tl_from_edge = np.array([town.lanes[ln].edge_id for ln in lines.lane_ids.tolist()], dtype=object)
        self._tl_to_edge = np.array([town.lanes[ln].edge_id for ln in lines.to_lane_ids.tolist()], dtype=object)
        self._stop_quads_m = _line_quads(lines.segment_m, config.stop_line_width_m)
        self.draws_stop_mask = any(c.kind == "stop_signs_pending" for c in config.channels)
        self.stop_sign_quads_m = (
            _line_quads(town.stop_sign_lines.segment_m, config.stop_line_width_m) if self.draws_stop_mask else _NO_QUADS
        )
        used = {c.kind for c in config.channels}
        self._actor_kinds = [(kind, select) for kind, select in _ACTOR_KINDS.items() if kind in used]
        self._last_static: tuple[Pose, list[np.ndarray]] | None = None  # a standing ego's view is reused
        h, w = config.size_px
        self._shape = (len(config.channels), h, w)
        self._static_out = [
            (ci, self._static_index[c.kind]) for ci, c in enumerate(config.channels) if c.kind in STATIC_KINDS
        ]
        first_of: dict[int, int] = {}  # static plane -> the first channel showing it
        self._static_repeats = []  # (channel, an earlier channel showing the same plane)
        for ci, si in self._static_out:
            if si in first_of:
                self._static_repeats.append((ci, first_of[si]))
            else:
                first_of[si] = ci
        self._split_plan = [
            (g, [first_of.get(PLANES_PER_GROUP * g + k) for k in range(PLANES_PER_GROUP)])
            for g in sorted({si // PLANES_PER_GROUP for si in first_of})
        ]  # fmt: skip
        self._scratch = np.zeros((h, w), np.uint8)
        self._by_time: dict[float, list[tuple[int, str]]] = {}
        for ci, c in enumerate(config.channels):
            if c.kind not in STATIC_KINDS:
                self._by_time.setdefault(c.time_s, []).append((ci, c.kind))
        self.reach_m = float(np.hypot(h, w)) / config.pixels_per_m  # the farthest a drawn point can be
        self._draws_route = any(c.kind == "route" for c in config.channels)
        self._routeless: BevDrive | None = None  # what `render` without a drive draws with

    # ---- geometry ---------------------------------------------------------------------------
    def raster_from_world(self, pose: Pose) -> np.ndarray:
        """(2, 3) affine map from world metres to raster (col, row) for a view from `pose`."""
        x0, y0, yaw = pose
        ppm = self.config.pixels_per_m
        c, s = np.cos(yaw), np.sin(yaw)
        # ego frame: forward = up (row decreases), left = left (col decreases)
        a = ppm * np.array([[s, -c], [-c, -s]])
        row0, col0 = self.config.ego_px
        b = np.array([col0, row0]) - a @ np.array([x0, y0])
        return np.column_stack([a, b])

    # ---- drives -----------------------------------------------------------------------------
    def start_drive(self, path: RoutePath | None) -> BevDrive:
        """A new drive on `path` (None: no route drawn, every light shows)."""
        return BevDrive(self, path)

    def lights_off_route(self, path: RoutePath | None) -> np.ndarray:
        """Per signal stop line, True where it is on the route's approaches but not of the
        route's own movement: on the route only the route's movement's light shows."""
        lines = self.town.signal_stop_lines
        if path is None or not len(lines):
            return np.zeros(len(lines), bool)
        edges, movements = route_movements(self.town, path)
        on_route = np.isin(self._tl_from_edge, edges)
        taken = np.array([(a, b) in movements for a, b in zip(self._tl_from_edge, self._tl_to_edge, strict=True)])
        return on_route & ~taken

    # ---- rendering --------------------------------------------------------------------------
    def render(self, frame: Frame, drive: BevDrive | None = None, pose: Pose | None = None) -> np.ndarray:
        """The raster of `frame` of `drive` seen from `pose` (default: the ego's). The route, the
        history channels and the stop mask come from the drive: what it has observed. Without a
        drive: no route, no past (history channels repeat the frame), every stop line pending."""
        if drive is None:
            drive = self._routeless = self._routeless or BevDrive(self, None)
        pose = (frame.ego.x_m, frame.ego.y_m, frame.ego.yaw_rad) if pose is None else tuple(map(float, pose))
        if len(pose) != 3 or not all(map(math.isfinite, pose)):
            raise PribootError(f"BEV pose must be three finite numbers (x_m, y_m, yaw_rad), got {pose}")
        m = self.raster_from_world(pose)  # type: ignore[arg-type]
        out = np.zeros(self._shape, np.uint8)
        self._draw_static(out, m, pose)  # type: ignore[arg-type]

        # Every world point of every dynamic channel goes through one affine transform.
        geometries = {t: drive.geometry(drive.frame_at(frame, t)) for t in self._by_time}
        parts = [_box_corners(pose, frame.ego.length_m, frame.ego.width_m)]
        for g in geometries.values():
            parts += [g.corners_m.reshape(-1, 2), g.signal_segments_m.reshape(-1, 2)]
        pieces = drive.route_pieces(frame, self.reach_m) if self._draws_route else []
        parts += pieces
        pending = drive.pending_stop_quads(pose)
        parts.append(pending.reshape(-1, 2))
        points = np.concatenate(parts).reshape(-1, 1, 2)
        px = cv2.transform(points, m * _SCALE).reshape(-1, 2)
        px = np.rint(px, out=px).astype(np.int32)
        ego_px, offset = px[:4].reshape(1, 4, 2), 4
        n_quads = sum(len(g.corners_m) + len(g.signal_segments_m) for g in geometries.values())
        all_quads = px[offset : offset + 4 * n_quads].reshape(-1, 4, 2)
        # half a Frame's actors are out of view: their cv2 calls would paint nothing
        all_shown = on_image(out[0], all_quads, _SHIFT).tolist()
        per_time, first = {}, 0
        for t, g in geometries.items():
            n_c, n_s = len(g.corners_m), len(g.signal_segments_m)
            per_time[t] = (g, all_quads[first : first + n_c], all_quads[first + n_c : first + n_c + n_s],
                           all_shown[first : first + n_c], all_shown[first + n_c : first + n_c + n_s])  # fmt: skip
            first += n_c + n_s
        offset += 4 * n_quads
        route_px = []
        for piece in pieces:
            route_px.append(px[offset : offset + len(piece)])
            offset += len(piece)
        pending_px = px[offset : offset + 4 * len(pending)].reshape(-1, 4, 2)

        for t, targets in self._by_time.items():
            g, boxes, segments, boxes_shown, segments_shown = per_time[t]
            for ci, kind in targets:
                plane = out[ci]
                if kind == "route":
                    if route_px:
                        fill_polygons(plane, route_px, 255, _SHIFT)
                elif kind == "ego":
                    fill_convex(plane, ego_px, 255, _SHIFT)
                elif kind == "stop_signs_pending":
                    if len(pending_px):
                        fill_convex(plane, pending_px, 255, _SHIFT)
                elif kind in _TL_KINDS:
                    self._draw_signals(plane, segments, segments_shown, g, kind)
                else:
                    for row in g.kind_rows[kind]:
                        if boxes_shown[row]:
                            cv2.fillConvexPoly(plane, boxes[row], 255, cv2.LINE_8, _SHIFT)
        return out

    def _draw_static(self, out: np.ndarray, m: np.ndarray, pose: Pose | None = None) -> None:
        """The static planes of the view `m`; `pose` (the view's) lets a standing ego's next
        render reuse this one's warp."""
        if not self._static_out:
            return
        if pose is not None and self._last_static is not None and self._last_static[0] == pose:
            self._copy_static(out, self._last_static[1])
            return
        s = self.static
        # raster_from_static_px = raster_from_world @ world_from_static_px
        a = m[:, :2] / s.pixels_per_m
        b = m[:, :2] @ s.origin_m + m[:, 2]
        warp = np.column_stack([a, b])
        h, w = self.config.size_px
        if s.tiled:  # warp from the window of the grid the view covers (2 px margin), as from the whole
            static_from_raster = cv2.invertAffineTransform(warp)
            corners = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], float) @ static_from_raster.T
            x0, y0 = (int(v) - 2 for v in np.floor(corners.min(axis=0)))
            x1, y1 = (int(v) + 3 for v in np.ceil(corners.max(axis=0)))
            groups = s.window(x0, y0, x1, y1)
            warp = np.column_stack([a, b + a @ np.array([x0, y0], float)])
        else:
            groups = s.groups
        planes = [cv2.warpAffine(g, warp, (w, h), flags=cv2.INTER_NEAREST, borderValue=0) for g in groups]
        self._last_static = (pose, planes) if pose is not None else None
        self._copy_static(out, planes)

    def _copy_static(self, out: np.ndarray, planes: list[np.ndarray]) -> None:
        # cv2.split writes a group's 4 planes straight into the raster's channels (a third of
        # the time of numpy's strided copy); a plane no channel shows goes to scratch
        for group, channels in self._split_plan:
            cv2.split(planes[group], [self._scratch if ci is None else out[ci] for ci in channels])
        for ci, first in self._static_repeats:
            out[ci] = out[first]

    @staticmethod
    def _draw_signals(plane: np.ndarray, segments: np.ndarray, shown: list[bool], g: _FrameGeometry, kind: str) -> None:
        if kind == "tl_stop_lines":  # green, yellow, red in that order: red wins where lines overlap
            for i, value in enumerate(g.signal_values):
                if shown[i]:
                    cv2.fillConvexPoly(plane, segments[i], value, cv2.LINE_8, _SHIFT)
            return
        lo, hi = g.signal_runs[_TL_COLOUR_OF_KIND[kind]]
        for i in range(lo, hi):
            if shown[i]:
                cv2.fillConvexPoly(plane, segments[i], 255, cv2.LINE_8, _SHIFT)


def check_raster(raster: np.ndarray, config: BevConfig) -> None:
    """Refuse a raster of the wrong shape or type for a config, naming both."""
    expected = (len(config.channels), *config.size_px)
    if not isinstance(raster, np.ndarray) or raster.dtype != np.uint8 or raster.shape != expected:
        got = getattr(raster, "shape", type(raster).__name__)
        raise PribootError(f"BEV raster for preset {config.name!r} must be uint8 {expected}, got {got}")
