"""ROS bag export speed: frames/s per core without and with BEV images, each format.

    python benchmarks/rosbag_export.py [--town grid] [--density regular] [--routes 2] [--preset default]

Records `--routes` human-style logs (SUMO time not counted), then times `export_log` (read,
decode, convert, serialise, write) for each bag format, without and with `/bev/image`, and
reports bag size; then the peak resident memory of exporting a log and a log five times as
long, each in a fresh process (streaming: it should not grow).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from datagen.rosbag.bag import BagFormat
from datagen.rosbag.export import ExportOptions, export_log
from logs.mcap_log import LogReader, read_log, write_log
from priboot.bev.config import preset
from priboot.bev.render import BevRenderer
from priboot.map.town import Town
from priboot.sim.recorder import profile_for, record_route
from priboot.sim.routes import sample_routes


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--town", default="grid")
    parser.add_argument("--density", default="regular")
    parser.add_argument("--routes", type=int, default=2)
    parser.add_argument("--preset", default="default")
    args = parser.parse_args()
    town = Town.load(args.town)
    routes = sample_routes(town, args.routes, min_length_m=600.0, seed=21, density=args.density)
    BevRenderer(town, preset(args.preset))  # static layers cached before timing
    towns = {town.source: town}  # a town loads once per process (0.3 s), as in export_logs: not timed
    with tempfile.TemporaryDirectory() as tmp:
        logs = [
            record_route(town, r, profile_for(21, i), Path(tmp) / f"{r.id}.mcap").path for i, r in enumerate(routes)
        ]
        frames = 0
        for log in logs:
            with LogReader(log) as reader:
                frames += reader.frame_count
        print(f"town {town.name}, density {args.density}: {len(logs)} logs, {frames} frames")
        print(f"{'format':17s} {'BEV':8s} {'frames/s':>9s} {'KB/frame':>9s}")
        for bev in (None, args.preset):
            for fmt in BagFormat:
                options = ExportOptions(fmt=fmt, bev_preset=bev, overwrite=True)
                t0 = time.perf_counter()
                bags = [export_log(log, Path(tmp) / fmt.bag_name(f"{log.stem}-{fmt.value}"), options, towns).path
                        for log in logs]  # fmt: skip
                dt = time.perf_counter() - t0
                size = sum(_size(b) for b in bags)
                print(f"{fmt.value:17s} {bev or '-':8s} {frames / dt:9.0f} {size / frames / 1e3:9.1f}")
        # memory: export a log and one 5x as long, each in a fresh process
        meta, frames = read_log(logs[0])
        span = frames[-1].time_s + 0.1
        longer = [replace(f, time_s=round(f.time_s + k * span, 6), step=f.step + k * len(frames))
                  for k in range(5) for f in frames]  # fmt: skip
        long_log = write_log(Path(tmp) / "long.mcap", meta, longer)
        for label, log in (("1x", logs[0]), ("5x", long_log)):
            peak = _export_peak_rss_mb(log, Path(tmp) / f"mem-{label}", args.preset)
            print(f"peak resident memory exporting {label} ({len(frames) * (5 if label == '5x' else 1)} frames, "
                  f"rosbag2-mcap with BEV): {peak:.0f} MB")  # fmt: skip


def _export_peak_rss_mb(log: Path, out: Path, bev: str) -> float:
    code = (
        "import resource, sys; from pathlib import Path; from datagen.rosbag.export import ExportOptions, export_log; "
        f"export_log(Path({str(log)!r}), Path({str(out)!r}), ExportOptions(bev_preset={bev!r})); "
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(result.stdout.split()[-1]) / 1e3


if __name__ == "__main__":
    main()
