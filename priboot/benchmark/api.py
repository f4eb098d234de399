"""The benchmark from Python: drive a suite with your own agent factory and get the report that
`priboot benchmark` prints.

    from priboot.benchmark.api import benchmark_agent
    from my_agents import MyAgent          # a class or function at a module's top level

    report = benchmark_agent(MyAgent, suite="small", out="bench")
    print(report_table(report))            # priboot.benchmark.run.report_table
    report.figures[report.agents[0]]       # condition -> DS, RC, IRS, per-km infractions

The factory is imported by name in each spawned worker process (one SUMO world each), so it
must live at a module's top level, as an agent file's entry point does (priboot.sim.agent_file).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

from logs.errors import PribootError
from priboot.benchmark.run import BenchmarkReport, run_suite
from priboot.benchmark.suite import Suite, load_suite
from priboot.sim.agent_file import load_agent
from priboot.sim.agent_guard import DEFAULT_AGENT_TIMEOUT_S


def factory_spec(factory: Callable[[], Any]) -> str:
    """`module:Name` of a top-level class or function (what the workers import); a one-line
    error for a lambda or a nested one, which no other process can import."""
    module, name = getattr(factory, "__module__", None), getattr(factory, "__qualname__", "")
    if not module or not callable(factory) or "<" in name or "." in name:
        raise PribootError(f"the agent factory {factory!r} must be a class or function at a module's top level "
                           "(each worker process imports it by name)")  # fmt: skip
    if module == "__main__":
        path = inspect.getsourcefile(factory)
        if path is None:
            raise PribootError(f"the agent factory {name} is defined in an interactive session: put it in a file")
        return f"{Path(path).resolve()}:{name}"
    return f"{module}:{name}"


def benchmark_agent(
    agent_factory: Callable[[], Any],
    suite: str | Suite = "small",
    out: str | Path = "priboot-benchmark",
    workers: int = 2,
    agent_config: str | None = None,
    fresh_autopilot: bool = False,
    progress: bool = True,
    overwrite: bool = False,
    keep_logs: bool = False,
    agent_timeout_s: float = DEFAULT_AGENT_TIMEOUT_S,
    repetitions: int = 1,
) -> BenchmarkReport:
    """Drive every route of `suite` (a shipped name or a Suite) with the agent the factory
    makes, in `workers` processes, score each (lb2), write the results files and summary.json
    into `out`, and return the report (the autopilot's figures beside it, as the CLI's).
    The agent is made once here first: a factory that fails is an error before any driving."""
    if workers < 1:
        raise PribootError(f"workers must be >= 1, got {workers}")
    spec = factory_spec(agent_factory)
    config = str(Path(agent_config).resolve()) if agent_config else ""
    if config and not Path(config).is_file():
        raise PribootError(f"agent_config: no such file: {agent_config}")
    sensors = load_agent(spec, config or None, agent_timeout_s).sensors
    chosen = suite if isinstance(suite, Suite) else load_suite(suite)
    suite_file = Path(suite) if isinstance(suite, str) and suite.endswith(".json") else None
    return run_suite(chosen, (spec,), "", Path(out), workers, fresh_autopilot, {spec: sensors}, progress,
                     keep_logs=keep_logs, overwrite=overwrite, agent_config=config, suite_file=suite_file,
                     agent_timeout_s=agent_timeout_s, repetitions=repetitions)  # fmt: skip
