"""The expert's path: where the ego's centre goes, as the route's centre line plus lateral offsets.

The route is privileged information the expert has anyway; its centre line is the prior, and
what is learned (or labelled) is only how far to the side of it to drive (a Frenet path, as
PDM-Hybrid's centre-line prior plus a learned correction):

- ROUTE_DISTANCES_M: the centre line's points at 0 (the ego's projection onto it), 1.5, 3, ...
  15 m along the route from the ego's progress, in the ego frame; the measurements carry them
  (priboot.expert.features), so every runtime and the server's `act` have them.
- the path: at each of PATH_DISTANCES_M (1.5 ... 15 m), the route point shifted along the centre
  line's left normal by that point's lateral offset (`compose_path`). Fixed distances, not
  times: the path says where to drive whatever the speed, and cannot trade position for speed
  in a turn (time-indexed waypoints collapse onto the car when it slows and cut the corner).
- the labels, the same for the logs and for the bootstrapping rounds (one teacher for the
  path): the ego's lateral offset from the centre line faded out over RECOVERY_S of driving at
  its speed (`recovery_offsets`), so a label rejoins the centre line from any pose. The logs'
  own lateral line is not imitated: SUMO's centre lies up to half a metre either side of the
  lane's centre line in bends (it places the front bumper on the lane and the centre a
  straight car length behind), which would teach the network two paths for one road.

One reference point throughout: the ego's centre (the Frame's pose, the BEV's ego pixel, the
labels and the controller's aim all measure from it).
"""

from __future__ import annotations

import numpy as np

from priboot.map.geometry import to_ego_frame
from priboot.map.route_path import RoutePath

PATH_SPACING_M = 1.5
PATH_POINTS = 10
PATH_DISTANCES_M = tuple(PATH_SPACING_M * k for k in range(1, PATH_POINTS + 1))  # 1.5 ... 15 m
ROUTE_DISTANCES_M = (0.0, *PATH_DISTANCES_M)
RECOVERY_S = 2.0  # a lateral offset fades over this long at the ego's speed ...
MIN_RECOVERY_M = 6.0  # ... but over no less (a standing car still aims back at the line) ...
MAX_RECOVERY_M = 30.0  # ... and no more


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def recovery_m(speed_mps: float) -> float:
    """How far a lateral offset takes to fade at this speed."""
    return float(np.clip(RECOVERY_S * max(0.0, speed_mps), MIN_RECOVERY_M, MAX_RECOVERY_M))


def recovery_offsets(offset_m: float, speed_mps: float, line_m: np.ndarray | None = None) -> np.ndarray:
    """(PATH_POINTS,) the label: the ego's lateral offset (m, + = left of the centre line) at
    each path distance, faded out smoothly over `recovery_m(speed)` onto the centre line, or
    onto `line_m` ((PATH_POINTS + 1,) offsets at ROUTE_DISTANCES_M: a detour's line)."""
    fade = 1.0 - smoothstep(np.asarray(PATH_DISTANCES_M) / recovery_m(speed_mps))
    if line_m is None:
        return (offset_m * fade).astype(np.float32)
    return (line_m[1:] + (offset_m - line_m[0]) * fade).astype(np.float32)


def route_points_ego(path: RoutePath, progress_m: float, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """(len(ROUTE_DISTANCES_M), 2) the centre line's points from `progress_m` on, in the frame of
    the pose (x forward, y left). Past the route's end the points stay at its end."""
    return to_ego_frame(path.point_along(progress_m, np.asarray(ROUTE_DISTANCES_M)), x_m, y_m, yaw_rad)


def path_normals(route_points: np.ndarray) -> np.ndarray:
    """(..., PATH_POINTS, 2) unit left normals of the centre line at the path points, from the
    route points (..., PATH_POINTS + 1, 2) by central differences (one-sided at the far end). A
    degenerate tangent (the route's end) gives a zero normal: the path stays on the line."""
    p = np.asarray(route_points, np.float64)
    tangent = np.concatenate([p[..., 2:, :] - p[..., :-2, :], p[..., -1:, :] - p[..., -2:-1, :]], axis=-2)
    length = np.linalg.norm(tangent, axis=-1, keepdims=True)
    unit = np.where(length > 1e-6, tangent / np.maximum(length, 1e-6), 0.0)
    return np.stack([-unit[..., 1], unit[..., 0]], axis=-1)


def compose_path(route_points: np.ndarray, offsets_m: np.ndarray) -> np.ndarray:
    """(..., PATH_POINTS, 2) path points in the ego frame: each route point beyond the first
    shifted along its left normal by its lateral offset (..., PATH_POINTS)."""
    p = np.asarray(route_points, np.float64)
    offsets = np.asarray(offsets_m, np.float64)[..., None]
    return (p[..., 1:, :] + path_normals(p) * offsets).astype(np.float32)
