"""DynamicObjectCrossing (LB2.0: DynamicObjectCrossing, PedestrianCrossing,
ParkingCrossingPedestrian): a pedestrian steps off the kerb and crosses the ego's lane where
there is no crossing, timed to reach the lane as the ego does.

The person waits on the right of the road `distance_m` past the trigger and sets off when the
ego, at its present speed (at least `min_ego_speed_mps`), would reach the crossing point in the
time the person needs to reach the middle of the lane; it walks straight across at
`walk_speed_mps` to the far side and leaves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from logs.frame import EgoState
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.base import ScenarioKind, lane_at, scan_trigger_points, straight_stretch


class DynamicObjectCrossing(ScenarioKind):
    name = "DynamicObjectCrossing"
    aliases = ("PedestrianCrossing", "ParkingCrossingPedestrian")
    summary = "a pedestrian steps out and crosses the ego's lane where there is no crossing"
    timeout_s = 60.0

    @dataclass(frozen=True)
    class Params:
        distance_m: float = 35.0  # from the trigger to where the person crosses
        walk_speed_mps: float = 2.0
        min_ego_speed_mps: float = 6.0
        kerb_m: float = 4.0  # how far off the lane's edge the person waits (behind a parked van)

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.distance_m + 6.0

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        return scan_trigger_points(
            path, cls.clear_after_m(params), lambda p: straight_stretch(town, path, p + params.distance_m, 10.0, 10.0)
        )

    def start(self, ego: EgoState, progress_m: float) -> None:
        crossing_m = self.spec.trigger_m + self.params.distance_m
        centre = self.path.point_along(crossing_m)
        ahead = self.path.point_along(crossing_m, 1.0) - centre
        forward = ahead / max(float(np.hypot(*ahead)), 1e-9)
        left = np.array([-forward[1], forward[0]])
        half_road_m = self._half_lane_width_m(crossing_m) + self.params.kerb_m
        self._from = centre - left * half_road_m
        self._to = centre + left * half_road_m
        self._heading = float(np.arctan2(left[1], left[0]))
        self._crossing_m = crossing_m
        self._walk_to_centre_s = half_road_m / self.params.walk_speed_mps
        self._walked_m: float | None = None
        person = self.stage.add_person(self.actor_name("pedestrian"), *map(float, self._from), self._heading)
        if person is not None:
            self.actor_ids.append(person)

    def _half_lane_width_m(self, progress_m: float) -> float:
        place = lane_at(self.town, self.path, progress_m)
        return 0.5 * (self.town.lanes[place[0]].width_m if place else 3.2)

    def update(self, ego: EgoState, progress_m: float) -> None:
        if not self.actor_ids:
            return
        person = self.actor_ids[0]
        if self._walked_m is None:
            eta_s = (self._crossing_m - progress_m) / max(ego.speed_mps, self.params.min_ego_speed_mps)
            if eta_s > self._walk_to_centre_s:
                # SUMO keeps a person moved by moveToXY only while it is moved every step
                self.stage.move_person(person, *map(float, self._from), self._heading)
                return
            self._walked_m = 0.0
        self._walked_m += self.params.walk_speed_mps * self.stage.step_length_s
        span = self._to - self._from
        length = float(np.hypot(*span))
        if self._walked_m >= length:
            self.stop()
            return
        x, y = self._from + span * (self._walked_m / length)
        self.stage.move_person(person, float(x), float(y), self._heading)
