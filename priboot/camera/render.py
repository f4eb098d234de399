"""The semantic camera: a pinhole camera on the ego's roof, drawn from the map and the Frame.

Per frame the ground polygons near the camera (priboot.camera.scene) are moved into the camera's
frame, clipped at its near plane, projected and filled in painting order, one polygon at a time
(OpenCV fills several in one call by the even-odd rule: overlaps would show holes); then every
actor (a box of its class's height, logs.frame.ACTOR_HEIGHT_M) and every traffic-light head in
its state is painted, far to near. Depth is exact per pixel: the flat ground's along each
pixel's ray (fixed for a camera), and for a box's pixels the ray's entry into the box. Labels
are `Semantic` values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from logs.frame import ACTOR_HEIGHT_M, ActorClass, EgoState, Frame, SignalState
from priboot.bev.polygon_fill import fill_polygons
from priboot.camera.config import ACTOR_SEMANTIC, PALETTE, CameraConfig, Semantic
from priboot.camera.scene import HEAD_SIZE_M, GroundPolygons, SignalHeads, ground_polygons, signal_heads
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
_GROUND_CACHE: dict[str, tuple[GroundPolygons, SignalHeads]] = {}
_GROUND_CACHE_TOWNS = 8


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
            cached = (ground_polygons(town), signal_heads(town))
        _GROUND_CACHE[town.network_hash] = cached  # the most recent last
        while len(_GROUND_CACHE) > _GROUND_CACHE_TOWNS:
            del _GROUND_CACHE[next(iter(_GROUND_CACHE))]
        self.ground, self.heads = cached
        c = self.config
        f, cx, cy = c.focal_px, 0.5 * c.width_px, 0.5 * c.height_px
        self._pitch_cos, self._pitch_sin = math.cos(math.radians(c.pitch_deg)), math.sin(math.radians(c.pitch_deg))
        u = (np.arange(c.width_px) + 0.5 - cx) / f
        v = (np.arange(c.height_px) + 0.5 - cy) / f
        xr, yr = np.meshgrid(u, v)  # each pixel's ray with z (optical axis) 1, camera axes x right, y down
        # the same rays in the camera's level frame: forward, left, up
        pc, ps = self._pitch_cos, self._pitch_sin
        self._rays = np.stack([pc - yr * ps, -xr, -ps - yr * pc], axis=-1).astype(np.float32)
        down = ps + yr * pc
        with np.errstate(divide="ignore"):
            ground = np.where(down > 1e-9, c.height_m / down, np.inf)
        self._base_depth = np.minimum(ground, c.max_range_m).astype(np.float32)
        self._base_labels = np.where(np.isfinite(ground), Semantic.TERRAIN, Semantic.SKY).astype(np.uint8)
        self._scale = f * (1 << _SHIFT)
        self._tan_half_fov = math.tan(math.radians(0.5 * c.fov_deg))
        self._corners_x = self.ground.box_m[:, [0, 2, 2, 0]]  # each ground polygon's bounding box corners
        self._corners_y = self.ground.box_m[:, [1, 1, 3, 3]]
        self._centre_px = np.array([cx, cy]) * (1 << _SHIFT)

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
    def _draw_ground(self, labels: np.ndarray, pose: tuple[float, float, float]) -> None:
        g, reach, near = self.ground, self.config.max_range_m, self.config.near_m
        x0, y0, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        box = g.box_m
        near_box = (box[:, 2] >= x0 - reach) & (box[:, 0] <= x0 + reach) & (box[:, 3] >= y0 - reach)
        near_box &= box[:, 1] <= y0 + reach
        # in view: a polygon's bounding box wholly behind the near plane, or wholly beyond one side
        # of the field of view (planes through the camera), cannot show
        nearby = np.flatnonzero(near_box)
        corners_x, corners_y = self._corners_x[nearby] - x0, self._corners_y[nearby] - y0  # (P, 4)
        fwd, left = c * corners_x + s * corners_y, -s * corners_x + c * corners_y
        z = fwd * self._pitch_cos + self.config.height_m * self._pitch_sin
        side = self._tan_half_fov * z
        in_view = (z.max(axis=1) >= near) & ~np.all(-left > side, axis=1) & ~np.all(left > side, axis=1)
        chosen = nearby[in_view]
        if not len(chosen):
            return
        counts = g.start[chosen + 1] - g.start[chosen]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        index = np.repeat(g.start[chosen] - starts, counts) + np.arange(int(counts.sum()))
        flat = g.vertices_m[index]
        cam = self._to_camera(np.column_stack([flat, np.zeros(len(flat))]), pose)
        z_min = np.minimum.reduceat(cam[:, 2], starts)
        z_max = np.maximum.reduceat(cam[:, 2], starts)
        visible = z_max >= near
        straddles = visible & (z_min < near)
        if straddles.any():  # cut those at the near plane, and put them back in painting order
            cut_counts = counts[straddles]
            cut_starts = np.concatenate([[0], np.cumsum(cut_counts)[:-1]])
            rows = np.repeat(starts[straddles] - cut_starts, cut_counts) + np.arange(int(cut_counts.sum()))
            clipped, clipped_starts = self._clip_near(cam[rows], cut_starts.astype(np.int64))
        pixels = self._pixels(np.where(cam[:, 2:3] >= near, cam, near))
        polys = [pixels[a : a + n] for a, n in zip(starts.tolist(), counts.tolist(), strict=True)]
        if straddles.any():
            clipped_px = self._pixels(clipped)
            ends = np.append(clipped_starts[1:], len(clipped)).tolist()
            for k, a, b in zip(np.flatnonzero(straddles).tolist(), clipped_starts.tolist(), ends, strict=True):
                polys[k] = clipped_px[a:b] if b - a >= 3 else None
        semantic = g.semantic[chosen]
        runs = np.flatnonzero(np.diff(semantic.astype(np.int16))) + 1
        for lo, hi in zip(np.concatenate([[0], runs]).tolist(), np.concatenate([runs, [len(chosen)]]).tolist(),
                          strict=True):  # fmt: skip
            group = [polys[k] for k in range(lo, hi) if visible[k] and polys[k] is not None]
            fill_polygons(labels, group, int(semantic[lo]), _SHIFT)  # one by one: overlaps stay filled

    def boxes(self, frame: Frame) -> Boxes:
        """The Frame's actors and the traffic-light heads of its signal links, as boxes."""
        a = frame.actors
        height = _HEIGHT_BY_CLASS[a.actor_class] if len(a) else np.zeros(0)
        actors = Boxes(
            np.column_stack([a.pose[:, :2], 0.5 * height]) if len(a) else np.zeros((0, 3)),
            a.pose[:, 2].astype(float) if len(a) else np.zeros(0),
            np.column_stack([0.5 * a.extent_m, 0.5 * height]) if len(a) else np.zeros((0, 3)),
            ACTOR_SEMANTIC[a.actor_class] if len(a) else np.zeros(0, np.uint8),
        )
        signals = frame.signals
        rows = [self.heads.row.get((t, int(i))) for t, i in zip(signals.tls_ids.tolist(), signals.link_index.tolist(),
                                                                 strict=True)]  # fmt: skip
        found = [(r, s) for r, s in zip(rows, signals.state.tolist(), strict=True) if r is not None]
        if not found:
            return actors
        index = np.array([r for r, _ in found], int)
        heads = Boxes(
            self.heads.centre_m[index], self.heads.yaw_rad[index],
            np.tile(0.5 * np.array(HEAD_SIZE_M), (len(index), 1)),
            np.array([_LIGHT.get(SignalState(s), Semantic.LIGHT_OFF) for _, s in found], np.uint8),
        )  # fmt: skip
        return Boxes.concat([actors, heads])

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
        rows, cols = np.nonzero(ids)
        if not len(rows):
            return
        k = ids[rows, cols].astype(np.int64) - 1
        x0, y0, yaw = pose
        # per box: the camera in the box's own frame, and the turn from the camera's frame to it
        origin = (np.array([x0, y0, self.config.height_m]) - boxes.centre_m).astype(np.float32)  # (N, 3)
        bc, bs = np.cos(boxes.yaw_rad).astype(np.float32), np.sin(boxes.yaw_rad).astype(np.float32)
        boxed = np.stack(
            [bc * origin[:, 0] + bs * origin[:, 1], -bs * origin[:, 0] + bc * origin[:, 1], origin[:, 2]], 1
        )
        turn = (boxes.yaw_rad - yaw).astype(np.float32)
        tc, ts = np.cos(turn)[k], np.sin(turn)[k]
        rays = self._rays[rows, cols]  # forward, left, up per unit of depth
        d = np.stack([tc * rays[:, 0] + ts * rays[:, 1], -ts * rays[:, 0] + tc * rays[:, 1], rays[:, 2]], 1)
        o = boxed[k]
        half = boxes.half_m[k].astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o) / d, (half - o) / d
        t_in = np.nanmax(np.minimum(t1, t2), axis=1)
        t_out = np.nanmin(np.maximum(t1, t2), axis=1)
        centre = np.linalg.norm(origin, axis=1)[k]  # a pixel the hull covers but the ray misses (an edge)
        hit = np.where((t_in <= t_out) & (t_out > 0), np.maximum(t_in, self.config.near_m), centre)
        depth[rows, cols] = np.minimum(hit, self.config.max_range_m)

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
