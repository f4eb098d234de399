"""ParkingExit (LB2.0's ParkingExit mirrored, as in its ParkingCutIn): a car parked at the kerb
pulls out into the ego's lane just in front of it.

The car stands at the kerb beside the ego's lane (the edge's rightmost car lane), `distance_m`
past the trigger, from the drive's start: a parked car is in the Frames (the BEV draws it, and
hitting it is a vehicle collision) but not in SUMO's traffic, which passes it as it passes any
kerbside car. Once the ego is within `exit_gap_m` of it, or `exit_ttc_s` at its speed, the car
pulls out over `exit_s`: forward from standstill at `exit_accel_mps2`, easing sideways into the
lane (scripted, as SUMO drives no manoeuvre out of a kerbside space); from then on SUMO's driver
drives it along the ego's route. The ego yields: brakes behind it and follows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from logs.frame import EgoState
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.scenarios.base import ScenarioKind, lane_at, route_edges_from, scan_trigger_points, straight_stretch

CAR_LENGTH_M = 4.5
CAR_WIDTH_M = 1.8
KERB_GAP_M = 0.3  # from the lane's edge to the parked car's side
APPROACH_M = 25.0  # straight lane before the parked car: the ego sees it there, settled after any junction
BEYOND_M = 30.0  # and past it: the car merges in and drives off before the next junction
FOLLOW_M = 20.0  # past the parked car's front to the clearing: the ego has followed it a while
MAX_YAW_RAD = math.radians(30.0)  # the car turns out of the space at most this far from the lane
ROOM_M = 3.0  # kept free of background traffic around the space when the car pulls out


def _pose_on(town: Town, lane_id: str, position_m: float, right_m: float) -> tuple[float, float, float]:
    """(x, y, heading) `right_m` to the right of `lane_id`'s centre, `position_m` along it."""
    shape = town.lanes[lane_id].shape_m
    seg = np.diff(shape, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    d = min(max(position_m, 0.0), float(cum[-1]))
    i = min(int(np.searchsorted(cum, d, side="right")) - 1, len(seg) - 1)
    t = (d - cum[i]) / max(float(cum[i + 1] - cum[i]), 1e-9)
    x, y = shape[i] + t * seg[i]
    heading = math.atan2(seg[i, 1], seg[i, 0])
    return x + right_m * math.sin(heading), y - right_m * math.cos(heading), heading


def _is_kerb_lane(town: Town, lane_id: str) -> bool:
    """Whether `lane_id` is its edge's rightmost car lane (SUMO numbers lanes from the right)."""
    lanes = [ln for ln in town.edge_lanes[town.lanes[lane_id].edge_id] if "passenger" in town.lanes[ln].allowed]
    return bool(lanes) and lanes[0] == lane_id


class ParkingExit(ScenarioKind):
    name = "ParkingExit"
    aliases = ("ParkingExitMirrored",)
    summary = "a car parked at the kerb pulls out into the ego's lane in front of it"
    timeout_s = 60.0
    static = True  # parked from the drive's start: the ego sees it as it comes

    @dataclass(frozen=True)
    class Params:
        distance_m: float = 45.0  # from the trigger to the parked car's front bumper
        exit_gap_m: float = 20.0  # the ego's front this near the car's rear: it pulls out
        exit_ttc_s: float = 3.5  # or this near in time at the ego's speed
        exit_s: float = 3.0  # from the kerb into the lane
        exit_accel_mps2: float = 1.5

    @classmethod
    def clear_after_m(cls, params: Params) -> float:
        return params.distance_m + FOLLOW_M

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Params) -> list[float]:
        def fits(progress: float) -> bool:
            front = progress + params.distance_m
            place = lane_at(town, path, front)
            return (place is not None and _is_kerb_lane(town, place[0])
                    and straight_stretch(town, path, front, APPROACH_M + CAR_LENGTH_M, BEYOND_M))  # fmt: skip

        return scan_trigger_points(path, cls.clear_after_m(params), fits)

    def start(self, ego: EgoState, progress_m: float) -> None:
        self._exit_started_s: float | None = None
        self._handed_over = False
        place = lane_at(self.town, self.path, self.spec.trigger_m + self.params.distance_m)
        if place is None:
            return
        self._lane_id, self._front_m = place
        self._kerb_right_m = 0.5 * self.town.lanes[self._lane_id].width_m + KERB_GAP_M + 0.5 * CAR_WIDTH_M
        x, y, heading = _pose_on(self.town, self._lane_id, self._front_m - 0.5 * CAR_LENGTH_M, self._kerb_right_m)
        car = self.stage.add_parked_car(self.actor_name("car"), x, y, heading, CAR_LENGTH_M, CAR_WIDTH_M)
        self.actor_ids.append(car)

    def update(self, ego: EgoState, progress_m: float) -> None:
        if not self.actor_ids or self._handed_over:
            return
        car = self.actor_ids[0]
        if self._exit_started_s is None:
            gap = self.spec.trigger_m + self.params.distance_m - CAR_LENGTH_M - (progress_m + 0.5 * ego.length_m)
            if gap > self.params.exit_gap_m and gap > ego.speed_mps * self.params.exit_ttc_s:
                return
            self.stage.make_room(self._lane_id, self._front_m - CAR_LENGTH_M - ROOM_M, self._front_m + BEYOND_M)
            edges = route_edges_from(self.town, self.path, self._lane_id)
            if not self.stage.unpark(car, self._lane_id, self._front_m, edges):
                return  # SUMO has no room in the lane this step: it waits at the kerb
            self._exit_started_s = self.stage.time_s
        t = self.stage.time_s - self._exit_started_s + self.stage.step_length_s  # the pose next step
        p = self.params
        t_clamped = min(t, p.exit_s)
        along_m = 0.5 * p.exit_accel_mps2 * t_clamped**2
        speed_along = p.exit_accel_mps2 * t_clamped
        phase = math.pi * t_clamped / p.exit_s
        right_m = 0.5 * self._kerb_right_m * (1.0 + math.cos(phase))
        speed_in = 0.5 * self._kerb_right_m * math.pi / p.exit_s * math.sin(phase)
        turn = min(math.atan2(speed_in, max(speed_along, 1e-3)), MAX_YAW_RAD)
        front_m = self._front_m + along_m
        x, y, heading = _pose_on(self.town, self._lane_id, front_m - 0.5 * CAR_LENGTH_M, right_m)
        speed = math.hypot(speed_along, speed_in)
        if t >= p.exit_s:
            self._handed_over = True
            self.stage.release(car, speed_along)
        else:
            self.stage.drive_to(car, x, y, heading + turn, speed, CAR_LENGTH_M)
