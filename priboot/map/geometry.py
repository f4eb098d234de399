"""SUMO's pose conventions, converted once, here.

SUMO reports a vehicle's position at its **front-bumper centre** and its angle in
**navigation degrees** (0 = north / +y, clockwise). priboot uses the vehicle **centre** and
yaw in radians counter-clockwise from +x. All functions accept scalars or numpy arrays.
"""

from __future__ import annotations

import math

import numpy as np

ArrayLike = float | np.ndarray


def wrap_angle_rad(angle_rad: ArrayLike) -> ArrayLike:
    """Wrap to (-pi, pi]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle_rad, dtype=float), 2 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def yaw_from_nav_deg(angle_deg: ArrayLike) -> ArrayLike:
    """SUMO navigation angle (deg, 0 = north, clockwise) -> yaw (rad, 0 = east, CCW)."""
    return wrap_angle_rad(np.radians(90.0 - np.asarray(angle_deg, dtype=float)))


def nav_deg_from_yaw(yaw_rad: ArrayLike) -> ArrayLike:
    """Yaw (rad, 0 = east, CCW) -> SUMO navigation angle in [0, 360)."""
    angle = np.mod(90.0 - np.degrees(np.asarray(yaw_rad, dtype=float)), 360.0)
    return float(angle) if np.ndim(angle) == 0 else angle


def centre_from_front(
    x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike, length_m: ArrayLike
) -> tuple[ArrayLike, ArrayLike]:
    """Front-bumper centre -> vehicle centre, half a length back along the heading."""
    half = 0.5 * np.asarray(length_m, dtype=float)
    return x_m - half * np.cos(yaw_rad), y_m - half * np.sin(yaw_rad)


def front_from_centre(
    x_m: ArrayLike, y_m: ArrayLike, yaw_rad: ArrayLike, length_m: ArrayLike
) -> tuple[ArrayLike, ArrayLike]:
    """Vehicle centre -> front-bumper centre, half a length ahead along the heading."""
    half = 0.5 * np.asarray(length_m, dtype=float)
    return x_m + half * np.cos(yaw_rad), y_m + half * np.sin(yaw_rad)


def footprint_corners(pose: np.ndarray, extent_m: np.ndarray) -> np.ndarray:
    """Oriented boxes -> corners.

    pose: (N, 3) centre x_m, y_m, yaw_rad; extent_m: (N, 2) length, width.
    Returns (N, 4, 2): front-left, front-right, rear-right, rear-left.
    """
    pose = np.atleast_2d(pose)
    extent_m = np.atleast_2d(extent_m)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    half_l, half_w = 0.5 * extent_m[:, 0], 0.5 * extent_m[:, 1]
    # Each corner is centre + (+-c*half_l) - (+-s*half_w): the signs are exact in floating point,
    # so forming the two products once gives the bits of the corner-by-corner sum.
    along_x, across_x = c * half_l, s * half_w
    along_y, across_y = s * half_l, c * half_w
    x0, y0 = pose[:, 0], pose[:, 1]
    out = np.empty((len(pose), 4, 2))
    out[:, 0, 0], out[:, 0, 1] = x0 + along_x - across_x, y0 + along_y + across_y
    out[:, 1, 0], out[:, 1, 1] = x0 + along_x + across_x, y0 + along_y - across_y
    out[:, 2, 0], out[:, 2, 1] = x0 - along_x + across_x, y0 - along_y - across_y
    out[:, 3, 0], out[:, 3, 1] = x0 - along_x - across_x, y0 - along_y + across_y
    return out


def project_onto_polyline(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest point on a polyline for each point.

    points: (N, 2); polyline: (K, 2) with K >= 2.
    Returns (arc_length_m (N,), signed_offset_m (N,) positive = left of the direction of
    travel, segment_index (N,)).
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    a, b = polyline[:-1], polyline[1:]
    seg = b - a
    seg_len = np.linalg.norm(seg, axis=1)
    seg_len_safe = np.where(seg_len > 0, seg_len, 1.0)
    rel = points[:, None, :] - a[None, :, :]  # (N, S, 2)
    t = np.clip(np.einsum("nsk,sk->ns", rel, seg) / seg_len_safe**2, 0.0, 1.0)
    closest = a[None] + t[..., None] * seg[None]
    dist = np.linalg.norm(points[:, None, :] - closest, axis=2)
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(points))
    cumulative = np.concatenate([[0.0], np.cumsum(seg_len)])
    arc = cumulative[best] + t[rows, best] * seg_len[best]
    cross = seg[best, 0] * rel[rows, best, 1] - seg[best, 1] * rel[rows, best, 0]
    offset = np.sign(cross) * dist[rows, best]
    return arc, offset, best


def boxes_penetration_m(pose: np.ndarray, extent_m: np.ndarray, poses: np.ndarray, extents_m: np.ndarray) -> np.ndarray:
    """How deep one oriented box overlaps each of N others, by the separating-axis test: the
    smallest overlap of their projections over the four box axes. Positive = overlapping by
    that many metres, zero = touching, negative = apart.

    pose: (3,) centre x_m, y_m, yaw_rad; extent_m: (2,) length, width; poses: (N, 3); extents_m: (N, 2).
    Returns (N,) metres.
    """
    poses = np.atleast_2d(np.asarray(poses, float))
    if len(poses) == 0:
        return np.zeros(0)
    corners_a = footprint_corners(np.asarray(pose, float)[None], np.asarray(extent_m, float)[None])  # (1, 4, 2)
    corners_b = footprint_corners(poses, np.atleast_2d(extents_m))  # (N, 4, 2)
    yaw_a = np.full(len(poses), float(pose[2]))
    axes = np.stack([yaw_a, yaw_a + np.pi / 2, poses[:, 2], poses[:, 2] + np.pi / 2], axis=1)  # (N, 4)
    axis_xy = np.stack([np.cos(axes), np.sin(axes)], axis=-1)  # (N, 4 axes, 2)
    proj_a = np.einsum("nak,ck->nac", axis_xy, corners_a[0])  # (N, 4 axes, 4 corners)
    proj_b = np.einsum("nak,nck->nac", axis_xy, corners_b)
    overlap = np.minimum(proj_a.max(axis=2), proj_b.max(axis=2)) - np.maximum(proj_a.min(axis=2), proj_b.min(axis=2))
    return overlap.min(axis=1)


def to_ego_frame(points_m: np.ndarray, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """(..., 2) world points -> the frame of a pose (x forward, y left)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    d = np.asarray(points_m, float) - (x_m, y_m)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_world_frame(points_ego: np.ndarray, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """(..., 2) points in the frame of a pose -> world points."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    p = np.asarray(points_ego, float)
    return np.stack([x_m + c * p[..., 0] - s * p[..., 1], y_m + s * p[..., 0] + c * p[..., 1]], axis=-1)


def dashes(polyline_m: np.ndarray, dash_m: float, points_per_dash: int = 4) -> list[np.ndarray]:
    """A broken line's painted pieces along a polyline: `dash_m` painted, `dash_m` gap, from its
    start; each piece `points_per_dash` points along the polyline (the last may be shorter)."""
    seg = np.linalg.norm(np.diff(polyline_m, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    pieces = []
    for start in np.arange(0.0, arc[-1], 2 * dash_m):
        s = np.linspace(start, min(start + dash_m, arc[-1]), points_per_dash)
        pieces.append(np.stack([np.interp(s, arc, polyline_m[:, 0]), np.interp(s, arc, polyline_m[:, 1])], axis=1))
    return pieces
