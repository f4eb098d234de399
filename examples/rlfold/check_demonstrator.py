"""The demonstrator checked where the learner goes: the expert's infraction rate on the states the
learner visits, against the rate on the expert's own states (RoG-DAgger's lesson: a rule-based
expert's labels from a learner's states collided in 29.6 % of cases, against 0.47 % from its own).

    python examples/rlfold/check_demonstrator.py rl.pt [--episodes 10] [--every-s 3] [--horizon-s 5]

For each of --episodes fixed routes (seeds apart from training's and validation's), and each
takeover time t = every-s, 2 every-s, ... up to --last-s:
  - learner's states: the learner (its mean action) drives from the start to t, then the expert's
    command (`info["expert"]`) drives for --horizon-s;
  - expert's own states: the expert drives throughout, and the same window [t, t + horizon-s)
    is read off its drive.
A window is counted where the drive is still going at t (a learner that left its route before t
has no state there). A window fails where an infraction of a moment (a collision, a red light, a
stop sign, an emergency vehicle not yielded to: what fails a scenario) comes within it, and the
route is left (route deviation or a blocked ego) is counted apart. Nothing ends a drive early but
leaving the route or reaching its goal, as on the leaderboard. Each takeover re-drives its route
from the start with the same seed (the env is deterministic for a seed), so every window is
the learner's own state, not a saved copy of one.

Prints one row per driver of the states (windows, the share that fail, those that fail within
1 s of the takeover, too soon for any driver; per kind; the route left)
and the paired difference over the windows both have; --out writes the table as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))  # agent.py, beside this file
from agent import OBSERVATIONS, load_checkpoint, load_policy, observation, to_command  # noqa: E402

from logs.atomic import write_atomically  # noqa: E402
from logs.errors import PribootError  # noqa: E402
from logs.outputs import OutputKind, claim_output, head_text  # noqa: E402
from metrics.events import InfractionKind  # noqa: E402
from priboot.benchmark.run import SCENARIO_FAILURES  # noqa: E402
from priboot.camera.config import CameraConfig  # noqa: E402
from priboot.env import UrbanDriveEnv  # noqa: E402
from priboot.report.table import format_table  # noqa: E402

CHECK_SEED = 2 * 10**6  # route k's seed: apart from training's (seed + i) and validation's (10**6 + k)
LEFT_ROUTE = frozenset({InfractionKind.ROUTE_DEVIATION.value, InfractionKind.VEHICLE_BLOCKED.value})
FAILURES = frozenset(k.value for k in SCENARIO_FAILURES)
NO_TIME_S = 1.0  # a window failing this soon after the takeover was lost before the expert could act
TABLE_KIND = "priboot.demonstrator-check"  # the --out JSON's first key: what --overwrite may replace
TABLE = OutputKind(
    "a demonstrator check's table (JSON)", lambda p: p.is_file() and f'"kind": "{TABLE_KIND}"' in head_text(p, 256)
)


@dataclass
class Drive:
    """One drive's infractions as (time s, kind), and how long it went on."""

    events: list[tuple[float, str]] = field(default_factory=list)
    end_s: float = 0.0
    ended_early: bool = False  # it left the route (not the goal, not the window's end)


def drive(env: UrbanDriveEnv, seed: int, learner: torch.nn.Module | None, takeover_s: float, until_s: float,
          max_speed_mps: float) -> Drive:  # fmt: skip
    """Reset with seed; the learner drives before takeover_s (None: the expert throughout), the
    expert after it, to until_s or the episode's end."""
    obs, info = env.reset(seed=seed)
    lidar_range_m, result, seen = env.camera_config.lidar_range_m, Drive(), 0
    while info["time_s"] < until_s:
        if learner is not None and info["time_s"] < takeover_s:
            o = {k: torch.from_numpy(v[None]) for k, v in observation(obs, lidar_range_m).items()}
            with torch.no_grad():
                action = to_command(learner(o).numpy(), max_speed_mps)[0]
        else:
            action = info["expert"]["command"]
        obs, _, terminated, truncated, info = env.step(action)
        new, seen = info["infractions"][seen:], len(info["infractions"])
        result.events += [(info["time_s"], kind) for kind in new]
        if terminated or truncated:
            result.ended_early = bool(LEFT_ROUTE & set(new))
            break
    result.end_s = info["time_s"]
    return result


def window(d: Drive, start_s: float, horizon_s: float) -> dict[str, object]:
    """What happened in [start_s, start_s + horizon_s) of a drive."""
    inside = [(t, k) for t, k in d.events if start_s <= t < start_s + horizon_s]
    kinds = [k for _, k in inside]
    first = min((t for t, k in inside if k in FAILURES), default=None)
    return {"failed": first is not None, "kinds": sorted(set(kinds) & FAILURES),
            "first_s": None if first is None else first - start_s,
            "left_route": any(k in LEFT_ROUTE for k in kinds)}  # fmt: skip


def summary(name: str, windows: list[dict]) -> dict[str, object]:
    n = len(windows)
    per_kind = {k: sum(k in w["kinds"] for w in windows) for k in sorted(FAILURES)}
    return {"states": name, "windows": n, "failed": sum(w["failed"] for w in windows),
            "fail_rate": sum(w["failed"] for w in windows) / n if n else float("nan"),
            "within_1s": sum(w["failed"] and w["first_s"] < NO_TIME_S for w in windows),
            "left_route": sum(w["left_route"] for w in windows), "per_kind": per_kind}  # fmt: skip


def check(checkpoint_path: str, expert: str, episodes: int, every_s: float, last_s: float, horizon_s: float,
          town: str | None, density: str | None, progress: bool = True) -> dict[str, object]:  # fmt: skip
    checkpoint = load_checkpoint(checkpoint_path)
    config = checkpoint["config"]
    learner, max_speed_mps = load_policy(checkpoint), float(config["max_speed_mps"])
    env = UrbanDriveEnv(town=town or config["town"], density=density or config["density"],
                        route_length_m=float(config["route_length_m"]), observations=OBSERVATIONS,
                        terminate_on=(), max_speed_mps=max_speed_mps, expert=expert,
                        camera=CameraConfig())  # fmt: skip
    takeovers = [every_s * j for j in range(1, int(last_s / every_s + 1e-9) + 1)]
    learner_windows, expert_windows, paired = [], [], []
    bar = tqdm(total=episodes * (len(takeovers) + 1), unit="drive", disable=not progress)
    try:
        for k in range(episodes):
            seed = CHECK_SEED + k
            own = drive(env, seed, None, 0.0, last_s + horizon_s, max_speed_mps)
            bar.update(1)
            for t in takeovers:
                theirs = drive(env, seed, learner, t, t + horizon_s, max_speed_mps)
                bar.update(1)
                if theirs.end_s < t or (theirs.ended_early and theirs.end_s <= t):
                    bar.update(len(takeovers) - takeovers.index(t) - 1)
                    break  # the learner's drive ended before t: no state of its own there or later
                w_learner = window(theirs, t, horizon_s)
                learner_windows.append(w_learner)
                if own.end_s >= t:
                    w_expert = window(own, t, horizon_s)
                    paired.append(float(w_learner["failed"]) - float(w_expert["failed"]))
            expert_windows += [window(own, t, horizon_s) for t in takeovers if own.end_s >= t]
    finally:
        bar.close()
        env.close()
    diffs = np.array(paired)
    rows = [summary("learner's", learner_windows), summary("expert's own", expert_windows)]
    return {"kind": TABLE_KIND, "windows": rows, "horizon_s": horizon_s, "every_s": every_s, "episodes": episodes,
            "paired": {"windows": len(diffs), "difference": float(diffs.mean()) if len(diffs) else float("nan"),
                       "standard_error": float(diffs.std(ddof=1) / np.sqrt(len(diffs))) if len(diffs) > 1
                       else float("nan")}}  # fmt: skip


def print_table(result: dict) -> None:
    kinds = sorted(FAILURES)
    rows = [[r["states"], r["windows"], f"{100 * r['fail_rate']:.1f} %", r["within_1s"],
             *[r["per_kind"][k] for k in kinds], r["left_route"]] for r in result["windows"]]  # fmt: skip
    short = [k.removeprefix("collisions_").removesuffix("_infractions").replace("_", " ") for k in kinds]
    print(format_table(["states", "windows", "fail", f"in first {NO_TIME_S:g} s", *short, "left route"], rows))
    p = result["paired"]
    print(f"paired over {p['windows']} windows: learner's - expert's own = {100 * p['difference']:+.1f} "
          f"± {100 * p['standard_error']:.1f} points (windows of {result['horizon_s']:g} s)")  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="an RLfOLD checkpoint (examples/rlfold/train.py --out)")
    parser.add_argument("--expert", default="local", help="the demonstrator: local (the shipped checkpoint), a "
                        "checkpoint, or tcp://host:port (default local)")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=10, help="fixed routes (default 10)")
    parser.add_argument("--every-s", type=float, default=3.0, help="seconds between takeovers (default 3)")
    parser.add_argument("--last-s", type=float, default=30.0, help="the last takeover's time (default 30 s)")
    parser.add_argument("--horizon-s", type=float, default=5.0, help="how long the expert drives (default 5 s)")
    parser.add_argument("--town", help="the routes' town (default: the learner's training town)")
    parser.add_argument("--density", help="traffic (default: the learner's)")
    parser.add_argument("--out", help="write the table here (JSON)")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it is such a table")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.episodes < 1:
            raise PribootError(f"--episodes must be >= 1, got {args.episodes}")
        if not (0 < args.every_s <= args.last_s) or not args.horizon_s > 0:
            raise PribootError(f"need 0 < --every-s ({args.every_s}) <= --last-s ({args.last_s}) and "
                               f"--horizon-s > 0 ({args.horizon_s})")  # fmt: skip
        if args.out:
            claim_output(Path(args.out), TABLE, args.overwrite, [])
        torch.set_num_threads(1)
        result = check(args.checkpoint, args.expert, args.episodes, args.every_s, args.last_s, args.horizon_s,
                       args.town, args.density, progress=not args.no_progress)  # fmt: skip
    except (ValueError, PribootError) as exc:
        parser.exit(2, f"check_demonstrator.py: error: {exc}\n")
    print_table(result)
    if args.out:
        write_atomically(Path(args.out), json.dumps(result, indent=2).encode())
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
