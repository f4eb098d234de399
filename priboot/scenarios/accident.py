"""Accident (LB2.0: Accident, ParkedObstacle): a broken-down car stands in the ego's lane.

The ego passes it by changing lanes, or by entering the opposite lane where the road allows it
(the leaderboard allows that invasion); SUMO's driver, which never enters the opposite lane,
waits behind it on a one-lane road until the scenario times out.
"""

from __future__ import annotations

from dataclasses import dataclass

from logs.frame import EgoState
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.base import ScenarioKind, lane_at, scan_trigger_points, straight_stretch

CAR_LENGTH_M = 4.5
# Straight lane before the obstacle's front (the ego sees it and swings out there, settled after
# any junction) and past it (the detour's way back ends before the next junction, where
# oncoming cars turn into the lane it uses)
APPROACH_M = 35.0
BEYOND_M = 25.0
# Past the obstacle's front to the clearing point: a detour's way back into the lane lies
# within it (the opposite lane is allowed until the clearing, as in the leaderboard)
BACK_IN_LANE_M = 20.0
QUEUE_CLEARED_M = 40.0
ROOM_M = 3.0  # kept free of background traffic around the broken-down car when it is placed


class Accident(ScenarioKind):
    name = "Accident"
    aliases = ("ParkedObstacle",)
    summary = "a broken-down car stands in the ego's lane"
    timeout_s = 60.0
    static = True

    @dataclass(frozen=True)
    class Params:
        distance_m: float = 40.0  # from the trigger to the broken-down car's front bumper

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.distance_m + CAR_LENGTH_M + BACK_IN_LANE_M

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        return scan_trigger_points(
            path,
            cls.clear_after_m(params),
            lambda p: straight_stretch(town, path, p + params.distance_m, APPROACH_M, BEYOND_M),
        )

    def update(self, ego: EgoState, progress_m: float) -> None:
        if self.actor_ids and self.stage.vehicle_lane_position(self.actor_ids[0]) is None:
            self.stop()  # still pending (no room even so): it must not appear later, by the ego
            return
        for car in self.actor_ids:
            self.stage.clear_queue_behind(car, QUEUE_CLEARED_M)
        self.stage.clear_standing_on(self._inflow)  # a queue spilling back into the junction

    def _junction_lanes_into(self, lane_id: str) -> list[str]:
        """The junction lanes that lead onto `lane_id`."""
        vias = [v for c in self.town.connections if c.to_lane == lane_id for v in c.via_lanes]
        return sorted(set(vias))

    def start(self, ego: EgoState, progress_m: float) -> None:
        place = lane_at(self.town, self.path, self.spec.trigger_m + self.params.distance_m)
        self._inflow: list[str] = []
        if place is None:
            return
        self._inflow = self._junction_lanes_into(place[0])
        self.stage.make_room(place[0], place[1] - CAR_LENGTH_M - ROOM_M, place[1] + ROOM_M)
        vehicle = self.stage.add_vehicle(self.actor_name("car"), place[0], place[1], 0.0)
        if vehicle is not None:
            self.stage.hold(vehicle)
            self.actor_ids.append(vehicle)
