"""Making way for an emergency vehicle: while one with its blue light on comes up behind the ego
in its lane, the labeller's path moves into the lane beside (the right one first, as drivers
pull over to the right) where that lane is free, and back once the vehicle has gone by.

The move is a Detour (priboot.expert.detour) whose obstacle is the emergency vehicle: a ramp of
RAMP_M from where the ego decided, held HOLD_AHEAD_M ahead of the ego while the vehicle is still
behind or beside it, then the ramp back, back in the route's lane before that lane ends (the lane
beside may not go where the route goes); the leader test looks along the moved line, and the
ramps are driven at ramp_speed_mps, as a detour's. Privileged, as PDM-Lite's: the blue light is
the world's.
"""

from __future__ import annotations

import math

import numpy as np

from logs.frame import Frame
from priboot.expert.detour import BAND_M, PASS_MARGIN_M, RAMP_M, Detour, vehicles_except
from priboot.map.geometry import project_onto_polyline
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.base import lane_at, neighbour_lane, route_lanes

LOOK_BACK_M = 40.0  # an emergency vehicle this far behind the ego's centre is made way for
SAME_LANE_M = 1.75  # its lateral distance from the ego's axis: in the ego's lane
HEADING_DEG = 45.0
GONE_BY_M = 8.0  # its centre this far ahead of the ego's: the ego may go back
HOLD_AHEAD_M = 15.0
FREE_BEHIND_M = 10.0  # the lane beside must be free this far behind the ego and to the ramp's end


def emergency_behind(frame: Frame) -> tuple[str, float] | None:
    """(id, along m: - behind, + ahead of the ego's centre) of the nearest emergency vehicle with
    its blue light on in the ego's lane or the next, from LOOK_BACK_M behind to GONE_BY_M ahead,
    or None."""
    actors, ego = frame.actors, frame.ego
    if not len(actors) or not actors.blue_light.any():
        return None
    c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
    best = None
    for i in np.flatnonzero(actors.blue_light).tolist():
        dx, dy = actors.pose[i, 0] - ego.x_m, actors.pose[i, 1] - ego.y_m
        along, lateral = c * dx + s * dy, -s * dx + c * dy
        heading = abs(math.degrees(math.remainder(actors.pose[i, 2] - ego.yaw_rad, 2 * math.pi)))
        near = -LOOK_BACK_M <= along <= GONE_BY_M and abs(lateral) <= 3.0 * SAME_LANE_M and heading <= HEADING_DEG
        if near and (best is None or abs(along) < abs(best[1])):
            best = (str(actors.ids[i]), along)
    return best


def _in_lane(frame: Frame, actor_id: str) -> bool:
    i = int(np.flatnonzero(frame.actors.ids == actor_id)[0])
    ego = frame.ego
    dx, dy = frame.actors.pose[i, 0] - ego.x_m, frame.actors.pose[i, 1] - ego.y_m
    return abs(-math.sin(ego.yaw_rad) * dx + math.cos(ego.yaw_rad) * dy) <= SAME_LANE_M


def lane_beside(town: Town, path: RoutePath, s_m: float) -> tuple[float, float] | None:
    """(the signed lateral offset, + left, from the route's line to the centre of the car lane
    beside the route's lane at progress `s_m`, the right one first; the route progress where the
    route's lane ends), or None (no lane beside)."""
    here = lane_at(town, path, s_m)
    if here is None:
        return None
    beside = neighbour_lane(town, here[0], left_first=False)
    if beside is None:
        return None
    span = next(span for span in route_lanes(town, path) if span.lane_id == here[0])
    arc, lateral, _ = project_onto_polyline(_resampled(town.lanes[beside].shape_m, 2.0), path.polyline_m)
    progress = arc - path.start_m
    # abreast of the route's lane only: a lane's ends project onto the junctions' curves
    inside = (progress > span.start_progress_m + 2.0) & (progress < span.end_progress_m - 2.0)
    if not inside.any():
        return None
    return float(np.median(lateral[inside])), span.end_progress_m


def _resampled(shape_m: np.ndarray, step_m: float) -> np.ndarray:
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(shape_m, axis=0).T))])
    at = np.arange(0.0, arc[-1] + 1e-9, step_m)
    return np.stack([np.interp(at, arc, shape_m[:, 0]), np.interp(at, arc, shape_m[:, 1])], axis=1)


def lane_is_free(frame: Frame, path: RoutePath, s_m: float, offset_m: float, ev_id: str) -> bool:
    """No vehicle but the emergency one in the lane beside, from FREE_BEHIND_M behind the ego to
    where the ramp over ends."""
    actors = frame.actors
    rows = vehicles_except(frame, frozenset({ev_id}))
    if not rows:
        return True
    arc, lateral, _ = project_onto_polyline(actors.pose[rows, :2], path.polyline_m)
    progress = arc - path.start_m
    in_lane = np.abs(lateral - offset_m) < BAND_M
    near = (progress > s_m - FREE_BEHIND_M) & (progress < s_m + RAMP_M + PASS_MARGIN_M + HOLD_AHEAD_M)
    return not bool(np.any(in_lane & near))


def make_way(frame: Frame, town: Town, path: RoutePath, current: Detour | None) -> Detour | None:
    """The move aside the ego drives now, if any (`current`: the one it drove last step)."""
    s = frame.route.distance_along_m
    coming = emergency_behind(frame)
    if current is not None:
        if coming is not None and coming[0] in current.obstacle_ids and coming[1] < GONE_BY_M:
            held = min(max(current.front_m, s + HOLD_AHEAD_M), _last_held_m(town, path, current))
            return Detour(current.obstacle_ids, current.rear_m, max(held, current.front_m), current.offset_m)
        return current if s <= current.end_m else None  # gone by (or gone): the ramp back
    if coming is None or coming[1] >= 0.0 or not _in_lane(frame, coming[0]):
        return None
    beside = lane_beside(town, path, s)
    if beside is None or not lane_is_free(frame, path, s, beside[0], coming[0]):
        return None
    rear = s + RAMP_M + PASS_MARGIN_M  # the ramp over begins here
    if rear + HOLD_AHEAD_M + PASS_MARGIN_M + RAMP_M > beside[1]:
        return None  # no room to move over and back before the lane ends
    return Detour(frozenset({coming[0]}), rear, rear + HOLD_AHEAD_M, beside[0])


def _last_held_m(town: Town, path: RoutePath, move: Detour) -> float:
    """The furthest `front_m` a move aside may hold to: its ramp back ends with the route's lane."""
    beside = lane_beside(town, path, move.rear_m)
    return move.front_m if beside is None else beside[1] - PASS_MARGIN_M - RAMP_M
