"""Town: the static map read from a SUMO network, as plain arrays.

Everything that needs the map (BEV, metrics, routes, the world) reads this one model. It keeps
no sumolib objects, so copying or pickling a Town does not drag a parser graph along.
"""

from __future__ import annotations

import gzip
import hashlib
import xml.sax
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import sumolib

from logs.errors import PribootError
from priboot.map.drivable import AreaLayers, DrivableArea, cached_drivable_area
from priboot.map.lane_index import LaneIndex

VEHICLE_FUNCTIONS = ("", "internal")  # sumolib: "" = normal lane


@dataclass(frozen=True)
class Lane:
    id: str
    edge_id: str
    function: str  # "normal" | "internal" | "crossing" | "walkingarea"
    shape_m: np.ndarray  # (K, 2) centre line (walking areas: outline polygon)
    width_m: float
    speed_limit_mps: float
    allowed: frozenset[str]  # SUMO vehicle classes

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.shape_m, axis=0), axis=1).sum())

    @property
    def is_vehicle_lane(self) -> bool:
        return self.function in ("normal", "internal") and bool(
            self.allowed & {"passenger", "truck", "bus", "bicycle", "emergency"}
        )

    @property
    def is_sidewalk(self) -> bool:
        return self.function == "normal" and self.allowed == frozenset({"pedestrian"})


@dataclass(frozen=True)
class Connection:
    """A movement through a junction from one lane to another."""

    from_lane: str
    to_lane: str
    via_lanes: tuple[str, ...]  # internal lanes crossed, in order
    direction: str  # SUMO: s straight, l left, r right, t turn, L/R partly
    state: str  # SUMO link state: M major, m minor, s stop, w all-way stop, o, =, ...
    tls_id: str  # "" when not signalised
    tls_link_index: int  # -1 when not signalised


@dataclass(frozen=True)
class Junction:
    id: str
    type: str  # traffic_light, priority, allway_stop, priority_stop, dead_end, ...
    polygon_m: np.ndarray  # (K, 2)
    centre_m: np.ndarray  # (2,)


@dataclass(frozen=True)
class StopLines:
    """Stop lines, one per controlled incoming lane (or link for signals), as arrays.

    segment_m: (N, 2, 2) endpoints across the lane end; lane_ids: (N,) str incoming lane;
    For signal links, tls_ids / link_index name the governing link; for stop signs,
    junction_ids and kind ('stop' for two-way stop, 'allway_stop').
    """

    segment_m: np.ndarray
    lane_ids: np.ndarray
    to_lane_ids: np.ndarray  # the movement's destination lane
    tls_ids: np.ndarray
    link_index: np.ndarray
    junction_ids: np.ndarray
    kind: np.ndarray

    def __len__(self) -> int:
        return len(self.lane_ids)


def _network_bytes(path: Path) -> bytes:
    opener = gzip.open if path.name.endswith(".gz") else open
    with opener(path, "rb") as f:
        return f.read()


def _stop_line(lane: Lane) -> np.ndarray:
    end, before = lane.shape_m[-1], lane.shape_m[-2]
    direction = (end - before) / max(1e-9, float(np.linalg.norm(end - before)))
    normal = np.array([-direction[1], direction[0]])
    half = 0.5 * lane.width_m
    return np.stack([end + half * normal, end - half * normal])


def offset_polyline(shape_m: np.ndarray, offset_m: float) -> np.ndarray:
    """A polyline shifted sideways by offset_m (positive = left of travel), with mitred joins."""
    shape_m = np.asarray(shape_m, float)
    seg = np.diff(shape_m, axis=0)
    seg_len = np.linalg.norm(seg, axis=1, keepdims=True)
    seg = seg / np.where(seg_len > 0, seg_len, 1.0)
    seg_normal = np.stack([-seg[:, 1], seg[:, 0]], axis=1)
    normals = np.empty_like(shape_m)
    normals[0], normals[-1] = seg_normal[0], seg_normal[-1]
    if len(shape_m) > 2:
        mean = seg_normal[:-1] + seg_normal[1:]
        mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-9)
        cos_half = np.clip(np.einsum("ij,ij->i", mean, seg_normal[1:]), 0.5, 1.0)
        normals[1:-1] = mean / cos_half[:, None]  # miter, capped at 2x
    return shape_m + offset_m * normals


def lane_polygon(shape_m: np.ndarray, width_m: float) -> np.ndarray:
    """A lane's area: its centre line offset by half its width each side."""
    return np.concatenate([offset_polyline(shape_m, 0.5 * width_m), offset_polyline(shape_m, -0.5 * width_m)[::-1]])


@dataclass
class Town:
    """The static map of one SUMO network."""

    name: str
    source: str  # what the user named: a built-in town or a network path
    path: Path
    network_hash: str  # sha256 of the network file's content
    lanes: dict[str, Lane]
    junctions: dict[str, Junction]
    connections: tuple[Connection, ...]
    edge_lanes: dict[str, tuple[str, ...]]  # edge id -> lane ids, rightmost first
    edge_function: dict[str, str]
    edge_nodes: dict[str, tuple[str, str]]  # edge id -> (from junction, to junction)
    bounds_m: tuple[float, float, float, float]
    _caches: dict[str, object] = field(default_factory=dict, repr=False)

    # ---- loading -------------------------------------------------------------------------
    @classmethod
    def load(cls, town: str) -> Town:
        """A built-in town name or a path to a .net.xml(.gz). A built-in town is built first if
        this machine has not built it yet."""
        # Deferred: the build pipeline (netconvert, recipes) is needed only to load by name, so
        # the map itself (scoring a log, serving) does not import it.
        from priboot.towns import network_path, town_name

        path = network_path(town)
        content = _network_bytes(path)
        try:
            net = sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)
        except (xml.sax.SAXException, ValueError, KeyError, AttributeError, IndexError) as exc:
            raise PribootError(f"network file {path} could not be read as a SUMO network: {exc}") from None
        if not net.getEdges():
            raise PribootError(f"network file {path} has no edges")
        return cls._from_sumolib(town_name(town), town, path, hashlib.sha256(content).hexdigest(), net)

    @classmethod
    def _from_sumolib(cls, name: str, source: str, path: Path, network_hash: str, net: sumolib.net.Net) -> Town:
        lanes: dict[str, Lane] = {}
        edge_lanes: dict[str, tuple[str, ...]] = {}
        edge_function: dict[str, str] = {}
        edge_nodes: dict[str, tuple[str, str]] = {}
        for edge in net.getEdges(withInternal=True):
            function = edge.getFunction() or "normal"
            edge_function[edge.getID()] = function
            edge_nodes[edge.getID()] = (edge.getFromNode().getID(), edge.getToNode().getID())
            ids = []
            for lane in edge.getLanes():
                shape = np.asarray(lane.getShape(), float)[:, :2]
                if len(shape) < 2:
                    continue
                lanes[lane.getID()] = Lane(
                    id=lane.getID(),
                    edge_id=edge.getID(),
                    function=function,
                    shape_m=shape,
                    width_m=float(lane.getWidth()),
                    speed_limit_mps=float(lane.getSpeed()),
                    allowed=frozenset(lane.getPermissions()),
                )
                ids.append(lane.getID())
            edge_lanes[edge.getID()] = tuple(ids)

        junctions = {}
        for node in net.getNodes():
            polygon = np.asarray(node.getShape(), float).reshape(-1, 2)
            centre = np.asarray(node.getCoord(), float)[:2]
            junctions[node.getID()] = Junction(node.getID(), node.getType(), polygon, centre)

        connections = []
        for edge in net.getEdges(withInternal=False):
            for conns in edge.getOutgoing().values():
                for conn in conns:
                    from_lane, to_lane = conn.getFromLane().getID(), conn.getToLane().getID()
                    if from_lane not in lanes or to_lane not in lanes:
                        continue
                    connections.append(
                        Connection(
                            from_lane=from_lane,
                            to_lane=to_lane,
                            via_lanes=_via_chain(net, conn.getViaLaneID(), to_lane),
                            direction=conn.getDirection(),
                            state=conn.getState(),
                            tls_id=conn.getTLSID() or "",
                            tls_link_index=int(conn.getTLLinkIndex()),
                        )
                    )
        # SUMO's boundary spans lane centre lines only; the map must hold the lanes' full
        # width, the sidewalks and the junction shapes too.
        outline = [ln.shape_m for ln in lanes.values()] + [j.polygon_m for j in junctions.values() if len(j.polygon_m)]
        points = np.concatenate(outline) if outline else np.asarray(net.getBoundary(), float).reshape(2, 2)
        half_width = max((0.5 * ln.width_m for ln in lanes.values()), default=0.0)
        (xmin, ymin), (xmax, ymax) = points.min(axis=0) - half_width, points.max(axis=0) + half_width
        return cls(
            name=name,
            source=source,
            path=path,
            network_hash=network_hash,
            lanes=lanes,
            junctions=junctions,
            connections=tuple(connections),
            edge_lanes=edge_lanes,
            edge_function=edge_function,
            edge_nodes=edge_nodes,
            bounds_m=(float(xmin), float(ymin), float(xmax), float(ymax)),
        )

    # ---- derived maps (built on first use) --------------------------------------------
    @cached_property
    def road_bounds_m(self) -> tuple[float, float, float, float]:
        """Bounds of the car lanes (with their widths): what a map of the town frames."""
        lanes = [ln for ln in self.lanes.values() if ln.is_vehicle_lane]
        if not lanes:
            return self.bounds_m
        points = np.concatenate([ln.shape_m for ln in lanes])
        half = max(ln.width_m for ln in lanes) / 2
        (xmin, ymin), (xmax, ymax) = points.min(axis=0) - half, points.max(axis=0) + half
        return (float(xmin), float(ymin), float(xmax), float(ymax))

    def vehicle_edges(self) -> list[str]:
        """Normal edges with a lane that a passenger car may use."""
        return [
            e
            for e, f in self.edge_function.items()
            if f == "normal" and any("passenger" in self.lanes[lane].allowed for lane in self.edge_lanes[e])
        ]

    @cached_property
    def vehicle_edges_set(self) -> frozenset[str]:
        return frozenset(self.vehicle_edges())

    @cached_property
    def successors(self) -> dict[str, dict[str, str]]:
        """edge -> {next edge: direction} for movements a passenger car may make."""
        result: dict[str, dict[str, str]] = {}
        for conn in self.connections:
            a, b = self.lanes[conn.from_lane], self.lanes[conn.to_lane]
            if "passenger" in a.allowed and "passenger" in b.allowed:
                result.setdefault(a.edge_id, {}).setdefault(b.edge_id, conn.direction)
        return result

    @cached_property
    def _connections_by_edge(self) -> dict[str, list[Connection]]:
        result: dict[str, list[Connection]] = {}
        for c in self.connections:
            result.setdefault(self.lanes[c.from_lane].edge_id, []).append(c)
        return result

    def connections_from(self, from_edge: str) -> list[Connection]:
        """Every connection leaving from_edge."""
        return self._connections_by_edge.get(from_edge, [])

    @cached_property
    def _signal_stop_line_mid_m(self) -> np.ndarray:
        return self.signal_stop_lines.segment_m.mean(axis=1).reshape(-1, 2)

    def signal_links_near(self, point_m: np.ndarray, radius_m: float) -> np.ndarray:
        """Indices into signal_stop_lines of the stop lines whose midpoint is within radius_m."""
        offset = self._signal_stop_line_mid_m - point_m
        return np.flatnonzero(np.einsum("ij,ij->i", offset, offset) <= radius_m**2)

    @cached_property
    def signal_stop_lines(self) -> StopLines:
        """One stop line per signalised link (several links may share one incoming lane)."""
        rows = [c for c in self.connections if c.tls_id and c.tls_link_index >= 0]
        rows = [c for c in rows if self.lanes[c.from_lane].is_vehicle_lane]
        return _stop_lines(
            self,
            rows,
            tls_ids=[c.tls_id for c in rows],
            link_index=[c.tls_link_index for c in rows],
            junction_ids=[self.edge_nodes[self.lanes[c.from_lane].edge_id][1] for c in rows],
            kind=["signal"] * len(rows),
        )

    @cached_property
    def signal_rows_by_link(self) -> dict[tuple[str, int], list[int]]:
        """(light id, link index) -> the rows of `signal_stop_lines` that link governs."""
        lines = self.signal_stop_lines
        rows: dict[tuple[str, int], list[int]] = {}
        for row, key in enumerate(zip(lines.tls_ids.tolist(), lines.link_index.tolist(), strict=True)):
            rows.setdefault(key, []).append(row)
        return rows

    @cached_property
    def stop_sign_lines(self) -> StopLines:
        """Stop lines of stop-controlled approaches: two-way stop ('s') and all-way stop ('w')."""
        seen: dict[str, Connection] = {}
        for c in self.connections:
            if c.state in ("s", "w") and self.lanes[c.from_lane].is_vehicle_lane:
                seen.setdefault(c.from_lane, c)
        rows = list(seen.values())
        return _stop_lines(
            self,
            rows,
            tls_ids=[""] * len(rows),
            link_index=[-1] * len(rows),
            junction_ids=[self.edge_nodes[self.lanes[c.from_lane].edge_id][1] for c in rows],
            kind=["allway_stop" if c.state == "w" else "stop" for c in rows],
        )

    def drivable_layers(self) -> AreaLayers:
        """Junction interiors, minus the walking areas at their corners, plus every vehicle lane."""
        vehicle = [lane_polygon(ln.shape_m, ln.width_m) for ln in self.lanes.values() if ln.is_vehicle_lane]
        junction_polys = [
            j.polygon_m for j in self.junctions.values() if len(j.polygon_m) >= 3 and j.type != "dead_end"
        ]
        walking = [ln.shape_m for ln in self.lanes.values() if ln.function == "walkingarea" and len(ln.shape_m) >= 3]
        return AreaLayers(junction_polys, walking, vehicle)

    def lane_markings(self) -> list[tuple[np.ndarray, bool]]:
        """(polyline, broken) per marking of every normal street: solid at the kerb and between
        directions, broken between lanes of one direction."""
        markings: list[tuple[np.ndarray, bool]] = []
        for edge in self.vehicle_edges():
            lanes = [self.lanes[ln] for ln in self.edge_lanes[edge] if self.lanes[ln].is_vehicle_lane]
            if not lanes:
                continue
            markings.append((offset_polyline(lanes[0].shape_m, -0.5 * lanes[0].width_m), False))
            for lane in lanes[:-1]:
                markings.append((offset_polyline(lane.shape_m, 0.5 * lane.width_m), True))
            markings.append((offset_polyline(lanes[-1].shape_m, 0.5 * lanes[-1].width_m), False))
        return markings

    @cached_property
    def car_lane_index(self) -> LaneIndex:
        """Nearest-lane queries over the lanes a passenger car may use (junction lanes included)."""
        return LaneIndex(ln for ln in self.lanes.values() if ln.is_vehicle_lane and "passenger" in ln.allowed)

    @cached_property
    def drivable_area(self) -> DrivableArea:
        return cached_drivable_area(self.name, self.network_hash,
                                    lambda: DrivableArea(self.drivable_layers(), self.bounds_m))  # fmt: skip

    @property
    def total_road_length_m(self) -> float:
        """Length of vehicle edges (each direction counted once)."""
        return float(sum(self.lanes[self.edge_lanes[e][0]].length_m for e in self.vehicle_edges()))


def _via_chain(net: sumolib.net.Net, via_id: str, to_lane: str) -> tuple[str, ...]:
    """Internal lanes from a connection's first via lane to its destination lane."""
    chain: list[str] = []
    current = via_id
    while current and current != to_lane and len(chain) < 8:
        chain.append(current)
        try:
            lane = net.getLane(current)
        except KeyError:
            break
        nxt = [c.getToLane().getID() for c in lane.getOutgoing()]
        current = nxt[0] if nxt else ""
    return tuple(chain)


def _stop_lines(
    town: Town,
    rows: list[Connection],
    tls_ids: list[str],
    link_index: list[int],
    junction_ids: list[str],
    kind: list[str],
) -> StopLines:
    segments = np.array([_stop_line(town.lanes[c.from_lane]) for c in rows]).reshape(-1, 2, 2)
    return StopLines(
        segment_m=segments,
        lane_ids=np.array([c.from_lane for c in rows], dtype=str),
        to_lane_ids=np.array([c.to_lane for c in rows], dtype=str),
        tls_ids=np.array(tls_ids, dtype=str),
        link_index=np.array(link_index, np.int32),
        junction_ids=np.array(junction_ids, dtype=str),
        kind=np.array(kind, dtype=str),
    )


def cached_town(towns: dict[str, Town], source: str) -> Town:
    """The town `source` from `towns` (a process's or a command's cache), loaded into it the first
    time: whoever drives many routes loads each town once."""
    town = towns.get(source)
    if town is None:
        town = towns[source] = Town.load(source)
    return town
