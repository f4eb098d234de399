"""The `priboot` command line: parse, call, print. The one place that knows every room."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from logs.errors import PribootError

DESCRIPTION = """\
priboot: a driving expert learned from privileged bird's-eye views and human-style driving
logs, on the Eclipse SUMO traffic simulator."""


def _add_towns(sub: argparse._SubParsersAction) -> None:
    towns = sub.add_parser("towns", help="list, build and look at the built-in towns")
    tsub = towns.add_subparsers(dest="towns_command", required=True, metavar="ACTION")
    tsub.add_parser("list", help="the built-in towns and whether they are built")
    build = tsub.add_parser("build", help="build towns into the cache (done on first use anyway)")
    build.add_argument("name", nargs="?", help="a built-in town name")
    build.add_argument("--all", action="store_true", help="build every built-in town")
    build.add_argument("--force", action="store_true", help="rebuild even if the cache is fresh")
    show = tsub.add_parser("show", help="draw a town's map with junction control and signals marked")
    show.add_argument("name", help="a built-in town name or a .net.xml(.gz) path")
    show.add_argument("--out", type=Path, required=True, help="PNG file to write")


def _add_routes(sub: argparse._SubParsersAction) -> None:
    routes = sub.add_parser("routes", help="sample and check route sets")
    rsub = routes.add_subparsers(dest="routes_command", required=True, metavar="ACTION")
    sample = rsub.add_parser("sample", help="sample connected routes with turns at junctions")
    sample.add_argument("--town", default=None, help="town name or network path (default: grid)")
    sample.add_argument("--count", type=int, default=10, help="number of routes (default 10)")
    sample.add_argument("--min-length-m", type=float, default=400.0, help="minimum route length (default 400)")
    sample.add_argument("--density", default="regular", help="background traffic: empty, regular, dense")
    sample.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    sample.add_argument("--out", type=Path, required=True, help="route-set JSON file to write")
    check = rsub.add_parser("check", help="validate a route-set file against its towns")
    check.add_argument("file", type=Path)


def _add_drive(sub: argparse._SubParsersAction) -> None:
    drive = sub.add_parser(
        "drive",
        help="drive routes with an agent and report what happened",
        description="Drive an agent over routes in the live SUMO world. Without --routes, samples "
        "--count routes on --town with --seed.",
    )
    drive.add_argument("--agent", default="autopilot", help="agent name (default autopilot)")
    drive.add_argument("--town", default=None, help="town for sampled routes (default grid)")
    drive.add_argument("--routes", type=Path, default=None, help="route-set JSON file")
    drive.add_argument("--count", type=int, default=1, help="routes to sample without --routes (default 1)")
    drive.add_argument("--min-length-m", type=float, default=400.0, help="length of sampled routes (default 400)")
    drive.add_argument("--density", default="regular", help="traffic for sampled routes (default regular)")
    drive.add_argument("--seed", type=int, default=0, help="seed for sampled routes (default 0)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="priboot", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"priboot {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_towns(sub)
    _add_routes(sub)
    _add_drive(sub)
    return parser


def _version() -> str:
    from priboot import __version__

    return __version__


# ---- commands ---------------------------------------------------------------------------
def cmd_towns(args: argparse.Namespace) -> None:
    from priboot.table import format_table
    from priboot.towns import build_town, cached_town_path, load_recipe, recipe_names

    if args.towns_command == "list":
        rows = []
        for name in recipe_names():
            path = cached_town_path(name)
            rows.append([name, "yes" if path.is_file() else "no", load_recipe(name).description])
        print(format_table(["town", "built", "description"], rows))
    elif args.towns_command == "build":
        if args.all == bool(args.name):
            raise PribootError("give a town name or --all")
        names = recipe_names() if args.all else [args.name]
        for name in names:
            print(f"{name}: {build_town(name, force=args.force)}")
    elif args.towns_command == "show":
        from priboot.town import Town
        from priboot.townmap import town_picture

        town = Town.load(args.name)
        _write_png(args.out, town_picture(town))
        print(f"wrote {args.out}")


def _write_png(path: Path, image: object) -> None:
    import cv2

    from priboot.towns.build import write_atomically

    ok, encoded = cv2.imencode(".png", image)
    if not ok:
        raise PribootError(f"could not encode {path}")
    write_atomically(path, encoded.tobytes())


def cmd_routes(args: argparse.Namespace) -> None:
    from priboot.routes import load_routes, sample_routes, save_routes, validate_route
    from priboot.town import Town
    from priboot.towns import DEFAULT_TOWN

    if args.routes_command == "sample":
        town = Town.load(args.town or DEFAULT_TOWN)
        routes = sample_routes(town, args.count, args.min_length_m, args.seed, args.density)
        save_routes(routes, args.out)
        print(f"wrote {len(routes)} routes on {town.name} to {args.out}")
    else:
        routes = load_routes(args.file)
        towns: dict[str, Town] = {}
        for route in routes:
            town = towns.setdefault(route.town, Town.load(route.town))
            validate_route(town, route)
        print(f"{args.file}: {len(routes)} valid routes")


def cmd_drive(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from priboot.agents import make_agent
    from priboot.routes import load_routes, sample_routes
    from priboot.runner import drive_route
    from priboot.table import format_table
    from priboot.town import Town
    from priboot.towns import DEFAULT_TOWN

    agent = make_agent(args.agent)
    towns: dict[str, Town] = {}
    if args.routes is not None:
        routes = load_routes(args.routes)
    else:
        town = Town.load(args.town or DEFAULT_TOWN)
        towns[town.source] = town
        routes = sample_routes(town, args.count, args.min_length_m, args.seed, args.density)
    results = []
    for route in tqdm(routes, desc=f"driving ({agent.name})", unit="route", disable=len(routes) < 2):
        town = towns.get(route.town) or towns.setdefault(route.town, Town.load(route.town))
        results.append(drive_route(town, route, agent))
    rows = [
        [r.route_id, r.town, r.density, f"{r.route_length_m:.0f}", f"{r.completion_pct:.1f}%", f"{r.duration_s:.1f}",
         f"{r.distance_m / max(r.duration_s, 1e-9):.1f}", r.finished, r.end_reason, r.teleports]
        for r in results
    ]  # fmt: skip
    print(
        format_table(
            ["route", "town", "density", "length_m", "done", "time_s", "mean_mps", "finished", "end", "teleports"], rows
        )
    )
    finished = sum(r.finished for r in results)
    print(f"{agent.name}: {finished}/{len(results)} routes finished")


COMMANDS = {"towns": cmd_towns, "routes": cmd_routes, "drive": cmd_drive}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        COMMANDS[args.command](args)
    except PribootError as exc:
        print(f"priboot: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("priboot: interrupted", file=sys.stderr)
        return 130
    return 0
