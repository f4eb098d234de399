"""Your own agent: `--agent path/to/agent.py:Name` or `--agent package.module:Name`, as the CARLA
leaderboard's `--agent` file with its entry point, and `--agent-config FILE` handed to it.

`Name` is a class (or a function returning an agent) in that file or module, called with no
arguments; an agent with a `setup(config_path)` method gets `--agent-config` there (None without
one), as the leaderboard's `setup(path_to_conf_file)`. What an agent is (`reset`, `act`, and the
optional `driver`, `sensors`, `name` and `attach_world`) is `priboot.sim.agents.Agent`.

A spec names a file by its absolute path once resolved (`resolve_agent_spec`), so spawned
worker processes, which start in the same directory, and Ray workers on a shared file system
load the same file. A broken file, a missing entry point or something that is not an agent is
a one-line PribootError naming it.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import re
import sys
from pathlib import Path
from typing import Any

from logs.errors import PribootError
from logs.frame import Frame
from priboot.map.route_path import RoutePath
from priboot.map.town import Town
from priboot.sim.agent_guard import DEFAULT_AGENT_TIMEOUT_S, AgentError, check_timeout, checked_command, guarded
from priboot.sim.vehicle import Command, EgoDriver

_SPEC = re.compile(r"(?P<source>[^:]+):(?P<entry>[A-Za-z_][A-Za-z0-9_.]*)")
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
DEFAULT_SENSORS = ("user.agent",)  # what the results files say an agent that names none observes


def is_agent_spec(name: str) -> bool:
    """Whether `name` names an agent in a file or module (`SOURCE:Name`), not a built-in one."""
    return _SPEC.fullmatch(name) is not None


def _parts(spec: str) -> tuple[str, str]:
    match = _SPEC.fullmatch(spec)
    if match is None:
        raise PribootError(f"an agent is written path/to/agent.py:Name or package.module:Name; got {spec!r}")
    return match["source"], match["entry"]


def _is_file(source: str) -> bool:
    return source.endswith(".py") or "/" in source or "\\" in source


def resolve_agent_spec(spec: str) -> str:
    """The spec with a file's path made absolute (checked to exist), a module's left as given."""
    source, entry = _parts(spec)
    if not _is_file(source):
        if _MODULE.fullmatch(source) is None:
            raise PribootError(f"agent {spec!r}: {source!r} is neither a .py file nor a module name")
        return spec
    path = Path(source).expanduser().resolve()
    if not path.is_file():
        raise PribootError(f"agent {spec!r}: no such file: {source}")
    return f"{path}:{entry}"


def agent_label(name: str) -> str:
    """A short name for tables and output folders: a built-in agent's own name, else the entry
    point's (`Name` of `path/to/agent.py:Name`)."""
    return _parts(name)[1] if is_agent_spec(name) else name


def agent_files(spec: str, config: str | None) -> list[Path]:
    """The files an agent is made of here (its .py file and its config), for fingerprints."""
    source, _ = _parts(spec)
    files = [Path(source)] if _is_file(source) else []
    return [p for p in (*files, *([Path(config)] if config else [])) if p.is_file()]


def _module(spec: str, timeout_s: float) -> Any:
    source, _ = _parts(spec)
    try:
        if not _is_file(source):
            return guarded(repr(spec), f"importing {source}", timeout_s, None, importlib.import_module, source)
        path = Path(source)
        if not path.is_file():
            raise PribootError(f"agent {spec!r}: no such file: {source}")
        # one module per file, named by its path, so two agents' files never clash
        name = "priboot_user_agent_" + hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
        if name in sys.modules:
            return sys.modules[name]
        found = importlib.util.spec_from_file_location(name, path)
        if found is None or found.loader is None:
            raise PribootError(f"agent {spec!r}: {source} cannot be loaded as Python")
        module = importlib.util.module_from_spec(found)
        sys.modules[name] = module
        try:
            guarded(repr(spec), f"loading {source}", timeout_s, str(path), found.loader.exec_module, module)
        except BaseException:
            del sys.modules[name]
            raise
        return module
    except AgentError as exc:
        if isinstance(exc.__context__, SyntaxError):  # a file that does not parse: where, as Python says it
            error = exc.__context__
            raise AgentError(f"agent {spec!r}: loading {source} failed: SyntaxError: {error.msg} "
                             f"({error.filename}:{error.lineno})") from None  # fmt: skip
        raise


class LoadedAgent:
    """A user's agent behind the protocol the runner needs: `driver` (default EXTERNAL: its
    `act` drives), `sensors` and `name` filled in where it leaves them out."""

    name: str
    driver: EgoDriver
    sensors: tuple[str, ...]

    def __init__(self, spec: str, inner: Any, timeout_s: float = DEFAULT_AGENT_TIMEOUT_S) -> None:
        self.spec, self.inner, self.timeout_s = spec, inner, timeout_s
        self.name = agent_label(spec)
        source, _ = _parts(spec)
        self.source = source if _is_file(source) else None
        driver = getattr(inner, "driver", EgoDriver.EXTERNAL)
        if isinstance(driver, str):
            try:
                driver = EgoDriver(driver)
            except ValueError:
                driver = None
        if not isinstance(driver, EgoDriver):
            raise PribootError(f"agent {spec!r}: driver must be an EgoDriver, got {getattr(inner, 'driver', None)!r}")
        self.driver = driver
        sensors = getattr(inner, "sensors", DEFAULT_SENSORS)
        if isinstance(sensors, str) or not all(isinstance(s, str) for s in sensors):
            raise PribootError(f"agent {spec!r}: sensors must be a sequence of names, got {sensors!r}")
        self.sensors = tuple(sensors)
        if callable(getattr(inner, "attach_world", None)):
            self.attach_world = self._attach_world

    def _call(self, call: str, fn: Any, *args: Any) -> Any:
        return guarded(repr(self.spec), call, self.timeout_s, self.source, fn, *args)

    def _attach_world(self, world: Any) -> None:
        self._call("attach_world", self.inner.attach_world, world)

    def reset(self, town: Town, path: RoutePath) -> None:
        self._call("reset", self.inner.reset, town, path)

    def act(self, frame: Frame) -> Command | None:
        command = self._call(f"act at step {frame.step}", self.inner.act, frame)
        return checked_command(repr(self.spec), frame.step, command, self.driver is EgoDriver.EXTERNAL)


def load_agent(spec: str, config: str | None = None, timeout_s: float = DEFAULT_AGENT_TIMEOUT_S) -> LoadedAgent:
    """The agent `spec` names, made and set up with `config`; PribootError (one line) for a
    file that does not load, an entry point it lacks, one that fails, exits, blocks past
    `timeout_s` (each call) or makes no agent (priboot.sim.agent_guard)."""
    source, entry = _parts(spec)
    timeout_s = check_timeout(timeout_s)
    module = _module(spec, timeout_s)
    factory: Any = module
    for part in entry.split("."):
        factory = getattr(factory, part, None)
        if factory is None:
            raise PribootError(f"agent {spec!r}: {entry!r} is not defined there")
    if not callable(factory):
        raise PribootError(f"agent {spec!r}: {entry!r} is not a class or function")
    file = source if _is_file(source) else None
    inner = guarded(repr(spec), f"{entry}()", timeout_s, file, factory)
    missing = [m for m in ("reset", "act") if not callable(getattr(inner, m, None))]
    if missing:
        raise PribootError(f"agent {spec!r}: {entry}() made no agent (it lacks {' and '.join(missing)})")
    setup = getattr(inner, "setup", None)
    if callable(setup):
        guarded(repr(spec), f"setup({config!r})", timeout_s, file, setup, config)
    elif config:
        raise PribootError(f"agent {spec!r}: --agent-config given, but the agent has no setup(config_path)")
    return LoadedAgent(spec, inner, timeout_s)
