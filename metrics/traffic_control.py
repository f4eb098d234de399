"""Red lights and stop signs: what the ego's front bumper does at stop lines.

- Red light: the front bumper crosses a signal stop line (moving forwards) while the link
  that governs the ego's movement is red (SUMO 'r' or red-yellow 'u'). The movement is the
  link from the crossed lane to the route's next edge; off the route, or where the lane has
  no link to it, every link of the lane must be red. The state is the one in force when the
  crossing began (the previous Frame's), so entering on yellow is no infraction.
- Stop sign: at two-way and all-way stop junctions, the front bumper crosses the stop line
  without the ego having been below STOP_SPEED_MPS (0.1 m/s, as the leaderboard) while its
  front bumper was in the stop zone: the last STOP_ZONE_M metres of the lane before the line,
  within half the lane width + 0.5 m of its centre.
"""

from __future__ import annotations

import numpy as np

from logs.frame import Frame, SignalLinks, SignalState
from metrics.context import Detector, RouteContext, front_bumper_m
from metrics.events import Infraction, InfractionKind
from priboot.town import StopLines, Town

RED_STATES = frozenset({SignalState.RED, SignalState.RED_YELLOW})
STOP_SPEED_MPS = 0.1
STOP_ZONE_M = 5.0
ZONE_LATERAL_MARGIN_M = 0.5
_NEAR_M = 20.0  # only stop lines this close to the bumper are tested


class StopLineGeometry:
    """Stop-line segments with the direction of travel across each, for crossing tests."""

    def __init__(self, town: Town, lines: StopLines) -> None:
        self.lines = lines
        seg = lines.segment_m.reshape(-1, 2, 2)
        self.a, self.b = seg[:, 0], seg[:, 1]
        self.mid = 0.5 * (self.a + self.b)
        direction = []
        for lane_id in lines.lane_ids.tolist():
            shape = town.lanes[lane_id].shape_m
            d = shape[-1] - shape[-2]
            direction.append(d / max(1e-9, float(np.linalg.norm(d))))
        self.direction = np.array(direction).reshape(-1, 2)
        self.half_width_m = np.array([0.5 * town.lanes[ln].width_m for ln in lines.lane_ids.tolist()])

    def _near(self, point_m: np.ndarray) -> np.ndarray:
        gap = self.mid - point_m
        return np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= _NEAR_M**2)

    def crossed(self, start_m: np.ndarray, end_m: np.ndarray) -> np.ndarray:
        """Indices of the lines that the motion start -> end crosses forwards."""
        if start_m[0] == end_m[0] and start_m[1] == end_m[1]:
            return np.zeros(0, int)
        near = self._near(end_m)
        if not len(near):
            return near
        a, b, d = self.a[near], self.b[near], self.direction[near]
        motion = end_m - start_m

        def side(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
            return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

        s1, s2 = side(a, b, start_m), side(a, b, end_m)
        s3, s4 = side(start_m, end_m, a), side(start_m, end_m, b)
        # end on the line counts (s2 == 0); start on it does not, so a crossing counts once
        hits = (s1 * s2 <= 0) & (s1 != 0) & (s3 * s4 <= 0) & (d @ motion > 0)
        return near[hits]

    def in_zone(self, point_m: np.ndarray, zone_m: float) -> np.ndarray:
        """Indices of the lines whose stop zone (zone_m before the line) holds the point."""
        near = self._near(point_m)
        rel = point_m - self.mid[near]
        d = self.direction[near]
        along = np.einsum("ij,ij->i", rel, d)
        lateral = np.abs(rel[:, 0] * d[:, 1] - rel[:, 1] * d[:, 0])
        inside = (along >= -zone_m) & (along <= 0.0) & (lateral <= self.half_width_m[near] + ZONE_LATERAL_MARGIN_M)
        return near[inside]


def _signal_state(signals: SignalLinks, tls_id: str, link_index: int) -> SignalState:
    hit = np.flatnonzero((signals.tls_ids == tls_id) & (signals.link_index == link_index))
    return SignalState(int(signals.state[hit[0]])) if len(hit) else SignalState.UNKNOWN


class RedLights(Detector):
    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._town = context.town
        self._lines = context.town.signal_stop_lines
        self._geometry = StopLineGeometry(context.town, self._lines)

    def _governing_links(self, lane_id: str) -> np.ndarray:
        links = np.flatnonzero(self._lines.lane_ids == lane_id)
        next_edge = self.context.next_edge(self._town.lanes[lane_id].edge_id)
        mine = [i for i in links.tolist() if self._town.lanes[str(self._lines.to_lane_ids[i])].edge_id == next_edge]
        return np.array(mine) if mine else links

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        if previous is None:
            return []
        hits = self._geometry.crossed(front_bumper_m(previous.ego), front_bumper_m(frame.ego))
        events = []
        for lane_id in sorted(set(self._lines.lane_ids[hits].tolist())):
            links = self._governing_links(lane_id)
            states = [
                _signal_state(previous.signals, str(self._lines.tls_ids[i]), int(self._lines.link_index[i]))
                for i in links.tolist()
            ]
            if not states or not all(s in RED_STATES for s in states):
                continue
            tls_id = str(self._lines.tls_ids[links[0]])
            link_text = ", ".join(str(int(self._lines.link_index[i])) for i in links.tolist())
            x, y = self._geometry.mid[links[0]].tolist()
            events.append(
                Infraction(
                    kind=InfractionKind.RED_LIGHT,
                    time_s=frame.time_s,
                    x_m=x,
                    y_m=y,
                    other_id=tls_id,
                    other_class="traffic_light",
                    description=f"crossed the stop line of lane {lane_id} on red (light {tls_id}, link {link_text}) "
                    f"at {frame.ego.speed_mps:.1f} m/s",
                )
            )
        return events


class StopSigns(Detector):
    def __init__(self, context: RouteContext) -> None:
        super().__init__(context)
        self._lines = context.town.stop_sign_lines
        self._geometry = StopLineGeometry(context.town, self._lines)
        self._stopped: set[int] = set()  # lines at which the ego has stopped in the zone

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        if not len(self._lines):
            return []
        front = front_bumper_m(frame.ego)
        if abs(frame.ego.speed_mps) < STOP_SPEED_MPS:
            self._stopped.update(self._geometry.in_zone(front, STOP_ZONE_M).tolist())
        if previous is None:
            return []
        events = []
        for i in self._geometry.crossed(front_bumper_m(previous.ego), front).tolist():
            if i in self._stopped:
                self._stopped.discard(i)
                continue
            junction = str(self._lines.junction_ids[i])
            x, y = self._geometry.mid[i].tolist()
            kind = "all-way stop" if self._lines.kind[i] == "allway_stop" else "stop sign"
            events.append(
                Infraction(
                    kind=InfractionKind.STOP_SIGN,
                    time_s=frame.time_s,
                    x_m=x,
                    y_m=y,
                    other_id=junction,
                    other_class="stop",
                    description=f"entered {kind} junction {junction} from lane {self._lines.lane_ids[i]} without "
                    f"stopping, at {frame.ego.speed_mps:.1f} m/s",
                )
            )
        return events
