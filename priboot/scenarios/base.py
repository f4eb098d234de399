"""What every scenario kind shares: the spec a route file holds, the stage it acts on, and where
things lie along the route.

A scenario is a piece of trouble placed on a route (a broken-down car in the ego's lane, a
pedestrian stepping out, a leader braking hard), named after its CARLA Leaderboard 2.0
counterpart. Its clock starts when the ego's progress reaches `trigger_m`; it is passed once the
progress reaches `clear_m`; an ego that takes longer than `timeout_s` gets a scenario timeout
(metrics.scenario_timeouts), and the scenario's actors are removed so the route can go on, as
the leaderboard does.

Kinds act on the world only through a `Stage` (priboot.sim.stage implements it): the world is
the one module that talks to SUMO.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Protocol

import numpy as np

from logs.errors import PribootError
from logs.frame import SCENARIO_ACTOR_PREFIX, EgoState
from priboot.map.geometry import project_onto_polyline
from priboot.map.route_path import RoutePath
from priboot.map.town import Town


@dataclass(frozen=True)
class ScenarioSpec:
    """One scenario on a route, as the route file holds it (every value resolved: a kind's
    defaults are filled in when the file is read, so a log's metadata says exactly what ran)."""

    kind: str
    trigger_m: float  # progress along the route where it starts
    clear_m: float  # progress where it counts as passed
    timeout_s: float  # time allowed from the trigger to the clearing
    params: dict[str, Any] = field(default_factory=dict, hash=False)  # compared, not hashed

    def __post_init__(self) -> None:
        for name in ("trigger_m", "clear_m", "timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise PribootError(f"scenario {self.kind!r}: {name} must be a finite number, got {value!r}")
        if self.trigger_m < 0:
            raise PribootError(f"scenario {self.kind!r}: trigger_m must be >= 0, got {self.trigger_m}")
        if self.clear_m <= self.trigger_m:
            raise PribootError(
                f"scenario {self.kind!r}: clear_m ({self.clear_m}) must lie beyond trigger_m ({self.trigger_m})"
            )
        if self.timeout_s <= 0:
            raise PribootError(f"scenario {self.kind!r}: timeout_s must be positive, got {self.timeout_s}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "trigger_m": self.trigger_m,
            "clear_m": self.clear_m,
            "timeout_s": self.timeout_s,
            "params": dict(self.params),
        }


def active_kind(specs: Sequence[ScenarioSpec], progress_m: float) -> str:
    """The kind of the scenario whose stretch (trigger to clearing) the ego is in, or "" (what
    each stored dataset frame says)."""
    return next((s.kind for s in specs if s.trigger_m <= progress_m < s.clear_m), "")


class Stage(Protocol):
    """What a scenario may do in the world. Actor ids are the stage's; every actor a scenario
    adds is removed by `remove`, and background-traffic housekeeping leaves them alone."""

    @property
    def time_s(self) -> float: ...

    @property
    def step_length_s(self) -> float: ...

    def add_vehicle(
        self,
        name: str,
        lane_id: str,
        position_m: float,
        speed_mps: float,
        route_edges: Sequence[str] = (),
        emergency: bool = False,
        slower_where_unsafe: bool = False,
    ) -> str | None:
        """A car (or an emergency vehicle with its blue light on) on `lane_id`, `position_m` from
        its start (front bumper), driving `route_edges` (the lane's edge first; default: that
        edge alone); None when SUMO refuses the place. `slower_where_unsafe`: no faster than
        `speed_mps` but as fast as SUMO finds safe there (a given speed too fast to brake for a
        junction ahead and SUMO drops the car)."""
        ...

    def add_cone(self, name: str, lane_id: str, position_m: float) -> str | None:
        """A traffic cone standing on `lane_id`'s centre `position_m` from its start: a static
        obstacle, held (`held_ids`); None when SUMO refuses the place."""
        ...

    def hold(self, vehicle_id: str) -> None:
        """The vehicle stands where it is, whatever comes (a broken-down car)."""
        ...

    def add_parked_car(self, name: str, x_m: float, y_m: float, yaw_rad: float, length_m: float, width_m: float) -> str:
        """A car parked off the lanes, its centre at (x, y): in the Frames, not in SUMO's
        traffic (SUMO's drivers pass a kerbside car by), until `unpark`."""
        ...

    def unpark(self, vehicle_id: str, lane_id: str, position_m: float, route_edges: Sequence[str]) -> bool:
        """The parked car becomes a car of SUMO's on `lane_id`, `position_m` along it (its front
        bumper), driving `route_edges`, and is moved only by `drive_to` until `release`; False
        when SUMO has no room there this step (it stays parked)."""
        ...

    def drive_to(
        self, vehicle_id: str, x_m: float, y_m: float, yaw_rad: float, speed_mps: float, length_m: float
    ) -> None:
        """The vehicle's centre is put at (x, y), heading `yaw_rad`, moving at `speed_mps`, next
        step (a scripted manoeuvre SUMO does not drive); SUMO's drivers see it on the lane nearest."""
        ...

    def release(self, vehicle_id: str, speed_mps: float) -> None:
        """After `drive_to`: SUMO's driver drives the vehicle on from `speed_mps`."""
        ...

    def set_speed(self, vehicle_id: str, speed_mps: float, decel_mps2: float | None = None) -> None:
        """Drive at this speed (braking at `decel_mps2` at most where given); a negative speed
        hands the vehicle back to SUMO's driver."""
        ...

    def change_lane(self, vehicle_id: str, lane_index: int, duration_s: float) -> None:
        """Into lane `lane_index` of its edge over `duration_s`, whoever is there (a cut-in); then
        SUMO's driver drives it on."""
        ...

    def ignore_right_of_way(self, vehicle_id: str) -> None:
        """The vehicle disregards red lights and the right of way (it still keeps to its leader),
        and changes no lanes of its own."""
        ...

    def add_person(self, name: str, x_m: float, y_m: float, yaw_rad: float) -> str | None:
        """A pedestrian standing at (x, y), moved only by `move_person`."""
        ...

    def move_person(self, person_id: str, x_m: float, y_m: float, yaw_rad: float) -> None: ...

    def move_along(self, vehicle_id: str, lane_id: str, position_m: float) -> None:
        """The vehicle is put `position_m` along `lane_id` (its front bumper) this step, whatever
        is in its way: a scripted pass SUMO's car-following would not drive."""
        ...

    def vehicle_lane_position(self, vehicle_id: str) -> tuple[str, float] | None:
        """(lane id, front bumper's distance along it), or None when the vehicle has left."""
        ...

    def vehicle_speed_mps(self, vehicle_id: str) -> float:
        """Its speed (0 when it has left or is not on the road yet)."""
        ...

    def remove(self, actor_id: str) -> None: ...

    def clear_standing_on(self, lane_ids: Sequence[str]) -> None:
        """Background traffic standing on these lanes is taken away (never the ego)."""
        ...

    def make_room(self, lane_id: str, from_m: float, to_m: float) -> None:
        """Background traffic with any part between `from_m` and `to_m` along `lane_id` is taken
        away (a static scene set at the drive's start: SUMO would keep a car it cannot insert
        pending, and insert it later, anywhere near the ego). Never the ego."""
        ...

    def clear_queue_behind(self, vehicle_id: str, within_m: float) -> None:
        """Background traffic standing behind the vehicle within `within_m` is taken away (SUMO's
        drivers never pass a broken-down car through the opposite lane; the leaderboard's
        obstacle scenarios clear the lane of background traffic too). Never the ego."""
        ...


@dataclass(frozen=True)
class RouteLane:
    """A normal lane the route follows and the route progress where it starts and ends."""

    lane_id: str
    start_progress_m: float
    end_progress_m: float


_ROUTE_LANES: list[tuple[RoutePath, list[RouteLane]]] = []  # the last few paths' (a path is immutable)


def route_lanes(town: Town, path: RoutePath) -> list[RouteLane]:
    """The route's normal lanes with their progress span (junction lanes lie between them).
    Kept for the last few paths: placement scans and a cut-in's every step ask again."""
    for cached, spans in _ROUTE_LANES:
        if cached is path:
            return spans
    spans = []
    for lane_id in path.lane_ids:
        shape = town.lanes[lane_id].shape_m
        arcs, _, _ = project_onto_polyline(np.array([shape[0], shape[-1]]), path.polyline_m)
        start, end = float(arcs[0]) - path.start_m, float(arcs[1]) - path.start_m
        spans.append(RouteLane(lane_id, start, max(end, start)))
    _ROUTE_LANES.insert(0, (path, spans))
    del _ROUTE_LANES[4:]
    return spans


def lane_at(town: Town, path: RoutePath, progress_m: float) -> tuple[str, float] | None:
    """(lane id, distance along it) of the route's normal lane at `progress_m`, or None inside
    a junction or beyond the route."""
    for span in route_lanes(town, path):
        if span.start_progress_m <= progress_m <= span.end_progress_m:
            length = town.lanes[span.lane_id].length_m
            return span.lane_id, min(max(progress_m - span.start_progress_m, 0.0), length)
    return None


def neighbour_lane(town: Town, lane_id: str, left_first: bool = True) -> str | None:
    """A car lane beside `lane_id` on the same edge (the left one first, unless not
    `left_first`), or None. SUMO numbers an edge's lanes from the right."""
    lanes = [ln for ln in town.edge_lanes[town.lanes[lane_id].edge_id] if "passenger" in town.lanes[ln].allowed]
    if lane_id not in lanes:
        return None
    i = lanes.index(lane_id)
    for j in (i + 1, i - 1) if left_first else (i - 1, i + 1):
        if 0 <= j < len(lanes):
            return lanes[j]
    return None


def progress_on_edge(town: Town, path: RoutePath, lane_id: str, position_m: float) -> float | None:
    """The route progress abreast of `position_m` along `lane_id`, a lane of one of the route's
    edges (its own lane or one beside it), or None off the route's edges."""
    edge = town.lanes[lane_id].edge_id
    span = next((s for s in route_lanes(town, path) if town.lanes[s.lane_id].edge_id == edge), None)
    return None if span is None else span.start_progress_m + position_m


def route_edges_from(town: Town, path: RoutePath, lane_id: str) -> list[str]:
    """The route's edges from `lane_id`'s edge on (a car placed there follows the ego's route)."""
    edges = [town.lanes[ln].edge_id for ln in path.lane_ids]
    edge = town.lanes[lane_id].edge_id
    return edges[edges.index(edge) :] if edge in edges else [edge]


def first_crossing(a_m: np.ndarray, b_m: np.ndarray) -> tuple[np.ndarray, float, float] | None:
    """Where polyline b first crosses polyline a, by b's arc: (point, arc along a, arc along b)."""
    p, r = a_m[:-1], np.diff(a_m, axis=0)  # (A, 2)
    q, s = b_m[:-1], np.diff(b_m, axis=0)  # (B, 2)
    denom = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]  # (A, B)
    qp = q[None, :, :] - p[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[None, :, 1] - qp[..., 1] * s[None, :, 0]) / denom
        u = (qp[..., 0] * r[:, None, 1] - qp[..., 1] * r[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-9) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    if not hit.any():
        return None
    arc_a = np.concatenate([[0.0], np.cumsum(np.hypot(*r.T))])
    arc_b = np.concatenate([[0.0], np.cumsum(np.hypot(*s.T))])
    along_b = np.where(hit, arc_b[None, :-1] + u * np.hypot(*s.T)[None, :], np.inf)
    i, j = np.unravel_index(int(np.argmin(along_b)), along_b.shape)
    point = p[i] + t[i, j] * r[i]
    return point, float(arc_a[i] + t[i, j] * np.hypot(*r[i])), float(along_b[i, j])


def straight_stretch(town: Town, path: RoutePath, progress_m: float, before_m: float, after_m: float) -> bool:
    """Whether the route runs on one normal lane from `progress_m - before_m` to
    `progress_m + after_m` (no junction in between)."""
    here = lane_at(town, path, progress_m)
    if here is None:
        return False
    span = next(s for s in route_lanes(town, path) if s.lane_id == here[0])
    return span.start_progress_m <= progress_m - before_m and progress_m + after_m <= span.end_progress_m


class ScenarioKind:
    """One kind of trouble. A subclass names itself (its LB2.0 name), its parameters (a frozen
    dataclass `Params` whose defaults a route may override), and
    - `clear_after_m(params)`: how far past the trigger the ego has passed it;
    - `trigger_points(town, path, params)`: the route progress values where it can be placed;
    - `start` (the ego reached the trigger, or the drive began for a static scene), `update`
      (every step after), `stop` (remove its actors).
    """

    name: ClassVar[str]
    aliases: ClassVar[tuple[str, ...]] = ()
    summary: ClassVar[str]
    timeout_s: ClassVar[float] = 60.0
    # A static scene (a broken-down car) is set when the drive starts: SUMO will not insert a
    # standing car in front of an approaching one. Its clock still starts at the trigger.
    static: ClassVar[bool] = False
    # Params' numbers must be positive; these may be zero too
    zero_allowed: ClassVar[frozenset[str]] = frozenset()

    @dataclass(frozen=True)
    class Params:
        pass

    def __init__(self, spec: ScenarioSpec, town: Town, path: RoutePath, stage: Stage, index: int) -> None:
        self.spec, self.town, self.path, self.stage, self.index = spec, town, path, stage, index
        self.params = self.parse_params(spec.params)
        self.actor_ids: list[str] = []

    @classmethod
    def parse_params(cls, params: dict[str, Any]) -> Any:
        """The kind's Params from a route file's object; PribootError naming an unknown key or
        a bad value."""
        known = {f.name: f for f in fields(cls.Params)}
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise PribootError(
                f"scenario {cls.name!r}: unknown parameter(s) {unknown}; known: {', '.join(known) or 'none'}"
            )
        for key, value in params.items():
            default = known[key].default
            if isinstance(default, bool) != isinstance(value, bool) or (
                isinstance(default, int | float) and not isinstance(value, int | float)
            ):
                raise PribootError(f"scenario {cls.name!r}: parameter {key} must be like {default!r}, got {value!r}")
            if isinstance(value, float) and not math.isfinite(value):
                raise PribootError(f"scenario {cls.name!r}: parameter {key} must be finite, got {value!r}")
        parsed = cls.Params(**params)
        for f in fields(parsed):
            value = getattr(parsed, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                continue
            if not (value >= 0 if f.name in cls.zero_allowed else value > 0):
                least = ">= 0" if f.name in cls.zero_allowed else "positive"
                raise PribootError(f"scenario {cls.name!r}: parameter {f.name} must be {least}, got {value!r}")
        return parsed

    @classmethod
    def clear_after_m(cls, params: Any) -> float:
        raise NotImplementedError

    @classmethod
    def trigger_points(cls, town: Town, path: RoutePath, params: Any) -> list[float]:
        raise NotImplementedError

    def actor_name(self, role: str) -> str:
        return f"{SCENARIO_ACTOR_PREFIX}{self.index}-{role}"

    def start(self, ego: EgoState, progress_m: float) -> None:
        raise NotImplementedError

    def update(self, ego: EgoState, progress_m: float) -> None:
        """Every step once started (default: nothing; static scenes need no direction)."""

    def stop(self) -> None:
        for actor_id in self.actor_ids:
            self.stage.remove(actor_id)
        self.actor_ids.clear()


def scan_trigger_points(
    path: RoutePath, clear_after_m: float, fits: Callable[[float], bool], first_m: float = 5.0, step_m: float = 5.0
) -> list[float]:
    """Every `step_m` from `first_m` along the route, the progress values where `fits` says the
    kind has room and it clears before the route's end."""
    points, progress = [], first_m
    while progress + clear_after_m < path.length_m:
        if fits(progress):
            points.append(progress)
        progress += step_m
    return points
