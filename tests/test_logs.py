import dataclasses
import subprocess
from dataclasses import asdict, fields

import numpy as np
import pytest

from logs.codec import SCHEMA_VERSION, decode_frame, encode_frame, encode_json_frame
from logs.errors import PribootError
from logs.frame import Actors, SignalLinks, SignalState
from logs.mcap_log import LogReader, read_log
from logs.summary import summarise_log
from priboot.sim.drivers import PROFILE_RANGES, sample_profile
from priboot.sim.fcd_import import import_fcd
from priboot.sim.recorder import profile_for, record_route
from priboot.sim.routes import Route
from priboot.towns.build import sumo_tool


@pytest.fixture(scope="module")
def short_route(grid_routes):
    return grid_routes[3]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, grid_town, short_route):
    """A log recorded with a human-style profile, and the live frames it came from."""
    from priboot.sim import recorder

    live = []
    original = recorder.with_lateral_offset

    def capture(frame, offset):
        shifted = original(frame, offset)
        live.append(shifted)
        return shifted

    recorder.with_lateral_offset = capture
    try:
        path = tmp_path_factory.mktemp("logs") / "drive.mcap"
        log = record_route(grid_town, short_route, profile_for(7, 0), path)
    finally:
        recorder.with_lateral_offset = original
    return log, live


def test_replayed_frames_equal_the_recorded_ones_field_by_field(recorded):
    log, live = recorded
    metadata, frames = read_log(log.path)
    assert len(frames) == len(live) == log.frames > 100
    for a, b in zip(frames, live, strict=True):
        assert a == b
        for f in fields(a.ego):
            assert getattr(a.ego, f.name) == getattr(b.ego, f.name)
        assert a.actors.ids.tolist() == b.actors.ids.tolist()
        np.testing.assert_array_equal(a.actors.pose, b.actors.pose)
        np.testing.assert_array_equal(a.signals.state, b.signals.state)


def test_metadata_describes_the_drive(recorded, grid_town, short_route):
    log, _ = recorded
    with LogReader(log.path) as reader:
        meta = reader.metadata
        assert reader.frame_count == log.frames
    assert meta.town == "grid" and meta.network_hash == grid_town.network_hash
    assert meta.route["id"] == short_route.id and meta.route["edges"] == list(short_route.edges)
    assert meta.density == short_route.density and meta.seed == short_route.seed
    assert meta.step_length_s == 0.1 and meta.agent == "autopilot"
    assert meta.driver_profile == asdict(log.profile)
    assert meta.priboot_version and meta.schema_version == SCHEMA_VERSION == 2


def test_seek_by_time_reads_from_that_time_on(recorded):
    log, live = recorded
    with LogReader(log.path) as reader:
        later = list(reader.frames(start_time_s=10.0))
        window = list(reader.frames(start_time_s=5.0, end_time_s=6.0))
    assert later[0].time_s == pytest.approx(10.0) and later == [f for f in live if f.time_s >= 10.0 - 1e-9]
    assert [round(f.time_s, 1) for f in window] == [round(5.0 + 0.1 * i, 1) for i in range(10)]


def test_truncated_and_corrupt_logs_get_a_clear_error(recorded, tmp_path):
    log, _ = recorded
    data = log.path.read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(PribootError, match=r"truncated\.mcap is truncated"):
        LogReader(truncated)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap at all" * 10)
    with pytest.raises(PribootError, match="garbage.mcap"):
        LogReader(garbage)
    from mcap.reader import make_reader

    with open(log.path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    flipped = bytearray(data)
    middle = chunk.chunk_start_offset + chunk.chunk_length // 2  # inside the first chunk's frames
    flipped[middle : middle + 64] = bytes(64)
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(flipped))
    with pytest.raises(PribootError, match="damaged.mcap"):
        read_log(damaged)


def _summary_start(data: bytes) -> int:
    import struct

    return struct.unpack("<BQQQI", data[-8 - 29 : -8])[2]  # the MCAP footer: opcode, length, summary start, ...


@pytest.mark.slow  # every byte of a log's summary and footer flipped in turn
def test_no_flipped_byte_in_the_summary_or_footer_changes_what_is_read(recorded, tmp_path, capsys):
    """Every byte of the MCAP summary and footer flipped in turn: each read either gives exactly
    the recorded frames (from the data section, with a warning) or fails naming the file."""
    from logs.mcap_log import write_log

    log, _ = recorded
    metadata, frames = read_log(log.path)
    small = write_log(tmp_path / "small.mcap", metadata, frames[:30])  # 30 frames: a quick read per flip
    data = small.read_bytes()
    summary_start = _summary_start(data)
    _, expected = read_log(small)
    damaged = tmp_path / "flipped.mcap"
    outcomes = {"same": 0, "error": 0}
    for at in range(summary_start, len(data) - 8):  # the end magic's own check is tested above
        flipped = bytearray(data)
        flipped[at] ^= 0x5A
        damaged.write_bytes(bytes(flipped))
        try:
            with LogReader(damaged) as reader:
                frames = list(reader)
                assert reader.frame_count == len(frames)
        except PribootError as exc:
            assert "flipped.mcap" in str(exc)
            outcomes["error"] += 1
            continue
        assert frames == expected, f"a flipped byte at {at} changed the frames read"
        outcomes["same"] += 1
    assert outcomes["same"] > 0 and sum(outcomes.values()) == len(data) - 8 - summary_start
    assert "read from the data section instead" in capsys.readouterr().err


def test_a_damaged_chunk_index_is_noticed(recorded, tmp_path, capsys):
    """A chunk index that skips a chunk, CRC recomputed (so only the cross-checks can tell)."""
    import struct
    import zlib

    from mcap.reader import make_reader

    log, _ = recorded
    data = bytearray(log.path.read_bytes())
    with open(log.path, "rb") as f:
        summary = make_reader(f).get_summary()
    summary_start = _summary_start(bytes(data))
    assert len(summary.chunk_indexes) >= 2
    for index in summary.chunk_indexes[1:2]:  # point the 2nd chunk's index at the 1st chunk
        first = summary.chunk_indexes[0].chunk_start_offset
        at = data.index(struct.pack("<Q", index.chunk_start_offset), summary_start)
        data[at : at + 8] = struct.pack("<Q", first)
    crc = zlib.crc32(bytes(data[summary_start : len(data) - 12]))
    data[len(data) - 12 : len(data) - 8] = struct.pack("<I", crc)
    damaged = tmp_path / "index.mcap"
    damaged.write_bytes(bytes(data))
    _, expected = read_log(log.path)
    try:
        _, frames = read_log(damaged)
    except PribootError as exc:
        assert "index.mcap is corrupt" in str(exc)
    else:
        assert frames == expected


def test_a_failed_recording_leaves_no_file_that_looks_whole(tmp_path, grid_town, short_route):
    from logs.mcap_log import LogWriter

    path = tmp_path / "killed.mcap"
    with pytest.raises(RuntimeError), LogWriter(path, _meta(grid_town, short_route)) as writer:
        writer.write(_any_frame())
        raise RuntimeError("recorder killed")
    assert not path.exists() and not list(tmp_path.iterdir())


def _meta(town, route):
    from logs.mcap_log import LogMetadata

    return LogMetadata(town.name, town.network_hash, {"id": route.id}, route.density, route.seed, 0.1, "test", "0")


def _any_frame():
    from logs.frame import Actors, EgoState, Frame, RouteProgress, SignalLinks

    return Frame(
        0, 0.0, EgoState(0, 0, 0, 0, 0, 0, 0, 4.6, 1.9), Actors.empty(), SignalLinks.empty(), RouteProgress(0, 1, 0)
    )


@pytest.mark.slow  # in the full suite; the fast set stays under 3 min
def test_same_route_seed_and_profile_give_identical_logs_another_seed_differs(
    recorded, grid_town, short_route, tmp_path
):
    log, _ = recorded
    again = record_route(grid_town, short_route, profile_for(7, 0), tmp_path / "again.mcap")
    assert read_log(again.path)[1] == read_log(log.path)[1]
    other_route = Route(**{**short_route.__dict__, "seed": short_route.seed + 1})
    other = record_route(grid_town, other_route, profile_for(7, 0), tmp_path / "other.mcap")
    assert read_log(other.path)[1] != read_log(log.path)[1]


def test_driver_profiles_vary_within_their_documented_ranges():
    rng = np.random.default_rng(0)
    profiles = [sample_profile(rng) for _ in range(300)]
    for name, (low, high) in PROFILE_RANGES.items():
        values = np.array([getattr(p, name) for p in profiles])
        assert values.min() >= low - 1e-9 and values.max() <= high + 1e-9, name
        assert values.std() > 0.05 * (high - low), name  # they really vary
    assert len({p for p in profiles}) == len(profiles)
    assert profile_for(3, 1) == profile_for(3, 1) and profile_for(3, 1) != profile_for(3, 2)


def test_logs_info_summarises(recorded):
    log, live = recorded
    summary = summarise_log(log.path)
    assert summary.frames == len(live)
    assert summary.duration_s == pytest.approx(live[-1].time_s - live[0].time_s)
    assert summary.distance_m > 100


def test_fcd_import_of_a_short_sumo_run(tmp_path, grid_town, grid_routes):
    route = grid_routes[0]
    routes_xml = tmp_path / "scenario.rou.xml"
    other = grid_routes[1]
    routes_xml.write_text(
        "<routes>\n"
        f'  <vehicle id="hero" depart="0" departPos="5"><route edges="{" ".join(route.edges)}"/></vehicle>\n'
        f'  <vehicle id="other" depart="2"><route edges="{" ".join(other.edges)}"/></vehicle>\n'
        f'  <vehicle id="follower" depart="3"><route edges="{" ".join(route.edges)}"/></vehicle>\n'
        "</routes>\n"
    )
    fcd = tmp_path / "fcd.xml"
    subprocess.run(
        [sumo_tool("sumo"), "-n", str(grid_town.path), "-r", str(routes_xml), "--fcd-output", str(fcd),
         "--step-length", "0.5", "--end", "60", "--no-step-log", "true", "--no-warnings", "true"],
        check=True, capture_output=True,
    )  # fmt: skip
    out = import_fcd(fcd, "grid", "hero", tmp_path / "hero.mcap")
    meta, frames = read_log(out)
    assert meta.source == "fcd-import" and meta.agent == "fcd:hero" and meta.step_length_s == 0.5
    assert len(frames) > 20 and frames[0].time_s == 0.0
    assert list(meta.route["edges"]) == list(route.edges[: len(meta.route["edges"])])
    # the ego's centre lies half a car (5 m default) behind the FCD's front-bumper position
    assert frames[-1].route.distance_along_m > frames[0].route.distance_along_m + 50
    assert all(abs(f.route.lateral_offset_m) < 2.0 for f in frames)
    assert any("follower" in f.actors.ids.tolist() for f in frames)
    assert all(set(f.signals.state.tolist()) <= {SignalState.UNKNOWN} for f in frames)
    assert any(len(f.signals) for f in frames)
    with pytest.raises(PribootError, match="no vehicle 'ghost'"):
        import_fcd(fcd, "grid", "ghost", tmp_path / "ghost.mcap")


def test_version_1_logs_still_read_and_their_frames_round_trip_in_version_2():
    """fixtures/bev_drive.mcap was written before version 2 (JSON frames)."""
    from pathlib import Path

    meta, frames = read_log(Path(__file__).parent / "fixtures" / "bev_drive.mcap")
    assert meta.schema_version == 1 and len(frames) == 654
    assert any(len(f.signals) == 0 for f in frames) and max(len(f.actors) for f in frames) > 10
    empty = dataclasses.replace(frames[0], actors=Actors.empty(), signals=SignalLinks.empty())
    assert decode_frame(encode_frame(empty)) == empty
    for frame in frames:
        again = decode_frame(encode_frame(frame))
        assert again == frame and decode_frame(encode_json_frame(frame)) == frame
        assert again.actors.pose.flags.writeable and again.actors.pose.flags.c_contiguous
        assert again.actors.ids.dtype.kind == "U" and again.signals.link_index.dtype == np.int32


def test_a_damaged_version_2_message_is_refused_by_name(recorded):
    log, live = recorded
    data = encode_frame(max(live, key=lambda f: len(f.actors)))
    with pytest.raises(PribootError, match="frame message is truncated or damaged"):
        decode_frame(data[: len(data) // 2])
    with pytest.raises(PribootError, match="bytes beyond its columns"):
        decode_frame(data + b"\0")
