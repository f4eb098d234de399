"""ROS bag export, read back with the rosbags reader in all three formats."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from datagen.rosbag.bag import BagFormat
from datagen.rosbag.export import ExpertStep, ExportOptions, channel_topic, export_drive, export_logs
from datagen.rosbag.messages import yaw_from_quaternion
from datagen.rosbag.types import typestore
from logs.frame import ACTOR_CLASS_NAMES
from logs.mcap_log import read_log, write_log
from priboot.bev.config import preset
from priboot.bev.render import BevRenderer
from priboot.bev.visual import composite
from priboot.cli import main
from priboot.map.log_town import route_path_for_log

PER_FRAME = ["/clock", "/tf", "/ego/odom", "/actors", "/signals", "/bev/image", "/expert/waypoints", "/expert/cmd"]


@pytest.fixture(scope="module")
def short_log(tmp_path_factory, grid_town, grid_routes):
    """A 120-frame log at regular density that has actors and signal links."""
    from priboot.sim.recorder import profile_for, record_route

    directory = tmp_path_factory.mktemp("bag-logs")
    full = record_route(grid_town, grid_routes[0], profile_for(3, 0), directory / "full.mcap").path
    meta, frames = read_log(full)
    start = next(i for i, f in enumerate(frames) if len(f.actors) and len(f.signals))
    path = write_log(directory / "short.mcap", meta, frames[start : start + 120])
    full.unlink()
    return path, meta, frames[start : start + 120]


def expert_steps(frames):
    return [
        ExpertStep(np.array([[2.0 * (k + 1), 0.1 * i] for k in range(4)]), 0.01 * i, 5.0 + 0.1 * i, 0.5)
        for i, _ in enumerate(frames)
    ]


def read_bag(path, ros1):
    with AnyReader([path], default_typestore=typestore(ros1)) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
        messages: dict[str, list] = {}
        for connection, stamp, raw in reader.messages():
            messages.setdefault(connection.topic, []).append((stamp, reader.deserialize(raw, connection.msgtype)))
    return types, counts, messages


@pytest.mark.parametrize("fmt", list(BagFormat))
def test_bag_reads_back_with_one_message_per_frame_equal_to_the_frames(tmp_path, short_log, grid_town, fmt):
    log, meta, frames = short_log
    bag = tmp_path / fmt.bag_name("drive")
    summary = export_drive(frames, meta, grid_town, bag, ExportOptions(fmt=fmt), experts=expert_steps(frames))
    assert summary.frames == len(frames) and not list(tmp_path.glob(".*.part"))
    types, counts, messages = read_bag(bag, fmt.ros1)
    assert types == {
        "/clock": "rosgraph_msgs/msg/Clock", "/tf": "tf2_msgs/msg/TFMessage", "/ego/odom": "nav_msgs/msg/Odometry",
        "/actors": "visualization_msgs/msg/MarkerArray", "/signals": "priboot_msgs/msg/TrafficSignalArray",
        "/route": "nav_msgs/msg/Path", "/bev/image": "sensor_msgs/msg/Image", "/expert/waypoints": "nav_msgs/msg/Path",
        "/expert/cmd": "ackermann_msgs/msg/AckermannDriveStamped",
    }  # fmt: skip
    assert all(counts[t] == len(frames) for t in PER_FRAME) and counts["/route"] == 1

    k = next(i for i, f in enumerate(frames) if len(f.actors) >= 2)
    frame = frames[k]
    stamp, odom = messages["/ego/odom"][k]
    assert stamp == int(round(frame.time_s * 1e9))
    assert odom.header.stamp.sec + odom.header.stamp.nanosec * 1e-9 == pytest.approx(frame.time_s, abs=1e-9)
    assert (odom.header.frame_id, odom.child_frame_id) == ("map", "base_link")
    p, q = odom.pose.pose.position, odom.pose.pose.orientation
    assert (p.x, p.y) == (frame.ego.x_m, frame.ego.y_m)
    assert yaw_from_quaternion(q.x, q.y, q.z, q.w) == pytest.approx(frame.ego.yaw_rad, abs=1e-12)
    assert odom.twist.twist.linear.x == frame.ego.speed_mps
    assert odom.twist.twist.angular.z == frame.ego.yaw_rate_radps
    tf = messages["/tf"][k][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id, tf.transform.translation.x) == ("map", "base_link", frame.ego.x_m)

    markers = messages["/actors"][k][1].markers
    assert markers[0].ns == "ego" and len(markers) == len(frame.actors) + 1
    for i, marker in enumerate(markers[1:]):
        assert marker.text == frame.actors.ids[i]
        assert marker.ns == ACTOR_CLASS_NAMES[frame.actors.actor_class[i]]
        o = marker.pose.orientation
        assert (marker.pose.position.x, marker.pose.position.y) == tuple(frame.actors.pose[i, :2])
        assert math.remainder(yaw_from_quaternion(o.x, o.y, o.z, o.w) - frame.actors.pose[i, 2], 2 * math.pi) == (
            pytest.approx(0.0, abs=1e-9)
        )
        assert (marker.scale.x, marker.scale.y) == tuple(frame.actors.extent_m[i])
    ids = {m.text: m.id for _, msg in messages["/actors"] for m in msg.markers}
    assert len(set(ids.values())) == len(ids)  # one marker id per actor over the whole bag

    signals = messages["/signals"][k][1].signals
    assert [(s.tls_id, s.link_index, s.state) for s in signals] == list(
        zip(
            frame.signals.tls_ids.tolist(), frame.signals.link_index.tolist(), frame.signals.state.tolist(), strict=True
        )
    )
    assert all(x.from_lane and x.to_lane for x in signals)

    config = preset("default")
    drive = BevRenderer(grid_town, config).start_drive(route_path_for_log(grid_town, meta, log))
    expected = composite(drive.push(frames[0]), config)
    image = messages["/bev/image"][0][1]
    assert (image.encoding, image.height, image.width) == ("bgr8", *config.size_px)
    assert np.array_equal(image.data.reshape(expected.shape), expected)

    waypoints = messages["/expert/waypoints"][k][1]
    assert waypoints.header.frame_id == "base_link"
    got = np.array([[ps.pose.position.x, ps.pose.position.y] for ps in waypoints.poses])
    assert np.allclose(got, expert_steps(frames)[k].waypoints_m)
    cmd = messages["/expert/cmd"][k][1].drive
    assert cmd.speed == pytest.approx(5.0 + 0.1 * k) and cmd.steering_angle == pytest.approx(0.01 * k)


def test_bev_channels_as_mono_images(tmp_path, short_log, grid_town):
    log, meta, frames = short_log
    bag = tmp_path / "channels"
    options = ExportOptions(bev_preset="roach", bev_channels=True)
    export_drive(frames[:5], meta, grid_town, bag, options)
    _, counts, messages = read_bag(bag, False)
    config = preset("roach")
    topics = [channel_topic(n) for n in config.channel_names]
    assert all(counts[t] == 5 for t in topics) and len(set(topics)) == len(topics)
    drive = BevRenderer(grid_town, config).start_drive(route_path_for_log(grid_town, meta, log))
    raster = drive.push(frames[0])
    for plane, topic in zip(raster, topics, strict=True):
        image = messages[topic][0][1]
        assert image.encoding == "mono8" and np.array_equal(image.data.reshape(plane.shape), plane)


def test_export_cli_refuses_to_overwrite_skips_bad_logs_and_leaves_no_partial_bag(tmp_path, short_log, capsys):
    log, _, _ = short_log
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "a.mcap").write_bytes(log.read_bytes())
    (logs / "b.mcap").write_bytes(log.read_bytes()[:4000])  # truncated
    out = tmp_path / "bags"
    assert main(["export", "rosbag", str(logs), "--out", str(out), "--no-bev"]) == 0
    captured = capsys.readouterr()
    assert "b.mcap" in captured.err and "skipped" in captured.err and "a.mcap" in captured.out
    assert sorted(p.name for p in out.iterdir()) == ["a"]  # a rosbag2 directory; nothing of b

    before = sorted(p.name for p in (out / "a").iterdir())
    assert main(["export", "rosbag", str(logs), "--out", str(out), "--no-bev"]) == 2
    assert "already exists; pass --overwrite" in capsys.readouterr().err
    assert sorted(p.name for p in (out / "a").iterdir()) == before
    assert main(["export", "rosbag", str(logs), "--out", str(out), "--no-bev", "--overwrite"]) == 0
    capsys.readouterr()

    assert main(["export", "rosbag", str(logs / "b.mcap"), "--out", str(tmp_path / "b"), "--format", "rosbag1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "b.mcap" in err and "\n" not in err
    assert not (tmp_path / "b.bag").exists() and not (tmp_path / "b").exists()
    assert not list(tmp_path.glob(".*.part"))
    assert main(["export", "rosbag", str(log), "--out", str(tmp_path / "x"), "--format", "ros3"]) == 2
    assert "unknown bag format 'ros3'" in capsys.readouterr().err


def test_overwrite_replaces_only_bags(tmp_path, short_log, capsys):
    log, _, _ = short_log
    mine = tmp_path / "mine"  # a directory of the user's where the bag would go
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["export", "rosbag", str(log), "--out", str(mine), "--no-bev", "--overwrite"]) == 2
    err = capsys.readouterr().err.strip()
    assert "is not a ROS bag; --overwrite replaces only a ROS bag" in err and str(mine) in err and "\n" not in err
    assert (mine / "notes.txt").read_text() == "keep me"
    for fmt in ("rosbag2-mcap", "rosbag1"):  # a bag priboot wrote is replaced
        bag = tmp_path / f"bag-{fmt}"
        assert main(["export", "rosbag", str(log), "--out", str(bag), "--no-bev", "--format", fmt]) == 0
        assert main(["export", "rosbag", str(log), "--out", str(bag), "--no-bev", "--format", fmt, "--overwrite"]) == 0


def test_export_logs_names_one_bag_per_log(tmp_path, short_log):
    log, _, _ = short_log
    done = export_logs([log], tmp_path / "one", ExportOptions(fmt=BagFormat.ROSBAG1, bev_preset=None))
    assert [d.path.name for d in done] == ["one.bag"] and done[0].path.is_file()


@pytest.mark.parametrize("ros1", [False, True])
def test_fast_serialisers_write_exactly_what_rosbags_writes(short_log, grid_town, ros1):
    from dataclasses import replace

    from datagen.rosbag.export import _stop_lines
    from datagen.rosbag.messages import RosMessages
    from datagen.rosbag.wire import SignalsWire, actor_markers_bytes
    from logs.frame import Actors, SignalLinks

    _, _, frames = short_log
    frames = [*frames[:40], replace(frames[0], actors=Actors.empty(), signals=SignalLinks.empty())]
    store = typestore(ros1)
    serialise = store.serialize_ros1 if ros1 else store.serialize_cdr
    build, ids, stop_lines = RosMessages(store, ros1), {}, _stop_lines(grid_town)
    signals = SignalsWire(stop_lines, ros1)
    for frame in frames:
        t_ns = int(round(frame.time_s * 1e9))
        markers = serialise(build.actor_markers(frame, t_ns), "visualization_msgs/msg/MarkerArray")
        assert actor_markers_bytes(frame, t_ns, ros1, ids) == bytes(markers)
        links = serialise(build.signals(frame, t_ns, stop_lines), "priboot_msgs/msg/TrafficSignalArray")
        assert signals(frame, t_ns) == bytes(links)
