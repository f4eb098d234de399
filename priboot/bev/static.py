"""Static BEV layers: the town's map rasterised once, north-aligned, at the config's resolution.

Per frame the renderer only warps the part around the ego into its view. Layers are kept in
memory per process and, optionally, on disk under the cache directory, keyed by the network's
content hash and the static part of the config (resolution and kinds).
"""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np

from logs.atomic import write_atomically
from logs.errors import PribootError
from priboot.bev.config import BROKEN_MARKING, BevConfig
from priboot.paths import cache_dir
from priboot.raster import fill_polygons
from priboot.town import Town, lane_polygon

_SHIFT = 4  # sub-pixel bits for cv2's fixed-point drawing
_DASH_M = 3.0  # broken markings: 3 m painted, 3 m gap
_MARKING_WIDTH_M = 0.15
_MARGIN_M = 60.0
_memory: dict[tuple[str, str], StaticLayers] = {}


def _dashes(polyline: np.ndarray) -> list[np.ndarray]:
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    pieces = []
    for start in np.arange(0.0, arc[-1], 2 * _DASH_M):
        s = np.linspace(start, min(start + _DASH_M, arc[-1]), 4)
        pieces.append(np.stack([np.interp(s, arc, polyline[:, 0]), np.interp(s, arc, polyline[:, 1])], axis=1))
    return pieces


class StaticLayers:
    """image: (H, W, K) uint8, one plane per static kind; pixel (col, row) = (world - origin) x ppm."""

    def __init__(self, image: np.ndarray, kinds: tuple[str, ...], origin_m: np.ndarray, pixels_per_m: float):
        self.image = image
        self.kinds = kinds
        self.origin_m = origin_m
        self.pixels_per_m = pixels_per_m
        # warpAffine handles up to 4 planes at once, and 4-plane images take its fast path
        # (2 planes measured 4x slower than 4): group them by four, padded with empty planes.
        self.groups = []
        for i in range(0, len(kinds), 4):
            group = image[..., i : i + 4]
            if group.shape[2] < 4:
                pad = np.zeros((*group.shape[:2], 4 - group.shape[2]), np.uint8)
                group = np.concatenate([group, pad], axis=2)
            self.groups.append(np.ascontiguousarray(group))

    @property
    def memory_bytes(self) -> int:
        return self.image.nbytes

    @classmethod
    def render(cls, town: Town, config: BevConfig) -> StaticLayers:
        kinds = tuple(dict.fromkeys(config.static_kinds))
        ppm = config.pixels_per_m
        xmin, ymin, xmax, ymax = town.bounds_m
        origin = np.array([xmin - _MARGIN_M, ymin - _MARGIN_M])
        width = int(np.ceil((xmax - xmin + 2 * _MARGIN_M) * ppm))
        height = int(np.ceil((ymax - ymin + 2 * _MARGIN_M) * ppm))
        scale = ppm * (1 << _SHIFT)

        def px(points: np.ndarray) -> np.ndarray:
            return np.round((np.asarray(points, float) - origin) * scale).astype(np.int32)

        def fill(plane: np.ndarray, polys: list[np.ndarray], value: int) -> None:
            if polys:
                fill_polygons(plane, [px(p) for p in polys], value, _SHIFT)

        def lines(plane: np.ndarray, polys: list[np.ndarray], value: int, width_m: float) -> None:
            if polys:
                thickness = max(1, int(round(width_m * ppm)))
                cv2.polylines(plane, [px(p) for p in polys], False, value, thickness, cv2.LINE_8, _SHIFT)

        lanes = list(town.lanes.values())
        planes = []
        for kind in kinds:
            plane = np.zeros((height, width), np.uint8)
            if kind == "drivable":
                layers = town.drivable_layers()
                fill(plane, list(layers.fill), 255)
                fill(plane, list(layers.cut), 0)
                fill(plane, list(layers.fill_after), 255)
            elif kind == "lane_markings":
                markings = town.lane_markings()
                lines(plane, [m for m, broken in markings if not broken], 255, _MARKING_WIDTH_M)
                dashes = [d for m, broken in markings if broken for d in _dashes(m)]
                lines(plane, dashes, BROKEN_MARKING, _MARKING_WIDTH_M)
            elif kind == "sidewalks":
                fill(plane, [ln.shape_m for ln in lanes if ln.function == "walkingarea" and len(ln.shape_m) >= 3], 255)
                fill(plane, [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_sidewalk], 255)
            elif kind == "crossings":
                fill(plane, [lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.function == "crossing"], 255)
            elif kind == "stop_signs":
                lines(plane, list(town.stop_sign_lines.segment_m), 255, config.stop_line_width_m)
            planes.append(plane)
        image = np.stack(planes, axis=-1) if planes else np.zeros((height, width, 0), np.uint8)
        return cls(image, kinds, origin, ppm)


# Bump when rendering changes what a town and config produce (2: the map spans full lane widths).
RENDER_VERSION = 2


def _disk_path(town: Town, config: BevConfig) -> Path:
    return cache_dir() / "bev" / f"{town.name}-{town.network_hash[:12]}-{config.static_key()}-r{RENDER_VERSION}.npz"


def static_layers(town: Town, config: BevConfig, use_disk: bool = True) -> StaticLayers:
    """The static layers of a town for a config: from memory, else disk, else rendered."""
    key = (town.network_hash, config.static_key())
    if key in _memory:
        return _memory[key]
    path = _disk_path(town, config)
    layers = None
    if use_disk and path.is_file():
        try:
            with np.load(path) as data:
                layers = StaticLayers(
                    data["image"], tuple(data["kinds"].tolist()), data["origin_m"], float(data["pixels_per_m"])
                )
        except (OSError, ValueError, KeyError):
            layers = None  # a damaged cache file is rebuilt below
    if layers is None:
        layers = StaticLayers.render(town, config)
        if use_disk:
            buffer = io.BytesIO()
            np.savez_compressed(
                buffer,
                image=layers.image,
                kinds=np.array(layers.kinds),
                origin_m=layers.origin_m,
                pixels_per_m=layers.pixels_per_m,
            )
            write_atomically(path, buffer.getvalue())
    if layers.kinds != tuple(dict.fromkeys(config.static_kinds)):
        raise PribootError(f"static BEV cache {path} does not match the config; delete it")
    _memory[key] = layers
    return layers
