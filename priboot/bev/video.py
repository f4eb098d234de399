"""BEV videos and picture series of logs: what people watch to debug what the expert sees."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from logs.errors import PribootError
from logs.frame import Frame
from logs.mcap_log import LogReader
from logs.outputs import PNG, OutputKind, claim_output, starts_with
from priboot.bev.config import BevConfig
from priboot.bev.render import BevDrive, BevRenderer
from priboot.bev.visual import colourise
from priboot.map.log_town import route_path_for_log, town_for_log
from priboot.map.town import Town
from priboot.report.png import write_png


def drive_for_log(reader: LogReader, config: BevConfig, towns: dict[str, Town] | None = None) -> BevDrive:
    """The log's drive, to be fed its frames, on its town (checked against its network hash) and route."""
    town = town_for_log(reader.metadata, reader.path, towns)
    return BevRenderer(town, config).start_drive(route_path_for_log(town, reader.metadata, reader.path))


VIDEO = OutputKind("a video (.mp4)", lambda p: p.is_file() and starts_with(p, b"ftyp", offset=4))
PNG_FRAMES = OutputKind(
    "a directory of PNG frames", lambda p: all(PNG.recognise(f) for f in p.iterdir()), directory=True
)


def render_log(
    log: Path, config: BevConfig, video: Path | None = None, png_dir: Path | None = None, every: int = 1,
    overwrite: bool = False,
) -> int:  # fmt: skip
    """Write a colour video and/or every Nth frame as PNG of what the log's ego sees in the BEV;
    returns the number of frames rendered (`render_log_with`)."""

    def pictures(reader: LogReader) -> Callable[[Frame], np.ndarray]:
        drive = drive_for_log(reader, config)
        return lambda frame: colourise(drive.push(frame), config)

    return render_log_with(log, pictures, video, png_dir, every, overwrite)


def render_log_with(
    log: Path, pictures: Callable[[LogReader], Callable[[Frame], np.ndarray]], video: Path | None = None,
    png_dir: Path | None = None, every: int = 1, overwrite: bool = False,
) -> int:  # fmt: skip
    """Write a video and/or every Nth frame as PNG of the BGR pictures `pictures(reader)` draws of
    each of the log's frames; returns the number of frames rendered. Existing outputs are
    replaced only with `overwrite`, and only if they are a video and a directory of PNGs
    (`logs.outputs`); no partial video is left behind."""
    if video is None and png_dir is None:
        raise PribootError("give --out VIDEO.mp4 and/or --png DIR")
    if every < 1:
        raise PribootError(f"--every must be >= 1, got {every}")
    if video is not None:
        claim_output(video, VIDEO, overwrite, inputs=[log])
    if png_dir is not None:
        claim_output(png_dir, PNG_FRAMES, overwrite, inputs=[log], option="--png")
    with LogReader(log) as reader:
        draw = pictures(reader)
        fps = 1.0 / reader.metadata.step_length_s
        writer = tmp = None
        if video is not None:
            video.parent.mkdir(parents=True, exist_ok=True)
            tmp = video.with_name(f".{video.stem}.part{video.suffix}")
        if png_dir is not None:
            png_dir.mkdir(parents=True, exist_ok=True)
        count, finished = 0, False
        try:
            for frame in tqdm(reader, total=reader.frame_count, desc=f"rendering {log.name}", unit="frame"):
                picture = draw(frame)
                if tmp is not None:
                    if writer is None:
                        height, width = picture.shape[:2]
                        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
                        if not writer.isOpened():
                            raise PribootError(f"cannot write video {video}: no encoder for {video.suffix}")
                    writer.write(picture)
                if png_dir is not None and count % every == 0:
                    write_png(png_dir / f"{log.stem}-{frame.step:06d}.png", picture)
                count += 1
            finished = True
        finally:
            if writer is not None:
                writer.release()
            if tmp is not None and not finished:  # no partial video is left behind
                tmp.unlink(missing_ok=True)
        if tmp is not None and video is not None:
            if count == 0:
                raise PribootError(f"log {log} has no frames")
            tmp.replace(video)
    return count


def pose_picture(town: Town, config: BevConfig, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """The town around a pose, with the ego box there (no traffic)."""
    from logs.frame import Actors, EgoState, Frame, RouteProgress, SignalLinks

    ego = EgoState(x_m, y_m, yaw_rad, 0.0, 0.0, 0.0, 0.0, 4.6, 1.9)
    frame = Frame(0, 0.0, ego, Actors.empty(), SignalLinks.empty(), RouteProgress(0.0, 0.0, 0.0))
    return colourise(BevRenderer(town, config).render(frame), config)
