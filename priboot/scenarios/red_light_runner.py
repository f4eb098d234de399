"""OppositeVehicleRunningRedLight and OppositeVehicleTakingPriority (LB2.0's names): at a
junction ahead, a car on a crossing approach disregards its red light (or the right of way, at
a junction without lights) and crosses the ego's path, timed to meet the ego there.

The foe is placed on its approach once the ego, at its present speed (at least
`min_ego_speed_mps`), would reach the conflict point in the time the foe needs to get there at
`foe_speed_mps`; it keeps that speed through the junction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from logs.frame import EgoState
from priboot.map.route_path import RoutePath
from priboot.map.town import Connection, Town
from priboot.scenarios.base import ScenarioKind, first_crossing

MIN_APPROACH_M = 15.0  # the foe starts at least this far before its stop line
GIVE_UP_S = 1.0  # an ego this close to the conflict has beaten the foe to it


@dataclass(frozen=True)
class Conflict:
    """The foe's movement across the ego's and where they meet."""

    foe: Connection
    ego_progress_m: float  # the ego's route progress at the conflict point
    foe_distance_m: float  # from the start of the foe's approach lane to the conflict point


def _via_shape(town: Town, connection: Connection) -> np.ndarray | None:
    shapes = [town.lanes[v].shape_m for v in connection.via_lanes if v in town.lanes]
    return np.vstack(shapes) if shapes else None


def junction_conflicts(town: Town, path: RoutePath, signalised: bool) -> list[Conflict]:
    """Every crossing movement at the route's junctions (signalised ones, or those without
    lights), first along the route first."""
    conflicts = []
    for lane, next_lane in zip(path.lane_ids, path.lane_ids[1:], strict=False):
        edge = town.lanes[lane].edge_id
        mine = next((c for c in town.connections_from(edge) if c.from_lane == lane and c.to_lane == next_lane), None)
        if mine is None or bool(mine.tls_id) != signalised:
            continue
        my_shape = _via_shape(town, mine)
        if my_shape is None or len(my_shape) < 2:
            continue
        node = town.edge_nodes[edge][1]
        my_to_edge = town.lanes[mine.to_lane].edge_id
        for foe in sorted(town.connections, key=lambda c: (c.from_lane, c.to_lane)):
            foe_edge = town.lanes[foe.from_lane].edge_id
            if foe_edge == edge or town.edge_nodes.get(foe_edge, ("", ""))[1] != node:
                continue
            if town.lanes[foe.to_lane].edge_id == my_to_edge or "passenger" not in town.lanes[foe.from_lane].allowed:
                continue
            foe_shape = _via_shape(town, foe)
            if foe_shape is None or len(foe_shape) < 2:
                continue
            meeting = first_crossing(my_shape, foe_shape)
            if meeting is None:
                continue
            point = meeting[0]
            progress = float(path.project(point)[0]) - path.start_m
            foe_lane_m = town.lanes[foe.from_lane].length_m
            if foe_lane_m < MIN_APPROACH_M:
                continue
            conflicts.append(Conflict(foe, progress, foe_lane_m + meeting[2]))
    return sorted(conflicts, key=lambda c: (c.ego_progress_m, c.foe.from_lane))


class OppositeVehicleRunningRedLight(ScenarioKind):
    name = "OppositeVehicleRunningRedLight"
    summary = "a car runs its red light across the ego's path at a junction"
    timeout_s = 60.0
    signalised: ClassVar[bool] = True

    @dataclass(frozen=True)
    class Params:
        distance_m: float = 45.0  # from the trigger to the conflict point
        foe_speed_mps: float = 10.0
        min_ego_speed_mps: float = 6.0

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.distance_m + 8.0

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        points = []
        for conflict in junction_conflicts(town, path, cls.signalised):
            trigger = round(conflict.ego_progress_m - params.distance_m, 1)
            if trigger >= 5.0 and conflict.ego_progress_m + 10.0 < path.length_m and trigger not in points:
                points.append(trigger)
        return points

    def start(self, ego: EgoState, progress_m: float) -> None:
        at = self.spec.trigger_m + self.params.distance_m
        conflicts = junction_conflicts(self.town, self.path, self.signalised)
        near = [c for c in conflicts if abs(c.ego_progress_m - at) < 1.0]
        self._conflict = near[0] if near else None
        self._spawned = False

    def update(self, ego: EgoState, progress_m: float) -> None:
        conflict = self._conflict
        if conflict is None or self._spawned:
            return
        eta_s = (conflict.ego_progress_m - progress_m) / max(ego.speed_mps, self.params.min_ego_speed_mps)
        if eta_s < GIVE_UP_S:
            self._spawned = True  # too late: the ego is through
            return
        start_m = conflict.foe_distance_m - eta_s * self.params.foe_speed_mps
        lane_m = self.town.lanes[conflict.foe.from_lane].length_m
        if start_m < 0.0:
            return  # not yet: the foe would start before its approach lane
        if start_m > lane_m - MIN_APPROACH_M:
            self._spawned = True  # too late for a foe to reach the conflict with the ego
            return
        edges = [self.town.lanes[conflict.foe.from_lane].edge_id, self.town.lanes[conflict.foe.to_lane].edge_id]
        foe = self.stage.add_vehicle(
            self.actor_name("foe"), conflict.foe.from_lane, start_m, self.params.foe_speed_mps, edges
        )
        self._spawned = True
        if foe is not None:
            self.actor_ids.append(foe)
            self.stage.ignore_right_of_way(foe)
            self.stage.set_speed(foe, self.params.foe_speed_mps)


class OppositeVehicleTakingPriority(OppositeVehicleRunningRedLight):
    name = "OppositeVehicleTakingPriority"
    summary = "a car takes the right of way across the ego's path at a junction without lights"
    signalised = False
