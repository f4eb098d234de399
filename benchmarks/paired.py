"""Paired DS differences between two benchmark outputs (two checkpoints, two code versions): drive
by drive on the same routes and traffic seeds, per condition and over the suite.

    python benchmarks/paired.py RUN_A/expert RUN_B/expert [--names lever,base]

Each argument is a folder of a benchmark's results files (`<condition>.json`: one agent's
folder of `priboot benchmark --out`). Drives are paired by priboot's route id (with
`--repetitions`, `X_rep<k>`), so both runs must have driven the same suite with the same
repetitions. Prints, per condition: the drives paired, mean DS of each, the difference A - B
and its standard error sd(d) / sqrt(n), and whether it is beyond twice that.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from priboot.benchmark.repetitions import difference_figures
from priboot.report.table import format_table


def drive_scores(folder: Path) -> dict[str, dict[str, float]]:
    """condition -> route id -> DS, from a folder's results files."""
    out = {}
    for path in sorted(folder.glob("*.json")):
        data = json.loads(path.read_text())
        records = data.get("_checkpoint", {}).get("records") if isinstance(data, dict) else None
        if records is None:
            continue  # summary.json, suite.json
        out[path.stem] = {r["priboot_route_id"]: float(r["scores"]["score_composed"]) for r in records}
    return out


def paired_rows(a: dict[str, dict[str, float]], b: dict[str, dict[str, float]]) -> list[list[str]]:
    rows, every = [], []
    for condition in [c for c in a if c in b] + ["suite"]:
        if condition == "suite":
            diffs, a_ds, b_ds = every, None, None
        else:
            shared = sorted(set(a[condition]) & set(b[condition]))
            diffs = [a[condition][r] - b[condition][r] for r in shared]
            every += diffs
            a_ds = sum(a[condition][r] for r in shared) / max(len(shared), 1)
            b_ds = sum(b[condition][r] for r in shared) / max(len(shared), 1)
        figures = difference_figures(diffs)  # the benchmark's own paired figures
        if figures is None:
            continue
        mean, se = figures["mean"], figures["se"]
        rows.append([condition, str(figures["pairs"]), "-" if a_ds is None else f"{a_ds:.1f}",
                     "-" if b_ds is None else f"{b_ds:.1f}", f"{mean:+.2f}", f"{se:.2f}",
                     "yes" if abs(mean) > 2 * se else "no"])  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--names", default="A,B", help="what to call the two runs in the table")
    args = parser.parse_args()
    name_a, name_b = (args.names.split(",") + ["A", "B"])[:2]
    scores = []
    for folder in (args.a, args.b):
        found = drive_scores(folder) if folder.is_dir() else {}
        if not found:
            sys.exit(f"paired: {folder} holds no benchmark results files (<condition>.json of one agent)")
        scores.append(found)
    rows = paired_rows(*scores)
    if not rows:
        sys.exit(f"paired: {args.a} and {args.b} share no drives (same suite and repetitions?)")
    print(format_table(["condition", "pairs", f"DS {name_a}", f"DS {name_b}", f"{name_a} - {name_b}", "se",
                        "beyond 2 se"], rows))  # fmt: skip


if __name__ == "__main__":
    main()
