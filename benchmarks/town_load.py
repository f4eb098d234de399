"""Town loading time for a large network (about 60 km of road), and the drivable-area query.

    python benchmarks/town_load.py [--blocks 12] [--block-length-m 250]

Builds a signalised grid with sidewalks and crossings with netgenerate into a temporary
directory, then times `Town.load`, the drivable-area raster and a vectorised query.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from priboot.map.town import Town
from priboot.towns.build import sumo_tool


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--blocks", type=int, default=12)
    parser.add_argument("--block-length-m", type=float, default=250.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        net = Path(tmp) / "big.net.xml"
        subprocess.run(
            [sumo_tool("netgenerate"), "--grid", "--grid.number", str(args.blocks),
             "--grid.length", str(args.block_length_m), "-L", "2", "-j", "traffic_light",
             "--sidewalks.guess", "--crossings.guess", "--walkingareas", "-o", str(net)],
            check=True, capture_output=True,
        )  # fmt: skip
        t0 = time.perf_counter()
        town = Town.load(str(net))
        t1 = time.perf_counter()
        area = town.drivable_area
        t2 = time.perf_counter()
        _ = town.signal_stop_lines, town.stop_sign_lines
        t3 = time.perf_counter()
        rng = np.random.default_rng(0)
        xmin, ymin, xmax, ymax = town.bounds_m
        points = rng.uniform([xmin, ymin], [xmax, ymax], size=(1_000_000, 2))
        t4 = time.perf_counter()
        area.contains(points)
        t5 = time.perf_counter()
        poses = np.column_stack([points[:10_000], rng.uniform(-np.pi, np.pi, 10_000)])
        area.footprint_fraction(poses, np.tile([4.6, 1.9], (10_000, 1)))
        t6 = time.perf_counter()
    print(f"network: {town.total_road_length_m / 1000:.1f} km of road, {len(town.lanes)} lanes, "
          f"{len(town.junctions)} junctions, file {net.name}")  # fmt: skip
    print(f"Town.load                        {t1 - t0:6.2f} s")
    print(f"drivable-area raster (0.2 m)     {t2 - t1:6.2f} s, {area.memory_bytes / 1e6:.1f} MB")
    print(f"stop lines                       {t3 - t2:6.2f} s")
    print(f"load total                       {t3 - t0:6.2f} s")
    print(f"point queries                    {1e6 / (t5 - t4) / 1e6:6.1f} M points/s")
    print(f"footprint queries (4.6 x 1.9 m)  {1e4 / (t6 - t5) / 1e3:6.1f} k boxes/s")


if __name__ == "__main__":
    main()
