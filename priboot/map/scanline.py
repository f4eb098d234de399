"""Polygon rasterisation in numpy, by cell centres: the map's own filler, so that scoring a log
needs no drawing library.

A cell is inside a polygon when its centre is, by the even-odd rule within one polygon;
several polygons are unioned (overlaps stay filled). Every polygon of a layer is handled in one
vectorised pass: each edge is expanded into the cell rows whose centre line it crosses
(half-open in y, so a vertex on a row is counted once), the crossings are sorted per polygon
and row and paired into spans, and the spans are summed into a per-row difference image.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

Spans = tuple[np.ndarray, np.ndarray, np.ndarray]  # rows, first columns, end columns (exclusive)


def _edges(polygons_px: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every polygon's edges as start points, end points and the polygon's index."""
    starts, owners = [], []
    for index, poly in enumerate(polygons_px):
        p = np.asarray(poly, float)
        if len(p) >= 3:
            starts.append(p)
            owners.append(np.full(len(p), index, np.int64))
    if not starts:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64)
    owner = np.concatenate(owners)
    a = np.concatenate(starts)
    last = np.r_[owner[1:] != owner[:-1], True]  # each polygon's last vertex closes on its first
    first_of_next = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
    b = np.roll(a, -1, axis=0)
    b[last] = a[first_of_next]
    return a, b, owner


def _crossings(a: np.ndarray, b: np.ndarray, owner: np.ndarray, dy_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the edges, moved by dy_px, cross the cell rows' centre lines, in pairs: rows and
    sorted x per polygon and row (each pair bounds an inside stretch)."""
    ay, by = a[:, 1] + dy_px, b[:, 1] + dy_px
    # rows r whose centre r + 0.5 lies in [y_lo, y_hi): half-open, so a vertex counts once
    first_row = np.ceil(np.minimum(ay, by) - 0.5).astype(np.int64)
    count = np.maximum(np.ceil(np.maximum(ay, by) - 0.5).astype(np.int64) - first_row, 0)
    edge = np.repeat(np.arange(len(count)), count)
    row = first_row[edge] + (np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count))
    ax, bx, ay, by = a[edge, 0], b[edge, 0], ay[edge], by[edge]
    x = ax + (row + 0.5 - ay) * (bx - ax) / (by - ay)
    key = owner[edge] * (int(row.max(initial=0)) - int(row.min(initial=0)) + 1) + (row - row.min(initial=0))
    order = np.lexsort((x, key))
    return row[order], x[order]


def _spans_between(row: np.ndarray, x: np.ndarray, dx_px: float) -> Spans:
    left, right = x[0::2] + dx_px, x[1::2] + dx_px
    first_col = np.ceil(left - 0.5).astype(np.int64)
    end_col = np.ceil(right - 0.5).astype(np.int64)
    wide = end_col > first_col
    return row[0::2][wide], first_col[wide], end_col[wide]


def polygon_spans(polygons_px: Sequence[np.ndarray]) -> Spans:
    """The filled spans of polygons given in cell units (float (K, 2) x, y; cell (c, r) spans
    [c, c+1) x [r, r+1)): rows, first columns and end columns (exclusive), as int64 arrays."""
    row, x = _crossings(*_edges(polygons_px), 0.0)
    return _spans_between(row, x, 0.0)


def touched_spans(polygons_px: Sequence[np.ndarray], reach_px: float = 0.5) -> Spans:
    """The spans of the cells a polygon comes within `reach_px` of, along x or y, from the cell
    centre: the union of the polygon's spans and those of its copies moved `reach_px` each way.
    With reach 0.5 this nearly fills every cell the polygon touches, as an outline-drawing
    filler such as OpenCV's does (the drivable area matches OpenCV's raster to 0.1-0.8 % of its
    cells); a sliver near a cell's corner only may be missed."""
    edges = _edges(polygons_px)
    row, x = _crossings(*edges, 0.0)
    parts = [_spans_between(row, x, dx) for dx in (0.0, reach_px, -reach_px)]  # moving x keeps the rows
    for dy in (reach_px, -reach_px):
        parts.append(_spans_between(*_crossings(*edges, dy), 0.0))
    rows, first, end = (np.concatenate(column) for column in zip(*parts, strict=True))
    return rows, first, end


def spans_by_row(spans: Spans) -> Spans:
    """The spans sorted by row, so that `rows_slice` can take a band of rows cheaply."""
    order = np.argsort(spans[0], kind="stable")
    return spans[0][order], spans[1][order], spans[2][order]


def rows_slice(sorted_spans: Spans, first_row: int, end_row: int) -> Spans:
    rows = sorted_spans[0]
    lo, hi = np.searchsorted(rows, first_row), np.searchsorted(rows, end_row)
    return sorted_spans[0][lo:hi], sorted_spans[1][lo:hi], sorted_spans[2][lo:hi]


def fill_spans(
    image: np.ndarray, spans: Spans, value: int, origin_px: tuple[int, int] = (0, 0)
) -> None:
    """Set the cells of `spans` that fall inside `image` (whose cell (0, 0) is the spans' cell
    `origin_px`, as x, y) to value."""
    rows, first, end = spans
    height, width = image.shape
    rows = rows - origin_px[1]
    first = np.clip(first - origin_px[0], 0, width)
    end = np.clip(end - origin_px[0], 0, width)
    keep = (rows >= 0) & (rows < height) & (end > first)
    rows, first, end = rows[keep], first[keep], end[keep]
    if not len(rows):
        return
    # +1 at each span's first cell, -1 past its last; a cell is covered where the running sum is
    # > 0. Only the rows that hold a span are summed: most of a large network's box is empty.
    touched, row_index = np.unique(rows, return_inverse=True)
    stride = width + 1
    delta = np.zeros(len(touched) * stride, np.int16)
    np.add.at(delta, row_index * stride + first, 1)
    np.subtract.at(delta, row_index * stride + end, 1)
    covered = np.cumsum(delta.reshape(len(touched), stride), axis=1, dtype=np.int16)[:, :width] > 0
    block = image[touched]
    block[covered] = value
    image[touched] = block
