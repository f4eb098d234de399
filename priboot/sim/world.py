"""The live world: SUMO through libsumo, with an ego that SUMO's driver or an agent drives.

This is the only module that talks to SUMO. Conventions are converted here, once: SUMO's
front-bumper positions and navigation angles become centre poses and yaw (priboot.map.geometry).

The ego is either
- **sumo-driven** (`EgoDriver.SUMO`): SUMO's own car-following and lane-change models drive it
  along the route (the autopilot, and the human-style drivers of the logs); or
- **externally driven** (`EgoDriver.EXTERNAL`): a kinematic bicycle model integrates the
  agent's command and the world places the ego in SUMO every step ("puppet" pattern) with
  `moveToXY(keepRoute=2)`, its own safety checks and lane changes off, so SUMO traffic reacts
  to it.

The one-step lag of `moveToXY`: SUMO applies the move during the next simulation step, after
the other vehicles have planned that step from the ego's previous pose. The world therefore
integrates the bicycle to t + dt and issues the move *before* stepping SUMO to t + dt: after
`step()` the ego stands exactly at its integrated pose, and traffic has reacted to the ego's
pose at t, i.e. with one step (0.1 s) of reaction delay, well inside human reaction times.
"""

from __future__ import annotations

import contextlib
import math
import sys
import tempfile
from dataclasses import astuple, dataclass, field
from pathlib import Path
from typing import Any

import libsumo
import numpy as np
from libsumo import constants as tc

from logs.errors import PribootError
from logs.frame import ActorClass, Actors, EgoState, Frame, RouteProgress, SignalLinks
from logs.frame import signal_state_from_sumo as _signal_state
from priboot.map.geometry import centre_from_front, front_from_centre, nav_deg_from_yaw, yaw_from_nav_deg
from priboot.map.route_path import RoutePath, build_route_path
from priboot.map.town import Town
from priboot.scenarios.director import ScenarioDirector
from priboot.sim.drivers import DriverProfile
from priboot.sim.population import PopulationDisc, populated_whole
from priboot.sim.routes import Route, validate_route
from priboot.sim.stage import EGO_ID, SumoStage
from priboot.sim.sumo_actors import actors_from_sumo
from priboot.sim.traffic import (
    ACTOR_CLASS_BY_VCLASS,
    CONE_TYPE,
    DENSITIES,
    EGO_TYPE,
    PEDESTRIAN_TYPE,
    VEHICLE_TYPES,
    vtypes_xml,
)
from priboot.sim.vehicle import (  # EgoDriver: re-exported, the world is where callers meet it
    BicycleState,
    Command,
    EgoDriver,
    VehicleParams,
    centre_pose,
    state_from_centre,
    step_bicycle,
)

_ACTOR_VARS = [
    tc.VAR_POSITION,
    tc.VAR_ANGLE,
    tc.VAR_SPEED,
    tc.VAR_LENGTH,
    tc.VAR_WIDTH,
    tc.VAR_TYPE,
    tc.VAR_VEHICLECLASS,
]
_EGO_VARS = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION]
_SPEED_MODE_ALL_CHECKS_OFF = 32
_TYPE_CLASS = {t.id: t.actor_class for t in VEHICLE_TYPES} | {
    PEDESTRIAN_TYPE: ActorClass.PEDESTRIAN, CONE_TYPE: ActorClass.STATIC
}
_TYPE_BLUELIGHT = {t.id for t in VEHICLE_TYPES if t.bluelight}


@dataclass(frozen=True)
class JunctionFoe:
    """A vehicle whose path crosses the ego's at a junction ahead (SUMO's getJunctionFoes):
    distances along each one's route from its front bumper to the conflict area's entry and
    exit; who must yield to whom by SUMO's right of way."""

    foe_id: str
    ego_distance_m: float
    ego_exit_m: float
    foe_distance_m: float
    foe_exit_m: float
    ego_must_yield: bool
    foe_must_yield: bool
    foe_speed_mps: float
    foe_length_m: float


@dataclass(frozen=True)
class NextLink:
    """The ego's next link (junction movement) by SUMO's junction model (getNextLinks): its
    state letter (G g r y u o O M m = s w), and whether SUMO would let a car through now given
    the foes approaching it (`is_open`)."""

    internal_lane_id: str
    state: str
    is_open: bool
    has_foe: bool


@dataclass(frozen=True)
class WorldConfig:
    step_length_s: float = 0.1
    frame_radius_m: float = 60.0  # actors and signal links reported in each Frame
    warmup_s: float = 10.0  # background traffic settles before the ego departs
    lane_change_duration_s: float = 3.0  # SUMO drivers change lane continuously over this time
    top_up_period_s: float = 1.0  # how often the background population is topped up
    spawn_clearance_m: float = 80.0  # new background actors appear at least this far from the ego
    max_insert_wait_s: float = 60.0  # the ego's departure may wait this long for a free spot
    # Background vehicles standing this long are removed: with teleports off, SUMO's junctions
    # can deadlock (a car that entered on a late yellow, an emergency vehicle that ran a red),
    # and a red light never holds a car this long. The ego is never removed.
    stuck_removal_s: float = 90.0
    # A network with more road than this is not populated whole: its background traffic lives on
    # a disc of population_radius_m around the ego (priboot.sim.population). Every synthetic
    # town (4-21 km) and the smaller real networks are populated whole.
    whole_network_max_km: float = 25.0
    population_radius_m: float = 400.0
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    def __post_init__(self) -> None:
        if not 0.01 <= self.step_length_s <= 1.0:
            raise PribootError(f"step_length_s must lie in [0.01, 1.0], got {self.step_length_s}")
        if self.frame_radius_m <= 0:
            raise PribootError("frame_radius_m must be positive")
        if self.warmup_s < 0 or self.lane_change_duration_s < 0:
            raise PribootError("warmup_s and lane_change_duration_s must be >= 0")
        if not self.population_radius_m > self.frame_radius_m:
            raise PribootError(f"population_radius_m must exceed frame_radius_m ({self.frame_radius_m}), "
                               f"got {self.population_radius_m}")  # fmt: skip
        if not self.whole_network_max_km >= 0:
            raise PribootError(f"whole_network_max_km must be >= 0, got {self.whole_network_max_km}")


_active_world: World | None = None
_WARNED_NO_SIDEWALKS: set[str] = set()  # towns whose lack of sidewalks was said (once a process)


def world_is_open() -> bool:
    """Whether this process already runs a World (libsumo allows one)."""
    return _active_world is not None



def _finite_command(command: Any) -> bool:
    try:
        return all(math.isfinite(v) for v in astuple(command))
    except TypeError:  # not a dataclass of numbers
        return False


class World:
    """One SUMO simulation with one ego on one route. Use as a context manager."""

    def __init__(
        self,
        town: Town,
        route: Route,
        driver: EgoDriver = EgoDriver.SUMO,
        config: WorldConfig | None = None,
        profile: DriverProfile | None = None,
    ) -> None:
        global _active_world
        if _active_world is not None:
            raise PribootError(
                "libsumo runs one simulation per process and one World is already open; close it first, "
                "or run worlds in separate processes (multiprocessing, gymnasium AsyncVectorEnv, Ray actors)"
            )
        if route.density not in DENSITIES:
            raise PribootError(f"unknown density {route.density!r}; known: {', '.join(DENSITIES)}")
        validate_route(town, route)
        self.town, self.route, self.driver = town, route, driver
        self.config = config or WorldConfig()
        self.profile = profile or DriverProfile()
        self.path: RoutePath = build_route_path(town, route.edges, route.start_offset_m)
        self.rng = np.random.default_rng(route.seed)
        self.step_count = 0
        self.ego_arrived = False
        self.ego_teleports = 0
        self._progress_m = 0.0
        self._offset_m = 0.0
        self._ego: EgoState | None = None  # as of the last step (_observe_ego)
        self._next_actor = 0
        self._bicycle: BicycleState | None = None
        self._last_ego_yaw: float | None = None
        self._ego_sumo: dict[int, object] = {}  # the ego's subscribed SUMO variables
        self._ego_inserted = False
        self._tmp = tempfile.TemporaryDirectory(prefix="priboot-world-")
        self._tls_ids = sorted(set(town.signal_stop_lines.tls_ids.tolist()))
        self._density = DENSITIES[route.density]
        self._disc = (None if populated_whole(town, self.config.whole_network_max_km) else
                      PopulationDisc(town, self.config.population_radius_m, self.config.spawn_clearance_m))  # fmt: skip
        self._target_vehicles, self._target_pedestrians = self._targets()
        self._spawn_edges = self._spawn_candidates()
        self._spawn_choice: dict[tuple[str, bool], tuple[list[str], list[str]]] = {}  # of this top-up
        self.stage = SumoStage(self.config.step_length_s, lambda: self.time_s)
        self.scenarios = ScenarioDirector(route.scenarios, town, self.path, self.stage)
        _active_world = self
        try:
            self._start()
        except BaseException:
            self.close()
            raise

    # ---- lifecycle ---------------------------------------------------------------------
    def _sumo_args(self) -> list[str]:
        vtypes = Path(self._tmp.name) / "vtypes.add.xml"
        params = self.config.vehicle
        vtypes.write_text(vtypes_xml(params.length_m, params.width_m))
        return [
            "sumo", "-n", str(self.town.path), "--additional-files", str(vtypes),
            "--step-length", str(self.config.step_length_s), "--seed", str(self.route.seed),
            "--time-to-teleport", "-1", "--collision.action", "warn", "--collision.mingap-factor", "0",
            "--collision.check-junctions", "true", "--lanechange.duration", str(self.config.lane_change_duration_s),
            "--pedestrian.model", "striping", "--ignore-route-errors", "true",
            "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
        ]  # fmt: skip

    def _start(self) -> None:
        try:
            libsumo.start(self._sumo_args())
        except libsumo.TraCIException as exc:
            raise PribootError(f"SUMO could not load {self.town.path}: {exc}") from None
        for tls in self._tls_ids:
            libsumo.trafficlight.subscribe(tls, [tc.TL_RED_YELLOW_GREEN_STATE])
        self._populate(initial=True)
        for _ in range(int(round(self.config.warmup_s / self.config.step_length_s))):
            libsumo.simulation.step()
        self._insert_ego()

    def close(self) -> None:
        global _active_world
        if _active_world is self:
            # closing a broken simulation must not mask the error that broke it
            with contextlib.suppress(Exception):
                libsumo.close()
            _active_world = None
        self._tmp.cleanup()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- background traffic --------------------------------------------------------------
    def _spawn_candidates(self) -> dict[str, tuple[list[str], np.ndarray]]:
        """Per vClass (and pedestrians): the edges where it may start, and their start points."""
        town = self.town
        by_class: dict[str, list[str]] = {}
        for edge in sorted(e for e, f in town.edge_function.items() if f == "normal"):
            lanes = [town.lanes[ln] for ln in town.edge_lanes[edge]]
            allowed = set().union(*(lane.allowed for lane in lanes))
            for vclass in {t.vclass for t in VEHICLE_TYPES}:
                if vclass in allowed:
                    by_class.setdefault(vclass, []).append(edge)
            if any(lane.is_sidewalk for lane in lanes):  # people walk on sidewalks, not on roads that allow them
                by_class.setdefault("pedestrian", []).append(edge)
        if "pedestrian" not in by_class and self._target_pedestrians and town.network_hash not in _WARNED_NO_SIDEWALKS:
            _WARNED_NO_SIDEWALKS.add(town.network_hash)
            print(f"priboot: note: {town.name} has no sidewalks: its worlds run without pedestrians", file=sys.stderr)
        return {
            vclass: (edges, np.array([town.lanes[town.edge_lanes[e][0]].shape_m[0] for e in edges]))
            for vclass, edges in by_class.items()
        }

    def _targets(self) -> tuple[int, int]:
        """How many background vehicles and pedestrians the world keeps: the density's per-km
        rates over the whole network, or over the road on the disc around the ego."""
        km = self.town.total_road_length_m / 1000.0 if self._disc is None else self._disc.road_km(self._ego_xy())
        return int(round(self._density.vehicles_per_km * km)), int(round(self._density.pedestrians_per_km * km))

    def _ego_xy(self) -> np.ndarray:
        """Where the ego is (SUMO's front bumper), or will depart before it has."""
        if not self._ego_inserted:
            return self.path.polyline_m[0]
        return np.asarray(self._ego_sumo[tc.VAR_POSITION])

    def _spawn_edges_for(self, vclass: str, initial: bool) -> tuple[list[str], list[str]]:
        """Start edges and destination edges for a new actor. Starts: after the ego departs,
        only those far from it (on a disc-populated network, in the disc's outer half);
        destinations: anywhere, or within the disc. Chosen once a top-up (the ego stands still
        between its actors)."""
        key = (vclass, initial)
        if key not in self._spawn_choice:
            self._spawn_choice[key] = self._choose_spawn_edges(vclass, initial)
        return self._spawn_choice[key]

    def _choose_spawn_edges(self, vclass: str, initial: bool) -> tuple[list[str], list[str]]:
        edges, starts = self._spawn_edges.get(vclass, ([], np.zeros((0, 2))))
        if not edges or (self._disc is None and (initial or not self._ego_inserted)):
            return edges, edges
        xy = self._ego_xy()
        if self._disc is not None:
            inside = self._disc.within(starts, xy)
            destinations = [e for e, ok in zip(edges, inside.tolist(), strict=True) if ok]
            band = inside if initial or not self._ego_inserted else self._disc.spawn_band(starts, xy)
            return [e for e, ok in zip(edges, band.tolist(), strict=True) if ok], destinations
        far = np.sum((starts - xy) ** 2, axis=1) > self.config.spawn_clearance_m**2
        kept = [e for e, ok in zip(edges, far.tolist(), strict=True) if ok] or edges
        return kept, kept

    @staticmethod
    def _trip(rng: np.random.Generator, origins: list[str], destinations: list[str]) -> tuple[str, str] | None:
        """An origin and a different destination edge, or None."""
        if origins is destinations:  # the whole network's draw (so its worlds stay as they were)
            if len(origins) < 2:
                return None
            a, b = (origins[i] for i in rng.choice(len(origins), 2, replace=False))
            return a, b
        if not origins or not destinations:
            return None
        a, b = origins[int(rng.integers(len(origins)))], destinations[int(rng.integers(len(destinations)))]
        return (a, b) if a != b else None

    def _add_vehicle(self, initial: bool) -> None:
        shares = np.array([t.share for t in VEHICLE_TYPES])
        vtype = VEHICLE_TYPES[int(self.rng.choice(len(VEHICLE_TYPES), p=shares / shares.sum()))]
        origins, destinations = self._spawn_edges_for(vtype.vclass, initial)
        if len(origins) < 2:
            return
        for _ in range(5):
            trip = self._trip(self.rng, origins, destinations)
            if trip is None:
                continue
            a, b = trip
            found = libsumo.simulation.findRoute(a, b, vType=vtype.id)
            if found.edges:
                break
        else:
            return
        vid = f"v{self._next_actor}"
        self._next_actor += 1
        try:
            libsumo.route.add(f"r_{vid}", found.edges)
            libsumo.vehicle.add(
                vid, f"r_{vid}", typeID=vtype.id, depart="now",
                departPos="random" if initial else "base", departLane="best", departSpeed="max" if initial else "0",
            )  # fmt: skip
        except libsumo.TraCIException:  # SUMO refuses this trip (a lane too short to depart on): skip it
            return

    def _add_pedestrian(self, initial: bool) -> None:
        origins, destinations = self._spawn_edges_for("pedestrian", initial)
        trip = self._trip(self.rng, origins, destinations)
        if trip is None:
            return
        a, b = trip
        stages = libsumo.simulation.findIntermodalRoute(a, b, modes="", vType=PEDESTRIAN_TYPE)
        if not stages:
            return
        pid = f"p{self._next_actor}"
        self._next_actor += 1
        # SUMO places a person along the edge; lanes of one edge differ in length in real networks
        length = min(self.town.lanes[ln].length_m for ln in self.town.edge_lanes[a])
        position = float(self.rng.uniform(0.0, max(0.0, length - 0.1)))
        try:
            libsumo.person.add(pid, a, pos=position, depart=-3, typeID=PEDESTRIAN_TYPE)
            for stage in stages:
                libsumo.person.appendStage(pid, stage)
        except libsumo.TraCIException:  # SUMO refuses this walk (an odd edge): try another at the next top-up
            with contextlib.suppress(libsumo.TraCIException):
                libsumo.person.remove(pid)

    def _remove_stuck(self) -> None:
        for vid in libsumo.vehicle.getIDList():
            if vid == EGO_ID or vid in self.stage.actor_ids:  # a scenario's broken-down car stands on purpose
                continue
            if libsumo.vehicle.getWaitingTime(vid) >= self.config.stuck_removal_s:
                libsumo.vehicle.remove(vid)

    def _remove_left_behind(self) -> None:
        """On a disc-populated network: remove the background actors the ego has left behind."""
        assert self._disc is not None
        xy = self._ego_xy()
        keep = {EGO_ID, *self.stage.actor_ids}
        vehicles = [v for v in libsumo.vehicle.getIDList() if v not in keep]
        far = self._disc.left_behind(np.array([libsumo.vehicle.getPosition(v) for v in vehicles]).reshape(-1, 2), xy)
        for vid in (v for v, gone in zip(vehicles, far.tolist(), strict=True) if gone):
            libsumo.vehicle.remove(vid)
        people = [p for p in libsumo.person.getIDList() if p not in keep]
        far = self._disc.left_behind(np.array([libsumo.person.getPosition(p) for p in people]).reshape(-1, 2), xy)
        for pid in (p for p, gone in zip(people, far.tolist(), strict=True) if gone):
            libsumo.person.remove(pid)

    def _populate(self, initial: bool) -> None:
        self._spawn_choice.clear()
        if self._disc is not None:
            if self._ego_inserted:
                self._remove_left_behind()
            self._target_vehicles, self._target_pedestrians = self._targets()
        vehicles = libsumo.vehicle.getIDCount() + len(libsumo.simulation.getPendingVehicles())
        vehicles -= int(self._ego_inserted)
        for _ in range(max(0, self._target_vehicles - vehicles)):
            self._add_vehicle(initial)
        for _ in range(max(0, self._target_pedestrians - libsumo.person.getIDCount())):
            self._add_pedestrian(initial)

    # ---- the ego -----------------------------------------------------------------------
    def _insert_ego(self) -> None:
        lane_index = int(self.path.lane_ids[0].rsplit("_", 1)[1])
        libsumo.route.add("ego_route", self._sumo_ego_edges())
        libsumo.vehicle.add(
            EGO_ID, "ego_route", typeID=EGO_TYPE, depart="now", departPos=f"{self.path.start_m:.2f}",
            departLane=str(lane_index), departSpeed="0",
        )  # fmt: skip
        self._apply_profile()
        for _ in range(int(self.config.max_insert_wait_s / self.config.step_length_s)):
            libsumo.simulation.step()
            if EGO_ID in libsumo.vehicle.getIDList():
                break
        else:
            raise PribootError(
                f"route {self.route.id!r}: the ego could not depart within {self.config.max_insert_wait_s:.0f} s"
            )
        libsumo.vehicle.subscribe(EGO_ID, _EGO_VARS)
        libsumo.vehicle.subscribeContext(EGO_ID, tc.CMD_GET_VEHICLE_VARIABLE, self.config.frame_radius_m, _ACTOR_VARS)
        libsumo.vehicle.subscribeContext(EGO_ID, tc.CMD_GET_PERSON_VARIABLE, self.config.frame_radius_m, _ACTOR_VARS)
        libsumo.simulation.step()  # fills the subscriptions
        self._ego_inserted = True
        self._read_ego()
        if self.driver is EgoDriver.EXTERNAL:
            libsumo.vehicle.setSpeedMode(EGO_ID, _SPEED_MODE_ALL_CHECKS_OFF)
            libsumo.vehicle.setLaneChangeMode(EGO_ID, 0)
            x, y, yaw = self._sumo_ego_centre()
            self._bicycle = state_from_centre(self.config.vehicle, x, y, yaw, float(self._ego_sumo[tc.VAR_SPEED]))
        self._progress_m = self.path.project(np.array(self._sumo_ego_centre()[:2]), None)[0]
        self._observe_ego()
        self.scenarios.update(self._ego, self._progress_m)

    def _observe_ego(self) -> None:
        """The ego's state and its progress along the route, once per step: what `frame` reports
        (the progress is tracked from step to step, so reading a frame changes nothing)."""
        self._ego = self._ego_state()
        self._progress_m, self._offset_m = self.path.project(np.array([self._ego.x_m, self._ego.y_m]), self._progress_m)

    def _sumo_ego_edges(self) -> list[str]:
        """The route plus one edge beyond it, so that SUMO does not take the ego off at the end
        of the last edge before the ego's centre has reached the goal (99 % of the route)."""
        edges = list(self.route.edges)
        beyond = self.town.successors.get(edges[-1], {})
        if beyond:
            straight = [e for e, d in sorted(beyond.items()) if d == "s"]
            edges.append(straight[0] if straight else sorted(beyond)[0])
        return edges

    def _apply_profile(self) -> None:
        p, vehicle = self.profile, libsumo.vehicle
        vehicle.setImperfection(EGO_ID, p.sigma)
        vehicle.setSpeedFactor(EGO_ID, p.speed_factor)
        vehicle.setTau(EGO_ID, p.tau_s)
        vehicle.setAccel(EGO_ID, p.accel_mps2)
        vehicle.setDecel(EGO_ID, p.decel_mps2)
        vehicle.setActionStepLength(EGO_ID, p.action_step_s)
        vehicle.setParameter(EGO_ID, "laneChangeModel.lcAssertive", str(p.lc_assertive))
        vehicle.setParameter(EGO_ID, "laneChangeModel.lcSpeedGain", str(p.lc_speed_gain))

    def _read_ego(self) -> None:
        result = libsumo.vehicle.getSubscriptionResults(EGO_ID)
        if result:
            self._ego_sumo = dict(result)

    def _sumo_ego_centre(self) -> tuple[float, float, float]:
        fx, fy = self._ego_sumo[tc.VAR_POSITION]
        yaw = float(yaw_from_nav_deg(self._ego_sumo[tc.VAR_ANGLE]))
        x, y = centre_from_front(fx, fy, yaw, self.config.vehicle.length_m)
        return float(x), float(y), yaw

    @property
    def time_s(self) -> float:
        return self.step_count * self.config.step_length_s

    # ---- stepping ----------------------------------------------------------------------
    def step(self, command: Command | None = None) -> None:
        """Advance one step. EXTERNAL needs a command; SUMO ignores it."""
        if self.ego_arrived:
            raise PribootError("the ego has already arrived at the end of its route")
        dt = self.config.step_length_s
        if self.driver is EgoDriver.EXTERNAL:
            if command is None:
                raise PribootError("an externally driven ego needs a command every step")
            if not _finite_command(command):
                raise PribootError(f"step {self.step_count}: the command {command} is not finite numbers; the ego is "
                                   "never driven by NaN (max(low, min(high, nan)) is full lock)")  # fmt: skip
            assert self._bicycle is not None
            self._last_ego_yaw = self._bicycle.yaw_rad
            self._bicycle = step_bicycle(self.config.vehicle, self._bicycle, command, dt)
            x, y, yaw = centre_pose(self.config.vehicle, self._bicycle)
            fx, fy = front_from_centre(x, y, yaw, self.config.vehicle.length_m)
            libsumo.vehicle.moveToXY(EGO_ID, "", -1, fx, fy, nav_deg_from_yaw(yaw), keepRoute=2)
            libsumo.vehicle.setPreviousSpeed(EGO_ID, max(0.0, self._bicycle.speed_mps))
        else:
            self._last_ego_yaw = self._sumo_ego_centre()[2]
        libsumo.simulation.step()
        self.step_count += 1
        self.stage.settle_departures()
        if EGO_ID in libsumo.simulation.getStartingTeleportIDList():
            self.ego_teleports += 1
        if EGO_ID in libsumo.simulation.getArrivedIDList():
            self.ego_arrived = True
            return
        self._read_ego()
        self._observe_ego()
        self.scenarios.update(self._ego, self._progress_m)
        if self.step_count % max(1, int(round(self.config.top_up_period_s / dt))) == 0:
            self._remove_stuck()
            self._populate(initial=False)

    def abandon_scenario(self, index: int) -> None:
        """The scorer timed scenario `index` out: its actors are removed so the route goes on."""
        self.scenarios.abandon(index)

    # ---- the ego's driver model, as functions ---------------------------------------------
    def follow_speed_mps(
        self, speed_mps: float, gap_m: float, leader_speed_mps: float, leader_decel_mps2: float
    ) -> float:
        """The speed SUMO's car-following model (the ego's, with its profile) would choose next
        step behind a leader `gap_m` ahead (bumper to bumper, minus the minimum gap)."""
        return float(libsumo.vehicle.getFollowSpeed(EGO_ID, speed_mps, gap_m, leader_speed_mps, leader_decel_mps2))

    def stop_speed_mps(self, speed_mps: float, gap_m: float) -> float:
        """The speed the ego's car-following model would choose next step to stop `gap_m` ahead."""
        return float(libsumo.vehicle.getStopSpeed(EGO_ID, speed_mps, gap_m))

    def junction_foes(self, distance_m: float) -> list[JunctionFoe]:
        """Vehicles whose path crosses the ego's within `distance_m` ahead on its route, with
        SUMO's right of way between the two (its junction model's link foes and approaching
        vehicles). Privileged: for the labeller, never for the scorer."""
        foes = []
        for foe_id, ego_d, foe_d, ego_exit, foe_exit, _, _, ego_yields, foe_yields in libsumo.vehicle.getJunctionFoes(
            EGO_ID, distance_m
        ):
            if foe_id == EGO_ID:
                continue
            try:
                speed, length = libsumo.vehicle.getSpeed(foe_id), libsumo.vehicle.getLength(foe_id)
            except libsumo.TraCIException:  # left the simulation this step
                continue
            foes.append(JunctionFoe(foe_id, ego_d, ego_exit, foe_d, foe_exit, ego_yields, foe_yields, speed, length))
        return foes

    def lanes_ahead_m(self, vehicle_id: str) -> np.ndarray | None:
        """(K, 2) where a background vehicle's lanes take it, from its front bumper: the rest of
        its lane, the junction lanes of its next link and the lane after. Privileged: for the
        labeller's forecasts. None when it has left or its lanes are not the town's."""
        try:
            lane_id, position = libsumo.vehicle.getLaneID(vehicle_id), libsumo.vehicle.getLanePosition(vehicle_id)
            links = libsumo.vehicle.getNextLinks(vehicle_id)
        except libsumo.TraCIException:
            return None
        lanes = self.town.lanes
        if lane_id not in lanes:
            return None
        shape = lanes[lane_id].shape_m
        sequence = [_polyline_from(shape, position)]
        if links:
            to_lane, via = links[0][0], links[0][4]
            vias = next((c.via_lanes for c in self.town.connections_from(lanes[lane_id].edge_id)
                         if c.from_lane == lane_id and c.to_lane == to_lane), (via,) if via else ())  # fmt: skip
            sequence += [lanes[v].shape_m for v in vias if v in lanes and v != lane_id]
            if to_lane in lanes:
                sequence.append(lanes[to_lane].shape_m)
        points = np.vstack(sequence)
        keep = np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > 1e-3])
        points = points[keep]
        return points if len(points) >= 2 else None

    def next_link(self) -> NextLink | None:
        """The first link ahead of the ego on its route by SUMO's right of way, if any."""
        links = libsumo.vehicle.getNextLinks(EGO_ID)
        if not links:
            return None
        _, _, is_open, has_foe, internal, state, _, _ = links[0]
        return NextLink(internal, state, bool(is_open), bool(has_foe))

    # ---- observing ---------------------------------------------------------------------
    def _ego_state(self) -> EgoState:
        params, dt = self.config.vehicle, self.config.step_length_s
        if self.driver is EgoDriver.EXTERNAL and self._bicycle is not None:
            x, y, yaw = centre_pose(params, self._bicycle)
            b = self._bicycle
            return EgoState(
                x, y, yaw, b.speed_mps, b.accel_mps2, b.yaw_rate_radps, b.steer_rad, params.length_m, params.width_m
            )
        x, y, yaw = self._sumo_ego_centre()
        speed = float(self._ego_sumo[tc.VAR_SPEED])
        previous = self._last_ego_yaw if self._last_ego_yaw is not None else yaw
        yaw_rate = math.remainder(yaw - previous, 2 * math.pi) / dt
        steer = math.atan(params.wheelbase_m * yaw_rate / speed) if speed > 0.5 else 0.0
        steer = max(-params.max_steer_rad, min(params.max_steer_rad, steer))
        accel = float(self._ego_sumo[tc.VAR_ACCELERATION])
        return EgoState(x, y, yaw, speed, accel, yaw_rate, steer, params.length_m, params.width_m)

    def _actors(self) -> Actors:
        context = libsumo.vehicle.getContextSubscriptionResults(EGO_ID)
        # libsumo reports a person's type-level variables (length, width, class) under the
        # type's id rather than the person's: rows without a position are those.
        type_rows = {k: v for k, v in context.items() if tc.VAR_POSITION not in v}
        rows = [(k, v) for k, v in sorted(context.items()) if k != EGO_ID and tc.VAR_POSITION in v]
        rows = [(k, {**type_rows.get(v.get(tc.VAR_TYPE, ""), {}), **v}) for k, v in rows]
        rows += self._parked_rows({k for k, _ in rows})
        if not rows:
            return Actors.empty()
        numbers = np.array(
            [
                (
                    *v[tc.VAR_POSITION],
                    v[tc.VAR_ANGLE],
                    v[tc.VAR_SPEED],
                    v.get(tc.VAR_LENGTH, 0.3),
                    v.get(tc.VAR_WIDTH, 0.5),
                )
                for _, v in rows
            ],
            float,
        )
        moved = self.stage.person_motion  # a scenario's pedestrians: SUMO does not know how they move
        for i, (actor_id, _) in enumerate(rows if moved else ()):
            if actor_id in moved:
                numbers[i, 3], numbers[i, 2] = moved[actor_id]
        types = [v.get(tc.VAR_TYPE, "") for _, v in rows]
        classes = [
            _TYPE_CLASS.get(t, ACTOR_CLASS_BY_VCLASS.get(v.get(tc.VAR_VEHICLECLASS, ""), ActorClass.CAR))
            for t, (_, v) in zip(types, rows, strict=True)
        ]
        return actors_from_sumo(
            [k for k, _ in rows],
            numbers[:, :2],
            numbers[:, 2],
            numbers[:, 3],
            numbers[:, 4:6],
            np.array(classes, np.uint8),
            np.array([t in _TYPE_BLUELIGHT for t in types], bool),
        )

    def _parked_rows(self, in_sumo: set[str]) -> list[tuple[str, dict[int, Any]]]:
        """A scenario's parked cars within the Frame's radius, as rows like SUMO's (one that SUMO
        has just inserted is SUMO's row)."""
        ego, radius = self._ego, self.config.frame_radius_m
        rows = []
        for car_id, (fx, fy, angle, length, width) in sorted(self.stage.parked.items()):
            if car_id not in in_sumo and ego is not None and math.hypot(fx - ego.x_m, fy - ego.y_m) <= radius:
                values = {tc.VAR_POSITION: (fx, fy), tc.VAR_ANGLE: angle, tc.VAR_SPEED: 0.0}
                rows.append((car_id, {**values, tc.VAR_LENGTH: length, tc.VAR_WIDTH: width, tc.VAR_TYPE: ""}))
        return rows

    def _signals(self, ego_xy: np.ndarray) -> SignalLinks:
        near = self.town.signal_links_near(ego_xy, self.config.frame_radius_m)
        if not len(near):
            return SignalLinks.empty()
        lines = self.town.signal_stop_lines
        states = libsumo.trafficlight.getAllSubscriptionResults()
        tls_ids = lines.tls_ids[near]
        link = lines.link_index[near]
        codes = np.array(
            [
                _signal_state(states[t][tc.TL_RED_YELLOW_GREEN_STATE][i])
                for t, i in zip(tls_ids.tolist(), link.tolist(), strict=True)
            ],
            np.uint8,
        )
        return SignalLinks(tls_ids=tls_ids, link_index=link.astype(np.int32), state=codes)

    def frame(self) -> Frame:
        """The world now, as a Frame."""
        if self.ego_arrived:
            raise PribootError("the ego has arrived; there is no further frame")
        ego = self._ego
        assert ego is not None  # observed when the ego was inserted, then every step
        return Frame(
            step=self.step_count,
            time_s=round(self.time_s, 6),
            ego=ego,
            actors=self._actors(),
            signals=self._signals(np.array([ego.x_m, ego.y_m])),
            route=RouteProgress(self._progress_m, self.path.length_m, self._offset_m),
        )


def _polyline_from(shape_m: np.ndarray, distance_m: float) -> np.ndarray:
    """The part of a polyline from `distance_m` along it to its end."""
    seg = np.diff(shape_m, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(seg[:, 0], seg[:, 1]))])
    d = min(max(distance_m, 0.0), float(cum[-1]))
    i = min(int(np.searchsorted(cum, d, side="right")) - 1, len(seg) - 1)
    t = (d - cum[i]) / max(float(cum[i + 1] - cum[i]), 1e-9)
    return np.vstack([shape_m[i] + t * seg[i], shape_m[i + 1 :]])
