"""Add Foxglove scene channels to a recorded log: a new log with the same metadata and frames."""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from logs.mcap_log import LOG, LogReader, LogWriter
from logs.outputs import claim_output
from priboot.bev.config import BevConfig
from priboot.foxglove.scene import SceneChannels
from priboot.map.log_town import route_path_for_log, town_for_log


def add_scene(log: Path, out: Path, bev: BevConfig | None, overwrite: bool = False, progress: bool = True) -> int:
    """Write `out`: the log at `log` with scene channels beside its frames (the BEV of `bev`).
    Returns the number of frames. The input is only read; `out` appears once complete, and an
    existing `out` is replaced only with `overwrite`, and only if it is a priboot log."""
    claim_output(out, LOG, overwrite, inputs=[log])
    with LogReader(log) as reader:
        meta = reader.metadata
        town = town_for_log(meta, log)
        path = route_path_for_log(town, meta, log)
        with LogWriter(out, meta) as writer:
            scene = SceneChannels(writer, town, path, bev)
            for frame in tqdm(reader, total=reader.frame_count, desc=f"scene {log.name}", unit="frame",
                              disable=not progress):  # fmt: skip
                writer.write(frame)
                scene.write(frame)
    return scene.frames
