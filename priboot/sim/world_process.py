"""A World in a child process: the second (and later) simulation of one process.

libsumo runs one simulation per process, but a trainer makes more than one environment in a
process (an evaluation env beside the training env, Gymnasium's own env checker). `open_world`
gives the process's first World in the process itself (the fast path) and every other one
in a child that hosts it, behind the same calls the environment makes: `path`, `route`,
`step`, `frame`, `ego_arrived`, `abandon_scenario`, `close`. One round trip a step: the child steps and sends the
new Frame back (pickled over a socket pair to its own parent; never over a network).

The child is a fresh interpreter running this module (priboot.sim.child_process): a script that
makes two environments needs no `if __name__ == "__main__":` guard, and when the child dies its
own last words reach the user in the error.
"""

from __future__ import annotations

from multiprocessing.connection import Connection

from logs.errors import PribootError
from logs.frame import Frame
from priboot.map.route_path import RoutePath, build_route_path
from priboot.map.town import Town
from priboot.sim.child_process import ChildProcess, child_connection
from priboot.sim.routes import Route, validate_route
from priboot.sim.vehicle import Command
from priboot.sim.world import EgoDriver, World, WorldConfig, world_is_open

CHILD_MODULE = __name__  # what the child runs (`python -m`)


def open_world(town: Town, route: Route, driver: EgoDriver, config: WorldConfig | None = None) -> World | WorldProcess:
    """A World here if this process has none open, else one in a child process."""
    if world_is_open():
        return WorldProcess(town, route, driver, config)
    return World(town, route, driver, config)


class WorldProcess:
    """A World hosted by a child process; dies with this process."""

    def __init__(self, town: Town, route: Route, driver: EgoDriver, config: WorldConfig | None = None) -> None:
        validate_route(town, route)  # bad input fails here, not in the child
        self.town, self.route, self.driver = town, route, driver
        self.path: RoutePath = build_route_path(town, route.edges, route.start_offset_m)
        self.ego_arrived = False
        self._child = ChildProcess(CHILD_MODULE, f"the world process of route {route.id!r}")
        self._child.send((town.source, route, driver, config))
        self._frame: Frame | None = self._child.receive()

    def step(self, command: Command | None = None) -> None:
        if self.ego_arrived:
            raise PribootError("the ego has already arrived at the end of its route")
        self._child.send(("step", command))
        self.ego_arrived, self._frame = self._child.receive()

    def abandon_scenario(self, index: int) -> None:
        self._child.send(("abandon", index))
        self._child.receive()

    def frame(self) -> Frame:
        if self._frame is None:
            raise PribootError("the ego has arrived: there is no frame after the route's end")
        return self._frame

    def close(self) -> None:
        self._child.close()

    def __enter__(self) -> WorldProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _host_world(conn: Connection) -> None:
    """The child: one World, stepped on request until told to close (or the parent dies)."""
    try:
        town_source, route, driver, config = conn.recv()
    except (EOFError, OSError):
        return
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
            if request == "abandon":
                world.abandon_scenario(command)
                conn.send(("ok", None))
                continue
            try:
                world.step(command)
                conn.send(("ok", (world.ego_arrived, None if world.ego_arrived else world.frame())))
            except PribootError as exc:
                conn.send(("error", str(exc)))
    except (EOFError, OSError):  # the parent went away
        return
    finally:
        world.close()


if __name__ == "__main__":  # the child: python -m priboot.sim.world_process FD PARENT_PID
    _host_world(child_connection())
