"""Driving a suite: every route of every condition by one agent, in spawned worker processes
(one SUMO world each, torch on one thread), scored as driven with lb2; a results file per
condition and one table per condition beside the autopilot's figures."""

from __future__ import annotations

import os
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import orjson
from tqdm import tqdm

from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.json_file import json_kind
from logs.mcap_log import LOG, LOG_SUFFIX
from logs.outputs import check_file_name, claim_output, claim_outputs
from metrics.events import InfractionKind
from metrics.results import RESULTS, ScoredRoute, score_outcome, write_results
from metrics.rules import rule_set
from metrics.scores import DEFAULT_IRS_LAMBDA
from priboot.benchmark.repetitions import difference_figures, paired_diffs, repeated, repetition_figures
from priboot.benchmark.suite import SUITE_FILE_KIND, Condition, Suite, save_suite
from priboot.report.table import format_table
from priboot.sim.agent_file import agent_files, agent_label, is_agent_spec
from priboot.sim.agent_guard import DEFAULT_AGENT_TIMEOUT_S
from priboot.sim.agents import agent_argument, takes_checkpoint
from priboot.sim.processes import die_with_parent
from priboot.sim.routes import Route, route_file_name, route_from_dict, route_to_dict

RULES = "lb2"
SUITE_FILE = "suite.json"  # in a benchmark output: the suite it drove
SUMMARY_FILE = "summary.json"  # in each agent's output: its figures per condition
SUMMARY = json_kind("a benchmark summary (summary.json)",
                    lambda data: isinstance(data, dict) and {"suite", "agent", "conditions"} <= set(data))  # fmt: skip


@dataclass(frozen=True)
class BenchmarkReport:
    suite: Suite
    agents: tuple[str, ...]
    figures: dict[str, dict[str, dict[str, Any]]]  # agent -> condition -> its figures
    autopilot: dict[str, dict[str, Any] | None]  # condition -> the autopilot's (stored or fresh)
    # agent -> reference driver -> condition (and "suite": every drive) -> DS difference mean, se, pairs
    paired: dict[str, dict[str, dict[str, dict[str, float]]]] = field(default_factory=dict)


def _drive(job: tuple[str, str, str, dict, str, float]) -> tuple[str, str, ScoredRoute]:
    import torch

    from priboot.sim.recorder import record_drive
    from priboot.sim.runner import drive_route
    from priboot.sim.worker_state import worker_state

    torch.set_num_threads(1)  # the same arithmetic in every worker
    condition, agent_name, agent_file, route_dict, log, agent_timeout_s = job  # agent_file: make_agent's
    route = route_from_dict(route_dict)
    state = worker_state()
    town = state.town(route.town)
    agent = state.agent(agent_name, agent_file, agent_timeout_s)
    result = record_drive(town, route, agent, Path(log)) if log else drive_route(town, route, agent)
    scored = score_outcome(result.outcome, rule_set(RULES), DEFAULT_IRS_LAMBDA, result.duration_system_s,
                           Path(log).name if log else "", agent=agent_name)  # fmt: skip
    return condition, agent_name, scored


def figures(scored: list[ScoredRoute]) -> dict[str, Any]:
    """Mean DS, RC, IRS over routes; infractions per km driven, by kind (lb2's kinds)."""
    km = sum(s.score.km_driven for s in scored)
    counts = Counter(e.kind.value for s in scored for e in s.outcome.events)
    n = max(1, len(scored))
    return {
        "routes": len(scored),
        "ds": round(sum(s.score.driving_score for s in scored) / n, 2),
        "rc": round(sum(s.score.route_completion_pct for s in scored) / n, 2),
        "irs": round(sum(s.score.infraction_rate_score for s in scored) / n, 2),
        "km": round(km, 3),
        "per_km": {k.value: round(counts[k.value] / max(km, 1e-3), 3) for k in InfractionKind if counts[k.value]},
        **({"scenarios": kinds} if (kinds := scenario_figures(scored)) else {}),
        **repetition_figures(scored),
    }


# Infractions a scenario is failed by when they happen between its trigger and its clearing: events
# at an instant (route-level shares, outside-lanes and minimum speed, are the route's business).
SCENARIO_FAILURES = frozenset({
    InfractionKind.COLLISION_PEDESTRIAN, InfractionKind.COLLISION_VEHICLE, InfractionKind.COLLISION_LAYOUT,
    InfractionKind.RED_LIGHT, InfractionKind.STOP_SIGN, InfractionKind.YIELD_EMERGENCY_VEHICLE,
})  # fmt: skip


def scenario_figures(scored: list[ScoredRoute]) -> dict[str, dict[str, int]]:
    """Per scenario kind: how many there were, passed (cleared in time with no infraction between
    trigger and clearing), timed out, and failed by an infraction."""
    table: dict[str, dict[str, int]] = {}
    for s in scored:
        for result in s.outcome.scenarios:
            row = table.setdefault(result.kind, {"scenarios": 0, "passed": 0, "timeouts": 0, "infractions": 0})
            row["scenarios"] += 1
            start = result.triggered_s
            end = result.cleared_s if result.cleared_s is not None else float("inf")
            hurt = start is not None and any(
                e.kind in SCENARIO_FAILURES and start <= e.time_s <= end for e in s.outcome.events
            )
            row["timeouts"] += result.timed_out
            row["infractions"] += hurt
            row["passed"] += result.passed and not hurt
    return dict(sorted(table.items()))


def _drive_batch(
    batch: list[int],
    width: int,
    jobs: list[tuple],
    drive: Callable[[tuple], tuple],
    scored: dict[int, ScoredRoute],
    bar: tqdm,
    failed: dict[int, str],
) -> tuple[list[int], list[int]]:
    """Drive jobs `batch` with `width` at a time into `scored` (a drive that fails with a
    PribootError, a user agent's AgentError above all, into `failed` with its line); if a worker
    dies, stop and return (the jobs in flight then, the jobs not started), else ([], [])."""
    todo, in_flight = list(batch), {}
    with ProcessPoolExecutor(max_workers=width, mp_context=get_context("spawn"), initializer=die_with_parent,
                             initargs=(os.getpid(),)) as pool:  # fmt: skip
        while todo or in_flight:
            while todo and len(in_flight) < width:
                i = todo.pop(0)
                in_flight[pool.submit(drive, jobs[i])] = i
            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            try:
                for future in done:
                    try:
                        scored[in_flight[future]] = future.result()[2]
                    except PribootError as exc:
                        failed[in_flight[future]] = str(exc)
                    del in_flight[future]
                    bar.update()
            except BrokenProcessPool:
                return list(in_flight.values()), todo
    return [], []


def drive_conditions(
    conditions: tuple[Condition, ...],
    agents: tuple[str, ...],
    checkpoint: str,
    workers: int,
    progress: bool,
    crashed: list[dict[str, str]] | None = None,
    drive: Callable[[tuple], tuple] | None = None,
    log_dirs: dict[str, Path] | None = None,
    agent_config: str = "",
    agent_timeout_s: float = DEFAULT_AGENT_TIMEOUT_S,
) -> dict[tuple[str, str], list[ScoredRoute]]:
    """(condition, agent) -> scored routes, in the suite's route order. A route whose worker
    process dies (SUMO itself crashed) is driven again alone; if it crashes alone it is left out
    and listed in `crashed`, and the run goes on. `log_dirs`: per agent, where each drive's log
    goes (`<route id>.mcap`); an agent not in it keeps none. `checkpoint` is the expert's,
    `agent_config` a user agent's (priboot.sim.agent_file)."""

    def log_path(agent: str, condition: str, route: Route) -> str:
        where = (log_dirs or {}).get(agent)
        return str(condition_log(where, condition, route)) if where is not None else ""

    jobs = [(c.name, a, agent_argument(a, checkpoint, agent_config), route_to_dict(r), log_path(a, c.name, r),
             agent_timeout_s) for c in conditions for r in c.routes for a in agents]  # fmt: skip
    scored: dict[int, ScoredRoute] = {}
    failed: dict[int, str] = {}
    bar = tqdm(total=len(jobs), desc="benchmark", unit="route", disable=not progress)
    queue, suspects = list(range(len(jobs))), []
    while queue or suspects:
        if not suspects:
            suspects, queue = _drive_batch(queue, workers, jobs, drive or _drive, scored, bar, failed)
            continue
        i = suspects.pop(0)  # after a crash, the routes that were in flight run one at a time
        if _drive_batch([i], 1, jobs, drive or _drive, scored, bar, failed)[0]:
            condition, agent, _, route, *_ = jobs[i]
            if crashed is not None:
                crashed.append({"condition": condition, "agent": agent, "route": route["id"], "town": route["town"]})
            tqdm.write(f"priboot: route {route['id']} ({route['town']}, {agent}) crashed its worker process "
                       "(SUMO itself); left out of the figures", file=sys.stderr)  # fmt: skip
            bar.update()
    bar.close()
    for i, error in sorted(failed.items()):
        condition, agent, _, route, *_ = jobs[i]
        if crashed is not None:
            crashed.append({"condition": condition, "agent": agent, "route": route["id"], "town": route["town"],
                            "error": error})  # fmt: skip
        tqdm.write(f"priboot: route {route['id']} ({route['town']}, {agent_label(agent)}) failed, left out of the "
                   f"figures: {error}", file=sys.stderr)  # fmt: skip
    driven: dict[tuple[str, str], list[ScoredRoute]] = {(c.name, a): [] for c in conditions for a in agents}
    for i, (condition, agent, *_) in enumerate(jobs):
        if i in scored:
            driven[(condition, agent)].append(scored[i])
    return driven


def claim_benchmark_outputs(
    suite: Suite, agents: tuple[str, ...], out: Path, keep_logs: bool, overwrite: bool, inputs: Sequence[Path] = (),
) -> None:  # fmt: skip
    """Every file a run writes into `out` is new, or (with `overwrite`) one of a benchmark's own
    (`logs.outputs`), and none is one of its `inputs` (the suite's file, agent files, configs,
    the checkpoint): checked before the first route is driven."""
    given = list(inputs)
    claim_output(out / SUITE_FILE, SUITE_FILE_KIND, overwrite, given)
    for agent in agents:
        where = agent_out(out, agents, agent)
        claim_output(where / SUMMARY_FILE, SUMMARY, overwrite, given)
        claim_outputs((where / f"{c.name}.json" for c in suite.conditions), RESULTS, overwrite, given)
        if keep_logs:
            logs = (condition_log(where / "logs", c.name, r) for c in suite.conditions for r in c.routes)
            claim_outputs(logs, LOG, overwrite, given)


def benchmark_inputs(agents: tuple[str, ...], checkpoint: str, agent_config: str) -> list[Path]:
    """The files a run reads besides the suite: user agents' files, their config, the checkpoint."""
    files = [p for a in agents if is_agent_spec(a) for p in agent_files(a, agent_config or None)]
    return [*files, *([Path(checkpoint)] if checkpoint else [])]


def condition_log(logs_dir: Path, condition: str, route: Route) -> Path:
    """A drive's log in a benchmark: `<logs>/<condition>/<route id>.mcap`; conditions share route
    ids (the same routes at regular and at dense)."""
    return logs_dir / check_file_name(condition, "condition name") / route_file_name(route.id, LOG_SUFFIX)


def run_suite(
    suite: Suite, agents: tuple[str, ...], checkpoint: str, out: Path, workers: int = 2, fresh_autopilot: bool = False,
    sensors: dict[str, tuple[str, ...]] | None = None, progress: bool = True, keep_logs: bool = False,
    overwrite: bool = False, agent_config: str = "", suite_file: Path | None = None,
    agent_timeout_s: float = DEFAULT_AGENT_TIMEOUT_S, repetitions: int = 1,
) -> BenchmarkReport:  # fmt: skip
    """Drive the suite with each of `agents` (on the same routes and traffic, in one pool), each
    route `repetitions` times with other traffic seeds (priboot.benchmark.repetitions). One
    agent writes `out/<condition>.json` (leaderboard results) and `out/summary.json`; several write
    the same into `out/<agent>/` each, and `out/suite.json` is the suite driven (so the output
    says its routes whatever later becomes of the suite's name or file). The autopilot's figures
    are the suite's stored ones unless `fresh_autopilot` (or the suite has none): then it drives
    the same routes too. `keep_logs`:
    each agent's drives are also written as logs, `<its out>/logs/<condition>/<route id>.mcap` (what a
    report's clips are rendered from). Existing outputs are refused unless `overwrite`, and then
    only a benchmark's own files are replaced (`claim_benchmark_outputs`). A user's agent
    (`path/to/agent.py:Name`, priboot.sim.agent_file) is made with `agent_config`; its files go
    into `out/<Name>/`. `suite_file`: the file the suite was read from (never written over).
    Each agent's DS is compared drive by drive with the autopilot's (when driven) and the first
    agent's: `BenchmarkReport.paired` and each summary's `paired`."""
    suite = replace(suite, conditions=repeated(suite.conditions, repetitions))
    inputs = [*([suite_file] if suite_file is not None else []), *benchmark_inputs(agents, checkpoint, agent_config)]
    claim_benchmark_outputs(suite, agents, out, keep_logs, overwrite, inputs)
    need_autopilot = "autopilot" not in agents and (
        fresh_autopilot or any(c.autopilot is None for c in suite.conditions)
    )
    driving = (*agents, "autopilot") if need_autopilot else agents
    crashed: list[dict[str, str]] = []
    log_dirs = {a: agent_out(out, agents, a) / "logs" for a in agents} if keep_logs else None
    driven = drive_conditions(suite.conditions, driving, checkpoint, workers, progress, crashed, log_dirs=log_dirs,
                              agent_config=agent_config, agent_timeout_s=agent_timeout_s)  # fmt: skip
    reference: dict[str, dict[str, Any] | None] = {}
    for condition in suite.conditions:
        if "autopilot" in driving:
            reference[condition.name] = figures(driven[(condition.name, "autopilot")])
        else:
            reference[condition.name] = condition.autopilot
    out.mkdir(parents=True, exist_ok=True)
    save_suite(suite, out / SUITE_FILE)
    paired = paired_against(suite, driving, driven)
    results = {}
    for agent in agents:
        where = agent_out(out, agents, agent)
        agent_sensors = (sensors or {}).get(agent, ())
        used = agent_argument(agent, checkpoint, agent_config)
        results[agent] = _write_agent(suite, agent, used, where, driven, crashed, reference, need_autopilot,
                                      agent_sensors, paired.get(agent, {}))  # fmt: skip
    return BenchmarkReport(suite, agents, results, reference, paired)


def paired_against(
    suite: Suite, driving: tuple[str, ...], driven: dict[tuple[str, str], list[ScoredRoute]]
) -> dict[str, dict[str, dict[str, dict[str, float]]]]:  # fmt: skip
    """Each driver's DS minus the autopilot's and the first driver's, drive by drive on the same
    routes and seeds (conditions share route ids, so pairs are made within a condition), per
    condition and over the whole suite."""
    references = [r for r in ("autopilot", driving[0]) if r in driving]
    out: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
    for agent in (a for a in driving if a != "autopilot"):
        for reference in dict.fromkeys(references):
            if reference == agent:
                continue
            by_condition = {c.name: paired_diffs(driven[(c.name, agent)], driven[(c.name, reference)])
                            for c in suite.conditions}  # fmt: skip
            rows = {name: f for name, diffs in by_condition.items() if (f := difference_figures(diffs))}
            every = difference_figures([d for diffs in by_condition.values() for d in diffs])
            if every is not None:
                out.setdefault(agent, {})[agent_label(reference)] = {**rows, "suite": every}
    return out


def agent_out(out: Path, agents: tuple[str, ...], agent: str) -> Path:
    """Where an agent's files go: `out` for a lone agent, else `out/<agent>` (a user's agent:
    `out/<its entry point>`)."""
    return out if len(agents) == 1 else out / agent_label(agent)


def _write_agent(
    suite: Suite, agent: str, agent_file: str, out: Path, driven: dict[tuple[str, str], list[ScoredRoute]],
    crashed: list[dict[str, str]], reference: dict[str, dict[str, Any] | None], fresh_autopilot: bool,
    sensors: tuple[str, ...], paired: dict[str, dict[str, dict[str, float]]],
) -> dict[str, dict[str, Any]]:  # fmt: skip
    """One agent's results file per condition and its summary.json into `out`; its figures.
    `agent_file`: what it was made with (agent_argument: a checkpoint or a user agent's config)."""
    out.mkdir(parents=True, exist_ok=True)
    made_with = {"checkpoint": agent_file or "shipped"} if takes_checkpoint(agent) else {}
    if is_agent_spec(agent) and agent_file:
        made_with = {"agent_config": agent_file}
    results: dict[str, dict[str, Any]] = {}
    for condition in suite.conditions:
        scored = driven[(condition.name, agent)]
        run = {"agent": agent, "safety_overrides": False, "suite": suite.name, "suite_version": suite.suite_version,
               "condition": condition.name}  # fmt: skip
        run.update(made_with)
        write_results(out / f"{condition.name}.json", scored, rule_set(RULES), DEFAULT_IRS_LAMBDA, run, sensors)
        results[condition.name] = figures(scored)
        results[condition.name]["crashed"] = sum(c["condition"] == condition.name and c["agent"] == agent
                                                 for c in crashed)  # fmt: skip
    summary = {"suite": suite.name, "suite_version": suite.suite_version, "agent": agent,
               "checkpoint": "", **made_with, "rules": RULES,
               "autopilot": "fresh" if fresh_autopilot or agent == "autopilot" else "stored", "conditions": results,
               "autopilot_conditions": reference, "paired": paired,
               "crashed": [c for c in crashed if c["agent"] == agent]}  # fmt: skip
    write_atomically(out / SUMMARY_FILE, orjson.dumps(summary, option=orjson.OPT_INDENT_2))
    return results


def report_table(report: BenchmarkReport) -> str:
    """One row per condition and driver: each agent's figures, then the autopilot's."""
    every = [f for by_condition in report.figures.values() for f in by_condition.values()]
    kinds = sorted({k for f in (*every, *(r for r in report.autopilot.values() if r)) for k in f.get("per_km", {})})
    short = {k: k.replace("_infractions", "").replace("collisions_", "coll_") for k in kinds}
    rows = []
    for condition in report.suite.conditions:
        name = condition.name
        drivers = [(agent_label(agent), report.figures[agent][name]) for agent in report.agents]
        if "autopilot" not in report.agents:
            drivers.append(("autopilot", report.autopilot.get(name)))
        for who, f in drivers:
            if f is None:
                continue
            per_km = ", ".join(f"{short[k]} {v:.2f}" for k, v in sorted(f.get("per_km", {}).items())) or "-"
            routes = f"{f['routes']}" + (f" (+{f['crashed']} failed)" if f.get("crashed") else "")
            ds = f"{f['ds']:.1f}" + (f" +-{f['ds_spread']:.1f}" if "ds_spread" in f else "")
            rows.append([name, who, routes, ds, f"{f['rc']:.1f}", f"{f['irs']:.1f}", f"{f['km']:.1f}", per_km])
    repetitions = max((f.get("repetitions", 1) for f in every), default=1)
    title = f"suite {report.suite.name} v{report.suite.suite_version}, rules {RULES}"
    if repetitions > 1:
        title += f", {repetitions} repetitions (routes counts drives; DS +- the spread of the repetitions' means)"
    table = title + "\n" + format_table(["condition", "driver", "routes", "DS", "RC", "IRS", "km", "per km"], rows)
    return table + scenario_table(report) + paired_table(report)


def paired_table(report: BenchmarkReport) -> str:
    """Each driver's DS minus a reference's, drive by drive (same routes and seeds): the mean
    and its standard error per condition and over the suite; "" when nothing is paired."""
    rows = []
    names = [c.name for c in report.suite.conditions] + ["suite"]
    for agent, by_reference in report.paired.items():
        for reference, by_condition in by_reference.items():
            cells = [f"{d['mean']:+.1f} +-{d['se']:.1f}" if (d := by_condition.get(n)) else "-" for n in names]
            rows.append([f"{agent_label(agent)} - {reference}", *cells])
    if not rows:
        return ""
    return ("\n\npaired DS differences (mean +- standard error over the drives both made)\n"
            + format_table(["drivers", *names], rows))  # fmt: skip


def scenario_table(report: BenchmarkReport) -> str:
    """Per scenario kind and driver, over the whole suite: success rate (passed with no
    infraction), infractions and timeouts; "" when the suite has no scenarios."""
    drivers = {agent: list(report.figures[agent].values()) for agent in report.agents}
    if "autopilot" not in report.agents:
        drivers["autopilot"] = [f for f in report.autopilot.values() if f]
    totals: dict[tuple[str, str], dict[str, int]] = {}
    for who, by_condition in drivers.items():
        for f in by_condition:
            for kind, row in f.get("scenarios", {}).items():
                total = totals.setdefault((kind, who), dict.fromkeys(row, 0))
                for key, value in row.items():
                    total[key] = total.get(key, 0) + value
    if not totals:
        return ""
    rows = [
        [kind, who, str(t["scenarios"]), f"{100.0 * t['passed'] / max(t['scenarios'], 1):.0f}%",
         str(t["infractions"]), str(t["timeouts"])]
        for (kind, who), t in sorted(totals.items(), key=lambda item: (item[0][0], list(drivers).index(item[0][1])))
    ]  # fmt: skip
    return "\n\nscenarios\n" + format_table(["kind", "driver", "scenarios", "success", "infractions", "timeouts"], rows)
