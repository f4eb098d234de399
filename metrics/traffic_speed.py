"""Keeping up with traffic and making way: minimum speed and yielding to emergency vehicles.

- Minimum speed, as CARLA Leaderboard 2.0's `MinimumSpeedRouteTest` computes it: the route is
  cut into MIN_SPEED_CHECKPOINTS (4) equal stretches by distance. On every Frame that holds a
  background vehicle, the mean speed of *all* of them (standing ones included, whatever their
  heading) is taken beside the ego's speed; over a stretch, the ego's mean speed below 100 % of
  traffic's mean is an event carrying that percentage, round(ego / traffic x 100, 2). A stretch
  whose traffic never moved is passed, as the leaderboard's. The last stretch is judged at the
  end if the ego got past 95 % of the route. Background vehicles are the Frame's motor vehicles
  (cars, trucks, buses, motorcycles, emergency vehicles: within the Frame's radius of the ego,
  standing in for LB2.0's background activity, which keeps traffic only around the ego);
  bicycles and pedestrians are left out, as that activity spawns neither.
- The `flow` reference (priboot's before suite version 2, rule set `lb2-flow`): the same, with
  surrounding traffic every vehicle in the Frame (bicycles included) heading within
  FLOW_HEADING_DEG of the ego, the flow the ego drives in. It does not count cross traffic that
  has green while the ego waits at a red light, so it is higher than the leaderboard's.
- Yield to an emergency vehicle: an emergency vehicle with its blue light on is behind the
  ego in its lane (up to EV_BEHIND_M back along the way the ego came, within EV_LATERAL_M of
  it, heading within EV_HEADING_DEG of the ego's there) for EV_WAIT_S (15 s, the leaderboard's
  waiting threshold) without getting past. One event per emergency vehicle. "The way the ego
  came" is its trail over the last EV_BEHIND_M (a straight line behind it at the start), so an
  emergency vehicle following it through a turn stays behind it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from logs.frame import ActorClass, Frame
from metrics.context import Detector, RouteContext
from metrics.events import Infraction, InfractionKind
from priboot.map.geometry import project_onto_polyline

MIN_SPEED_CHECKPOINTS = 4
LAST_CHECKPOINT_FRACTION = 0.95
FLOW_HEADING_DEG = 45.0
EV_BEHIND_M = 25.0
EV_LATERAL_M = 1.75
EV_HEADING_DEG = 45.0
EV_WAIT_S = 15.0
TRAIL_STEP_M = 0.5
_NOT_TRAFFIC_FLOW = (ActorClass.PEDESTRIAN, ActorClass.STATIC)
_NOT_TRAFFIC = (*_NOT_TRAFFIC_FLOW, ActorClass.BICYCLE)


def _class_table(left_out: tuple[ActorClass, ...]) -> np.ndarray:
    """(256,) bool by uint8 actor class: a lookup instead of np.isin, ~20x cheaper a Frame."""
    table = np.ones(256, bool)
    table[list(left_out)] = False
    return table


_IS_TRAFFIC_FLOW, _IS_TRAFFIC = _class_table(_NOT_TRAFFIC_FLOW), _class_table(_NOT_TRAFFIC)


def background_speeds_mps(frame: Frame, reference: str) -> np.ndarray:
    """The speeds of the vehicles the minimum-speed rule compares the ego with."""
    actors = frame.actors
    if reference == "flow":
        heading = np.abs(np.degrees(np.remainder(actors.pose[:, 2] - frame.ego.yaw_rad + np.pi, 2 * np.pi) - np.pi))
        chosen = _IS_TRAFFIC_FLOW[actors.actor_class] & (heading <= FLOW_HEADING_DEG)
    else:
        chosen = _IS_TRAFFIC[actors.actor_class]
    return np.linalg.norm(actors.velocity_mps[chosen], axis=1)


class MinimumSpeed(Detector):
    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._reference = context.min_speed_reference
        self._route_length_m = context.route_length_m
        self._stretch_m = context.route_length_m / MIN_SPEED_CHECKPOINTS
        self._stretch_start_m = 0.0
        self._ego_sum = 0.0
        self._traffic_sum = 0.0
        self._samples = 0

    def _judge(self, frame: Frame) -> list[Infraction]:
        ego_mean, traffic_mean = self._ego_sum / max(1, self._samples), self._traffic_sum / max(1, self._samples)
        self._ego_sum = self._traffic_sum = 0.0
        samples, self._samples = self._samples, 0
        if samples == 0 or traffic_mean <= 0.0:
            return []
        pct = round(100.0 * ego_mean / traffic_mean, 2)
        if pct >= 100.0:
            return []
        description = (
            f"mean speed {ego_mean:.1f} m/s against traffic's {traffic_mean:.1f} m/s ({pct:.1f}%) "
            f"up to {frame.route.distance_along_m:.0f} m along the route"
        )
        return [Infraction.at_ego(frame, InfractionKind.MIN_SPEED, description, percentage=pct)]

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        events = []
        progress = frame.route.distance_along_m
        if progress - self._stretch_start_m > self._stretch_m:
            events = self._judge(frame)
            self._stretch_start_m = progress
        speeds = background_speeds_mps(frame, self._reference)
        if len(speeds):
            self._traffic_sum += float(speeds.mean())
            self._ego_sum += abs(frame.ego.speed_mps)
            self._samples += 1
        return events

    def finish(self, last: Frame | None) -> list[Infraction]:
        if last is None or last.route.distance_along_m < LAST_CHECKPOINT_FRACTION * self._route_length_m:
            return []
        return self._judge(last)


class EmergencyVehicleYield(Detector):
    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._behind_since_s: dict[str, float] = {}
        self._reported: set[str] = set()
        # the ego's past positions, oldest first, and the lengths between them (trimmed as it
        # goes: per Frame it costs a distance, the arrays are built only with a blue light in view)
        self._trail: deque[tuple[float, float]] = deque()
        self._steps_m: deque[float] = deque()
        self._trail_m = 0.0

    def _update_trail(self, x_m: float, y_m: float, yaw_rad: float) -> float:
        """Extend the trail to the ego's centre and trim it to the last point EV_BEHIND_M or more
        behind; returns the length from the newest stored point to the centre."""
        if not self._trail:
            self._trail.append((x_m - EV_BEHIND_M * math.cos(yaw_rad), y_m - EV_BEHIND_M * math.sin(yaw_rad)))
        step_m = math.dist(self._trail[-1], (x_m, y_m))
        if step_m >= TRAIL_STEP_M:
            self._trail.append((x_m, y_m))
            self._steps_m.append(step_m)
            self._trail_m += step_m
            step_m = 0.0
        while self._steps_m and self._trail_m - self._steps_m[0] + step_m >= EV_BEHIND_M:
            self._trail.popleft()
            self._trail_m -= self._steps_m.popleft()
        return step_m

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        actors, ego = frame.actors, frame.ego
        tail_m = self._update_trail(ego.x_m, ego.y_m, ego.yaw_rad)
        if not self._behind_since_s and not (len(actors) and actors.blue_light.any()):
            return []  # nothing to follow or forget: most Frames
        blue = np.flatnonzero(actors.blue_light) if len(actors) else np.zeros(0, int)
        behind_now = set()
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        trail = np.array([*self._trail, *([(ego.x_m, ego.y_m)] if tail_m > 1e-6 else [])]) if len(blue) else None
        if trail is not None and len(trail) >= 2:
            arc, lateral, segment = project_onto_polyline(actors.pose[blue, :2], trail)
            back = self._trail_m + tail_m - arc
            way = trail[segment + 1] - trail[segment]
            trail_yaw = np.arctan2(way[:, 1], way[:, 0])  # the ego's heading where it was there
            for k, i in enumerate(blue.tolist()):
                dx, dy = actors.pose[i, 0] - ego.x_m, actors.pose[i, 1] - ego.y_m
                heading = abs(math.degrees(math.remainder(actors.pose[i, 2] - trail_yaw[k], 2 * math.pi)))
                in_lane = abs(lateral[k]) <= EV_LATERAL_M and 0.0 < back[k] <= EV_BEHIND_M
                if in_lane and c * dx + s * dy < 0.0 and heading <= EV_HEADING_DEG:
                    behind_now.add(str(actors.ids[i]))
        for gone in set(self._behind_since_s) - behind_now:
            del self._behind_since_s[gone]
        events = []
        for ev_id in sorted(behind_now):
            since = self._behind_since_s.setdefault(ev_id, frame.time_s)
            if ev_id in self._reported or frame.time_s - since < EV_WAIT_S:
                continue
            self._reported.add(ev_id)
            description = (
                f"emergency vehicle {ev_id} with its blue light on was held behind the ego for {EV_WAIT_S:.0f} s"
            )
            events.append(
                Infraction.at_ego(
                    frame, InfractionKind.YIELD_EMERGENCY_VEHICLE, description, other_id=ev_id, other_class="emergency"
                )
            )
        return events
