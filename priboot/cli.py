"""The `priboot` command line: parse, call, print. The one place that knows every room."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from logs.errors import PribootError
from priboot.cli_options import add_field_options, field_values
from priboot.expert import DEFAULT_RUNTIME, RUNTIMES
from priboot.expert.device import DEFAULT_DEVICE
from priboot.expert.train_args import TrainArgs
from priboot.report.report_options import ReportOptions
from priboot.route_defaults import DEFAULT_DENSITY, DEFAULT_MIN_ROUTE_LENGTH_M, DEFAULT_SAMPLING_SEED, DEFAULT_TOWN

if TYPE_CHECKING:  # the commands import their rooms lazily, so `priboot --help` stays fast
    from metrics.results import ScoredRoute
    from metrics.rules import RuleSet
    from priboot.map.town import Town

DESCRIPTION = """\
priboot: a driving expert learned from privileged bird's-eye views and human-style driving
logs, on the Eclipse SUMO traffic simulator."""


OVERWRITE_HELP = "replace outputs that exist, if they are what this command writes (never anything else)"


def _add_overwrite(parser: argparse.ArgumentParser, what: str = "") -> None:
    """--overwrite: the one overwrite policy (logs.outputs; README, Outputs)."""
    parser.add_argument("--overwrite", action="store_true", help=f"replace {what} if it exists" if what
                        else OVERWRITE_HELP)  # fmt: skip


def _add_towns(sub: argparse._SubParsersAction) -> None:
    towns = sub.add_parser("towns", help="list, build, import (OpenStreetMap) and look at towns and networks")
    tsub = towns.add_subparsers(dest="towns_command", required=True, metavar="ACTION")
    tsub.add_parser("list", help="the built-in towns and whether they are built")
    build = tsub.add_parser("build", help="build towns into the cache (done on first use anyway)")
    build.add_argument("name", nargs="?", help="a built-in town name, gen:<family>:<seed> or gen:<family>:<a>-<b>")
    build.add_argument("--all", action="store_true", help="build every built-in town")
    build.add_argument("--force", action="store_true", help="rebuild even if the cache is fresh")
    show = tsub.add_parser("show", help="draw a town's map with junction control and signals marked")
    show.add_argument("name", help="a built-in town name, sumo:<name> or a .net.xml(.gz) path")
    show.add_argument("--out", type=Path, required=True, help="PNG file to write")
    _add_overwrite(show, "--out (a PNG)")
    osm = tsub.add_parser(
        "import-osm", help="an OpenStreetMap extract as a network priboot drives on (netconvert, deterministic)",
        description="Runs netconvert with what a driving user needs: sidewalks and crossings guessed where OSM "
        "lacks them, signals guessed and joined, junction clusters joined, roundabouts and ramps guessed, only "
        "edges road users may use, no polygons, the built-in towns' junction corner rules. The same extract "
        "always gives the same bytes. Use the output wherever a town name goes.",
    )  # fmt: skip
    osm.add_argument("osm", type=Path, help="the .osm (.osm.xml, .osm.gz) file, e.g. an openstreetmap.org export")
    osm.add_argument("--out", type=Path, required=True, help="network to write: .net.xml or .net.xml.gz")
    _add_overwrite(osm, "--out (a SUMO network)")


def _add_sampling_options(
    parser: argparse.ArgumentParser, count: int | None, count_help: str, density: str | None = DEFAULT_DENSITY,
    density_help: str = "background traffic: empty, regular, dense", seed_help: str = "sampling seed",
) -> None:  # fmt: skip
    """--town, --count, --min-length-m, --density and --seed, for the commands that sample routes."""

    def shown(text: str, default: object) -> str:
        return text if default is None or "default" in text else f"{text} (default {default})"

    parser.add_argument("--town", default=None, help=f"town name or network path (default {DEFAULT_TOWN})")
    parser.add_argument("--count", type=int, default=count, help=shown(count_help, count))
    parser.add_argument("--min-length-m", type=float, default=DEFAULT_MIN_ROUTE_LENGTH_M,
                        help=shown("length of sampled routes", f"{DEFAULT_MIN_ROUTE_LENGTH_M:g}"))  # fmt: skip
    parser.add_argument("--density", default=density, help=shown(density_help, density))
    parser.add_argument("--seed", type=int, default=DEFAULT_SAMPLING_SEED, help=shown(seed_help, DEFAULT_SAMPLING_SEED))


def _add_routes(sub: argparse._SubParsersAction) -> None:
    routes = sub.add_parser("routes", help="sample and check route sets")
    rsub = routes.add_subparsers(dest="routes_command", required=True, metavar="ACTION")
    sample = rsub.add_parser("sample", help="sample connected routes with turns at junctions")
    _add_sampling_options(sample, count=10, count_help="number of routes")
    sample.add_argument("--out", type=Path, required=True, help="route-set JSON file to write")
    sample.add_argument("--scenarios", default=None, metavar="KIND,...",
                        help="place these Leaderboard 2.0 scenario kinds on every route where it has room "
                             "(`priboot scenarios list` names them)")  # fmt: skip
    _add_overwrite(sample, "--out (a route set)")
    check = rsub.add_parser("check", help="validate a route-set file against its towns")
    check.add_argument("file", type=Path)


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    scenarios = sub.add_parser("scenarios", help="the Leaderboard 2.0 scenario kinds routes may hold",
                               description="Scenario kinds, named after their CARLA Leaderboard 2.0 counterparts; "
                               "`priboot routes sample --scenarios KIND,...` places them on routes.")  # fmt: skip
    ssub = scenarios.add_subparsers(dest="scenarios_command", required=True, metavar="ACTION")
    ssub.add_parser("list", help="each kind: its names, what happens, its timeout and parameters")


def _add_agent_timeout(parser: argparse.ArgumentParser, past_it: str, default: float | None = 30.0) -> None:
    parser.add_argument("--agent-timeout-s", type=float, default=default, metavar="S",
                        help=f"your own agent's wall-clock limit for each call (its loading, reset, act), in "
                             f"seconds (default 30); past it, {past_it}")  # fmt: skip


def _add_drive(sub: argparse._SubParsersAction) -> None:
    drive = sub.add_parser(
        "drive",
        help="drive routes with an agent and report what happened",
        description="Drive an agent over routes in the live SUMO world. Without --routes, samples "
        "--count routes on --town with --seed.",
    )
    drive.add_argument("--agent", default="autopilot", help="autopilot (default), expert, labeller, blind or idle; "
                       "or a split driver speed=A+path=B (A's target speed, B's steering; A, B: expert, labeller, "
                       "blind); or your own: path/to/agent.py:Name or package.module:Name")  # fmt: skip
    drive.add_argument("--agent-config", default=None, metavar="FILE",
                       help="handed to your own agent's setup(config_path)")  # fmt: skip
    _add_agent_timeout(drive, "the drive stops with an error naming the call and the step")
    drive.add_argument("--checkpoint", default=None, help="the expert's checkpoint (default: the shipped one)")
    drive.add_argument("--log-dir", type=Path, default=None, help="also write a log (.mcap) of each drive here")
    drive.add_argument("--routes", type=Path, default=None, help="route-set JSON file")
    _add_sampling_options(drive, count=1, count_help="routes to sample without --routes")
    _add_scoring_options(drive)


def _add_scoring_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("results.json"),
        help="results file in the CARLA Leaderboard 2.0 format, plus IRS and events (default results.json)",
    )  # fmt: skip
    parser.add_argument(
        "--rules",
        default="lb2",
        help="scoring rule set: lb2 (default), lb2-flow (lb2, minimum speed against the ego's flow only), "
        "lb1, lb21, bench2drive (see the README)",
    )
    parser.add_argument(
        "--lambda", dest="irs_lambda", type=float, default=1.0,
        help="lambda of the Infraction Rate Score (default 1.0; larger punishes infraction rates harder)",
    )  # fmt: skip
    parser.add_argument("--plot", type=Path, default=None, help="PNG map of the routes with infractions marked")
    _add_overwrite(parser)


def _add_train(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser(
        "train",
        help="train the expert on logs (behaviour cloning, then bootstrapping rounds)",
        description="Train the expert: samples from the logs (BEV, measurements, future waypoints and target speed, "
        "plus perturbed recovery copies), epochs with early stopping on held-out logs, then --rounds bootstrapping "
        "rounds in which the expert drives new routes and SUMO's driver model labels what it saw. Writes the "
        "checkpoint and a PNG of the loss curves beside it. Deterministic for a seed.",
    )
    train.add_argument("--logs", type=Path, required=True, help="directory of logs (priboot logs record)")
    train.add_argument("--out", type=Path, required=True, help="checkpoint to write (.pt)")
    _add_overwrite(train, "--out (a checkpoint) and its curves (.png); --resume implies it")
    add_field_options(train, TrainArgs)  # --preset, --epochs, --rounds, ...: TrainArgs' fields and defaults
    train.add_argument(
        "--resume", action="store_true",
        help="go on from OUT.state/ where an interrupted run with the same arguments and logs stopped (its "
        "progress is saved after every epoch and round); --rounds may be raised to add rounds to a finished run",
    )  # fmt: skip


def _add_spread_heads(sub: argparse._SubParsersAction) -> None:
    spread = sub.add_parser(
        "spread-heads",
        help="fit spread heads onto a trained expert: its uncertainty, reported beside each command",
        description="The network frozen, fit K heads of its own (path and target speed) on the logs' samples, "
        "each on its own bootstrap of them. Their disagreement is the expert's spread, reported in the env's "
        "info['expert']['spread'] and in the server's replies (protocol version 3): [target speed m/s, path m]. "
        "What drives is unchanged. Writes a copy of the checkpoint with the heads (and its int8 calibration).",
    )  # fmt: skip
    spread.add_argument("checkpoint", type=Path, help="a trained expert checkpoint (.pt)")
    spread.add_argument("--logs", type=Path, required=True, help="directory of logs (priboot logs record)")
    spread.add_argument("--out", type=Path, required=True, help="the checkpoint with spread heads to write")
    spread.add_argument("--heads", type=int, default=8, help="spread heads, 2..16 (default 8)")
    spread.add_argument("--input", choices=("fused", "trunk"), default="trunk", help="what the heads read: the "
                        "conv trunk's map with the measurements, or the driving heads' fused features "
                        "(default trunk)")  # fmt: skip
    spread.add_argument("--hidden", type=int, default=16, help="each head's hidden layer width; 0: linear heads "
                        "(default 16)")  # fmt: skip
    spread.add_argument("--lr", type=float, default=1e-3, help="the heads' learning rate (default 1e-3)")
    spread.add_argument("--epochs", type=int, default=15, help="passes over the samples (default 15)")
    spread.add_argument("--seed", type=int, default=0)
    spread.add_argument("--workers", type=int, default=2, help="processes rendering the logs' samples")
    _add_overwrite(spread, "--out (a checkpoint) and its calibration")


def _add_score(sub: argparse._SubParsersAction) -> None:
    score = sub.add_parser(
        "score",
        help="score logged drives: infractions, Driving Score, Infraction Rate Score",
        description="Replay logs through the infraction detectors and score each drive with the Driving Score "
        "and the Infraction Rate Score. Writes a leaderboard-compatible results file and prints a table. "
        "Directories are searched for *.mcap; unreadable logs in them are skipped with a warning.",
    )
    score.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="log files (.mcap) or directories of logs")
    _add_scoring_options(score)


def _add_logs(sub: argparse._SubParsersAction) -> None:
    logs = sub.add_parser("logs", help="record, import and inspect driving logs (MCAP)")
    lsub = logs.add_subparsers(dest="logs_command", required=True, metavar="ACTION")
    record = lsub.add_parser(
        "record",
        help="record human-style logs: SUMO's driver with a sampled profile per log",
        description="Drive each route with the autopilot in human style (a driver profile drawn per log) "
        "and write one MCAP log per route. Without --routes, samples --count routes on --town.",
    )
    record.add_argument("--routes", type=Path, default=None, help="route-set JSON file (default: sample routes)")
    _add_sampling_options(
        record, count=None, count_help="number of logs (default: all routes, or 4 sampled)", density=None,
        density_help="override the routes' background traffic density",
        seed_help="seeds route sampling and driver profiles",
    )  # fmt: skip
    record.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    record.add_argument("--out", type=Path, required=True, help="directory for the logs")
    _add_overwrite(record, "logs (and results.json) of the same names in --out")
    _add_scene_options(record, "also write Foxglove scene channels (map, route, actors, signals, tf, BEV) in each log")
    fox = lsub.add_parser(
        "foxglove",
        help="a copy of a log with Foxglove scene channels, to open in Foxglove",
        description="Write a copy of LOG with the channels Foxglove shows as a scene beside its frames: "
        "/foxglove/map (lanes, sidewalks, junctions, stop signs), /foxglove/route, /foxglove/actors (boxes "
        "coloured by class, the ego in green), /foxglove/signals (stop lines coloured by state), /foxglove/tf "
        "(map -> ego) and /foxglove/bev (the BEV in colour). The copy is still a priboot log: it replays and "
        "scores as the original. Open it in Foxglove (File > Open local file) and add a 3D and an Image panel.",
    )  # fmt: skip
    fox.add_argument("log", type=Path, help="a log (.mcap)")
    fox.add_argument("--out", type=Path, required=True, help="the scene log to write (.mcap)")
    _add_overwrite(fox, "--out (a priboot log)")
    _add_scene_options(fox, None)
    fcd = lsub.add_parser("import-fcd", help="turn SUMO FCD output into a log, one vehicle as the ego")
    fcd.add_argument("fcd", type=Path, help="FCD file written by sumo --fcd-output")
    fcd.add_argument("--net", required=True, help="the network the FCD was recorded on (town name or path)")
    fcd.add_argument("--ego", required=True, help="vehicle id to log as the ego")
    fcd.add_argument("--out", type=Path, required=True, help="log file to write (.mcap)")
    _add_overwrite(fcd, "--out (a priboot log)")
    info = lsub.add_parser("info", help="summarise a log, or every log in a directory")
    info.add_argument("path", type=Path)


def _add_scene_options(parser: argparse.ArgumentParser, flag_help: str | None) -> None:
    """--foxglove (where the scene is optional) and the BEV preset its image channel draws."""
    if flag_help is not None:
        parser.add_argument("--foxglove", action="store_true", help=flag_help)
    parser.add_argument("--scene-bev", default="default", metavar="PRESET",
                        help="BEV preset of /foxglove/bev ('priboot bev presets'; 'none': no image)")  # fmt: skip


def _scene_bev(name: str) -> str | None:
    from priboot.bev.config import preset

    if name == "none":
        return None
    preset(name)  # an unknown preset: one line, before any work
    return name


def _add_bev(sub: argparse._SubParsersAction) -> None:
    bev = sub.add_parser("bev", help="privileged bird's-eye views: presets, videos of logs, single views")
    bsub = bev.add_subparsers(dest="bev_command", required=True, metavar="ACTION")
    bsub.add_parser("presets", help="the BEV presets: size, resolution, view and channels")
    render = bsub.add_parser("render", help="a colour video (and/or PNGs) of what a log's ego sees")
    _add_log_video_options(render)
    render.add_argument("--preset", default="default", help="BEV preset (priboot bev presets lists them)")
    show = bsub.add_parser("show", help="one BEV picture of a town at a pose (no traffic)")
    show.add_argument("--town", default=None, help="town name or network path (default grid)")
    show.add_argument("--at", required=True, help="X,Y,YAW: metres, metres, degrees counter-clockwise from east")
    show.add_argument("--preset", default="default", help="BEV preset (priboot bev presets lists them)")
    show.add_argument("--out", type=Path, required=True, help="PNG file to write")
    _add_overwrite(show, "--out (a PNG)")


def _add_log_video_options(render: argparse.ArgumentParser) -> None:
    """A log in, a video and/or PNG frames out (bev render, camera render)."""
    render.add_argument("log", type=Path, help="a log (.mcap)")
    render.add_argument("--out", type=Path, default=None, help="video file to write (.mp4)")
    render.add_argument("--png", type=Path, default=None, help="directory for PNG frames")
    render.add_argument("--every", type=int, default=1, help="with --png: every Nth frame (default 1)")
    _add_overwrite(render, "--out (a video) and --png (a directory of PNGs)")


def _add_camera(sub: argparse._SubParsersAction) -> None:
    from priboot.camera.config import CameraConfig

    camera = sub.add_parser("camera", help="the front semantic camera and its depth (non-privileged observations)")
    csub = camera.add_subparsers(dest="camera_command", required=True, metavar="ACTION")
    render = csub.add_parser("render", help="a video (and/or PNGs) of what the camera sees along a log's drive")
    _add_log_video_options(render)
    add_field_options(render, CameraConfig)
    show = csub.add_parser("show", help="one camera picture (labels beside depth) of a town at a pose (no traffic)")
    show.add_argument("--town", default=None, help="town name or network path (default grid)")
    show.add_argument("--at", required=True, help="X,Y,YAW of the ego's centre: metres, metres, degrees "
                      "counter-clockwise from east")  # fmt: skip
    show.add_argument("--out", type=Path, required=True, help="PNG file to write")
    add_field_options(show, CameraConfig)
    _add_overwrite(show, "--out (a PNG)")


def _add_export(sub: argparse._SubParsersAction) -> None:
    export = sub.add_parser("export", help="export drives for other tools: ROS bags")
    esub = export.add_subparsers(dest="export_command", required=True, metavar="FORMAT")
    bag = esub.add_parser(
        "rosbag",
        help="logs as ROS bags (rosbag2 with mcap or sqlite3 storage, or ROS 1)",
        description="Export logs as ROS bags with standard messages: /clock, /tf (map -> base_link), /ego/odom, "
        "/route, /actors (MarkerArray), /signals (priboot_msgs/TrafficSignalArray), /bev/image (bgr8) and, with "
        "--bev-channels, one mono8 image per BEV channel. One log file: --out is the bag. Several logs or a "
        "directory: --out is a directory with one bag per log; unreadable logs in a directory are skipped with "
        "a warning. Streams: memory does not grow with the log.",
    )
    bag.add_argument(
        "inputs", nargs="+", type=Path, metavar="LOG|DIR|DATASET",
        help="log files (.mcap), directories of logs, or one dataset of priboot generate (stored with 'frame')",
    )  # fmt: skip
    bag.add_argument(
        "--format", default="rosbag2-mcap", help="rosbag2-mcap (default), rosbag2-sqlite3 or rosbag1 (a .bag file)"
    )
    bag.add_argument("--out", type=Path, required=True, help="the bag (one log) or a directory of bags")
    bag.add_argument("--preset", default="default", help="BEV preset of /bev/image (priboot bev presets lists them)")
    bag.add_argument("--no-bev", action="store_true", help="leave out the BEV images (much faster, smaller bags)")
    bag.add_argument("--bev-channels", action="store_true", help="also one mono8 image per BEV channel")
    _add_overwrite(bag, "bags that already exist (only ROS bags: a directory holding anything else is refused)")


def _add_benchmark(sub: argparse._SubParsersAction) -> None:
    bench = sub.add_parser(
        "benchmark", help="closed-loop driving quality on a fixed, versioned suite of routes, beside the autopilot",
        description="Drives every route of a shipped suite (priboot/benchmark/suites: 'small' for quick checks, "
        "'standard' for the full one) with one agent or several in worker processes, scores each as driven (lb2), "
        "writes a leaderboard results file per condition and summary.json into --out, and prints one row per condition "
        "and driver: DS, RC, IRS, infractions per km by kind, with SUMO's driver (the autopilot) on the same "
        "routes and traffic (its figures are stored in the suite; --fresh-autopilot drives it again).",
    )  # fmt: skip
    bench.add_argument("--agent", action="append", default=None, metavar="AGENT",
                       help="expert (default), labeller, autopilot, blind or idle, or a split driver "
                       "speed=A+path=B (A's target speed, B's steering: which half loses the points); several "
                       "(repeated or comma-separated, e.g. expert,labeller,speed=expert+path=labeller) drive the "
                       "same routes in one run, each agent's files in --out/<agent>/; or your own: "
                       "path/to/agent.py:Name or package.module:Name (files in --out/<Name>/)")  # fmt: skip
    bench.add_argument("--agent-config", default=None, metavar="FILE",
                       help="handed to your own agent's setup(config_path), in every worker")  # fmt: skip
    _add_agent_timeout(bench, "the route is left out of the figures as failed, and the run goes on")
    bench.add_argument("--checkpoint", default=None, help="the expert's checkpoint (default: the shipped one)")
    bench.add_argument("--suite", default="small",
                       help="a shipped suite (small: a quick look; validation: for ranking levers and ship decisions; "
                            "standard: the test, driven once at the end; scenarios) or a suite .json")  # fmt: skip
    bench.add_argument("--repetitions", type=int, default=1, metavar="N",
                       help="drive each route N times with other traffic seeds (the leaderboard's --repetitions; "
                            "N > 1 drives the autopilot too): the table gives each condition's spread over the "
                            "repetitions and every driver's paired difference with its standard error")  # fmt: skip
    bench.add_argument("--out", type=Path, required=True, help="directory for the results files and summary.json")
    bench.add_argument("--workers", type=int, default=2, help="worker processes, one SUMO world each (default 2)")
    bench.add_argument("--fresh-autopilot", action="store_true", help="drive the autopilot too, not its stored figures")
    bench.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_overwrite(bench, "the results, summaries, suite, logs and report of an earlier run in --out")
    bench.add_argument("--report", action="store_true",
                       help="also keep each drive's log (<out>/logs/) and write the HTML report (<out>/report.html), "
                       "its path printed at the end")  # fmt: skip


def _add_report(sub: argparse._SubParsersAction) -> None:
    report = sub.add_parser(
        "report", help="one self-contained HTML report of a dataset, a benchmark output or a results file",
        description="Write one HTML file that opens offline (pictures and clips inline): score tables per town and "
        "density, DS and IRS histograms, each town's map with the routes and their infractions (click a mark for "
        "its event), the worst routes first with their events and a short BEV clip around each infraction "
        "(rendered from the dataset's stored BEV or from the drives' logs), every route, and the job or suite "
        "that produced it.",
    )  # fmt: skip
    report.add_argument("source", type=Path, help="a dataset directory (priboot generate), a benchmark --out "
                        "directory or a results .json")  # fmt: skip
    report.add_argument("--out", type=Path, default=None, help="HTML file (default: DIR/report.html, RESULTS.html)")
    report.add_argument("--worst", type=int, default=ReportOptions.worst,
                        help=f"routes shown in full, lowest DS first (default {ReportOptions.worst})")  # fmt: skip
    report.add_argument("--no-clips", action="store_true", help="no BEV clips (a smaller, faster report)")
    _add_overwrite(report, "--out (a priboot report)")


def _seed_list(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be integers separated by commas, got {text!r}") from None
    return seeds


def _add_generate(sub: argparse._SubParsersAction) -> None:
    generate = sub.add_parser(
        "generate",
        help="generate a dataset: the expert drives many routes, every frame is stored and every route scored",
        description="Run a generation job (TOML; see --print-default-job). Without JOB, the built-in default job "
        "runs: 4 routes on grid with the shipped expert, into ./priboot-dataset. Rerunning a job into its "
        "directory resumes: completed routes are skipped. Shards are WebDataset tars; read them with "
        "datagen.dataset.GeneratedDataset.",
    )
    generate.add_argument("job", nargs="?", type=Path, default=None, help="job file (.toml); default: the built-in job")
    generate.add_argument(
        "--print-default-job", action="store_true", help="print the default job, documented, and exit"
    )
    generate.add_argument("--out", default=None, help="output directory (overrides the job's out)")
    generate.add_argument("--agent", default=None, help="who drives (overrides the job's agent): expert, "
                          "autopilot, labeller, blind, idle, or your own: path/to/agent.py:Name or "
                          "package.module:Name")  # fmt: skip
    generate.add_argument("--agent-config", default=None, metavar="FILE",
                          help="handed to your own agent's setup(config_path) (overrides agent_config)")  # fmt: skip
    _add_agent_timeout(generate, "the route fails with that reason and the job goes on (overrides agent_timeout_s)",
                       default=None)  # fmt: skip
    generate.add_argument("--workers", type=int, default=None, help="worker processes (overrides the job's workers)")
    generate.add_argument(
        "--seeds",
        default=None,
        metavar="N[,N...]",
        type=_seed_list,
        help="route and traffic seeds (overrides routes.seeds): new routes for a DAgger round",
    )
    generate.add_argument(
        "--min-ds", type=float, default=None, help="keep only routes with DS >= this (overrides min_ds)"
    )
    generate.add_argument(
        "--backend", default="local", choices=("local", "ray", "inline"),
        help="local: a process pool (default); ray: a Ray cluster; inline: this process, one route at a time (debug)",
    )  # fmt: skip
    generate.add_argument(
        "--address", default=None, help="with --backend ray: the cluster's address (default: start one)"
    )
    generate.add_argument("--no-progress", action="store_true", help="no progress bar (for logs of batch systems)")
    generate.add_argument("--report", action="store_true",
                          help="also write the dataset's HTML report (<out>/report.html), print its path")  # fmt: skip


def _add_dataset(sub: argparse._SubParsersAction) -> None:
    dataset = sub.add_parser("dataset", help="inspect and verify generated datasets")
    dsub = dataset.add_subparsers(dest="dataset_command", required=True, metavar="ACTION")
    info = dsub.add_parser("info", help="frames, routes, scores and disk size of a dataset")
    info.add_argument("dir", type=Path, help="a directory written by priboot generate")
    info.add_argument("--plot", type=Path, default=None, help="PNG of the routes' DS and IRS distribution")
    info.add_argument("--failed", action="store_true", help="also list the failed routes with their reasons")
    _add_overwrite(info, "--plot (a PNG)")
    verify = dsub.add_parser(
        "verify", help="check a dataset end to end: records, shard sizes and sha256, tar headers, indexes, frames",
        description="Checks that every kept route's record agrees with the manifest and that its shards are the "
        "bytes it wrote (size and sha256), readable tars whose index matches their headers, holding the frames "
        "the record counts. Lists each problem on a line and exits 2 if there is one; rerunning the job redoes "
        "the routes with damaged shards.",
    )  # fmt: skip
    verify.add_argument("dir", type=Path, help="a directory written by priboot generate")
    verify.add_argument("--deep", action="store_true",
                        help="decode every sample too, against the dataset's schema (dtypes, shapes, sizes, finite "
                             "labels): slower, catches samples that no reader would accept")  # fmt: skip
    verify.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_serve(sub: argparse._SubParsersAction) -> None:
    from priboot.serve.protocol import DEFAULT_MAX_BATCH, DEFAULT_MAX_CLIENTS, DEFAULT_MAX_WAIT_MS, DEFAULT_PORT

    serve = sub.add_parser(
        "serve",
        help="serve the expert to trainer processes (ZeroMQ + msgpack, dynamic batching)",
        description="Answer 'what would the expert do' for many clients at once: requests carry an observation "
        "(BEV + measurements) or a Frame with its town and route (the server rasterises). Protocol: "
        "priboot/serve/protocol.md; Python client: priboot.serve.client.ExpertClient. Stops on SIGTERM or Ctrl-C.",
    )
    serve.add_argument("--checkpoint", default=None, help="the expert's checkpoint (default: the shipped one)")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback only)")
    port_help = f"TCP port, 0-65535, 0 for any free one (default {DEFAULT_PORT})"
    serve.add_argument("--port", type=int, default=DEFAULT_PORT, help=port_help)
    serve.add_argument("--max-batch", type=int, default=DEFAULT_MAX_BATCH,
                       help=f"observations per network call at most (default {DEFAULT_MAX_BATCH})")  # fmt: skip
    serve.add_argument("--max-wait-ms", type=float, default=DEFAULT_MAX_WAIT_MS,
                       help=f"longest a request waits for a batch (default {DEFAULT_MAX_WAIT_MS:g})")  # fmt: skip
    serve.add_argument("--threads", type=int, default=2, help="inference threads (default 2)")
    serve.add_argument("--max-clients", type=int, default=DEFAULT_MAX_CLIENTS,
                       help=f"connections at once (default {DEFAULT_MAX_CLIENTS}); more are refused at their "
                            "handshake: it bounds the memory that requests take (protocol.md)")  # fmt: skip
    serve.add_argument(
        "--runtime", choices=RUNTIMES, default=None,
        help=f"where the network runs (default {DEFAULT_RUNTIME}; openvino-int8: int8 convolutions, several "
        "times faster at the batch sizes many clients reach, needs the openvino extra)",
    )  # fmt: skip
    serve.add_argument(
        "--calibration", default=None,
        help="int8 calibration observations, an .npz of bev_u8 and measurements (default: CHECKPOINT's "
        "NAME.calibration.npz beside it, which priboot train writes; the shipped checkpoint has its own)",
    )  # fmt: skip
    serve.add_argument(
        "--towns", default="", help="towns to load at start for act_frame, comma-separated (otherwise on first use)"
    )
    serve.add_argument("--device", default=DEFAULT_DEVICE, help="where the network runs: cpu (default), or "
                       "cuda[:N] where a GPU is (ONNX Runtime's CUDA provider if installed, else torch)")  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="priboot", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"priboot {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_towns(sub)
    _add_routes(sub)
    _add_scenarios(sub)
    _add_drive(sub)
    _add_score(sub)
    _add_train(sub)
    _add_spread_heads(sub)
    _add_logs(sub)
    _add_bev(sub)
    _add_camera(sub)
    _add_export(sub)
    _add_generate(sub)
    _add_benchmark(sub)
    _add_dataset(sub)
    _add_report(sub)
    _add_serve(sub)
    return parser


def _version() -> str:
    from priboot import __version__

    return __version__


# ---- commands ---------------------------------------------------------------------------
def cmd_towns(args: argparse.Namespace) -> None:
    from priboot.report.table import format_table
    from priboot.towns import cached_town_path, load_recipe, recipe_names
    from priboot.towns.build import build_generated_town, build_town
    from priboot.towns.generated import expand_town_names, is_generated
    from priboot.towns.sumo_networks import HELD_OUT, NETWORKS

    if args.towns_command == "list":
        rows = []
        for name in recipe_names():
            path = cached_town_path(name)
            rows.append([name, "yes" if path.is_file() else "no", load_recipe(name).description])
        for network in NETWORKS.values():
            held_out = " (held out of training)" if network.name in HELD_OUT else ""
            rows.append([f"sumo:{network.name}", "ships with SUMO", network.what + held_out])
        print(format_table(["town", "built", "description"], rows))
    elif args.towns_command == "build":
        if args.all == bool(args.name):
            raise PribootError("give a town name or --all")
        names = recipe_names() if args.all else list(expand_town_names((args.name,)))
        for name in names:
            built = build_generated_town(name, args.force) if is_generated(name) else build_town(name, args.force)
            print(f"{name}: {built}")
    elif args.towns_command == "show":
        from logs.outputs import PNG, claim_output
        from priboot.map.town import Town
        from priboot.report.png import write_png
        from priboot.report.townmap import town_picture

        claim_output(args.out, PNG, args.overwrite, inputs=[Path(args.name)])
        town = Town.load(args.name)
        write_png(args.out, town_picture(town))
        print(f"wrote {args.out}")
    elif args.towns_command == "import-osm":
        from priboot.towns.osm_import import import_osm

        path, town = import_osm(args.osm, args.out, overwrite=args.overwrite)
        print(f"wrote {path}: {town.total_road_length_m / 1000:.1f} km of road, {len(town.junctions)} junctions")


def cmd_routes(args: argparse.Namespace) -> None:
    from priboot.map.town import Town, cached_town
    from priboot.sim.routes import load_routes, sample_routes, save_routes, validate_route

    if args.routes_command == "sample":
        from logs.outputs import claim_output
        from priboot.sim.routes import ROUTE_SET

        claim_output(args.out, ROUTE_SET, args.overwrite)
        kinds = None
        if args.scenarios is not None:
            from priboot.scenarios.placement import parse_kinds, place_scenarios

            kinds = parse_kinds(args.scenarios)
        town = Town.load(args.town or DEFAULT_TOWN)
        routes = sample_routes(town, args.count, args.min_length_m, args.seed, args.density)
        if kinds is not None:
            routes = place_scenarios(town, routes, kinds, args.seed)
        save_routes(routes, args.out)
        placed = f" with {sum(len(r.scenarios) for r in routes)} scenarios" if kinds else ""
        print(f"wrote {len(routes)} routes on {town.name} to {args.out}{placed}")
    else:
        routes = load_routes(args.file)
        towns: dict[str, Town] = {}
        for route in routes:
            town = cached_town(towns, route.town)
            validate_route(town, route)
        print(f"{args.file}: {len(routes)} valid routes")


def cmd_scenarios(args: argparse.Namespace) -> None:
    from dataclasses import fields

    from priboot.report.table import format_table
    from priboot.scenarios import SCENARIO_KINDS

    rows = []
    for kind in SCENARIO_KINDS:
        params = ", ".join(f"{f.name}={f.default}" for f in fields(kind.Params))
        names = " / ".join((kind.name, *kind.aliases))
        rows.append([names, kind.summary, f"{kind.timeout_s:.0f} s", params])
    print(format_table(["kind", "what happens", "timeout", "parameters (defaults)"], rows))


def _agent_config(config: str | None, agents: Sequence[str]) -> str:
    """--agent-config, checked: a file, for a user's agent among `agents` ("" without one)."""
    from priboot.sim.agent_file import is_agent_spec

    if config is None:
        return ""
    if not any(is_agent_spec(a) for a in agents):
        raise PribootError(f"--agent-config is for your own agent (path/to/agent.py:Name), not {', '.join(agents)}")
    path = Path(config).expanduser()
    if not path.is_file():
        raise PribootError(f"--agent-config: no such file: {config}")
    return str(path.resolve())


def _agent_and_file(name: str, checkpoint: str | None, config: str | None) -> tuple[str, str | None]:
    """(the agent's name, a user agent's file path made absolute; the file it is made with)."""
    from priboot.sim.agent_file import is_agent_spec, resolve_agent_spec

    if not is_agent_spec(name):
        if config is not None:
            _agent_config(config, [name])  # the one-line refusal
        return name, checkpoint
    if checkpoint is not None:
        raise PribootError(f"--checkpoint is for the expert agent, not {name!r} (use --agent-config)")
    return resolve_agent_spec(name), _agent_config(config, [name]) or None


def cmd_drive(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from logs.mcap_log import LOG_SUFFIX
    from metrics.results import score_outcome
    from priboot.map.town import Town, cached_town
    from priboot.sim.agent_guard import check_timeout
    from priboot.sim.agents import make_agent, takes_checkpoint
    from priboot.sim.recorder import record_drive
    from priboot.sim.routes import load_routes, route_file_name, sample_routes, validate_route
    from priboot.sim.runner import drive_route

    rules = _scoring_rules(args)
    _claim_scoring_outputs(args, inputs=[] if args.routes is None else [args.routes])
    name, agent_file = _agent_and_file(args.agent, args.checkpoint, args.agent_config)
    agent = make_agent(name, agent_file, check_timeout(args.agent_timeout_s))
    towns: dict[str, Town] = {}
    if args.routes is not None:
        routes = load_routes(args.routes)
        for route in routes:  # before any is driven: an edge, a link or a scenario that does not fit
            validate_route(cached_town(towns, route.town), route)
    else:
        town = Town.load(args.town or DEFAULT_TOWN)
        towns[town.source] = town
        routes = sample_routes(town, args.count, args.min_length_m, args.seed, args.density)
    if args.log_dir is not None:
        from logs.mcap_log import LOG
        from logs.outputs import claim_outputs

        claim_outputs((args.log_dir / route_file_name(r.id, LOG_SUFFIX) for r in routes), LOG, args.overwrite,
                      [] if args.routes is None else [args.routes], option="--log-dir")  # fmt: skip
    scored, teleports = [], 0
    for route in tqdm(routes, desc=f"driving ({agent.name})", unit="route", disable=len(routes) < 2):
        town = cached_town(towns, route.town)
        log = None if args.log_dir is None else args.log_dir / route_file_name(route.id, LOG_SUFFIX)
        reference = rules.min_speed_reference
        result = (
            record_drive(town, route, agent, log, min_speed_reference=reference)
            if log is not None
            else drive_route(town, route, agent, min_speed_reference=reference)
        )
        teleports += result.teleports
        save_name = log.name if log is not None else ""
        scored.append(score_outcome(result.outcome, rules, args.irs_lambda, result.duration_system_s, save_name))
    run = {"agent": agent.name, "safety_overrides": False}  # priboot's agents have no hand-written overrides
    if takes_checkpoint(agent.name):
        run["checkpoint"] = str(args.checkpoint or "shipped")
    elif args.agent_config:
        run["agent_config"] = str(args.agent_config)
    _report_scores(args, scored, rules, towns, run, agent.sensors)
    if teleports:
        print(f"warning: SUMO teleported the ego {teleports} times", file=sys.stderr)


def _claim_scoring_outputs(args: argparse.Namespace, inputs: Sequence[Path]) -> None:
    """--out (a results file) and --plot (a PNG) under the one overwrite policy, before any work."""
    from logs.outputs import PNG, claim_output
    from metrics.results import RESULTS

    claim_output(args.out, RESULTS, args.overwrite, inputs)
    if args.plot is not None:
        claim_output(args.plot, PNG, args.overwrite, inputs, option="--plot")


def _scoring_rules(args: argparse.Namespace) -> RuleSet:
    from metrics.rules import rule_set

    if not args.irs_lambda >= 0:
        raise PribootError(f"--lambda must be >= 0, got {args.irs_lambda}")
    return rule_set(args.rules)


def _report_scores(
    args: argparse.Namespace, scored: list[ScoredRoute], rules: RuleSet, towns: dict[str, Town],
    run: dict | None = None, sensors: Sequence[str] = (),
) -> None:  # fmt: skip
    from metrics.results import write_results
    from priboot.report.score_report import results_table, write_route_plots

    document = write_results(args.out, scored, rules, args.irs_lambda, run, sensors)
    print(results_table(document))
    print(f"wrote {args.out}")
    if args.plot is not None:
        for path in write_route_plots(args.plot, scored, towns, args.overwrite):
            print(f"wrote {path}")


def cmd_score(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from logs.mcap_log import named_log_files
    from metrics.replay import score_log
    from priboot.sim.agents import agent_sensors

    rules = _scoring_rules(args)
    files = named_log_files(args.logs)
    _claim_scoring_outputs(args, inputs=[path for path, _ in files])
    towns: dict[str, Town] = {}
    scored = []
    for path, named in tqdm(files, desc="scoring", unit="log", disable=len(files) < 2):
        try:
            scored.append(score_log(path, rules, args.irs_lambda, towns))
        except PribootError as exc:
            if named:
                raise
            print(f"priboot: warning: skipped {exc}", file=sys.stderr)
    if not scored:
        raise PribootError("no log could be scored")
    sensors = sorted({sensor for s in scored for sensor in agent_sensors(s.agent)})
    _report_scores(args, scored, rules, towns, sensors=sensors)


def cmd_logs(args: argparse.Namespace) -> None:
    if args.logs_command == "record":
        _logs_record(args)
    elif args.logs_command == "foxglove":
        from priboot.bev.config import preset
        from priboot.foxglove.convert import add_scene

        bev = _scene_bev(args.scene_bev)
        frames = add_scene(args.log, args.out, None if bev is None else preset(bev), args.overwrite)
        print(f"wrote {args.out}: {frames} frames with Foxglove scene channels; open it in Foxglove")
    elif args.logs_command == "import-fcd":
        from logs.mcap_log import LOG, LogReader
        from logs.outputs import claim_output
        from priboot.sim.fcd_import import import_fcd

        claim_output(args.out, LOG, args.overwrite, inputs=[args.fcd])
        path = import_fcd(args.fcd, args.net, args.ego, args.out)
        with LogReader(path) as reader:
            print(f"wrote {path}: {reader.frame_count} frames, {reader.duration_s:.1f} s")
    else:
        _logs_info(args.path)


def _logs_record(args: argparse.Namespace) -> None:
    from dataclasses import replace

    from logs.mcap_log import LOG, LOG_SUFFIX
    from logs.outputs import claim_output, claim_outputs
    from metrics.results import RESULTS, read_results, score_outcome, write_results
    from metrics.rules import DEFAULT_RULES, rule_set
    from metrics.scores import DEFAULT_IRS_LAMBDA
    from priboot.map.town import Town
    from priboot.report.table import format_table
    from priboot.sim.agents import Autopilot
    from priboot.sim.recorder import SceneOptions, record_logs
    from priboot.sim.routes import load_routes, route_file_name, sample_routes
    from priboot.sim.traffic import DENSITIES

    if args.density is not None and args.density not in DENSITIES:
        raise PribootError(f"unknown density {args.density!r}; known: {', '.join(DENSITIES)}")
    if args.routes is not None:
        routes = load_routes(args.routes)
        if args.count is not None:
            routes = routes[: args.count]
    else:
        town = Town.load(args.town or DEFAULT_TOWN)
        routes = sample_routes(town, args.count or 4, args.min_length_m, args.seed, args.density or "regular")
    if args.density is not None:
        routes = [replace(r, density=args.density) for r in routes]
    if args.workers < 1:
        raise PribootError(f"--workers must be >= 1, got {args.workers}")
    claim_outputs((args.out / route_file_name(r.id, LOG_SUFFIX) for r in routes), LOG, args.overwrite)
    # The directory's results.json covers every log recorded into it: a later recording adds its
    # logs' records to an earlier one's (a file there that is not a results file is refused).
    results_path = args.out / "results.json"
    earlier = read_results(results_path) if results_path.is_file() and RESULTS.recognise(results_path) else None
    if earlier is None:
        claim_output(results_path, RESULTS, args.overwrite)
    scene = SceneOptions(_scene_bev(args.scene_bev)) if args.foxglove else None
    logs = record_logs(routes, args.out, args.seed, args.workers, scene)
    rules = rule_set(DEFAULT_RULES)
    scored = [
        score_outcome(log.result.outcome, rules, DEFAULT_IRS_LAMBDA, log.result.duration_system_s, log.path.name)
        for log in logs
    ]
    rows = [
        [log.path.name, log.frames, f"{log.result.duration_s:.1f}", f"{log.result.completion_pct:.0f}%",
         f"{s.score.driving_score:.1f}", log.result.end_reason, f"{log.profile.sigma:.2f}",
         f"{log.profile.speed_factor:.2f}", f"{log.profile.action_step_s:.1f}"]
        for log, s in zip(logs, scored, strict=True)
    ]  # fmt: skip
    headers = ["log", "frames", "time_s", "done", "DS", "end", "sigma", "speed_factor", "reaction_s"]
    print(format_table(headers, rows))
    write_results(results_path, scored, rules, DEFAULT_IRS_LAMBDA, sensors=Autopilot.sensors, keep_from=earlier)
    print(f"wrote {len(logs)} logs and their scores (results.json) to {args.out}")


def _logs_info(path: Path) -> None:
    from logs.mcap_log import log_files
    from logs.summary import summarise_log
    from priboot.report.table import format_table

    files = log_files(path)
    if not files:
        raise PribootError(f"{path} holds no logs (*.mcap)")
    summaries = []
    for file in files:
        try:
            summaries.append(summarise_log(file))
        except PribootError as exc:
            if len(files) == 1:
                raise
            print(f"priboot: warning: skipped {exc}", file=sys.stderr)
    rows = []
    for s in summaries:
        p = s.metadata.driver_profile
        profile = (
            f"sigma {p['sigma']:.2f}, speed x{p['speed_factor']:.2f}, reaction {p['action_step_s']:.1f} s" if p else "-"
        )
        rows.append([s.path.name, s.metadata.town, s.metadata.density, s.frames, f"{s.duration_s:.1f}",
                     f"{s.distance_m:.0f}", f"{s.mean_actors:.1f}", s.max_actors, s.max_pedestrians,
                     f"{s.size_bytes / max(s.frames, 1):.0f}", s.metadata.agent, profile])  # fmt: skip
    print(format_table(["log", "town", "density", "frames", "time_s", "distance_m", "mean_actors", "max_actors",
                        "max_peds", "bytes/frame", "agent", "driver profile"], rows))  # fmt: skip
    if len(summaries) > 1:
        frames = sum(s.frames for s in summaries)
        hours = sum(s.duration_s for s in summaries) / 3600
        km = sum(s.distance_m for s in summaries) / 1000
        print(f"{len(summaries)} logs, {frames} frames, {hours:.2f} h, {km:.1f} km")


def cmd_bev(args: argparse.Namespace) -> None:
    from priboot.bev.config import PRESETS, preset

    if args.bev_command == "presets":
        from priboot.report.table import format_table

        rows = []
        for config in PRESETS.values():
            v = config.view_m
            people = f"{config.pedestrian_min_m:g}" if config.pedestrian_min_m else "to scale"
            rows.append([config.name, f"{config.size_px[0]}x{config.size_px[1]}", f"{config.pixels_per_m:g}",
                         f"{v['ahead']:.1f}", f"{v['behind']:.1f}", f"{v['left']:.1f}", people, len(config.channels),
                         ", ".join(config.channel_names)])  # fmt: skip
        header = ["preset", "HxW", "px/m", "ahead_m", "behind_m", "side_m", "people_min_m", "C", "channels"]
        print(format_table(header, rows))
        return
    config = preset(args.preset)
    if args.bev_command == "render":
        from priboot.bev.video import render_log

        count = render_log(args.log, config, args.out, args.png, args.every, args.overwrite)
        written = [str(p) for p in (args.out, args.png) if p is not None]
        print(f"rendered {count} frames of {args.log} ({config.name}) to {' and '.join(written)}")
    else:
        from logs.outputs import PNG, claim_output
        from priboot.bev.video import pose_picture
        from priboot.map.town import Town
        from priboot.report.png import write_png

        x, y, yaw = _pose_at(args.at)
        claim_output(args.out, PNG, args.overwrite)
        town = Town.load(args.town or DEFAULT_TOWN)
        write_png(args.out, pose_picture(town, config, x, y, yaw))
        print(f"wrote {args.out}")


def _pose_at(text: str) -> tuple[float, float, float]:
    """--at X,Y,YAW (metres, metres, degrees) -> (x, y, yaw in radians)."""
    import math

    try:
        x, y, yaw_deg = (float(v) for v in text.split(","))
    except ValueError:
        raise PribootError(f"--at must be X,Y,YAW (three numbers), got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw_deg)):
        raise PribootError(f"--at must be three finite numbers, got {text!r}")
    return x, y, math.radians(yaw_deg)


def cmd_camera(args: argparse.Namespace) -> None:
    from priboot.camera.config import CameraConfig

    config = CameraConfig(**field_values(args, CameraConfig))
    if args.camera_command == "render":
        from priboot.camera.pictures import render_camera_log

        count = render_camera_log(args.log, config, args.out, args.png, args.every, args.overwrite)
        written = [str(p) for p in (args.out, args.png) if p is not None]
        print(f"rendered {count} camera frames of {args.log} to {' and '.join(written)}")
        return
    from logs.outputs import PNG, claim_output
    from priboot.camera.pictures import pose_camera_picture
    from priboot.map.town import Town
    from priboot.report.png import write_png

    x, y, yaw = _pose_at(args.at)
    claim_output(args.out, PNG, args.overwrite)
    town = Town.load(args.town or DEFAULT_TOWN)
    write_png(args.out, pose_camera_picture(town, config, x, y, yaw))
    print(f"wrote {args.out}")


def cmd_train(args: argparse.Namespace) -> None:
    from logs.outputs import PNG, claim_output
    from priboot.expert.checkpoint import CHECKPOINT
    from priboot.expert.runtime import CALIBRATION, calibration_path
    from priboot.expert.train import train

    replace = args.overwrite or args.resume  # a resumed run writes the checkpoint it set out to
    claim_output(args.out, CHECKPOINT, replace, inputs=[args.logs])
    claim_output(args.out.with_suffix(".png"), PNG, replace, inputs=[args.logs])
    claim_output(calibration_path(args.out), CALIBRATION, replace, inputs=[args.logs])
    metrics = train(TrainArgs(logs=args.logs, out=args.out, resume=args.resume, **field_values(args, TrainArgs)))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}: validation path L1 "
          f"{metrics['val_path_l1_m']:.2f} m, speed L1 {metrics['val_speed_l1_mps']:.2f} m/s, "
          f"{metrics['train_time_s'] / 60:.1f} min")  # fmt: skip


def cmd_spread_heads(args: argparse.Namespace) -> None:
    from logs.outputs import claim_output
    from priboot.expert.checkpoint import CHECKPOINT
    from priboot.expert.runtime import CALIBRATION, calibration_path
    from priboot.expert.spread import SpreadArgs, spread_checkpoint

    spread = SpreadArgs(heads=args.heads, input=args.input, hidden=args.hidden, epochs=args.epochs, lr=args.lr,
                        seed=args.seed, workers=args.workers)  # fmt: skip
    claim_output(args.out, CHECKPOINT, args.overwrite, inputs=[args.checkpoint, args.logs])
    claim_output(calibration_path(args.out), CALIBRATION, args.overwrite, inputs=[args.checkpoint, args.logs])
    done = spread_checkpoint(args.checkpoint, args.logs, args.out, spread)
    print(f"wrote {args.out}: {args.heads} spread heads fitted on {done['samples']:.0f} samples, "
          f"{done['minutes']:.1f} min")  # fmt: skip


def cmd_export(args: argparse.Namespace) -> None:
    from datagen.rosbag.bag import bag_format
    from datagen.rosbag.export import ExportOptions, export_logs
    from priboot.report.table import format_table

    if args.no_bev and args.bev_channels:
        raise PribootError("--bev-channels needs the BEV: drop --no-bev")
    options = ExportOptions(
        fmt=bag_format(args.format),
        bev_preset=None if args.no_bev else args.preset,
        bev_channels=args.bev_channels,
        overwrite=args.overwrite,
    )
    from datagen.rosbag.dataset_export import export_dataset, is_dataset

    datasets = [p for p in args.inputs if is_dataset(p)]
    if datasets and len(args.inputs) > 1:
        raise PribootError("export one dataset at a time, and logs separately")
    done = export_dataset(datasets[0], args.out, options) if datasets else export_logs(args.inputs, args.out, options)
    rows = [[d.source.name, str(d.path), d.frames, sum(d.messages.values()), f"{_disk_bytes(d.path) / 1e6:.1f}"]
            for d in done]  # fmt: skip
    print(format_table(["source", "bag", "frames", "messages", "MB"], rows))
    print(f"wrote {len(done)} {options.fmt.value} bag{'s' if len(done) != 1 else ''}")


def cmd_generate(args: argparse.Namespace) -> None:
    from dataclasses import replace

    from datagen.generate import run_job
    from datagen.job import JobSpec, job_toml, load_job
    from datagen.report import dataset_table

    if args.print_default_job:
        print(job_toml(JobSpec(), "the default job of priboot generate"), end="")
        return
    job = load_job(args.job) if args.job is not None else JobSpec()
    overrides = {"out": args.out, "workers": args.workers, "min_ds": args.min_ds, "agent": args.agent,
                 "agent_config": args.agent_config, "agent_timeout_s": args.agent_timeout_s}  # fmt: skip
    job = replace(job, **{k: v for k, v in overrides.items() if v is not None})
    if args.seeds is not None:
        job = replace(job, routes=replace(job.routes, seeds=args.seeds))  # checked as a job file's seeds are
    report = run_job(job, args.backend, args.address, progress=not args.no_progress)
    print(dataset_table(report.manifest))
    if report.ran:
        print(f"{report.ran} routes driven, {report.frames_written} frames stored in {report.duration_s:.0f} s "
              f"({report.frames_per_s:.0f} frames/s); {report.skipped} were already done")  # fmt: skip
    else:
        print(f"nothing to do: all {report.skipped} routes were already done")
    print(f"dataset: {report.out} ({report.manifest.frames} frames, {_disk_bytes(report.out) / 1e6:.1f} MB)")
    if args.report:  # the dataset's own report: rewritten whenever the job is (the directory is the job's)
        _write_report(report.out, None, ReportOptions(), not args.no_progress, overwrite=True)
    if report.failed:
        raise PribootError(f"{len(report.failed)} routes failed (see {report.out}/manifest.json); rerun to retry them")


def cmd_dataset(args: argparse.Namespace) -> None:
    from datagen.manifest import dataset_bytes, read_manifest
    from datagen.records import RouteStatus

    if args.dataset_command == "verify":
        _verify_dataset(args.dir, not args.no_progress, args.deep)
        return
    from datagen.report import dataset_table, score_distribution_picture

    manifest = read_manifest(args.dir)
    print(dataset_table(manifest))
    size = dataset_bytes(args.dir)
    frames = manifest.frames
    per_frame = f", {size / frames / 1e3:.1f} KB/frame" if frames else ""
    print(f"{args.dir}: {frames} frames in {len(manifest.shards)} shards, {size / 1e6:.1f} MB{per_frame}; "
          f"fields: {', '.join(manifest.fields)}")  # fmt: skip
    if args.failed:
        for r in manifest.routes:
            if r.status == RouteStatus.FAILED:
                print(f"failed: {r.id}: {r.error or '?'}")
    if args.plot is not None:
        from logs.outputs import PNG, claim_output
        from priboot.report.png import write_png

        claim_output(args.plot, PNG, args.overwrite, option="--plot")
        write_png(args.plot, score_distribution_picture(manifest))
        print(f"wrote {args.plot}")


def _verify_dataset(directory: Path, progress: bool, deep: bool = False) -> None:
    from datagen.verify import verify_dataset

    report = verify_dataset(directory, progress, deep)
    for problem in report.problems:
        print(f"problem: {problem}")
    verdict = "OK" if report.ok else f"{len(report.problems)} problems"
    print(f"{directory}: {report.routes} routes, {report.shards} shards, {report.frames} frames, "
          f"{report.bytes / 1e6:.1f} MB checked: {verdict}")  # fmt: skip
    if not report.ok:
        raise PribootError(f"{directory}: {len(report.problems)} problems; rerun its job to redo the damaged routes")


def cmd_benchmark(args: argparse.Namespace) -> None:
    from priboot.benchmark.run import report_table, run_suite
    from priboot.benchmark.suite import load_suite
    from priboot.sim.agent_file import agent_label, is_agent_spec, resolve_agent_spec
    from priboot.sim.agent_guard import check_timeout
    from priboot.sim.agents import agent_argument, make_agent, takes_checkpoint

    if args.workers < 1:
        raise PribootError(f"--workers must be >= 1, got {args.workers}")
    from priboot.benchmark.repetitions import check_repetitions

    check_repetitions(args.repetitions)
    suite = load_suite(args.suite)
    names = [n.strip() for given in (args.agent or ["expert"]) for n in given.split(",") if n.strip()]
    agents = tuple(dict.fromkeys(resolve_agent_spec(n) if is_agent_spec(n) else n for n in names))
    if not agents:
        raise PribootError("--agent names no agent")
    labels = [agent_label(a) for a in agents]
    if len(set(labels)) < len(labels):
        raise PribootError(f"--agent: two agents go by one name ({', '.join(labels)}): their files would share "
                           "a folder")  # fmt: skip
    # each agent is made once here: its name, checkpoint and file are checked before any driving
    if args.checkpoint is not None and not any(takes_checkpoint(a) for a in agents):
        raise PribootError(f"--checkpoint is for the expert agent, not {', '.join(agents)}")
    config = _agent_config(args.agent_config, agents)
    timeout_s = check_timeout(args.agent_timeout_s)
    sensors = {name: tuple(make_agent(name, agent_argument(name, args.checkpoint or "", config) or None,
                                      timeout_s).sensors) for name in agents}  # fmt: skip
    suite_file = Path(args.suite) if args.suite.endswith(".json") else None
    if suite_file is not None:  # a suite of the user's: its routes checked as a route file's are (shipped: tested)
        from priboot.benchmark.suite import validate_suite_routes

        validate_suite_routes(suite)
    if args.report:
        from logs.outputs import claim_output
        from priboot.benchmark.run import benchmark_inputs
        from priboot.report.html_report import REPORT, default_report_path

        inputs = [*([suite_file] if suite_file else []), *benchmark_inputs(agents, args.checkpoint or "", config)]
        claim_output(default_report_path(args.out), REPORT, args.overwrite, inputs)
    report = run_suite(suite, agents, args.checkpoint or "", args.out, args.workers, args.fresh_autopilot,
                       sensors, not args.no_progress, keep_logs=args.report, overwrite=args.overwrite,
                       agent_config=config, suite_file=suite_file, agent_timeout_s=timeout_s,
                       repetitions=args.repetitions)  # fmt: skip
    print(report_table(report))
    where = args.out if len(agents) == 1 else args.out / "<agent>"
    print(f"wrote {where}/<condition>.json and {where}/summary.json")
    if args.report:
        _write_report(args.out, None, ReportOptions(), not args.no_progress, overwrite=True)  # claimed above


def cmd_report(args: argparse.Namespace) -> None:
    if args.worst < 0:
        raise PribootError(f"--worst must be >= 0, got {args.worst}")
    _write_report(args.source, args.out, ReportOptions(worst=args.worst, clips=not args.no_clips), True,
                  args.overwrite)  # fmt: skip


def _write_report(source: Path, out: Path | None, options: ReportOptions, progress: bool, overwrite: bool) -> None:
    from priboot.report.html_report import write_report

    path = write_report(source, out, options, progress, overwrite)
    print(f"report: {path.resolve()}")


def cmd_serve(args: argparse.Namespace) -> None:
    import signal

    from priboot.serve.server import make_server

    towns = tuple(t for t in args.towns.split(",") if t)
    server = make_server(
        args.checkpoint, args.host, args.port, args.max_batch, args.max_wait_ms, args.threads, towns,
        runtime=args.runtime, calibration=args.calibration, max_clients=args.max_clients, device=args.device,
    )  # fmt: skip
    signal.signal(signal.SIGTERM, lambda *_: server.stop())
    signal.signal(signal.SIGINT, lambda *_: server.stop())
    print(f"serving the expert (model {server.model_hash}) on {server.address}; "
          f"batches of up to {args.max_batch}, {args.max_wait_ms:g} ms wait", flush=True)  # fmt: skip
    server.serve_forever()
    stats = server.stats
    print(f"stopped: {stats.requests} requests, {stats.batches} batches, {stats.errors} errors", flush=True)


def _disk_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size


COMMANDS = {
    "towns": cmd_towns,
    "routes": cmd_routes,
    "scenarios": cmd_scenarios,
    "drive": cmd_drive,
    "score": cmd_score,
    "train": cmd_train,
    "spread-heads": cmd_spread_heads,
    "logs": cmd_logs,
    "bev": cmd_bev,
    "camera": cmd_camera,
    "export": cmd_export,
    "generate": cmd_generate,
    "benchmark": cmd_benchmark,
    "dataset": cmd_dataset,
    "report": cmd_report,
    "serve": cmd_serve,
}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        COMMANDS[args.command](args)
    except PribootError as exc:
        print(f"priboot: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a path the system refused (a read-only place, /proc, a full disk): one line
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"priboot: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("priboot: interrupted", file=sys.stderr)
        return 130
    return 0
