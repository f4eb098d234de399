"""Static BEV layers: the town's map rasterised once, north-aligned, at the config's resolution.

Per frame the renderer only warps the part around the ego into its view. Layers are kept in
memory per process and, optionally, on disk under the cache directory, keyed by the network's
content hash and the static part of the config (resolution and kinds).
"""

from __future__ import annotations

import io
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.npz import NPZ_ERRORS, read_npz
from priboot.bev.config import BROKEN_MARKING, BevConfig
from priboot.bev.polygon_fill import fill_polygons
from priboot.map.geometry import dashes
from priboot.map.town import Town, lane_polygon
from priboot.paths import cache_dir

_SHIFT = 4  # sub-pixel bits for cv2's fixed-point drawing
_DASH_M = 3.0  # broken markings: 3 m painted, 3 m gap
_MARKING_WIDTH_M = 0.15
_MARGIN_M = 60.0
TILE_PX = 512
TILED_ABOVE_BYTES = 96 * 1024 * 1024  # a grid larger than this is drawn in tiles, on demand
MAX_CACHED_BYTES = TILED_ABOVE_BYTES + (1 << 20)  # larger grids are tiled, never cached: a file claiming more: unread
MAX_TILES = 48  # per town and config: 48 x 512 x 512 x 8 planes = 100 MB at most
# Static layers per (network hash, config digest), for the process: immutable once built and keyed
# by content, so renderers of one town and config share one copy instead of holding several
# (an env, a policy and a datagen worker in one process draw the same town).
_memory: dict[tuple[str, str], StaticLayers | TiledStaticLayers] = {}


@dataclass(frozen=True)
class _DrawOp:
    """One drawing step of a static plane, in the full grid's fixed-point pixels."""

    lines: bool  # False: fill the polygons
    polygons: list[np.ndarray]  # (K, 2) int32, scaled by 2**_SHIFT
    boxes: np.ndarray  # (N, 4) int32 pixel bounds of each polygon (x0, y0, x1, y1), thickness included
    value: int
    thickness: int = 1


def _plane_ops(town: Town, config: BevConfig, kind: str, origin: np.ndarray) -> list[_DrawOp]:
    """What draws one static plane: the same steps for the whole grid and for any tile of it."""
    ppm = config.pixels_per_m
    scale = ppm * (1 << _SHIFT)

    def op(polys: list[np.ndarray], value: int, width_m: float | None = None) -> _DrawOp:
        fixed = [np.round((np.asarray(p, float) - origin) * scale).astype(np.int32) for p in polys]
        thickness = max(1, int(round(width_m * ppm))) if width_m is not None else 1
        pad = thickness + 2
        boxes = np.array([[*(f.min(axis=0) >> _SHIFT) - pad, *(f.max(axis=0) >> _SHIFT) + pad] for f in fixed],
                         np.int64).reshape(-1, 4)  # fmt: skip
        return _DrawOp(width_m is not None, fixed, boxes, value, thickness)

    lanes = list(town.lanes.values())
    if kind == "drivable":
        layers = town.drivable_layers()
        return [op(list(layers.fill), 255), op(list(layers.cut), 0), op(list(layers.fill_after), 255)]
    if kind == "lane_markings":
        markings = town.lane_markings()
        pieces = [d for m, broken in markings if broken for d in dashes(m, _DASH_M)]
        return [op([m for m, broken in markings if not broken], 255, _MARKING_WIDTH_M),
                op(pieces, BROKEN_MARKING, _MARKING_WIDTH_M)]  # fmt: skip
    if kind == "sidewalks":
        walking = [ln.shape_m for ln in lanes if ln.function == "walkingarea" and len(ln.shape_m) >= 3]
        return [op(walking, 255), op([lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.is_sidewalk], 255)]
    if kind == "crossings":
        return [op([lane_polygon(ln.shape_m, ln.width_m) for ln in lanes if ln.function == "crossing"], 255)]
    if kind == "stop_signs":
        return [op(list(town.stop_sign_lines.segment_m), 255, config.stop_line_width_m)]
    return []


def _draw(plane: np.ndarray, ops: list[_DrawOp], offset_px: tuple[int, int]) -> None:
    """Draw `ops` into `plane`, whose pixel (0, 0) is the full grid's pixel `offset_px`. An integer
    shift of fixed-point coordinates rasterises exactly as the full grid does (tested)."""
    ox, oy = offset_px
    height, width = plane.shape
    shift = np.array([ox * (1 << _SHIFT), oy * (1 << _SHIFT)], np.int32)
    for op in ops:
        if not op.polygons:
            continue
        inside = (
            (op.boxes[:, 2] >= ox)
            & (op.boxes[:, 0] < ox + width)
            & (op.boxes[:, 3] >= oy)
            & (op.boxes[:, 1] < oy + height)
        )
        polys = [p - shift if ox or oy else p for p, keep in zip(op.polygons, inside.tolist(), strict=True) if keep]
        if not polys:
            continue
        if op.lines:
            cv2.polylines(plane, polys, False, op.value, op.thickness, cv2.LINE_8, _SHIFT)
        else:
            fill_polygons(plane, polys, op.value, _SHIFT)


def _grid(town: Town, config: BevConfig) -> tuple[np.ndarray, int, int]:
    """The static grid of a town: its origin (world m) and size (width, height px)."""
    ppm = config.pixels_per_m
    xmin, ymin, xmax, ymax = town.bounds_m
    origin = np.array([xmin - _MARGIN_M, ymin - _MARGIN_M])
    width = int(np.ceil((xmax - xmin + 2 * _MARGIN_M) * ppm))
    height = int(np.ceil((ymax - ymin + 2 * _MARGIN_M) * ppm))
    return origin, width, height


PLANES_PER_GROUP = 4  # warpAffine's fast path (see _groups_of)


def _groups_of(planes: list[np.ndarray], shape: tuple[int, int]) -> list[np.ndarray]:
    """warpAffine handles up to 4 planes at once, and 4-plane images take its fast path (2
    planes measured 4x slower than 4): planes grouped by four, padded with empty planes."""
    groups = []
    for i in range(0, len(planes), PLANES_PER_GROUP):
        group = planes[i : i + PLANES_PER_GROUP]
        group += [np.zeros(shape, np.uint8)] * (PLANES_PER_GROUP - len(group))
        groups.append(np.ascontiguousarray(np.stack(group, axis=-1)))
    return groups


class StaticLayers:
    """The whole grid in memory. groups: (H, W, 4) uint8 each, planes in `kinds` order (the last
    group padded); pixel (col, row) = (world - origin) x ppm."""

    tiled = False

    def __init__(self, image: np.ndarray, kinds: tuple[str, ...], origin_m: np.ndarray, pixels_per_m: float):
        self.kinds = kinds
        self.origin_m = origin_m
        self.pixels_per_m = pixels_per_m
        self.groups = _groups_of([image[..., i] for i in range(image.shape[2])], image.shape[:2])
        # only the groups are kept: holding the (H, W, K) image as well doubled a city's raster memory

    @property
    def image(self) -> np.ndarray:
        """(H, W, K): the planes, one per kind (assembled from the groups)."""
        planes = np.concatenate(self.groups, axis=2) if self.groups else np.zeros((0, 0, 0), np.uint8)
        return planes[..., : len(self.kinds)]

    @property
    def memory_bytes(self) -> int:
        return sum(g.nbytes for g in self.groups)

    @classmethod
    def render(cls, town: Town, config: BevConfig) -> StaticLayers:
        kinds = tuple(dict.fromkeys(config.static_kinds))
        origin, width, height = _grid(town, config)
        planes = []
        for kind in kinds:
            plane = np.zeros((height, width), np.uint8)
            _draw(plane, _plane_ops(town, config, kind, origin), (0, 0))
            planes.append(plane)
        image = np.stack(planes, axis=-1) if planes else np.zeros((height, width, 0), np.uint8)
        return cls(image, kinds, origin, config.pixels_per_m)


class TiledStaticLayers:
    """The grid of a large town as tiles of TILE_PX, drawn when a view first needs them and kept
    up to `max_tiles` (least recently used dropped): memory is bounded whatever the town's
    size. `window` gives the groups of any pixel rectangle of the grid, as the whole grid
    would hold it."""

    tiled = True

    def __init__(self, town: Town, config: BevConfig, max_tiles: int) -> None:
        self.kinds = tuple(dict.fromkeys(config.static_kinds))
        self.origin_m, self.width_px, self.height_px = _grid(town, config)
        self.pixels_per_m = config.pixels_per_m
        self._ops = [_plane_ops(town, config, kind, self.origin_m) for kind in self.kinds]
        self._tiles: OrderedDict[tuple[int, int], list[np.ndarray]] = OrderedDict()
        self.max_tiles = max_tiles

    @property
    def memory_bytes(self) -> int:
        return sum(g.nbytes for groups in self._tiles.values() for g in groups)

    def _tile(self, ix: int, iy: int) -> list[np.ndarray]:
        key = (ix, iy)
        groups = self._tiles.get(key)
        if groups is None:
            planes = []
            tx0, ty0 = ix * TILE_PX, iy * TILE_PX
            for ops in self._ops:
                # cv2 rasterises a shape cut by the canvas edge a few pixels differently from the
                # same shape uncut: the canvas spans every shape drawn into the tile, whole
                x0, y0, x1, y1 = tx0, ty0, tx0 + TILE_PX, ty0 + TILE_PX
                for op in ops:
                    b = op.boxes
                    hit = (b[:, 2] >= tx0) & (b[:, 0] < tx0 + TILE_PX) & (b[:, 3] >= ty0) & (b[:, 1] < ty0 + TILE_PX)
                    if hit.any():
                        x0, y0 = min(x0, int(b[hit, 0].min())), min(y0, int(b[hit, 1].min()))
                        x1, y1 = max(x1, int(b[hit, 2].max()) + 1), max(y1, int(b[hit, 3].max()) + 1)
                x0, y0 = max(0, x0), max(0, y0)
                x1, y1 = min(max(x1, tx0 + TILE_PX), self.width_px + 1), min(max(y1, ty0 + TILE_PX), self.height_px + 1)
                canvas = np.zeros((max(y1, ty0 + TILE_PX) - y0, max(x1, tx0 + TILE_PX) - x0), np.uint8)
                _draw(canvas, ops, (x0, y0))
                planes.append(
                    np.ascontiguousarray(canvas[ty0 - y0 : ty0 - y0 + TILE_PX, tx0 - x0 : tx0 - x0 + TILE_PX])
                )
            groups = self._tiles[key] = _groups_of(planes, (TILE_PX, TILE_PX))
            while len(self._tiles) > self.max_tiles:
                self._tiles.popitem(last=False)
        self._tiles.move_to_end(key)
        return groups

    def window(self, x0: int, y0: int, x1: int, y1: int) -> list[np.ndarray]:
        """The groups of grid pixels [x0, x1) x [y0, y1); outside the grid is 0."""
        out = [np.zeros((y1 - y0, x1 - x0, 4), np.uint8) for _ in range(-(-len(self.kinds) // 4))]
        for iy in range(max(0, y0 // TILE_PX), min(self.height_px - 1, y1 - 1) // TILE_PX + 1):
            for ix in range(max(0, x0 // TILE_PX), min(self.width_px - 1, x1 - 1) // TILE_PX + 1):
                tile = self._tile(ix, iy)
                tx0, ty0 = ix * TILE_PX, iy * TILE_PX
                ax0, ay0 = max(x0, tx0), max(y0, ty0)
                ax1, ay1 = min(x1, tx0 + TILE_PX, self.width_px), min(y1, ty0 + TILE_PX, self.height_px)
                if ax1 <= ax0 or ay1 <= ay0:
                    continue
                for group, src in zip(out, tile, strict=True):
                    group[ay0 - y0 : ay1 - y0, ax0 - x0 : ax1 - x0] = src[ay0 - ty0 : ay1 - ty0, ax0 - tx0 : ax1 - tx0]
        return out


# Bump when rendering changes what a town and config produce (2: the map spans full lane widths).
RENDER_VERSION = 2


def _disk_path(town: Town, config: BevConfig) -> Path:
    return cache_dir() / "bev" / f"{town.name}-{town.network_hash[:12]}-{config.static_key()}-r{RENDER_VERSION}.npz"


def static_layers(
    town: Town, config: BevConfig, use_disk: bool = True, tiled: bool | None = None
) -> StaticLayers | TiledStaticLayers:
    """The static layers of a town for a config: from memory, else disk, else rendered; a town
    whose grid would take more than TILED_ABOVE_BYTES (a city of a few km) is drawn in tiles
    on demand instead (`tiled` forces either)."""
    key = (town.network_hash, config.static_key())
    if key in _memory and (tiled is None or _memory[key].tiled == tiled):
        return _memory[key]
    _, width, height = _grid(town, config)
    groups = -(-len(dict.fromkeys(config.static_kinds)) // 4)
    if tiled or (tiled is None and width * height * 4 * groups > TILED_ABOVE_BYTES):
        tiles = _memory[key] = TiledStaticLayers(town, config, MAX_TILES)
        return tiles
    path = _disk_path(town, config)
    layers = None
    if use_disk and path.is_file():
        try:
            data = read_npz(path, ("image", "kinds", "origin_m", "pixels_per_m"), MAX_CACHED_BYTES)
            layers = StaticLayers(
                data["image"], tuple(data["kinds"].tolist()), data["origin_m"], float(data["pixels_per_m"])
            )
        except NPZ_ERRORS:  # damaged (read_npz checks the members' CRC-32s) or not ours
            layers = None  # rebuilt below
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
