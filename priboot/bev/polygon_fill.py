"""Polygon filling that unions overlapping polygons.

cv2.fillPoly given several polygons in one call fills by the even-odd rule across all of
them: where two overlap, the overlap is left empty (two cars touching would show a hole, two
lanes sharing an edge a hairline gap). Every drawing of polygons (the BEV, town maps) goes through
here, which draws them one by one; the map's own raster is `priboot.map.scanline`, without OpenCV.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np


def fill_polygons(
    image: np.ndarray,
    polygons: Iterable[np.ndarray],
    value: int | tuple[int, ...],
    shift: int = 0,
    line_type: int = cv2.LINE_8,
) -> None:
    """Fill each (K, 2) int32 polygon (coordinates scaled by 2**shift) with value."""
    for polygon in polygons:
        cv2.fillPoly(image, [polygon], value, line_type, shift)


_MARGIN_PX = 2  # a polygon this far past an edge paints nothing (OpenCV rounds vertices to the pixel)


def on_image(image: np.ndarray, polygons: np.ndarray, shift: int = 0) -> np.ndarray:
    """(N,) bool: which of an (N, K, 2) array of polygons (scaled by 2**shift) may paint a pixel
    of the image; the others lie wholly past one of its edges, and drawing them changes nothing."""
    h, w = image.shape[:2]
    # (K, 2, N): numpy reduces over a leading axis element-wise, twice as fast as over the 4 corners
    by_corner = np.ascontiguousarray(polygons.transpose(1, 2, 0))
    low, high = by_corner.min(axis=0).T, by_corner.max(axis=0).T
    margin = _MARGIN_PX << shift
    return (high[:, 0] >= -margin) & (high[:, 1] >= -margin) & (low[:, 0] <= (w << shift) + margin) & (
        low[:, 1] <= (h << shift) + margin
    )


def fill_convex(image: np.ndarray, polygons: np.ndarray, value: int, shift: int = 0) -> None:
    """Fill each convex polygon of an (N, K, 2) int32 array (boxes, quads): the fast path."""
    for polygon in polygons:
        cv2.fillConvexPoly(image, polygon, value, cv2.LINE_8, shift)
