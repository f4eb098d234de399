"""The drivable area of a town as a bit-packed raster, for vectorised point and box queries.

Rasterised once per town at `resolution_m` (0.2 m: a box edge is placed to +-0.1 m), one bit
per cell, drawn in tiles so that a large imported network never needs one huge image: a
4 km x 4 km network takes 50 MB. A cell is drivable where a lane or junction reaches within
half a cell of it (`touched_spans`), less the walking areas' cells by the same rule.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from logs.atomic import write_atomically
from logs.npz import NPZ_ERRORS, read_npz
from priboot.map.scanline import fill_spans, rows_slice, spans_by_row, touched_spans
from priboot.paths import cache_dir

TILE_PX = 4096  # multiple of 8, so tiles pack into whole bytes
# Cells are sampled half a cell toward -x, -y of the cell `contains` maps a point to (0.1 m at
# 0.2 m cells): the convention every score so far was computed with, kept so that none moves.
SAMPLE_SHIFT_PX = 0.5
# A raster this large is kept on disk (it takes seconds to draw: 20 s for a 590 km city, 0.4 s
# to read back); smaller ones are drawn in well under a second and are not.
DISK_CACHE_ABOVE_BYTES = 4 << 20
MAX_CACHED_BYTES = 2 << 30  # a cache file claiming more is not read (the 590 km city's raster is 81 MB)
RASTER_VERSION = 1  # bump when the raster a town's polygons give changes


@dataclass(frozen=True)
class AreaLayers:
    """Polygons in world metres, painted in this order: fill, then cut, then fill_after."""

    fill: Sequence[np.ndarray]
    cut: Sequence[np.ndarray]
    fill_after: Sequence[np.ndarray]


class DrivableArea:
    def __init__(
        self, layers: AreaLayers, bounds_m: tuple[float, float, float, float], resolution_m: float = 0.2
    ) -> None:
        xmin, ymin, xmax, ymax = bounds_m
        margin = 2.0
        self.origin_m = np.array([xmin - margin, ymin - margin])
        self.resolution_m = resolution_m
        width_px = int(np.ceil((xmax - xmin + 2 * margin) / resolution_m))
        height_px = int(np.ceil((ymax - ymin + 2 * margin) / resolution_m))
        width_px = (width_px + 7) // 8 * 8
        self.shape_px = (height_px, width_px)
        self.bits = np.zeros((height_px, width_px // 8), np.uint8)
        def to_cells(polygons: Sequence[np.ndarray]) -> list[np.ndarray]:
            return [(np.asarray(p, float) - self.origin_m) / resolution_m + SAMPLE_SHIFT_PX for p in polygons]

        spans = [
            (spans_by_row(touched_spans(to_cells(polygons))), value)
            for polygons, value in ((layers.fill, 1), (layers.cut, 0), (layers.fill_after, 1))
        ]
        for y0 in range(0, height_px, TILE_PX):
            band = [(rows_slice(layer_spans, y0, y0 + TILE_PX), value) for layer_spans, value in spans]
            for x0 in range(0, width_px, TILE_PX):
                tile = np.zeros((min(TILE_PX, height_px - y0), min(TILE_PX, width_px - x0)), np.uint8)
                for layer_spans, value in band:
                    fill_spans(tile, layer_spans, value, (x0, y0))
                self.bits[y0 : y0 + tile.shape[0], x0 // 8 : (x0 + tile.shape[1]) // 8] = np.packbits(tile, axis=1)

    @classmethod
    def from_bits(cls, bits: np.ndarray, origin_m: np.ndarray, resolution_m: float) -> DrivableArea:
        """The area of an already drawn raster (`bits`: rows of packed cells)."""
        area = cls.__new__(cls)
        area.bits, area.origin_m, area.resolution_m = bits, np.asarray(origin_m, float), float(resolution_m)
        area.shape_px = (bits.shape[0], bits.shape[1] * 8)
        return area

    @property
    def memory_bytes(self) -> int:
        return self.bits.nbytes

    def contains(self, points_m: np.ndarray) -> np.ndarray:
        """(..., 2) world points -> (...) bool, True where drivable."""
        points_m = np.asarray(points_m, float)
        return self.contains_xy(points_m[..., 0], points_m[..., 1])

    def box_fraction(
        self, x_m: float, y_m: float, yaw_rad: float, length_m: float, width_m: float, spacing_m: float = 0.25
    ) -> float:
        """`footprint_fraction` of one box (the ego's, every Frame), from its grid in metres kept
        per size: the same samples and arithmetic in the same order, in half the numpy calls."""
        local_x, local_y = box_sample_offsets_m(length_m, width_m, spacing_m)
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        return float(self.contains_xy(x_m + c * local_x - s * local_y, y_m + s * local_x + c * local_y).mean())

    def contains_xy(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """`contains` of points given as x and y arrays of one shape."""
        col = np.floor((x_m - self.origin_m[0]) / self.resolution_m).astype(np.int64)
        row = np.floor((y_m - self.origin_m[1]) / self.resolution_m).astype(np.int64)
        return self._cells_drivable(row, col)

    def _cells_drivable(self, row: np.ndarray, col: np.ndarray) -> np.ndarray:
        # as unsigned, a negative index is past the end: one comparison per axis
        inside = (row.view(np.uint64) < self.shape_px[0]) & (col.view(np.uint64) < self.shape_px[1])
        if not inside.all():
            row, col = np.where(inside, row, 0), np.where(inside, col, 0)
        byte = self.bits[row, col >> 3]
        return inside & (byte & (128 >> (col & 7)) != 0)

    def footprint_fraction(self, pose: np.ndarray, extent_m: np.ndarray, spacing_m: float = 0.25) -> np.ndarray:
        """Fraction of each oriented box that lies on drivable ground.

        pose: (N, 3) centre x_m, y_m, yaw_rad; extent_m: (N, 2) length, width. Samples a
        regular grid of points over each box (spacing_m apart, edges included).
        """
        pose = np.atleast_2d(np.asarray(pose, float))
        extent_m = np.atleast_2d(np.asarray(extent_m, float))
        if len(extent_m) == 1:
            return np.array([self.box_fraction(*pose[0].tolist(), *extent_m[0].tolist(), spacing_m)])
        grid = box_sample_grid(float(extent_m[:, 0].max()), float(extent_m[:, 1].max()), spacing_m)
        local_x = grid[None, :, 0] * extent_m[:, :1]
        local_y = grid[None, :, 1] * extent_m[:, 1:2]
        c, s = np.cos(pose[:, 2:3]), np.sin(pose[:, 2:3])
        x_m, y_m = pose[:, :1] + c * local_x - s * local_y, pose[:, 1:2] + s * local_x + c * local_y
        return self.contains_xy(x_m, y_m).mean(axis=1)


def cached_drivable_area(name: str, network_hash: str, build: Callable[[], DrivableArea]) -> DrivableArea:
    """A town's area from the disk cache (keyed by its network's sha256), else `build()`, kept
    on disk when large. A damaged or unreadable cache file is drawn again."""
    path = cache_dir() / "drivable" / f"{name.replace('/', '_')}-{network_hash[:16]}-v{RASTER_VERSION}.npz"
    if path.is_file():
        try:
            data = read_npz(path, ("bits", "origin_m", "resolution_m"), MAX_CACHED_BYTES)
            return DrivableArea.from_bits(data["bits"], data["origin_m"], float(data["resolution_m"]))
        except NPZ_ERRORS:  # damaged (read_npz checks the CRC-32s) or not ours: drawn again
            pass
    area = build()
    if area.memory_bytes > DISK_CACHE_ABOVE_BYTES:
        buffer = io.BytesIO()
        np.savez_compressed(buffer, bits=area.bits, origin_m=area.origin_m, resolution_m=area.resolution_m)
        with contextlib.suppress(OSError):  # a read-only or full cache: the next process draws it again
            write_atomically(path, buffer.getvalue())
    return area


@lru_cache(maxsize=64)
def box_sample_offsets_m(length_m: float, width_m: float, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(1, K) x and (1, K) y offsets in metres of one box's samples (box_sample_grid x its size)."""
    grid = box_sample_grid(length_m, width_m, spacing_m)
    offsets = grid[None, :, 0] * length_m, grid[None, :, 1] * width_m
    for a in offsets:
        a.flags.writeable = False
    return offsets


@lru_cache(maxsize=64)
def box_sample_grid(length_m: float, width_m: float, spacing_m: float) -> np.ndarray:
    """(K, 2) sample points over a unit box (coordinates in [-0.5, 0.5]), about spacing_m apart
    over a box of the given size, edges included. Cached: the same boxes are asked for each step."""
    n_long = max(2, int(np.ceil(length_m / spacing_m)) + 1)
    n_lat = max(2, int(np.ceil(width_m / spacing_m)) + 1)
    uu, vv = np.meshgrid(np.linspace(-0.5, 0.5, n_long), np.linspace(-0.5, 0.5, n_lat), indexing="ij")
    grid = np.stack([uu.ravel(), vv.ravel()], axis=1)
    grid.flags.writeable = False
    return grid
