"""A big city as fast as a small town: world steps/s with SUMO's driver on the ego, on `grid`,
on the largest network SUMO ships (`sumo:berlin-southeast`, 38 km of road) and on a 2,000+
junction OpenStreetMap import, with the background populated over the whole network (as
before) and on the disc around the ego (priboot.sim.population, the default).

    python benchmarks/big_city.py [--steps 600] [--density regular] [--nodes 46]

No OSM extract of that size ships with SUMO and nothing may be downloaded, so the city is an
OSM file this script writes (seeded): a jittered street grid of --nodes x --nodes crossings
110 m apart at Berlin's latitude, with secondary avenues every 5th street (traffic signals
where two cross), one-way residential streets and ~8 % of blocks missing. It goes through
`priboot towns import-osm` like any extract. Prints one row per town and mode: road km,
junctions, background actors when the ego departs and at the end, world start (populating
+ the warm-up), steps/s over --steps steps after it (step + Frame), and the ratio to grid's.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import libsumo
import numpy as np

from priboot.map.town import Town
from priboot.report.table import format_table
from priboot.sim.routes import sample_routes
from priboot.sim.world import EgoDriver, World, WorldConfig
from priboot.towns.cache import town_cache_dir

_LAT0, _LON0 = 52.45, 13.40
_M_PER_DEG_LAT = 111_200.0


def write_city_osm(path: Path, nodes: int, spacing_m: float = 110.0, seed: int = 0) -> None:
    """A synthetic OSM extract: a jittered grid of streets (see the module's docstring)."""
    rng = np.random.default_rng(seed)
    m_per_deg_lon = _M_PER_DEG_LAT * np.cos(np.radians(_LAT0))
    jitter = rng.uniform(-15.0, 15.0, (nodes, nodes, 2))
    lines = ["<?xml version='1.0' encoding='UTF-8'?>", '<osm version="0.6" generator="priboot benchmarks/big_city.py">']
    for i in range(nodes):
        for j in range(nodes):
            north_m, east_m = i * spacing_m + jitter[i, j, 0], j * spacing_m + jitter[i, j, 1]
            lat, lon = _LAT0 + north_m / _M_PER_DEG_LAT, _LON0 + east_m / m_per_deg_lon
            signal = i % 5 == 0 and j % 5 == 0
            tag = '><tag k="highway" v="traffic_signals"/></node>' if signal else "/>"
            lines.append(f'<node id="{1 + i * nodes + j}" version="1" lat="{lat:.7f}" lon="{lon:.7f}"{tag}')
    way = 1
    for axis in (0, 1):
        for k in range(nodes):
            avenue = k % 5 == 0
            kind = "secondary" if avenue else "residential"
            oneway = not avenue and k % 3 == 1
            for block in range(nodes - 1):
                if not avenue and rng.random() < 0.08:
                    continue
                ends = [(k, block), (k, block + 1)] if axis == 0 else [(block, k), (block + 1, k)]
                refs = "".join(f'<nd ref="{1 + i * nodes + j}"/>' for i, j in ends)
                name = f"{'Avenue' if avenue else 'Street'} {axis}-{k}"
                tags = (f'<tag k="highway" v="{kind}"/><tag k="name" v="{name}"/>'
                        f'<tag k="lanes" v="{2 if avenue else 1}"/><tag k="maxspeed" v="{50 if avenue else 30}"/>'
                        + ('<tag k="oneway" v="yes"/>' if oneway else ""))  # fmt: skip
                lines.append(f'<way id="{way}" version="1">{refs}{tags}</way>')
                way += 1
    lines.append("</osm>")
    path.write_text("\n".join(lines) + "\n")


def city_network(nodes: int) -> Path:
    """The imported city, built once and kept in priboot's town cache."""
    directory = town_cache_dir() / "benchmarks"
    directory.mkdir(parents=True, exist_ok=True)
    net = directory / f"osm-city-{nodes}.net.xml.gz"
    if not net.is_file():
        osm = directory / f"osm-city-{nodes}.osm"
        write_city_osm(osm, nodes)
        started = time.perf_counter()
        command = [sys.executable, "-m", "priboot", "towns", "import-osm", str(osm), "--out", str(net)]
        subprocess.run(command, check=True)
        print(f"imported {osm.name} in {time.perf_counter() - started:.0f} s", flush=True)
    return net


def measure(town: Town, density: str, whole: bool, steps: int, seed: int) -> dict:
    route = sample_routes(town, 1, seed=seed, min_length_m=600.0, density=density)[0]
    config = WorldConfig()
    if whole:
        config = replace(config, whole_network_max_km=float("inf"))
    started = time.perf_counter()
    with World(town, route, EgoDriver.SUMO, config) as world:
        start_s = time.perf_counter() - started
        at_start = libsumo.vehicle.getIDCount() + libsumo.person.getIDCount() - 1
        t, done = time.perf_counter(), 0
        for _ in range(steps):
            world.step()
            if world.ego_arrived:
                break
            world.frame()
            done += 1
        rate = done / (time.perf_counter() - t)
        at_end = libsumo.vehicle.getIDCount() + libsumo.person.getIDCount() - 1
    return {"start_s": start_s, "rate": rate, "at_start": at_start, "at_end": at_end}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--density", default="regular")
    parser.add_argument("--nodes", type=int, default=46, help="the synthetic city's crossings per side")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--skip-whole-city", action="store_true", help="not the OSM city populated whole (slow)")
    args = parser.parse_args()
    towns = ["grid", "sumo:berlin-southeast", str(city_network(args.nodes))]
    rows, grid_rate = [], None
    for name in towns:
        town = Town.load(name)
        for whole in (True, False):
            if whole and name == towns[-1] and args.skip_whole_city:
                continue
            r = measure(town, args.density, whole, args.steps, args.seed)
            grid_rate = grid_rate or r["rate"]
            rows.append([Path(name).name.split(".")[0], f"{town.total_road_length_m / 1000:.0f}",
                         str(sum(j.type != "internal" for j in town.junctions.values())),
                         "whole network" if whole else "disc (default)", str(r["at_start"]), str(r["at_end"]),
                         f"{r['start_s']:.1f}", f"{r['rate']:.0f}", f"{r['rate'] / grid_rate:.2f}"])  # fmt: skip
            print(" | ".join(rows[-1]), flush=True)
    print(format_table(["town", "road km", "junctions", "population", "actors at start", "at end", "start s",
                        "steps/s", "vs grid"], rows))  # fmt: skip


if __name__ == "__main__":
    main()
