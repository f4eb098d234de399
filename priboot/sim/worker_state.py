"""What a worker process keeps between the routes it drives: loaded towns, agents (an expert
loads its network once) and BEV renderers (their static layers are built once per town).

A pool hands a worker one route at a time through a plain function, so the state must outlive
the call: each process owns one `WorkerState`, which `worker_state()` returns (made on first
use, and anew in a forked child, which must not share its parent's agents).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from priboot.bev.config import preset
from priboot.bev.render import BevRenderer
from priboot.map.town import Town, cached_town
from priboot.sim.agent_guard import DEFAULT_AGENT_TIMEOUT_S
from priboot.sim.agents import make_agent


@dataclass
class WorkerState:
    pid: int = field(default_factory=os.getpid)
    towns: dict[str, Town] = field(default_factory=dict)
    agents: dict[tuple[str, str, float], Any] = field(default_factory=dict)
    renderers: dict[tuple[str, str], BevRenderer] = field(default_factory=dict)
    sensors: dict[tuple[str, str], Any] = field(default_factory=dict)  # (network hash, kind): camera, scanner

    def town(self, source: str) -> Town:
        return cached_town(self.towns, source)

    def agent(self, name: str, checkpoint: str, agent_timeout_s: float = DEFAULT_AGENT_TIMEOUT_S) -> Any:
        """The process's agent `name` ("" checkpoint: the shipped one; a user's agent's calls
        limited to `agent_timeout_s` each). An expert's torch runs on one thread: the same
        arithmetic in every worker, so outputs are byte-identical."""
        key = (name, checkpoint, agent_timeout_s)
        if key not in self.agents:
            if name == "expert":
                import torch

                torch.set_num_threads(1)
            self.agents[key] = make_agent(name, checkpoint or None, agent_timeout_s)
        return self.agents[key]

    def camera(self, town: Town) -> Any:
        """The process's semantic camera of `town` (priboot.camera, default settings)."""
        key = (town.network_hash, "camera")
        if key not in self.sensors:
            from priboot.camera.render import SemanticCamera

            self.sensors[key] = SemanticCamera(town)
        return self.sensors[key]

    def scanner(self, town: Town) -> Any:
        """The process's range scanner of `town` (priboot.camera.lidar, default settings)."""
        key = (town.network_hash, "lidar")
        if key not in self.sensors:
            from priboot.camera.lidar import RangeScanner

            self.sensors[key] = RangeScanner(town)
        return self.sensors[key]

    def renderer(self, town: Town, preset_name: str) -> BevRenderer:
        key = (town.network_hash, preset_name)
        if key not in self.renderers:
            self.renderers[key] = BevRenderer(town, preset(preset_name))
        return self.renderers[key]


_state: WorkerState | None = None


def worker_state() -> WorkerState:
    """This process's state."""
    global _state
    if _state is None or _state.pid != os.getpid():
        _state = WorkerState()
    return _state
