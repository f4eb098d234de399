"""Red lights and stop signs: what the ego's front bumper does at stop lines.

- Red light: the front bumper crosses a signal stop line (moving forwards) while the link
  that governs the ego's movement is red (SUMO 'r' or red-yellow 'u'). The movement is the
  link from the crossed lane to the route's next edge; off the route, or where the lane has
  no link to it, every link of the lane must be red. The state is the one in force when the
  crossing began (the previous Frame's), so entering on yellow is no infraction.
- Stop sign: at two-way and all-way stop junctions, the front bumper crosses the stop line
  without the ego having stopped in the line's stop zone first (priboot.map.stop_lines: below
  0.1 m/s, as the leaderboard, in the last 5 m of the lane; the BEV's stop mask uses the same rule).
"""

from __future__ import annotations

import numpy as np

from logs.frame import Frame, SignalLinks, SignalState
from metrics.context import Detector, RouteContext
from metrics.events import Infraction, InfractionKind
from priboot.map.stop_lines import StopLineGeometry, StopSignMemory, front_bumper_m

RED_STATES = frozenset({SignalState.RED, SignalState.RED_YELLOW})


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
        self._memory = StopSignMemory(context.town)
        self._lines = self._memory.geometry.lines

    def update(self, frame: Frame, previous: Frame | None) -> list[Infraction]:
        if previous is None:
            self._memory.reset()
        events = []
        for i in self._memory.update(frame.ego):
            junction = str(self._lines.junction_ids[i])
            x, y = self._memory.geometry.mid[i].tolist()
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
