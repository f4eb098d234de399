"""Observations the expert saw while driving, picked evenly from a generated dataset: the recorded
inputs that tests/fixtures/expert_inputs.npz holds (32, for the runtimes' agreement tests) and
that the int8 runtime calibrates on.

    priboot generate --out /tmp/default-job            # the default job: the shipped expert drives
    python benchmarks/record_observations.py /tmp/default-job --count 32 --out tests/fixtures/expert_inputs.npz

Prints how many observations it wrote and the spread of their speeds and turns.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from datagen.dataset import GeneratedDataset
from priboot.expert.features import LAYOUT
from priboot.expert.runtime import save_calibration


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path, help="a dataset of priboot generate with bev_default and measurements")
    parser.add_argument("--count", type=int, default=32)
    parser.add_argument("--out", type=Path, required=True, help=".npz of bev_u8 and measurements")
    args = parser.parse_args()
    data = GeneratedDataset(args.dataset, fields=("bev_default", "measurements"))
    rows = np.linspace(0, len(data) - 1, min(args.count, len(data))).round().astype(int)
    samples = [data[int(i)] for i in rows]
    bev = np.stack([s["bev_default"] for s in samples])
    meas = np.stack([s["measurements"] for s in samples]).astype(np.float32)
    save_calibration(args.out, bev, meas)
    speeds = [LAYOUT.speed_mps(m) for m in meas]
    far_y = LAYOUT.route_points(meas)[:, -1, 1]
    print(f"wrote {args.out}: {len(rows)} observations of {len(data)}, speed {min(speeds):.1f}-{max(speeds):.1f} m/s, "
          f"route 15 m ahead {far_y.min():.1f} to {far_y.max():.1f} m to the side")  # fmt: skip


if __name__ == "__main__":
    main()
