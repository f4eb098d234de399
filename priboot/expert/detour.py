"""Passing a broken-down car or a coned-off stretch: the labeller's path swings left around the
obstacles standing in the ego's lane, into the next lane or the opposite one (Leaderboard 2.0
allows that invasion in its obstacle scenarios), when that side is road and no traffic comes
there.

The detour is a lateral offset along the route (+ = left of its centre line): a smooth ramp of
RAMP_M up to `offset_m` ending PASS_MARGIN_M behind the obstacle's rear, held past its front by
PASS_MARGIN_M, and a ramp back. Obstacles closer to each other than a ramp back and out again
(a row of cones) are passed in one detour. The labeller's path label is that profile (the
recovery fade of priboot.expert.path toward it), and its leader test looks along the detoured
line, so the obstacle no longer stops the ego once the way is clear.

Privileged, as PDM-Lite's scenario handling is: which standing vehicles are obstacles (the
scenarios' broken-down cars) the world says, never the scorer.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from logs.frame import ActorClass, Frame
from priboot.map.geometry import footprint_corners, project_onto_polyline
from priboot.map.route_path import RoutePath
from priboot.map.town import Town

RAMP_M = 15.0
PASS_MARGIN_M = 4.0
CLEARANCE_M = 0.8  # between the ego's side and the obstacle's
LOOK_AHEAD_M = 50.0
# Oncoming traffic: the pass is begun only if no vehicle in the detour's band would reach its
# far end before the ego has cleared it, at the vehicle's speed plus this margin.
ONCOMING_MARGIN_S = 3.0
PASS_SPEED_MPS = 5.0  # the speed assumed for clearing the obstacle (the ego may still be standing)
BAND_M = 1.8  # half the width of the strip the detour uses, about its line
# The ramps' lateral acceleration (a smoothstep of D over RAMP_M peaks at 6 D v^2 / RAMP_M^2)
# within the bends' limit: the detour is driven at no more than this.
LATERAL_ACCEL_MPS2 = 4.0
WAIT_BACK_M = 8.0  # where the ego waits behind the obstacle for the way to clear: room to swing out
GROUP_GAP_M = 2.0 * (RAMP_M + PASS_MARGIN_M)  # obstacles nearer each other than this: one detour
SHORT_RAMP_M = 8.0  # a way back cut short (Detour.cut_back)
STANDING_MPS = 0.5


def ramp_speed_mps(offset_m: float, ramp_m: float = RAMP_M) -> float:
    return float(np.sqrt(LATERAL_ACCEL_MPS2 * ramp_m**2 / (6.0 * max(abs(offset_m), 0.1))))


def smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class Detour:
    """A lateral offset profile around one obstacle or a row of them, in route progress (m)."""

    obstacle_ids: frozenset[str]
    rear_m: float  # the obstacles' rear and front along the route
    front_m: float
    offset_m: float
    back_ramp_m: float = RAMP_M
    back_from_m: float | None = None  # where the ramp back begins (default: PASS_MARGIN_M past the front)

    @property
    def start_m(self) -> float:
        return self.rear_m - PASS_MARGIN_M - RAMP_M

    @property
    def back_m(self) -> float:
        return self.front_m + PASS_MARGIN_M if self.back_from_m is None else self.back_from_m

    @property
    def end_m(self) -> float:
        return self.back_m + self.back_ramp_m

    @property
    def ramp_speed_mps(self) -> float:
        return ramp_speed_mps(self.offset_m, min(RAMP_M, self.back_ramp_m))

    def offset_at(self, progress_m: np.ndarray | float) -> np.ndarray:
        p = np.asarray(progress_m, float)
        up = smoothstep((p - self.start_m) / RAMP_M)
        down = 1.0 - smoothstep((p - self.back_m) / self.back_ramp_m)
        return self.offset_m * np.minimum(up, down)

    def cut_back(self, s_m: float) -> Detour:
        """The way back begun at `s_m`, over SHORT_RAMP_M: a standing car on the detour's line
        ahead (an oncoming queue that formed after the ego swung out) would hold the ego in the
        other lane for good, once the obstacle is behind it."""
        return replace(self, back_from_m=min(self.back_m, s_m), back_ramp_m=SHORT_RAMP_M)


def line_points(path: RoutePath, progress_m: np.ndarray, offset_m: np.ndarray) -> np.ndarray:
    """(N, 2) the route's points at `progress_m` shifted left by `offset_m`."""
    here = path.point_along(0.0, progress_m)
    ahead = path.point_along(0.0, progress_m + 0.5)
    behind = path.point_along(0.0, progress_m - 0.5)
    d = ahead - behind
    d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    return here + np.stack([-d[:, 1], d[:, 0]], axis=1) * offset_m[:, None]


def find_detour(frame: Frame, town: Town, path: RoutePath, obstacle_ids: set[str], ego_width_m: float) -> Detour | None:
    """A detour around the nearest obstacle standing in the route's lane ahead, and those that
    follow it within GROUP_GAP_M, or None (none there, or the left side is not road all along)."""
    actors = frame.actors
    if not obstacle_ids or not len(actors):
        return None
    rows = [i for i, a in enumerate(actors.ids.tolist()) if a in obstacle_ids]
    if not rows:
        return None
    s = frame.route.distance_along_m
    found: list[Detour] = []
    for i in rows:
        corners = footprint_corners(actors.pose[i : i + 1], actors.extent_m[i : i + 1])[0]
        arc, lateral, _ = project_onto_polyline(corners, path.polyline_m)
        progress = arc - path.start_m
        if progress.max() < s or progress.min() > s + LOOK_AHEAD_M or lateral.min() > 1.5 or lateral.max() < -1.5:
            continue
        offset = float(lateral.max()) + CLEARANCE_M + 0.5 * ego_width_m
        found.append(Detour(frozenset({str(actors.ids[i])}), float(progress.min()), float(progress.max()), offset))
    if not found:
        return None
    found.sort(key=lambda d: d.rear_m)
    best = found[0]
    for later in found[1:]:
        if later.rear_m > best.front_m + GROUP_GAP_M:
            break
        best = Detour(best.obstacle_ids | later.obstacle_ids, best.rear_m, max(best.front_m, later.front_m),
                      max(best.offset_m, later.offset_m))  # fmt: skip
    if not _on_road(town, path, best, ego_width_m):
        return None
    return best


def _on_road(town: Town, path: RoutePath, detour: Detour, ego_width_m: float) -> bool:
    """Whether the ego's footprint along the held part of the detour stays on drivable road."""
    progress = np.arange(detour.rear_m - PASS_MARGIN_M, detour.front_m + PASS_MARGIN_M, 1.0)
    offset = detour.offset_at(progress)
    outer = line_points(path, progress, offset + 0.5 * ego_width_m)
    return bool(np.all(town.drivable_area.contains(outer)))


def vehicles_except(frame: Frame, excluded: frozenset[str]) -> list[int]:
    """The Frame's rows of vehicles (every actor but pedestrians) not among `excluded`."""
    actors = frame.actors
    people = actors.actor_class == ActorClass.PEDESTRIAN
    return [i for i, a in enumerate(actors.ids.tolist()) if a not in excluded and not people[i]]


def way_is_clear(frame: Frame, path: RoutePath, detour: Detour) -> bool:
    """No vehicle but the obstacle in the detour's way: none in its band between its start and
    end, and none coming the other way in the next lane that would reach the detour's end
    before the ego (at PASS_SPEED_MPS at least) has cleared it, ONCOMING_MARGIN_S to spare."""
    actors = frame.actors
    vehicles = vehicles_except(frame, detour.obstacle_ids)
    if not vehicles:
        return True
    arc, lateral, segment = project_onto_polyline(actors.pose[vehicles, :2], path.polyline_m)
    progress = arc - path.start_m
    s = frame.route.distance_along_m
    in_way = (np.abs(lateral - detour.offset_at(progress)) < BAND_M) & (detour.start_m <= progress)
    in_way &= (progress <= detour.end_m) & (progress > s)
    if in_way.any():
        return False
    d = path.polyline_m[np.minimum(segment + 1, len(path.polyline_m) - 1)] - path.polyline_m[segment]
    heading = actors.pose[vehicles, 2]
    oncoming = np.cos(heading) * d[:, 0] + np.sin(heading) * d[:, 1] < 0.0
    speed = np.hypot(actors.velocity_mps[vehicles, 0], actors.velocity_mps[vehicles, 1])
    next_lane = np.abs(lateral - detour.offset_m) < BAND_M
    clear_s = (detour.end_m - s) / max(frame.ego.speed_mps, PASS_SPEED_MPS)
    arrives_s = (progress - detour.end_m) / np.maximum(speed, 0.1)
    coming = oncoming & next_lane & (progress > detour.end_m) & (speed > 0.5)
    return not bool(np.any(coming & (arrives_s < clear_s + ONCOMING_MARGIN_S)))


def line_blocked(frame: Frame, path: RoutePath, detour: Detour, ahead_m: float = RAMP_M) -> bool:
    """A standing vehicle (not one of the obstacles) on the detour's line within `ahead_m`."""
    actors = frame.actors
    rows = [
        i for i in vehicles_except(frame, detour.obstacle_ids)
        if float(np.hypot(*actors.velocity_mps[i])) < STANDING_MPS
    ]  # fmt: skip
    if not rows:
        return False
    corners = footprint_corners(actors.pose[rows], actors.extent_m[rows]).reshape(-1, 2)  # its box, not its centre
    arc, lateral, _ = project_onto_polyline(corners, path.polyline_m)
    progress = arc - path.start_m
    s = frame.route.distance_along_m
    near = (progress > s) & (progress < s + ahead_m)
    return bool(np.any(near & (np.abs(lateral - detour.offset_at(progress)) < BAND_M)))
