"""The semantic camera: a pinhole camera on the ego's roof, drawn from the map and the Frame.

Per frame each ground pixel takes the label of the ground point its centre's ray meets, sampled
from a raster of the town's ground polygons around the camera (priboot.camera.ground_raster: 5 cm
cells for the near rows, 20 cm for the far ones); then every actor (a box of its class's height,
logs.frame.ACTOR_HEIGHT_M), every traffic-light head in its state and every stop sign facing the
camera is painted, far to near.
Depth is exact per pixel: the flat ground's along each pixel's ray (fixed for a camera), and for
a box's pixels the ray's entry into the box. Labels are `Semantic` values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from logs.frame import ACTOR_HEIGHT_M, ActorClass, EgoState, Frame, SignalState
from priboot.bev.polygon_fill import fill_polygons
from priboot.camera.config import ACTOR_SEMANTIC, PALETTE, CameraConfig, Semantic
from priboot.camera.ground_raster import GroundWindow
from priboot.camera.scene import (
    HEAD_SIZE_M,
    SIGN_SIZE_M,
    GroundPolygons,
    SignalHeads,
    ground_polygons,
    signal_heads,
    stop_signs,
)
from priboot.map.town import Town

_SHIFT = 4  # sub-pixel bits for OpenCV's fixed-point filling
_HEIGHT_BY_CLASS = np.array([ACTOR_HEIGHT_M[c] for c in ActorClass], float)
_LIGHT = {
    SignalState.RED: Semantic.LIGHT_RED, SignalState.RED_YELLOW: Semantic.LIGHT_YELLOW,
    SignalState.YELLOW: Semantic.LIGHT_YELLOW, SignalState.GREEN_PRIORITY: Semantic.LIGHT_GREEN,
    SignalState.GREEN_YIELD: Semantic.LIGHT_GREEN, SignalState.GREEN_STOP: Semantic.LIGHT_GREEN,
}  # fmt: skip
# a box's corners as multiples of its half extents, and its six faces by corner
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_FACES = np.array([[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]])
# by network hash (immutable once built), for the last few towns a process drew: a worker going
# through generated towns one route each keeps a few, not all
_GROUND_CACHE: dict[str, tuple[GroundPolygons, SignalHeads, tuple[np.ndarray, np.ndarray]]] = {}
_GROUND_CACHE_TOWNS = 8
# the ground rasters' cells (m), fine to coarse: a row samples the coarsest no wider than its pixels
RASTER_CELLS_M = (0.05, 0.2)


@dataclass(frozen=True)
class CameraImage:
    """labels: (H, W) uint8 Semantic; depth_m: (H, W) float32, along the optical axis (sky and
    what lies beyond max_range_m read max_range_m)."""

    labels: np.ndarray
    depth_m: np.ndarray

    def colour(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB picture of the labels."""
        return PALETTE[self.labels]


@dataclass(frozen=True)
class Boxes:
    """Upright boxes: centre (N, 3), yaw (N,), half extents (N, 3), semantic (N,)."""

    centre_m: np.ndarray
    yaw_rad: np.ndarray
    half_m: np.ndarray
    semantic: np.ndarray

    @classmethod
    def concat(cls, parts: list[Boxes]) -> Boxes:
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("centre_m", "yaw_rad", "half_m",
                                                                             "semantic")))  # fmt: skip


class SemanticCamera:
    def __init__(self, town: Town, config: CameraConfig | None = None) -> None:
        self.town, self.config = town, config or CameraConfig()
        cached = _GROUND_CACHE.pop(town.network_hash, None)
        if cached is None:
            cached = (ground_polygons(town), signal_heads(town), stop_signs(town))
        _GROUND_CACHE[town.network_hash] = cached  # the most recent last
        while len(_GROUND_CACHE) > _GROUND_CACHE_TOWNS:
            del _GROUND_CACHE[next(iter(_GROUND_CACHE))]
        self.ground, self.heads, (self._sign_centre_m, self._sign_yaw_rad) = cached
        c = self.config
        f, cx, cy = c.focal_px, 0.5 * c.width_px, 0.5 * c.height_px
        self._pitch_cos, self._pitch_sin = math.cos(math.radians(c.pitch_deg)), math.sin(math.radians(c.pitch_deg))
        u = (np.arange(c.width_px) + 0.5 - cx) / f
        v = (np.arange(c.height_px) + 0.5 - cy) / f
        xr, yr = np.meshgrid(u, v)  # each pixel's ray with z (optical axis) 1, camera axes x right, y down
        # the same rays in the camera's level frame: forward, left, up
        pc, ps = self._pitch_cos, self._pitch_sin
        self._rays = tuple(np.ravel(r).astype(np.float32) for r in (pc - yr * ps, -xr, -ps - yr * pc))  # per pixel
        down = ps + yr * pc
        with np.errstate(divide="ignore"):
            ground = np.where(down > 1e-9, c.height_m / down, np.inf)
        self._base_depth = np.minimum(ground, c.max_range_m).astype(np.float32)
        self._base_labels = np.where(np.isfinite(ground), Semantic.TERRAIN, Semantic.SKY).astype(np.uint8)
        self._row_depth_m = ground[:, 0]  # a ground pixel's depth depends on its row alone
        self._scale = f * (1 << _SHIFT)
        self._bands = self._ground_bands()
        self._centre_px = np.array([cx, cy]) * (1 << _SHIFT)

    def _ground_bands(self) -> list[tuple[GroundWindow, tuple[int, int]]]:
        """The ground rows within max_range_m, in runs of one window each: a row's pixel spans
        depth / focal_px metres of ground across, and samples the coarsest raster no coarser."""
        c = self.config
        shown = np.flatnonzero(self._row_depth_m <= c.max_range_m)
        if not len(shown):
            return []
        level = np.searchsorted(np.array(RASTER_CELLS_M), self._row_depth_m[shown] / c.focal_px, side="right") - 1
        level = np.maximum(level, 0)
        cuts = np.flatnonzero(np.diff(level)) + 1
        bands = []
        for lo, hi in zip(np.r_[0, cuts].tolist(), np.r_[cuts, len(shown)].tolist(), strict=True):
            rows = (int(shown[lo]), int(shown[hi - 1]) + 1)
            corners = np.array([[0, rows[0], 1], [c.width_px, rows[0], 1], [0, rows[1], 1], [c.width_px, rows[1], 1]])
            seen = corners @ self.world_from_pixel((0.0, 0.0, 0.0)).T  # the band's ground, the camera at 0
            reach = float(np.max(np.hypot(seen[:, 0] / seen[:, 2], seen[:, 1] / seen[:, 2]))) + 1.0
            bands.append((GroundWindow(self.ground, RASTER_CELLS_M[int(level[lo])], reach), rows))
        return bands

    # ---- geometry ------------------------------------------------------------------------
    def camera_pose(self, ego: EgoState) -> tuple[float, float, float]:
        """(x, y, yaw) of the camera on the ground plane."""
        return (ego.x_m + self.config.forward_m * math.cos(ego.yaw_rad),
                ego.y_m + self.config.forward_m * math.sin(ego.yaw_rad), ego.yaw_rad)  # fmt: skip

    def _to_camera(self, xyz: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
        """(..., 3) world points -> (..., 3) camera coordinates (x right, y down, z ahead)."""
        x0, y0, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy, up = xyz[..., 0] - x0, xyz[..., 1] - y0, xyz[..., 2] - self.config.height_m
        fwd, left = c * dx + s * dy, -s * dx + c * dy
        pc, ps = self._pitch_cos, self._pitch_sin
        return np.stack([-left, -fwd * ps - up * pc, fwd * pc - up * ps], axis=-1)

    def _pixels(self, cam: np.ndarray) -> np.ndarray:
        """(..., 3) camera points in front of the near plane -> (..., 2) int32 fixed-point pixels."""
        uv = cam[..., :2] / cam[..., 2:3] * self._scale + self._centre_px
        return np.clip(uv, -(1 << 26), 1 << 26).astype(np.int32)

    def _clip_near(self, cam: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Polygons (their vertices `cam` (V, 3), polygon k's first at starts[k]) cut at the near
        plane (Sutherland-Hodgman against one plane), all at once: (vertices, starts) again."""
        near, total = self.config.near_m, len(cam)
        counts = np.diff(np.append(starts, total))
        nxt = np.arange(1, total + 1)
        nxt[starts + counts - 1] = starts  # each polygon's last vertex is followed by its first
        following = cam[nxt]
        inside, next_inside = cam[:, 2] >= near, following[:, 2] >= near
        crossing = inside != next_inside
        t = np.zeros(total)
        t[crossing] = (near - cam[crossing, 2]) / (following[crossing, 2] - cam[crossing, 2])
        cut = cam + t[:, None] * (following - cam)
        keep = np.stack([inside, crossing], axis=1)  # (V, 2): the vertex if inside, then the cut if any
        out = np.stack([cam, cut], axis=1)[keep]
        kept = keep.sum(axis=1)
        new_counts = np.add.reduceat(kept, starts) if total else np.zeros(0, int)
        return out, np.concatenate([[0], np.cumsum(new_counts)[:-1]]).astype(np.int64)

    # ---- drawing -------------------------------------------------------------------------
    def world_from_pixel(self, pose: tuple[float, float, float]) -> np.ndarray:
        """The homography from a pixel (column, row, 1) to where its centre's ray meets the
        ground, (X w, Y w, w) in world metres: the ray's scale to the ground is 1/w."""
        c = self.config
        f, cx, cy = c.focal_px, 0.5 * c.width_px, 0.5 * c.height_px
        pc, ps, h = self._pitch_cos, self._pitch_sin, c.height_m
        w = np.array([0.0, pc / f, ps + pc * (0.5 - cy) / f])  # how far down the ray points
        forward = h * np.array([0.0, -ps / f, pc - ps * (0.5 - cy) / f])  # x w ahead, in the camera's level frame
        left = -h * np.array([1 / f, 0.0, (0.5 - cx) / f])
        x0, y0, yaw = pose
        cos, sin = math.cos(yaw), math.sin(yaw)
        return np.stack([x0 * w + cos * forward - sin * left, y0 * w + sin * forward + cos * left, w])

    def _draw_ground(self, labels: np.ndarray, pose: tuple[float, float, float]) -> None:
        world_from_pixel = self.world_from_pixel(pose)
        for window, rows in self._bands:
            window.follow(pose[0], pose[1])
            window.sample(labels, rows, world_from_pixel)

    def boxes(self, frame: Frame) -> Boxes:
        """The Frame's actors, the traffic-light heads of its signal links and the stop signs
        within the camera's range, as boxes."""
        a = frame.actors
        height = _HEIGHT_BY_CLASS[a.actor_class] if len(a) else np.zeros(0)
        actors = Boxes(
            np.column_stack([a.pose[:, :2], 0.5 * height]) if len(a) else np.zeros((0, 3)),
            a.pose[:, 2].astype(float) if len(a) else np.zeros(0),
            np.column_stack([0.5 * a.extent_m, 0.5 * height]) if len(a) else np.zeros((0, 3)),
            ACTOR_SEMANTIC[a.actor_class] if len(a) else np.zeros(0, np.uint8),
        )
        parts = [actors]
        signals = frame.signals
        rows = [self.heads.row.get((t, int(i))) for t, i in zip(signals.tls_ids.tolist(), signals.link_index.tolist(),
                                                                 strict=True)]  # fmt: skip
        found = [(r, s) for r, s in zip(rows, signals.state.tolist(), strict=True) if r is not None]
        if found:
            index = np.array([r for r, _ in found], int)
            parts.append(Boxes(
                self.heads.centre_m[index], self.heads.yaw_rad[index],
                np.tile(0.5 * np.array(HEAD_SIZE_M), (len(index), 1)),
                np.array([_LIGHT.get(SignalState(s), Semantic.LIGHT_OFF) for _, s in found], np.uint8),
            ))  # fmt: skip
        if len(self._sign_yaw_rad):
            x, y, _ = self.camera_pose(frame.ego)
            reach = self.config.max_range_m
            dx, dy = x - self._sign_centre_m[:, 0], y - self._sign_centre_m[:, 1]
            facing = np.cos(self._sign_yaw_rad) * dx + np.sin(self._sign_yaw_rad) * dy > 0  # its back shows nothing
            near = np.flatnonzero(facing & (np.hypot(dx, dy) <= reach))
            if len(near):
                parts.append(Boxes(self._sign_centre_m[near], self._sign_yaw_rad[near],
                                   np.tile(0.5 * np.array(SIGN_SIZE_M), (len(near), 1)),
                                   np.full(len(near), Semantic.STOP_SIGN, np.uint8)))  # fmt: skip
        return parts[0] if len(parts) == 1 else Boxes.concat(parts)

    def _draw_boxes(self, labels: np.ndarray, ids: np.ndarray, boxes: Boxes, pose: tuple[float, float, float]) -> None:
        if not len(boxes.yaw_rad):
            return
        c, s = np.cos(boxes.yaw_rad)[:, None], np.sin(boxes.yaw_rad)[:, None]
        local = _CORNERS[None] * boxes.half_m[:, None, :]  # (N, 8, 3)
        corners = np.stack([boxes.centre_m[:, None, 0] + c * local[..., 0] - s * local[..., 1],
                            boxes.centre_m[:, None, 1] + s * local[..., 0] + c * local[..., 1],
                            boxes.centre_m[:, None, 2] + local[..., 2]], axis=-1)  # fmt: skip
        cam = self._to_camera(corners, pose)
        near, reach = self.config.near_m, self.config.max_range_m
        centre_z = cam[..., 2].mean(axis=1)
        shown = (cam[..., 2].max(axis=1) >= near) & (centre_z <= reach)
        in_front = cam[..., 2].min(axis=1) >= near
        pixels = self._pixels(np.where(in_front[:, None, None], cam, 1.0))
        for i in np.flatnonzero(shown)[np.argsort(-centre_z[shown])].tolist():  # far to near
            value, tag = int(boxes.semantic[i]), i + 1
            if in_front[i]:
                hull = cv2.convexHull(pixels[i])
                cv2.fillConvexPoly(labels, hull, value, cv2.LINE_8, _SHIFT)
                cv2.fillConvexPoly(ids, hull, tag, cv2.LINE_8, _SHIFT)
                continue
            clipped, starts = self._clip_near(cam[i, _FACES.ravel()], np.arange(0, 24, 4))  # straddling the near plane
            ends = np.append(starts[1:], len(clipped))
            face_px = self._pixels(clipped)
            faces = [face_px[a:b] for a, b in zip(starts.tolist(), ends.tolist(), strict=True) if b - a >= 3]
            fill_polygons(labels, faces, value, _SHIFT)
            fill_polygons(ids, faces, tag, _SHIFT)

    def _box_depth(self, depth: np.ndarray, ids: np.ndarray, boxes: Boxes, pose: tuple[float, float, float]) -> None:
        """Each box pixel's depth: where its ray enters the box (slabs in the box's own frame)."""
        pixel = np.flatnonzero(ids.ravel() != 0)  # of a bool: far faster than np.nonzero of the ids
        if not len(pixel):
            return
        k = ids.ravel()[pixel] - 1
        x0, y0, yaw = pose
        # per box: the camera in the box's own frame, and the turn from the camera's frame to it
        origin = (np.array([x0, y0, self.config.height_m]) - boxes.centre_m).astype(np.float32)  # (N, 3)
        bc, bs = np.cos(boxes.yaw_rad).astype(np.float32), np.sin(boxes.yaw_rad).astype(np.float32)
        boxed = (bc * origin[:, 0] + bs * origin[:, 1], -bs * origin[:, 0] + bc * origin[:, 1], origin[:, 2])
        half = boxes.half_m.astype(np.float32)
        turn = (boxes.yaw_rad - yaw).astype(np.float32)
        tc, ts = np.cos(turn)[k], np.sin(turn)[k]
        forward, left, up = (r[pixel] for r in self._rays)  # the pixel's ray per unit of depth
        t_in = np.full(len(pixel), -np.inf, np.float32)
        t_out = np.full(len(pixel), np.inf, np.float32)
        in_box_axes = (tc * forward + ts * left, -ts * forward + tc * left, up)  # the ray in the box's axes
        for axis, d in enumerate(in_box_axes):
            d[d == 0] = 1e-20  # a ray along a face: no 0/0
            inv = 1 / d
            # the slab |o + t d| <= h is entered at -o/d - h/|d| and left at -o/d + h/|d|
            mid, spread = -boxed[axis][k] * inv, half[k, axis] * np.abs(inv)
            np.maximum(t_in, mid - spread, out=t_in)
            np.minimum(t_out, mid + spread, out=t_out)
        centre = np.linalg.norm(origin, axis=1)[k]  # a pixel the hull covers but the ray misses (an edge)
        hit = np.where((t_in <= t_out) & (t_out > 0), np.maximum(t_in, self.config.near_m), centre)
        depth.reshape(-1)[pixel] = np.minimum(hit, self.config.max_range_m)

    def render(self, frame: Frame) -> CameraImage:
        """The camera's picture of `frame`: semantic labels and depth."""
        pose = self.camera_pose(frame.ego)
        labels = self._base_labels.copy()
        depth = self._base_depth.copy()
        self._draw_ground(labels, pose)
        boxes = self.boxes(frame)
        ids = np.zeros(labels.shape, np.int32)
        self._draw_boxes(labels, ids, boxes, pose)
        self._box_depth(depth, ids, boxes, pose)
        return CameraImage(labels, depth)
