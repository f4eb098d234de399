"""Log size and speed: bytes per frame, write and read throughput on one core.

    python benchmarks/log_io.py [--town grid] [--density regular] [--routes 3]

Records `--routes` human-style logs at the density (SUMO time is not counted), then times
re-writing all their frames to a new log and reading them back (decode to Frames included).
Then, on the same frames in memory, decoding alone in the log format's version 2 (binary
columns, what logs are written in) against version 1 (JSON, what older logs hold).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from logs.codec import decode_frame, encode_frame, encode_json_frame
from logs.mcap_log import LogReader, read_log, write_log
from priboot.map.town import Town
from priboot.sim.recorder import profile_for, record_route
from priboot.sim.routes import sample_routes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--town", default="grid")
    parser.add_argument("--density", default="regular")
    parser.add_argument("--routes", type=int, default=3)
    args = parser.parse_args()
    town = Town.load(args.town)
    routes = sample_routes(town, args.routes, min_length_m=600.0, seed=21, density=args.density)
    with tempfile.TemporaryDirectory() as tmp:
        paths = [
            record_route(town, r, profile_for(21, i), Path(tmp) / f"{r.id}.mcap").path for i, r in enumerate(routes)
        ]
        logs = [read_log(p) for p in paths]
        frames = sum(len(f) for _, f in logs)
        size = sum(p.stat().st_size for p in paths)
        actors = sum(len(fr.actors) for _, f in logs for fr in f) / frames
        signals = sum(len(fr.signals) for _, f in logs for fr in f) / frames
        t0 = time.perf_counter()
        for i, (meta, f) in enumerate(logs):
            write_log(Path(tmp) / f"copy{i}.mcap", meta, f)
        t1 = time.perf_counter()
        read = 0
        for p in paths:
            with LogReader(p) as reader:
                for _ in reader:
                    read += 1
        t2 = time.perf_counter()
    every = [fr for _, f in logs for fr in f]
    decode_s = {}
    for name, encode in (("version 2", encode_frame), ("version 1", encode_json_frame)):
        messages = [encode(fr) for fr in every]
        t = time.perf_counter()
        for message in messages:
            decode_frame(message)
        decode_s[name] = (time.perf_counter() - t, sum(map(len, messages)) / len(messages))
    print(f"town {town.name}, density {args.density}: {len(paths)} logs, {frames} frames, "
          f"{actors:.1f} actors and {signals:.1f} signal links per frame")  # fmt: skip
    print(f"bytes per frame (zstd chunks, with index):  {size / frames:8.0f}")
    print(f"write throughput:                           {frames / (t1 - t0):8.0f} frames/s")
    print(f"read throughput (decoded to Frames):        {read / (t2 - t1):8.0f} frames/s")
    for name, (seconds, size) in decode_s.items():
        print(f"decode alone, {name}:                     {len(every) / seconds:8.0f} frames/s "
              f"({size:.0f} B a message before compression)")  # fmt: skip


if __name__ == "__main__":
    main()
