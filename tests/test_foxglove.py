"""Logs that open as a scene in Foxglove: the scene channels, checked in Python and, where
Node.js is installed, with Foxglove's own readers (@mcap/core, @foxglove/schemas)."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import orjson
import pytest
from mcap.reader import make_reader

from logs.frame import SignalState
from logs.mcap_log import LogReader, LogWriter, read_log
from priboot.bev.config import preset
from priboot.bev.render import BevRenderer
from priboot.bev.visual import composite
from priboot.cli import main
from priboot.foxglove import schemas
from priboot.foxglove.scene import CLASS_COLOURS, EGO_COLOUR, SIGNAL_COLOURS, TOPICS
from priboot.map.log_town import route_path_for_log

FIXTURE_LOG = Path(__file__).parent / "fixtures" / "bev_drive.mcap"
CHECKER = Path(__file__).parent / "foxglove"


def _messages(path: Path) -> dict[str, list[tuple[str, int, bytes]]]:
    by_topic: dict[str, list[tuple[str, int, bytes]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            by_topic.setdefault(channel.topic, []).append((schema.name, message.log_time, message.data))
    return by_topic


@pytest.fixture(scope="module")
def scene_log(tmp_path_factory, grid_town):
    out = tmp_path_factory.mktemp("scene") / "view.mcap"
    assert main(["logs", "foxglove", str(FIXTURE_LOG), "--out", str(out)]) == 0
    return out


def test_the_scene_copy_is_still_the_same_priboot_log(scene_log):
    meta, frames = read_log(FIXTURE_LOG)
    meta_copy, frames_copy = read_log(scene_log)
    assert meta_copy == meta and frames_copy == frames


def test_every_frame_has_its_scene_messages_at_its_time(scene_log, grid_town):
    _, frames = read_log(FIXTURE_LOG)
    by_topic = _messages(scene_log)
    times = [int(round(f.time_s * 1e9)) for f in frames]
    for kind in ("actors", "signals", "tf", "bev"):
        assert [t for _, t, _ in by_topic[TOPICS[kind]]] == times, kind
    assert len(by_topic[TOPICS["map"]]) == len(by_topic[TOPICS["route"]]) == 1
    names = {topic: messages[0][0] for topic, messages in by_topic.items()}
    assert names[TOPICS["actors"]] == "foxglove.SceneUpdate" and names[TOPICS["tf"]] == "foxglove.FrameTransform"
    assert names[TOPICS["bev"]] == "foxglove.CompressedImage"
    # the ego's box and every actor's, coloured by class, where the frame puts them
    i = len(frames) // 2
    (entity,) = orjson.loads(by_topic[TOPICS["actors"]][i][2])["entities"]
    cubes = entity["cubes"]
    frame = frames[i]
    assert len(cubes) == 1 + len(frame.actors)
    assert (cubes[0]["pose"]["position"]["x"], cubes[0]["pose"]["position"]["y"]) == (frame.ego.x_m, frame.ego.y_m)
    assert tuple(cubes[0]["color"].values()) == EGO_COLOUR
    for cube, cls, pose in zip(cubes[1:], frame.actors.actor_class, frame.actors.pose, strict=True):
        assert tuple(cube["color"].values()) == CLASS_COLOURS[cls]
        assert cube["pose"]["position"]["x"] == pose[0] and cube["pose"]["position"]["y"] == pose[1]
    tf = orjson.loads(by_topic[TOPICS["tf"]][i][2])
    assert tf["translation"]["x"] == frame.ego.x_m
    assert tf["rotation"]["z"] == pytest.approx(np.sin(frame.ego.yaw_rad / 2))
    # the BEV image is the preset's raster of that frame, in colour, lossless
    meta, _ = read_log(FIXTURE_LOG)
    drive = BevRenderer(grid_town, preset("default")).start_drive(route_path_for_log(grid_town, meta, FIXTURE_LOG))
    for f in frames[: i + 1]:
        raster = drive.push(f)
    png = base64.b64decode(orjson.loads(by_topic[TOPICS["bev"]][i][2])["data"])
    decoded = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(decoded, composite(raster, preset("default")))


def test_signal_lines_take_their_lights_colours(scene_log, grid_town):
    by_topic = _messages(scene_log)
    _, frames = read_log(FIXTURE_LOG)
    lines = grid_town.signal_stop_lines
    rows_of = {}
    for row, key in enumerate(zip(lines.tls_ids.tolist(), lines.link_index.tolist(), strict=True)):
        rows_of.setdefault(key, []).append(row)
    seen = set()
    for (_, _, data), frame in zip(by_topic[TOPICS["signals"]], frames, strict=True):
        (line,) = orjson.loads(data)["entities"][0]["lines"]
        expected = [SIGNAL_COLOURS.get(SignalState(state), None)
                    for tls, link, state in zip(frame.signals.tls_ids.tolist(), frame.signals.link_index.tolist(),
                                                frame.signals.state.tolist(), strict=True)
                    for _ in rows_of.get((tls, link), ())]  # fmt: skip
        shown = [tuple(c.values()) for c in line["colors"][::2]]  # two points, one colour, per stop line
        assert len(line["points"]) == 2 * len(expected) == len(line["colors"])
        assert all(e is None or e == c for e, c in zip(expected, shown, strict=True))
        seen |= set(shown)
    assert {SIGNAL_COLOURS[SignalState.RED], SIGNAL_COLOURS[SignalState.GREEN_PRIORITY]} <= seen


def test_bad_requests_get_one_line_and_touch_nothing(tmp_path, capsys):
    assert main(["logs", "foxglove", str(FIXTURE_LOG), "--out", str(FIXTURE_LOG)]) == 2
    assert "is this command's own input" in capsys.readouterr().err
    out = tmp_path / "v.mcap"
    out.write_bytes(b"mine")
    assert main(["logs", "foxglove", str(FIXTURE_LOG), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err and out.read_bytes() == b"mine"
    assert main(["logs", "foxglove", str(FIXTURE_LOG), "--out", str(tmp_path / "w.mcap"), "--scene-bev", "x"]) == 2
    assert "unknown BEV preset 'x'" in capsys.readouterr().err and not (tmp_path / "w.mcap").exists()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(FIXTURE_LOG.read_bytes()[:5000])
    assert main(["logs", "foxglove", str(broken), "--out", str(tmp_path / "b.mcap")]) == 2
    assert "broken.mcap" in capsys.readouterr().err and not (tmp_path / "b.mcap").exists()


def test_recording_with_foxglove_writes_the_scene_beside_the_frames(tmp_path):
    assert main(["logs", "record", "--count", "1", "--min-length-m", "150", "--foxglove", "--scene-bev", "none",
                 "--out", str(tmp_path)]) == 0  # fmt: skip
    (log,) = tmp_path.glob("*.mcap")
    with LogReader(log) as reader:
        frames = reader.frame_count
    by_topic = _messages(log)
    assert TOPICS["bev"] not in by_topic  # --scene-bev none
    assert len(by_topic[TOPICS["actors"]]) == len(by_topic[TOPICS["tf"]]) == frames > 50


# ---- Foxglove's own readers ------------------------------------------------------------------
@pytest.fixture(scope="module")
def foxglove_checker(tmp_path_factory):
    """check.mjs with its npm packages installed (npm ci, pinned by package-lock.json)."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("Node.js and npm are not installed: Foxglove's own readers cannot run here")
    directory = tmp_path_factory.mktemp("foxglove-check")
    for name in ("package.json", "package-lock.json", "check.mjs"):
        shutil.copy(CHECKER / name, directory / name)
    result = subprocess.run(["npm", "ci", "--no-audit", "--no-fund"], cwd=directory, capture_output=True, text=True,
                            timeout=300)  # fmt: skip
    if result.returncode != 0:
        pytest.skip(f"npm could not install @mcap/core and @foxglove/schemas: {result.stderr.strip()[-300:]}")
    return directory


def _check(checker: Path, log: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["node", "check.mjs", str(log)], cwd=checker, capture_output=True, text=True, timeout=300)


def test_foxglove_reads_and_validates_every_message(foxglove_checker, scene_log):
    result = _check(foxglove_checker, scene_log)
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads(result.stdout)
    _, frames = read_log(FIXTURE_LOG)
    n = len(frames)
    assert summary["topics"] == {"/priboot/frame": n, TOPICS["map"]: 1, TOPICS["route"]: 1, TOPICS["tf"]: n,
                                 TOPICS["actors"]: n, TOPICS["signals"]: n, TOPICS["bev"]: n}  # fmt: skip
    assert summary["messages"] == 5 * n + 2 and summary["images"] == n
    assert summary["primitives"]["cubes"] == sum(1 + len(f.actors) for f in frames)


def test_foxglove_rejects_a_message_its_schema_does_not_allow(foxglove_checker, tmp_path):
    """The check can fail: a SceneUpdate whose entity lacks `frame_locked` is refused."""
    meta, frames = read_log(FIXTURE_LOG)
    bad = tmp_path / "bad.mcap"
    with LogWriter(bad, meta) as writer:
        channel = writer.add_channel("/foxglove/actors", "foxglove.SceneUpdate", schemas.SCHEMA_ENCODING,
                                     schemas.schema_bytes(schemas.SCENE_UPDATE), schemas.MESSAGE_ENCODING)  # fmt: skip
        writer.write(frames[0])
        entity = {"timestamp": {"sec": 0, "nsec": 0}, "frame_id": "map", "id": "x", "lifetime": {"sec": 0, "nsec": 0},
                  "metadata": [], "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
                  "triangles": [], "texts": [], "models": []}  # fmt: skip
        writer.write_message(channel, frames[0].time_s, orjson.dumps({"deletions": [], "entities": [entity]}))
    result = _check(foxglove_checker, bad)
    assert result.returncode != 0 and "frame_locked" in result.stderr
