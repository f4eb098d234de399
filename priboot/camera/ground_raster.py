"""The camera's ground, sampled: the ground polygons around the camera are drawn into a square
raster of semantic labels (a window), and each frame every ground pixel takes the label where
its centre's ray meets the ground, in one `warpPerspective` (the ground is a plane, so the map
from pixels to the ground is a homography).

Near rows sample a fine window and far rows a coarse one, each about as fine as a pixel's width
on the ground there: a fine raster sampled from far away would break thin paint into specks at
random, a coarse one seen from close by would show its cells. A window is drawn again, centred
on the camera, only once the camera has moved so far that the ground its rows see could leave it.
"""

from __future__ import annotations

import cv2
import numpy as np

from priboot.bev.polygon_fill import fill_polygons
from priboot.camera.config import Semantic
from priboot.camera.scene import GroundPolygons

_SHIFT = 4  # sub-pixel bits for OpenCV's fixed-point filling


class GroundWindow:
    """The ground polygons as labels on square cells of cell_m, within a square around the
    camera that holds every ground point within reach_m of it for the next reach_m of travel."""

    def __init__(self, ground: GroundPolygons, cell_m: float, reach_m: float) -> None:
        self.ground, self.cell_m, self.reach_m = ground, cell_m, reach_m
        self.cells = int(np.ceil(4 * reach_m / cell_m))
        self.origin: tuple[int, int] | None = None  # the raster's lower corner, in cells from the world's origin
        self.raster = np.zeros((0, 0), np.uint8)
        # every vertex in fixed-point cells from the world's origin: a window anywhere draws each
        # cell alike, so a Frame's picture does not depend on where the window was drawn before
        scaled = np.round(ground.vertices_m * ((1 << _SHIFT) / cell_m) - (1 << (_SHIFT - 1)))
        self._vertices = np.clip(scaled, -(1 << 40), 1 << 40).astype(np.int64)

    def follow(self, x_m: float, y_m: float) -> None:
        """Draw the window again, centred on (x_m, y_m), if the ground within reach_m of it is
        not all inside."""
        half = 0.5 * self.cells * self.cell_m
        if self.origin is not None:
            cx, cy = self.origin[0] * self.cell_m + half, self.origin[1] * self.cell_m + half
            if abs(x_m - cx) <= half - self.reach_m and abs(y_m - cy) <= half - self.reach_m:
                return
        self.origin = (int(np.floor((x_m - half) / self.cell_m)), int(np.floor((y_m - half) / self.cell_m)))
        self.raster = self._draw()

    def _draw(self) -> np.ndarray:
        g, side = self.ground, self.cells * self.cell_m
        x0, y0 = self.origin[0] * self.cell_m, self.origin[1] * self.cell_m
        raster = np.full((self.cells, self.cells), Semantic.TERRAIN, np.uint8)
        box = g.box_m
        inside = (box[:, 2] >= x0) & (box[:, 0] <= x0 + side) & (box[:, 3] >= y0) & (box[:, 1] <= y0 + side)
        touching = np.flatnonzero(inside)
        if not len(touching):
            return raster
        # cell (row r, column c) has its centre at origin + (c + 0.5, r + 0.5) cells: OpenCV's pixel c
        cells = self._vertices - (np.array(self.origin, np.int64) << _SHIFT)
        cells = np.clip(cells, -(1 << 26), 1 << 26).astype(np.int32)
        semantic = g.semantic[touching]
        runs = np.flatnonzero(np.diff(semantic.astype(np.int16))) + 1
        bounds = np.concatenate([[0], runs, [len(touching)]]).tolist()
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):  # in painting order, one class at a time
            polygons = [cells[g.start[k] : g.start[k + 1]] for k in touching[lo:hi].tolist()]
            fill_polygons(raster, polygons, int(semantic[lo]), _SHIFT)  # one by one: overlaps stay filled
        return raster

    def sample(self, labels: np.ndarray, rows: tuple[int, int], world_from_pixel: np.ndarray) -> None:
        """Write into labels[rows[0]:rows[1]] the label under each pixel's centre;
        world_from_pixel: the homography from a pixel (column, row, 1) to its ground point."""
        r0, r1 = rows
        ox, oy = self.origin
        to_cells = np.array([[1 / self.cell_m, 0, -ox - 0.5], [0, 1 / self.cell_m, -oy - 0.5], [0, 0, 1]])
        from_band = np.array([[1, 0, 0], [0, 1, r0], [0, 0, 1]], float)
        view = labels[r0:r1]
        cv2.warpPerspective(self.raster, to_cells @ world_from_pixel @ from_band, (labels.shape[1], r1 - r0),
                            dst=view, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_TRANSPARENT)  # fmt: skip
