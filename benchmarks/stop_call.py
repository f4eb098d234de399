"""A copy of a stop-point checkpoint that calls a stand at another probability: the same
weights, decoded otherwise, to be driven on the validation suite beside the original.

    python benchmarks/stop_call.py CKPT.pt --probability 0.3 --out CKPT-p30.pt [--overwrite]

The copy's int8 calibration observations are the original's (copied beside it).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from logs.errors import PribootError
from logs.outputs import claim_output
from priboot.expert.checkpoint import CHECKPOINT, load_checkpoint, record_extra, save_checkpoint
from priboot.expert.model import ExpertNet, ModelConfig
from priboot.expert.runtime import copy_calibration


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--probability", type=float, required=True, help="the stop head's call probability")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    try:
        model, bev, record = load_checkpoint(args.checkpoint)
        if not model.config.stop_point:
            raise PribootError(f"checkpoint {args.checkpoint} has no stop-point head")
        config: ModelConfig = replace(model.config, stop_call_probability=args.probability)
        claim_output(args.out, CHECKPOINT, args.overwrite, inputs=[args.checkpoint])
        copy = ExpertNet(config)
        copy.load_state_dict(model.state_dict())
        save_checkpoint(args.out, copy, bev, record_extra(record))
    except PribootError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    copy_calibration(args.checkpoint, args.out)
    print(f"wrote {args.out} (stop call probability {args.probability})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
