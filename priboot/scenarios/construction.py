"""ConstructionObstacle (LB2.0: ConstructionObstacle, ConstructionObstacleTwoWays): a stretch of
the ego's lane is coned off for works.

Traffic cones stand every `cone_spacing_m` along the lane's centre over `zone_m`, the first
`distance_m` past the trigger. The ego passes the whole row in one detour, into the next lane or
the opposite one where the road allows it (the leaderboard allows that invasion); SUMO's driver,
which never enters the opposite lane, waits at the first cone on a one-lane road until the
scenario times out.

The closure is cones, not `lane.setDisallowed`: SUMO closes a lane along its whole edge, and maps
the ego (placed by moveToXY) only onto lanes it may use, so SUMO's drivers would see the ego in
the next lane while it still drove in the closed one. Cones are static obstacles (class STATIC in
the Frames): the BEV draws them with the vehicles, and hitting one is a layout collision, as the
leaderboard scores its static props.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from logs.frame import EgoState
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.accident import APPROACH_M, BACK_IN_LANE_M, BEYOND_M, QUEUE_CLEARED_M
from priboot.scenarios.base import ScenarioKind, lane_at, scan_trigger_points, straight_stretch

CONE_HALF_M = 0.3
ROOM_M = 3.0  # kept free of background traffic around the zone when the cones are placed


class ConstructionObstacle(ScenarioKind):
    name = "ConstructionObstacle"
    aliases = ("ConstructionObstacleTwoWays",)
    summary = "a stretch of the ego's lane is coned off for works"
    timeout_s = 60.0
    static = True

    @dataclass(frozen=True)
    class Params:
        distance_m: float = 40.0  # from the trigger to the first cone
        zone_m: float = 12.0  # from the first cone to the last
        cone_spacing_m: float = 3.0

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.distance_m + params.zone_m + 2 * CONE_HALF_M + BACK_IN_LANE_M

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        return scan_trigger_points(
            path,
            cls.clear_after_m(params),
            lambda p: straight_stretch(town, path, p + params.distance_m, APPROACH_M, params.zone_m + BEYOND_M),
        )

    def start(self, ego: EgoState, progress_m: float) -> None:
        first_m = self.spec.trigger_m + self.params.distance_m
        count = int(math.floor(self.params.zone_m / self.params.cone_spacing_m + 1e-9)) + 1
        first = lane_at(self.town, self.path, first_m)
        if first is not None:
            self.stage.make_room(first[0], first[1] - ROOM_M, first[1] + self.params.zone_m + ROOM_M)
        for k in range(count):
            place = lane_at(self.town, self.path, first_m + k * self.params.cone_spacing_m + CONE_HALF_M)
            cone = None if place is None else self.stage.add_cone(self.actor_name(f"cone{k}"), *place)
            if cone is not None:
                self.actor_ids.append(cone)

    def update(self, ego: EgoState, progress_m: float) -> None:
        if self.actor_ids:
            self.stage.clear_queue_behind(self.actor_ids[0], QUEUE_CLEARED_M)
