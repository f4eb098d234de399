"""The scenarios' stage: the few SUMO calls scenario kinds make (priboot.scenarios.base.Stage),
here so that the world's room stays the one that talks to SUMO."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence

import libsumo

from priboot.map.geometry import front_from_centre, nav_deg_from_yaw
from priboot.sim.traffic import CONE_TYPE, PEDESTRIAN_TYPE

SCENARIO_VEHICLE_TYPE = "car"  # vTypes of priboot.sim.traffic
EMERGENCY_VEHICLE_TYPE = "emergency"
EGO_ID = "ego"  # the ego's SUMO id (priboot.sim.world re-exports it)
_SPEED_MODE_KEEP_LEADER_ONLY = 7  # safe speed, accel and decel limits; no red lights, no right of way
_SPEED_MODE_NONE = 0


class SumoStage:
    def __init__(self, step_length_s: float, clock_s: Callable[[], float]) -> None:
        self.step_length_s = step_length_s
        self._clock_s = clock_s
        self.actor_ids: set[str] = set()
        self.held_ids: set[str] = set()  # standing for good (broken-down cars): obstacles to pass
        # SUMO reports a person moved by moveToXY as standing, facing anywhere: the stage keeps
        # what it commanded (speed, navigation angle) for the world's Frames
        self.person_motion: dict[str, tuple[float, float]] = {}
        self._person_xy: dict[str, tuple[float, float]] = {}
        # parked cars, off SUMO's lanes and out of its traffic: (front x, y, navigation angle,
        # length, width) for the world's Frames
        self.parked: dict[str, tuple[float, float, float, float, float]] = {}
        self._routes = 0
        # cars whose speed is capped until SUMO inserts them (add_vehicle): their own max speed
        self._insertion_caps: dict[str, float] = {}

    @property
    def time_s(self) -> float:
        return self._clock_s()

    def add_vehicle(
        self,
        name: str,
        lane_id: str,
        position_m: float,
        speed_mps: float,
        route_edges: Sequence[str] = (),
        emergency: bool = False,
        type_id: str = SCENARIO_VEHICLE_TYPE,
        slower_where_unsafe: bool = False,
    ) -> str | None:
        """A scenario's car, departing now at `speed_mps`. At a given speed SUMO drops a car for
        good where it could not brake for a junction ahead; `slower_where_unsafe` departs it at
        SUMO's fastest safe speed there instead, capped at `speed_mps` until it is inserted."""
        type_id = EMERGENCY_VEHICLE_TYPE if emergency else type_id
        edge, index = lane_id.rsplit("_", 1)
        route_id = f"r_{name}_{self._routes}"
        self._routes += 1
        capped = slower_where_unsafe and speed_mps > 0.0
        try:
            libsumo.route.add(route_id, list(route_edges) or [edge])
            libsumo.vehicle.add(
                name, route_id, typeID=type_id, depart="now", departLane=index, departPos=f"{max(position_m, 0.1):.2f}",
                departSpeed="max" if capped else f"{max(speed_mps, 0.0):.2f}",
            )  # fmt: skip
            if capped:
                self._insertion_caps[name] = libsumo.vehicletype.getMaxSpeed(type_id)
                libsumo.vehicle.setMaxSpeed(name, speed_mps)
        except libsumo.TraCIException:
            return None
        self.actor_ids.add(name)
        return name

    def settle_departures(self) -> None:
        """After a simulation step: the cars SUMO has just inserted get their own max speed back."""
        if self._insertion_caps:
            for vehicle_id in set(libsumo.simulation.getDepartedIDList()) & self._insertion_caps.keys():
                with contextlib.suppress(libsumo.TraCIException):
                    libsumo.vehicle.setMaxSpeed(vehicle_id, self._insertion_caps.pop(vehicle_id))

    def add_cone(self, name: str, lane_id: str, position_m: float) -> str | None:
        cone = self.add_vehicle(name, lane_id, position_m, 0.0, type_id=CONE_TYPE)
        if cone is not None:
            self.hold(cone)
        return cone

    def hold(self, vehicle_id: str) -> None:
        self.held_ids.add(vehicle_id)
        with contextlib.suppress(libsumo.TraCIException):
            libsumo.vehicle.setSpeedMode(vehicle_id, _SPEED_MODE_NONE)
            libsumo.vehicle.setSpeed(vehicle_id, 0.0)
            libsumo.vehicle.setLaneChangeMode(vehicle_id, 0)

    def add_parked_car(self, name: str, x_m: float, y_m: float, yaw_rad: float, length_m: float, width_m: float) -> str:
        fx, fy = (float(v) for v in front_from_centre(x_m, y_m, yaw_rad, length_m))
        self.parked[name] = (fx, fy, float(nav_deg_from_yaw(yaw_rad)), length_m, width_m)
        self.actor_ids.add(name)
        return name

    def unpark(self, vehicle_id: str, lane_id: str, position_m: float, route_edges: Sequence[str]) -> bool:
        # the parked car stays in the Frames until SUMO has inserted it (next step)
        return self.add_vehicle(vehicle_id, lane_id, position_m, 0.0, route_edges) is not None

    def drive_to(
        self, vehicle_id: str, x_m: float, y_m: float, yaw_rad: float, speed_mps: float, length_m: float
    ) -> None:
        fx, fy = (float(v) for v in front_from_centre(x_m, y_m, yaw_rad, length_m))
        with contextlib.suppress(libsumo.TraCIException):
            libsumo.vehicle.moveToXY(vehicle_id, "", -1, fx, fy, nav_deg_from_yaw(yaw_rad), keepRoute=2)
            libsumo.vehicle.setPreviousSpeed(vehicle_id, max(0.0, speed_mps))
        if vehicle_id in self.parked and self.vehicle_lane_position(vehicle_id) is not None:
            del self.parked[vehicle_id]  # on SUMO's road now: its Frames row is SUMO's

    def release(self, vehicle_id: str, speed_mps: float) -> None:
        self.parked.pop(vehicle_id, None)
        with contextlib.suppress(libsumo.TraCIException):
            libsumo.vehicle.setPreviousSpeed(vehicle_id, max(0.0, speed_mps))

    def set_speed(self, vehicle_id: str, speed_mps: float, decel_mps2: float | None = None) -> None:
        with contextlib.suppress(libsumo.TraCIException):
            if decel_mps2 is not None:
                libsumo.vehicle.setDecel(vehicle_id, decel_mps2)
                libsumo.vehicle.setEmergencyDecel(vehicle_id, max(decel_mps2, 9.0))
            libsumo.vehicle.setSpeed(vehicle_id, speed_mps)

    def change_lane(self, vehicle_id: str, lane_index: int, duration_s: float) -> None:
        with contextlib.suppress(libsumo.TraCIException):
            libsumo.vehicle.setLaneChangeMode(vehicle_id, 0)  # TraCI's request, without safety checks
            libsumo.vehicle.changeLane(vehicle_id, lane_index, duration_s)

    def ignore_right_of_way(self, vehicle_id: str) -> None:
        with contextlib.suppress(libsumo.TraCIException):
            libsumo.vehicle.setSpeedMode(vehicle_id, _SPEED_MODE_KEEP_LEADER_ONLY)
            libsumo.vehicle.setParameter(vehicle_id, "junctionModel.ignoreIDs", "ego")
            libsumo.vehicle.setLaneChangeMode(vehicle_id, 0)

    def add_person(self, name: str, x_m: float, y_m: float, yaw_rad: float) -> str | None:
        try:
            edge, position, _ = libsumo.simulation.convertRoad(x_m, y_m, isGeo=False, vClass="pedestrian")
            libsumo.person.add(name, edge, pos=max(position, 0.0), depart=-3, typeID=PEDESTRIAN_TYPE)
            libsumo.person.appendWaitingStage(name, 10_000.0)
        except libsumo.TraCIException:
            return None
        self.actor_ids.add(name)
        self.move_person(name, x_m, y_m, yaw_rad)
        return name

    def move_person(self, person_id: str, x_m: float, y_m: float, yaw_rad: float) -> None:
        last = self._person_xy.get(person_id, (x_m, y_m))
        speed_mps = math.hypot(x_m - last[0], y_m - last[1]) / self.step_length_s
        angle_deg = float(nav_deg_from_yaw(yaw_rad))
        self._person_xy[person_id] = (x_m, y_m)
        self.person_motion[person_id] = (speed_mps, angle_deg)
        with contextlib.suppress(libsumo.TraCIException):
            libsumo.person.moveToXY(person_id, "", x_m, y_m, angle_deg, keepRoute=2)

    def move_along(self, vehicle_id: str, lane_id: str, position_m: float) -> None:
        with contextlib.suppress(libsumo.TraCIException):
            libsumo.vehicle.moveTo(vehicle_id, lane_id, position_m)

    def vehicle_lane_position(self, vehicle_id: str) -> tuple[str, float] | None:
        try:
            return libsumo.vehicle.getLaneID(vehicle_id), libsumo.vehicle.getLanePosition(vehicle_id)
        except libsumo.TraCIException:
            return None

    def vehicle_speed_mps(self, vehicle_id: str) -> float:
        try:
            return float(libsumo.vehicle.getSpeed(vehicle_id))
        except libsumo.TraCIException:
            return 0.0

    def clear_standing_on(self, lane_ids: Sequence[str]) -> None:
        with contextlib.suppress(libsumo.TraCIException):
            for lane_id in lane_ids:
                for other in libsumo.lane.getLastStepVehicleIDs(lane_id):
                    if other != EGO_ID and other not in self.actor_ids and libsumo.vehicle.getSpeed(other) < 0.1:
                        libsumo.vehicle.remove(other)

    def make_room(self, lane_id: str, from_m: float, to_m: float) -> None:
        with contextlib.suppress(libsumo.TraCIException):
            for other in libsumo.lane.getLastStepVehicleIDs(lane_id):
                if other == EGO_ID or other in self.actor_ids:
                    continue
                front_m = libsumo.vehicle.getLanePosition(other)
                rear_m = front_m - libsumo.vehicle.getLength(other) - libsumo.vehicle.getMinGap(other)
                if rear_m < to_m and front_m > from_m:
                    libsumo.vehicle.remove(other)

    def clear_queue_behind(self, vehicle_id: str, within_m: float) -> None:
        # every lane of the car's edge: a queue may stand in the next lane too (SUMO's getFollower
        # sees the car's own lane only)
        with contextlib.suppress(libsumo.TraCIException):
            edge, position_m = libsumo.vehicle.getRoadID(vehicle_id), libsumo.vehicle.getLanePosition(vehicle_id)
            for other in libsumo.edge.getLastStepVehicleIDs(edge):
                if other == EGO_ID or other in self.actor_ids:
                    continue
                behind_m = position_m - libsumo.vehicle.getLanePosition(other)
                if 0.0 < behind_m <= within_m and libsumo.vehicle.getSpeed(other) < 0.1:
                    libsumo.vehicle.remove(other)

    def remove(self, actor_id: str) -> None:
        self.parked.pop(actor_id, None)
        with contextlib.suppress(libsumo.TraCIException):
            if actor_id in libsumo.person.getIDList():
                libsumo.person.remove(actor_id)
            else:
                libsumo.vehicle.remove(actor_id)
        self.actor_ids.discard(actor_id)
        self.held_ids.discard(actor_id)
        self._insertion_caps.pop(actor_id, None)
        self.person_motion.pop(actor_id, None)
        self._person_xy.pop(actor_id, None)
