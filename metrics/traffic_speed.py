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
  ego in its lane (up to EV_BEHIND_M back, within EV_LATERAL_M of the ego's axis, heading within
  EV_HEADING_DEG of the ego's) for EV_WAIT_S (15 s, the leaderboard's waiting threshold) without
  getting past. One event per emergency vehicle.
"""

from __future__ import annotations

import math

import numpy as np

from logs.frame import ActorClass, Frame
from metrics.context import Detector, RouteContext
from metrics.events import Infraction, InfractionKind

MIN_SPEED_CHECKPOINTS = 4
LAST_CHECKPOINT_FRACTION = 0.95
FLOW_HEADING_DEG = 45.0
EV_BEHIND_M = 25.0
EV_LATERAL_M = 1.75
EV_HEADING_DEG = 45.0
EV_WAIT_S = 15.0


def background_speeds_mps(frame: Frame, reference: str) -> np.ndarray:
    """The speeds of the vehicles the minimum-speed rule compares the ego with."""
    actors = frame.actors
    if reference == "flow":
        heading = np.abs(np.degrees(np.remainder(actors.pose[:, 2] - frame.ego.yaw_rad + np.pi, 2 * np.pi) - np.pi))
        chosen = (actors.actor_class != ActorClass.PEDESTRIAN) & (heading <= FLOW_HEADING_DEG)
    else:
        chosen = (actors.actor_class != ActorClass.PEDESTRIAN) & (actors.actor_class != ActorClass.BICYCLE)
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

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        actors, ego = frame.actors, frame.ego
        blue = np.flatnonzero(actors.blue_light) if len(actors) else np.zeros(0, int)
        behind_now = set()
        c, s = math.cos(ego.yaw_rad), math.sin(ego.yaw_rad)
        for i in blue.tolist():
            dx, dy = actors.pose[i, 0] - ego.x_m, actors.pose[i, 1] - ego.y_m
            along, lateral = c * dx + s * dy, -s * dx + c * dy
            heading = abs(math.degrees(math.remainder(actors.pose[i, 2] - ego.yaw_rad, 2 * math.pi)))
            if -EV_BEHIND_M <= along < 0.0 and abs(lateral) <= EV_LATERAL_M and heading <= EV_HEADING_DEG:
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
