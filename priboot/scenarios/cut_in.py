"""StaticCutIn (LB2.0: StaticCutIn, ParkingCutIn as its kin): on a road with a second lane the
same way, a car in the next lane just ahead of the ego cuts into the ego's lane in front of it.

The cutter is placed `lead_m` ahead of the ego's front bumper in the next lane at a share
`speed_share` of the lane's speed limit (or of the ego's speed if higher), and changes into the
ego's lane over `change_s` once the ego has closed to `cut_gap_m` behind it, or to `cut_ttc_s`
at the speed it closes in (a cut at 8 m with the ego 7 m/s faster could not be avoided, and
tests nothing), or `max_wait_s` has passed, ignoring the ego (SUMO's lane-change safety off);
then it drives on.
"""

from __future__ import annotations

from dataclasses import dataclass

from logs.frame import EgoState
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

FIRST_M = 30.0  # no cut-in while the ego is still pulling away
MIN_SPEED_MPS = 4.0
MIN_LEAD_M = 4.0  # a cutter no further ahead than this (its insertion was late) does not cut in
CAR_LENGTH_M = 4.5


class StaticCutIn(ScenarioKind):
    name = "StaticCutIn"
    aliases = ("ParkingCutIn",)
    summary = "a car in the next lane cuts into the ego's lane just in front of it"
    timeout_s = 60.0

    @dataclass(frozen=True)
    class Params:
        lead_m: float = 20.0  # from the ego's front bumper to the cutter's rear when it is placed
        speed_share: float = 0.6
        cut_gap_m: float = 8.0
        cut_ttc_s: float = 2.5
        max_wait_s: float = 5.0
        change_s: float = 1.5

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.lead_m + 40.0

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        def fits(progress: float) -> bool:
            place = lane_at(town, path, progress)
            return (place is not None and neighbour_lane(town, place[0]) is not None
                    and straight_stretch(town, path, progress, 0.0, cls.clear_after_m(params)))  # fmt: skip

        return scan_trigger_points(path, cls.clear_after_m(params), fits, first_m=FIRST_M)

    def start(self, ego: EgoState, progress_m: float) -> None:
        self._changed = False
        place = lane_at(self.town, self.path, progress_m + 0.5 * ego.length_m + self.params.lead_m + CAR_LENGTH_M)
        beside = None if place is None else neighbour_lane(self.town, place[0])
        if place is None or beside is None:
            return
        limit = self.town.lanes[beside].speed_limit_mps
        speed = max(max(ego.speed_mps, limit) * self.params.speed_share, MIN_SPEED_MPS)
        edges = route_edges_from(self.town, self.path, place[0])
        cutter = self.stage.add_vehicle(
            self.actor_name("cutter"), beside, place[1], speed, edges, slower_where_unsafe=True
        )
        if cutter is not None:
            self.actor_ids.append(cutter)
            self.stage.set_speed(cutter, speed)
            self._target_lane = int(place[0].rsplit("_", 1)[1])
            self._started_s = self.stage.time_s

    def update(self, ego: EgoState, progress_m: float) -> None:
        if not self.actor_ids or self._changed:
            return
        cutter = self.actor_ids[0]
        where = self.stage.vehicle_lane_position(cutter)
        if where is None or where[0] not in self.town.lanes:
            return  # not on the road yet (SUMO inserts it when there is room) or in a junction
        rear = progress_on_edge(self.town, self.path, where[0], where[1] - CAR_LENGTH_M)
        if rear is None:
            self._changed = True  # off the ego's route: no cut-in
            return
        gap_m = rear - (progress_m + 0.5 * ego.length_m)
        closing_mps = ego.speed_mps - self.stage.vehicle_speed_mps(cutter)
        near = gap_m <= self.params.cut_gap_m or gap_m <= closing_mps * self.params.cut_ttc_s
        if not near and self.stage.time_s - self._started_s < self.params.max_wait_s:
            return
        self._changed = True
        if gap_m >= MIN_LEAD_M:
            self.stage.change_lane(cutter, self._target_lane, self.params.change_s)
