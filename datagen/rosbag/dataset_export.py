"""A generated dataset as ROS bags: one bag per kept route, from the stored Frames, with the
expert's waypoints and command where the dataset has them. Needs the `frame` field."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from datagen.dataset import dataset_schema
from datagen.manifest import MANIFEST, read_manifest
from datagen.records import RouteRecord
from datagen.rosbag.bag import check_bag_paths
from datagen.rosbag.export import ExpertStep, ExportOptions, ExportSummary, export_drive
from datagen.samples import decode_sample
from datagen.schema import SampleSchema
from datagen.shards import SHARDS_DIR, iter_shard
from logs.errors import PribootError
from logs.frame import Frame
from priboot.map.town import Town, cached_town
from priboot.sim.recorder import drive_metadata
from priboot.sim.routes import route_file_name
from priboot.sim.vehicle import VehicleParams
from priboot.sim.world import WorldConfig


def is_dataset(path: Path) -> bool:
    return path.is_dir() and (path / MANIFEST).is_file()


def _route_samples(
    root: Path, record: RouteRecord, vehicle: VehicleParams, schema: SampleSchema
) -> Iterator[tuple[Frame, ExpertStep | None]]:
    for shard in record.shards:
        for key, members in iter_shard(root / SHARDS_DIR / shard):
            try:
                sample = decode_sample(members, {"frame", "expert"}, schema)
            except PribootError as exc:
                raise PribootError(f"{root}: sample {key}: {exc}") from None
            if "frame" not in sample:
                raise PribootError(f"{root}: sample {key} has no frame (store.fields lacks 'frame')")
            frame = sample["frame"]
            step = None
            if "expert" in sample:
                expert = sample["expert"]
                command = expert["command"]
                if command is None:
                    raise PribootError(f"{root}: sample {key}: its expert label has no command")
                step = ExpertStep(
                    waypoints_m=np.asarray(expert["waypoints_m"], float),
                    steer_rad=float(command["steer"]) * vehicle.max_steer_rad,
                    speed_mps=float(command["target_speed_mps"]),
                )
            yield frame, step


class _Lockstep:
    """A route's Frames, streamed, and beside them the expert's step at the Frame last handed
    out (export_drive takes one step after each Frame)."""

    def __init__(self, samples: Iterator[tuple[Frame, ExpertStep | None]]) -> None:
        self._samples = samples
        self.step: ExpertStep | None = None

    def frames(self) -> Iterator[Frame]:
        for frame, step in self._samples:
            self.step = step
            yield frame

    def experts(self) -> Iterator[ExpertStep | None]:
        while True:
            yield self.step


def export_dataset(root: Path, out: Path, options: ExportOptions) -> list[ExportSummary]:
    """One bag per kept route of the dataset at `root`, named by route id, in directory `out`."""
    manifest = read_manifest(root)
    if "frame" not in manifest.fields:
        raise PribootError(
            f"{root}: the dataset stores no full Frames (store.fields has no 'frame'); generate it with "
            "'frame' in store.fields to export ROS bags"
        )
    records = manifest.kept
    if not records:
        raise PribootError(f"{root}: the dataset has no completed route to export")
    plan = [(r, out / options.fmt.bag_name(route_file_name(r.id))) for r in records]
    check_bag_paths([bag for _, bag in plan], options.overwrite, inputs=[root])
    out.mkdir(parents=True, exist_ok=True)
    towns: dict[str, Town] = {}
    vehicle, config = VehicleParams(), WorldConfig()
    schema = dataset_schema(root, manifest)
    done = []
    for record, bag in tqdm(plan, desc="exporting", unit="route", disable=len(plan) < 2):
        route = record.route
        town = cached_town(towns, route.town)
        meta = drive_metadata(town, route, manifest.agent, config, "generated")
        drive = _Lockstep(_route_samples(root, record, vehicle, schema))
        try:
            done.append(export_drive(drive.frames(), meta, town, bag, options,
                                     experts=drive.experts() if "expert" in manifest.fields else None,
                                     source=root / SHARDS_DIR / record.shards[0]))  # fmt: skip
        except PribootError as exc:
            print(f"priboot: warning: skipped route {record.id}: {exc}", file=sys.stderr)
    return done
