"""YieldToEmergencyVehicle (LB2.0's name): an emergency vehicle with its blue light on comes up
behind the ego in its lane, on a road with a second lane the same way; the ego makes way by
moving into that lane until it has gone by.

The emergency vehicle is placed `behind_m` behind the ego's rear in its lane (the route's) and
driven at `speed_mps` along the ego's route, through red lights and the right of way (it keeps
to its leader), changing no lanes: SUMO's driver would overtake by itself, and an ego that
never makes way would never be found out. While the ego keeps out of its lane (made way) and it
is not yet past, the scenario drives it past at `speed_mps` itself: SUMO's driver may still
follow the ego as its leader then (the lanes merge ahead, or its route needs the ego's lane).
Once it is GONE_AHEAD_M ahead of the ego it has done its part and is taken away (it could not
change into a lane its route needs further on). One held behind the ego for 15 s is the
leaderboard's yield-to-emergency-vehicle infraction (metrics.traffic_speed); the scenario clears
`clear_after_m` past the trigger, far enough for a driver that never makes way to be held that
long.
"""

from __future__ import annotations

from dataclasses import dataclass

from logs.frame import EgoState
from priboot.map.geometry import project_onto_polyline
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.base import (
    ScenarioKind,
    lane_at,
    neighbour_lane,
    progress_on_edge,
    route_edges_from,
    scan_trigger_points,
    straight_stretch,
)

EV_LENGTH_M = 6.5
MAKE_WAY_M = 80.0  # two lanes the same way from the trigger on, for the ego to make way in
FIRST_M = 30.0
GONE_AHEAD_M = 40.0
MADE_WAY_M = 2.0  # the ego's centre this far from the route's line: out of the lane
PAST_M = 10.0  # the emergency vehicle's rear this far ahead of the ego's centre: past it


class YieldToEmergencyVehicle(ScenarioKind):
    name = "YieldToEmergencyVehicle"
    summary = "an emergency vehicle with its blue light on comes up behind the ego"
    timeout_s = 120.0  # its stretch is long (see clear_after_m): two red lights may lie on it

    @dataclass(frozen=True)
    class Params:
        behind_m: float = 12.0  # from its front bumper to the ego's rear
        speed_mps: float = 18.0
        clear_after_m: float = 180.0  # 15 s behind a driver that never makes way, at 11 m/s

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.clear_after_m

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        behind_m = params.behind_m + EV_LENGTH_M + 5.0

        def fits(progress: float) -> bool:
            place = lane_at(town, path, progress)
            return (place is not None and neighbour_lane(town, place[0]) is not None
                    and straight_stretch(town, path, progress, behind_m, MAKE_WAY_M))  # fmt: skip

        return scan_trigger_points(path, cls.clear_after_m(params), fits, first_m=FIRST_M)

    def start(self, ego: EgoState, progress_m: float) -> None:
        place = lane_at(self.town, self.path, progress_m - 0.5 * ego.length_m - self.params.behind_m)
        if place is None:
            return
        edges = route_edges_from(self.town, self.path, place[0])
        speed = max(ego.speed_mps, 0.0)
        vehicle = self.stage.add_vehicle(self.actor_name("ambulance"), place[0], place[1], speed, edges, emergency=True)
        if vehicle is not None:
            self.actor_ids.append(vehicle)
            # on call: through red lights, as LB2.0's; and no lane changes, or SUMO's driver would
            # overtake by itself, or queue up behind the ego in the lane its route needs
            self.stage.ignore_right_of_way(vehicle)
            self.stage.set_speed(vehicle, self.params.speed_mps)

    def update(self, ego: EgoState, progress_m: float) -> None:
        if not self.actor_ids:
            return
        where = self.stage.vehicle_lane_position(self.actor_ids[0])
        if where is None or where[0] not in self.town.lanes:
            return  # not on the road yet, or in a junction
        rear = progress_on_edge(self.town, self.path, where[0], where[1] - EV_LENGTH_M)
        if rear is None:
            return
        if rear - progress_m > GONE_AHEAD_M:
            self.stop()
            return
        step_m = self.params.speed_mps * self.stage.step_length_s
        made_way = abs(float(project_onto_polyline([[ego.x_m, ego.y_m]], self.path.polyline_m)[1][0])) > MADE_WAY_M
        if made_way and rear - progress_m < PAST_M and where[1] + step_m < self.town.lanes[where[0]].length_m:
            self.stage.move_along(self.actor_ids[0], where[0], where[1] + step_m)
