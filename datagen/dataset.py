"""Read a generated dataset for training: a map-style torch Dataset over the manifest's shards.

    from torch.utils.data import DataLoader
    from datagen.dataset import GeneratedDataset, collate_samples

    data = GeneratedDataset("priboot-dataset", fields=("bev_default", "measurements", "expert"))
    loader = DataLoader(data, batch_size=64, shuffle=True, num_workers=4, collate_fn=collate_samples)

A sample is a dict: "key", "meta" (route, step, time_s, command), then per stored member
"bev_<preset>" (C, H, W) uint8, "measurements" (31,) float32, "expert" (waypoints_m (10, 2): the path,
target_speed_mps, command), "boxes" (N, 9) float32 (manifest.box_columns), "signals",
"frame" (a logs.frame.Frame). Only the routes the manifest lists as completed are read, so a
dataset being written or left by a killed job reads as the routes finished so far. The shards
are plain WebDataset tars, one `<key>.mp` member a sample: the `webdataset` library reads them
too (`wds.WebDataset(urls).decode()` gives sample["mp"], the msgpack map of datagen.samples, whose
arrays `datagen.samples.decode_sample({"mp": raw})` turns into numpy).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from datagen.manifest import read_manifest
from datagen.records import Manifest
from datagen.samples import SAMPLE_MEMBER, decode_sample, member_field, sample_fields
from datagen.schema import OPEN, SampleSchema, learned_schema
from datagen.shards import SHARDS_DIR, SampleIndex, index_shard, iter_shard
from logs.errors import PribootError


class GeneratedDataset(Dataset):
    """Every stored frame of the completed routes, in manifest order (route by route, step by
    step). `fields` picks members by key ("bev_default", "expert", ...); None reads them all."""

    def __init__(self, root: Path | str, fields: Sequence[str] | None = None) -> None:
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.fields = None if fields is None else set(fields)
        self.shards: list[Path] = []
        self.samples: list[tuple[int, SampleIndex]] = []
        for record in self.manifest.kept:
            for name in record.shards:
                path = self.root / SHARDS_DIR / name
                self.shards.append(path)
                self.samples.extend((len(self.shards) - 1, s) for s in index_shard(path))
        self._files: dict[int, Any] = {}
        self._pid = os.getpid()
        self.schema = self.manifest.schema or OPEN
        if self.samples:
            if self.fields is not None:
                present = set(sample_fields(self._members(0)))
                missing = self.fields - present
                if missing:
                    raise PribootError(
                        f"{self.root}: no field {', '.join(sorted(missing))}; stored: {', '.join(sorted(present))}"
                    )
            if self.manifest.schema is None:  # a manifest from before schemas: its first sample says
                self.schema = learned_schema(self[0])

    def __len__(self) -> int:
        return len(self.samples)

    def _file(self, shard: int) -> Any:
        if self._pid != os.getpid():  # a DataLoader worker: never share the parent's handles
            self._files, self._pid = {}, os.getpid()
        f = self._files.get(shard)
        if f is None:
            f = self._files[shard] = open(self.shards[shard], "rb")  # noqa: SIM115 (kept open for reads)
        return f

    def _members(self, index: int, wanted: set[str] | None = None) -> dict[str, bytes]:
        """The stored bytes of sample `index`: its one member, or the old layout's members of `wanted`."""
        shard, sample = self.samples[index]
        f = self._file(shard)
        members = {}
        for member, (offset, size) in sample.members.items():
            if member != SAMPLE_MEMBER and wanted is not None and member_field(member) not in wanted | {"meta"}:
                continue
            f.seek(offset)
            data = members[member] = f.read(size)
            if len(data) != size:
                raise PribootError(f"shard {self.shards[shard]}: truncated at {sample.key}.{member}")
        return members

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"sample {index} of {len(self)}")
        shard, sample = self.samples[index]
        try:
            return {"key": sample.key, **decode_sample(self._members(index, self.fields), self.fields, self.schema)}
        except PribootError as exc:
            raise PribootError(f"shard {self.shards[shard]}: {sample.key}.{exc}") from None

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_files": {}}


def dataset_schema(root: Path, manifest: Manifest) -> SampleSchema:
    """What the dataset's samples hold (`datagen.schema`): the manifest's, or for a manifest
    written before schemas were kept, what its first stored sample holds."""
    if manifest.schema is not None:
        return manifest.schema
    for record in manifest.kept:
        for name in record.shards:
            for _, members in iter_shard(root / SHARDS_DIR / name):
                return learned_schema(decode_sample(members))
    return OPEN


def collate_samples(batch: list[dict[str, Any]]) -> dict[str, Any]:
    """A DataLoader batch: arrays of one shape are stacked into tensors (the BEV, measurements);
    expert labels become waypoints_m (B, K, 2) and target_speed_mps (B,); anything ragged
    (boxes, signals, meta, frames) stays a list."""
    out: dict[str, Any] = {}
    for key in batch[0]:
        values = [b[key] for b in batch]
        if key == "expert":
            out["waypoints_m"] = torch.as_tensor(np.stack([np.asarray(v["waypoints_m"], np.float32) for v in values]))
            out["target_speed_mps"] = torch.tensor([v["target_speed_mps"] for v in values], dtype=torch.float32)
        elif isinstance(values[0], np.ndarray) and all(v.shape == values[0].shape for v in values):
            out[key] = torch.from_numpy(np.stack(values))
        else:
            out[key] = values
    return out
