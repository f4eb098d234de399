"""A World in a child process: the second (and later) simulation of one process.

libsumo runs one simulation per process, but a trainer makes more than one environment in a
process (an evaluation env beside the training env, Gymnasium's own env checker). `open_world`
gives the process's first World in the process itself (the fast path) and every other one
in a spawned child that hosts it, behind the same calls the environment makes: `path`,
`route`, `step`, `frame`, `ego_arrived`, `close`. One round trip a step: the child steps and
sends the new Frame back (pickled over a pipe to its own parent; never over a network).
"""

from __future__ import annotations

import contextlib
import os
from multiprocessing import get_context
from multiprocessing.connection import Connection
from typing import Any

from logs.errors import PribootError
from logs.frame import Frame
from priboot.map.route_path import RoutePath, build_route_path
from priboot.map.town import Town
from priboot.sim.processes import die_with_parent
from priboot.sim.routes import Route, validate_route
from priboot.sim.vehicle import Command
from priboot.sim.world import EgoDriver, World, WorldConfig, world_is_open

_CLOSE_TIMEOUT_S = 10.0


def open_world(town: Town, route: Route, driver: EgoDriver, config: WorldConfig | None = None) -> World | WorldProcess:
    """A World here if this process has none open, else one in a child process."""
    if world_is_open():
        return WorldProcess(town, route, driver, config)
    return World(town, route, driver, config)


class WorldProcess:
    """A World hosted by a spawned child process; dies with this process."""

    def __init__(self, town: Town, route: Route, driver: EgoDriver, config: WorldConfig | None = None) -> None:
        validate_route(town, route)  # bad input fails here, not in the child
        self.town, self.route, self.driver = town, route, driver
        self.path: RoutePath = build_route_path(town, route.edges, route.start_offset_m)
        self.ego_arrived = False
        context = get_context("spawn")
        self._conn, child = context.Pipe()
        self._process = context.Process(
            target=_host_world, args=(child, town.source, route, driver, config, os.getpid()), daemon=True,
            name=f"priboot-world-{route.id}",
        )  # fmt: skip
        self._process.start()
        child.close()
        self._frame: Frame | None = self._receive()

    def _receive(self) -> Any:
        try:
            status, value = self._conn.recv()
        except (EOFError, OSError):
            self._process.join(1.0)
            raise PribootError(
                f"the world process of route {self.route.id!r} died (exit code {self._process.exitcode})"
            ) from None
        if status == "error":
            raise PribootError(value)
        return value

    def step(self, command: Command | None = None) -> None:
        if self.ego_arrived:
            raise PribootError("the ego has already arrived at the end of its route")
        self._conn.send(("step", command))
        self.ego_arrived, self._frame = self._receive()

    def frame(self) -> Frame:
        if self._frame is None:
            raise PribootError("the ego has arrived: there is no frame after the route's end")
        return self._frame

    def close(self) -> None:
        if self._process.is_alive():
            with contextlib.suppress(OSError):  # the child is gone already
                self._conn.send(("close", None))
            self._process.join(_CLOSE_TIMEOUT_S)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        self._conn.close()

    def __enter__(self) -> WorldProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _host_world(
    conn: Connection, town_source: str, route: Route, driver: EgoDriver, config: WorldConfig | None, parent_pid: int
) -> None:
    """The child: one World, stepped on request until told to close (or the parent dies)."""
    die_with_parent(parent_pid)
    try:
        world = World(Town.load(town_source), route, driver, config)
    except PribootError as exc:
        conn.send(("error", str(exc)))
        return
    try:
        conn.send(("ok", world.frame()))
        while True:
            request, command = conn.recv()
            if request == "close":
                return
            try:
                world.step(command)
                conn.send(("ok", (world.ego_arrived, None if world.ego_arrived else world.frame())))
            except PribootError as exc:
                conn.send(("error", str(exc)))
    except (EOFError, OSError):  # the parent went away
        return
    finally:
        world.close()
