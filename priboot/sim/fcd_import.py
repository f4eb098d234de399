"""Turn SUMO FCD output of any scenario into a priboot log, with one vehicle as the ego.

Other vehicles and persons come from the same FCD. FCD carries no signal states: every
traffic-light link near the ego is logged with state UNKNOWN. FCD carries no vehicle sizes
either: sizes come from priboot's vehicle types when the type id matches one, else from the
class guessed from the type id (SUMO's defaults: a passenger car is 5.0 m x 1.8 m).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from logs.errors import PribootError
from logs.fcd import FcdObject, read_fcd
from logs.frame import ActorClass, Actors, EgoState, Frame, RouteProgress, SignalLinks, SignalState
from logs.mcap_log import LogMetadata, LogWriter
from priboot import __version__
from priboot.map.geometry import centre_from_front, yaw_from_nav_deg
from priboot.map.route_path import build_route_path
from priboot.map.town import Town
from priboot.sim.sumo_actors import actors_from_sumo
from priboot.sim.traffic import PEDESTRIAN_TYPE, VEHICLE_TYPES
from priboot.sim.vehicle import VehicleParams

_KNOWN = {t.id: (t.actor_class, t.length_m, t.width_m) for t in VEHICLE_TYPES}
_KNOWN[PEDESTRIAN_TYPE] = (ActorClass.PEDESTRIAN, 0.3, 0.5)
_GUESSES = (  # substring of a type id -> class and SUMO's default size for it
    (("ped", "person", "walk"), ActorClass.PEDESTRIAN, 0.215, 0.478),
    (("bike", "bicycle", "cycl"), ActorClass.BICYCLE, 1.6, 0.65),
    (("moto", "moped", "scooter"), ActorClass.MOTORCYCLE, 2.2, 0.9),
    (("bus", "coach"), ActorClass.BUS, 12.0, 2.5),
    (("truck", "trailer", "lorry", "hgv"), ActorClass.TRUCK, 7.1, 2.4),
    (("emergency", "ambulance", "police", "fire"), ActorClass.EMERGENCY, 6.5, 2.16),
)


def actor_kind(obj: FcdObject) -> tuple[ActorClass, float, float]:
    if obj.type_id in _KNOWN:
        return _KNOWN[obj.type_id]
    if obj.is_person:
        return ActorClass.PEDESTRIAN, 0.215, 0.478
    lowered = obj.type_id.lower()
    for words, kind, length, width in _GUESSES:
        if any(w in lowered for w in words):
            return kind, length, width
    return ActorClass.CAR, 5.0, 1.8


def _route_edges(town: Town, lanes: list[str]) -> list[str]:
    edges: list[str] = []
    for lane in lanes:
        edge = lane.rsplit("_", 1)[0]
        if edge.startswith(":") or edge not in town.vehicle_edges_set:
            continue
        if not edges or edges[-1] != edge:
            edges.append(edge)
    return edges


def import_fcd(fcd_path: Path | str, net: str, ego_id: str, out_path: Path | str, radius_m: float = 60.0) -> Path:
    fcd_path = Path(fcd_path)
    town = Town.load(net)
    ego_lanes, first_pos, times = [], None, []
    for step in read_fcd(fcd_path):
        for obj in step.objects:
            if obj.id == ego_id and not obj.is_person:
                ego_lanes.append(obj.lane_id)
                times.append(step.time_s)
                if first_pos is None:
                    first_pos = obj.pos_m
    if not times:
        raise PribootError(f"FCD file {fcd_path} has no vehicle {ego_id!r}")
    edges = _route_edges(town, ego_lanes)
    if not edges:
        raise PribootError(f"vehicle {ego_id!r} in {fcd_path} never drives on a road of {net}: wrong --net?")
    path = build_route_path(town, edges, first_pos or 0.0)
    step_length_s = float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    metadata = LogMetadata(
        town=town.name,
        network_hash=town.network_hash,
        route={"id": f"fcd-{ego_id}", "town": town.source, "edges": edges, "start_offset_m": path.start_m,
               "density": "unknown", "seed": 0},
        density="unknown",
        seed=0,
        step_length_s=step_length_s,
        agent=f"fcd:{ego_id}",
        priboot_version=__version__,
        source="fcd-import",
    )  # fmt: skip
    params = VehicleParams()
    previous: EgoState | None = None
    t0 = times[0]
    progress = 0.0
    with LogWriter(out_path, metadata) as writer:
        index = 0
        for step in read_fcd(fcd_path):
            ego_obj = next((o for o in step.objects if o.id == ego_id and not o.is_person), None)
            if ego_obj is None:
                continue
            _, length, width = actor_kind(ego_obj)
            yaw = float(yaw_from_nav_deg(ego_obj.angle_deg))
            x, y = centre_from_front(ego_obj.x_m, ego_obj.y_m, yaw, length)
            speed = ego_obj.speed_mps
            if previous is None:
                accel = yaw_rate = 0.0
            else:
                accel = (speed - previous.speed_mps) / step_length_s
                yaw_rate = math.remainder(yaw - previous.yaw_rad, 2 * math.pi) / step_length_s
            steer = math.atan(params.wheelbase_m * yaw_rate / speed) if speed > 0.5 else 0.0
            steer = max(-params.max_steer_rad, min(params.max_steer_rad, steer))
            ego = EgoState(float(x), float(y), yaw, speed, accel, yaw_rate, steer, length, width)
            ego_xy = np.array([ego.x_m, ego.y_m])
            progress, offset = path.project(ego_xy, progress if previous is not None else None)
            near = [
                o for o in step.objects if o.id != ego_id and math.hypot(o.x_m - ego.x_m, o.y_m - ego.y_m) <= radius_m
            ]
            near.sort(key=lambda o: o.id)
            writer.write(
                Frame(
                    step=index,
                    time_s=round(step.time_s - t0, 6),
                    ego=ego,
                    actors=_actors(near),
                    signals=_unknown_signals(town, ego_xy, radius_m),
                    route=RouteProgress(progress, path.length_m, offset),
                )
            )
            previous = ego
            index += 1
    return Path(out_path)


def _actors(objects: list[FcdObject]) -> Actors:
    kinds = [actor_kind(o) for o in objects]
    return actors_from_sumo(
        [o.id for o in objects],
        np.array([(o.x_m, o.y_m) for o in objects], float).reshape(-1, 2),
        np.array([o.angle_deg for o in objects], float),
        np.array([o.speed_mps for o in objects], float),
        np.array([(k[1], k[2]) for k in kinds], float).reshape(-1, 2),
        np.array([k[0] for k in kinds], np.uint8),
        np.zeros(len(objects), bool),
    )


def _unknown_signals(town: Town, ego_xy: np.ndarray, radius_m: float) -> SignalLinks:
    near = town.signal_links_near(ego_xy, radius_m)
    lines = town.signal_stop_lines
    return SignalLinks(
        tls_ids=lines.tls_ids[near],
        link_index=lines.link_index[near].astype(np.int32),
        state=np.full(len(near), SignalState.UNKNOWN, np.uint8),
    )
