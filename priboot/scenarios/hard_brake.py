"""HardBreakRoute (LB2.0's name): the car ahead brakes hard to a stop, stands, and drives on.

A leader is placed `gap_m` ahead of the ego in its lane at the ego's speed, follows the ego's
route for `cruise_s`, brakes at `decel_mps2` to a standstill, stands `hold_s` and drives on.
"""

from __future__ import annotations

from dataclasses import dataclass

from logs.frame import EgoState
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.base import ScenarioKind, lane_at, route_edges_from, scan_trigger_points

LEADER_LENGTH_M = 4.5
MIN_SPEED_MPS = 5.0  # a leader placed ahead of a slow ego still drives off


class HardBreakRoute(ScenarioKind):
    name = "HardBreakRoute"
    summary = "the car ahead brakes hard to a stop"
    timeout_s = 60.0
    zero_allowed = frozenset({"hold_s"})

    @dataclass(frozen=True)
    class Params:
        gap_m: float = 20.0  # from the ego's front bumper to the leader's rear
        cruise_s: float = 3.0
        decel_mps2: float = 8.0
        hold_s: float = 4.0

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.gap_m + 60.0

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        ahead_m = params.gap_m + LEADER_LENGTH_M + 2.5
        return scan_trigger_points(
            path, cls.clear_after_m(params), lambda p: lane_at(town, path, p + ahead_m) is not None
        )

    def start(self, ego: EgoState, progress_m: float) -> None:
        self._braked_at_s: float | None = None
        self._released = False
        place = lane_at(self.town, self.path, progress_m + ego.length_m / 2 + self.params.gap_m + LEADER_LENGTH_M)
        if place is None:
            return
        speed = max(ego.speed_mps, MIN_SPEED_MPS)
        edges = route_edges_from(self.town, self.path, place[0])
        leader = self.stage.add_vehicle(
            self.actor_name("leader"), place[0], place[1], speed, edges, slower_where_unsafe=True
        )
        if leader is not None:
            self.actor_ids.append(leader)
            self.stage.set_speed(leader, speed)
            self._started_s = self.stage.time_s
            self._stand_after_s = speed / self.params.decel_mps2 + self.params.hold_s

    def update(self, ego: EgoState, progress_m: float) -> None:
        if not self.actor_ids or self._released:
            return
        leader, now = self.actor_ids[0], self.stage.time_s
        if self._braked_at_s is None and now - self._started_s >= self.params.cruise_s:
            self.stage.set_speed(leader, 0.0, self.params.decel_mps2)
            self._braked_at_s = now
        elif self._braked_at_s is not None and now - self._braked_at_s >= self._stand_after_s:
            self.stage.set_speed(leader, -1.0)  # SUMO's driver takes it on
            self._released = True
