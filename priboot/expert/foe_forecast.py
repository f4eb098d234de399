"""Footprint forecasts at junctions, in the manner of PDM-Lite (carla_garage): the ego along its
route at its planned speed, a crossing vehicle along its *own* lanes through the junction (its
lane's rest, the junction lane it takes, the lane after) at its speed, both as footprints over
time; where they come within a margin of each other the two would meet.

A footprint is DISCS circles along the vehicle's axis, each covering its share of the box (the
usual disc cover of motion planners): cheap to test pairwise for every instant at once, and a
slight over-approximation of the box, which errs on the side of yielding.

The foe is forecast twice, at its speed and accelerating at FOE_ACCEL_MPS2 (a car that has
just pulled away keeps speeding up), so that a gap opens only when both forecasts leave it.
"""

from __future__ import annotations

import numpy as np

DISCS = 3
CLEARANCE_M = 0.5  # between the two footprints' discs, beyond their radii
FOE_ACCEL_MPS2 = 1.5
FORECAST_DT_S = 0.2
FORECAST_HORIZON_S = 5.0


def forecast_times_s() -> np.ndarray:
    return np.arange(0.0, FORECAST_HORIZON_S + 1e-9, FORECAST_DT_S)


def along_polyline(polyline_m: np.ndarray, distance_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) points and (N,) headings at distances along a polyline (K >= 2), clipped to its ends
    (a forecast past a polyline's end holds there)."""
    seg = np.diff(polyline_m, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    d = np.clip(np.asarray(distance_m, float), 0.0, cum[-1])
    i = np.clip(np.searchsorted(cum, d, side="right") - 1, 0, len(seg) - 1)
    t = (d - cum[i]) / np.maximum(lengths[i], 1e-9)
    return polyline_m[i] + t[:, None] * seg[i], np.arctan2(seg[i, 1], seg[i, 0])


def disc_centres(centre_m: np.ndarray, heading_rad: np.ndarray, length_m: float) -> np.ndarray:
    """(N, DISCS, 2) disc centres along each footprint's axis."""
    offsets = (np.arange(DISCS) + 0.5) / DISCS - 0.5  # -1/3, 0, 1/3 of the length for 3 discs
    axis = np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=-1)
    return centre_m[:, None, :] + offsets[None, :, None] * length_m * axis[:, None, :]


def disc_radius_m(length_m: float, width_m: float) -> float:
    return float(np.hypot(0.5 * length_m / DISCS, 0.5 * width_m))


def footprints_meet(
    ego_centre_m: np.ndarray,
    ego_heading_rad: np.ndarray,
    ego_extent_m: tuple[float, float],
    foe_centre_m: np.ndarray,
    foe_heading_rad: np.ndarray,
    foe_extent_m: tuple[float, float],
    clearance_m: float = CLEARANCE_M,
) -> np.ndarray:
    """(N,) whether the two footprints come within clearance_m of each other at each instant."""
    ego = disc_centres(ego_centre_m, ego_heading_rad, ego_extent_m[0])
    foe = disc_centres(foe_centre_m, foe_heading_rad, foe_extent_m[0])
    reach = disc_radius_m(*ego_extent_m) + disc_radius_m(*foe_extent_m) + clearance_m
    gaps = np.linalg.norm(ego[:, :, None, :] - foe[:, None, :, :], axis=-1)  # (N, DISCS, DISCS)
    return (gaps <= reach).any(axis=(1, 2))


def foe_centres(
    foe_path_m: np.ndarray, foe_speed_mps: float, foe_length_m: float, times_s: np.ndarray, accel_mps2: float
) -> tuple[np.ndarray, np.ndarray]:
    """The foe's centre and heading at each time, its front starting at the path's first point
    (the path is extended a car length backwards, straight, for its rear)."""
    first = foe_path_m[1] - foe_path_m[0]
    back = foe_path_m[0] - first / max(float(np.hypot(*first)), 1e-9) * foe_length_m
    front = foe_speed_mps * times_s + 0.5 * accel_mps2 * times_s**2
    return along_polyline(np.vstack([back, foe_path_m]), front + 0.5 * foe_length_m)


def first_meeting_s(
    ego_centre_m: np.ndarray,
    ego_heading_rad: np.ndarray,
    ego_extent_m: tuple[float, float],
    foe_path_m: np.ndarray,
    foe_speed_mps: float,
    foe_extent_m: tuple[float, float],
    times_s: np.ndarray,
) -> float | None:
    """When the ego (its centres and headings at `times_s`, along its plan) and a foe driving its
    own path (from its front bumper) at its speed, or speeding up, first come too close; None
    when they stay apart over the forecast."""
    first: float | None = None
    for accel in (0.0, FOE_ACCEL_MPS2):
        centre, heading = foe_centres(foe_path_m, foe_speed_mps, foe_extent_m[0], times_s, accel)
        meet = footprints_meet(ego_centre_m, ego_heading_rad, ego_extent_m, centre, heading, foe_extent_m)
        if meet.any():
            t = float(times_s[int(np.argmax(meet))])
            first = t if first is None else min(first, t)
    return first
