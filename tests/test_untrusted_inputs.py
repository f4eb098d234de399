"""Hardening III: a resume, a retry or an --overwrite removes only what the command itself wrote;
every size read from a file or the wire is bounded before it is allocated; every value read
back is checked against what the code expects of it (dtype, shape, range, fitting the route)."""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from priboot.cli import main


def test_a_resume_deletes_only_the_jobs_own_leftovers(tiny_dataset, tmp_path):
    from datagen.generate import run_job

    source, job = tiny_dataset
    data = tmp_path / "data"
    shutil.copytree(source, data)
    shard = next((data / "shards").glob("*.tar"))
    route = shard.name.removesuffix("-000.tar")
    users = {  # a user's files in the dataset directory: none is the job's
        "shards/my-backup.tar": shard.read_bytes(), "shards/my-notes.tar.idx": b"{}", "thesis-draft.part": b"draft",
        "routes/notes.part": b"notes", "shards/my-backup-000.tar": b"not a route of this job",
        "routes/.other.json.abcdefgh.part": b"x",
    }  # fmt: skip
    ours = [  # what a killed run of this job leaves: partly written shards, records, manifest, probes
        f"shards/{route}-098.tar.part", f"shards/.{route}-098.tar.idx.k2m9x_0q.part",
        f"routes/.{route}.json.a1b2c3d4.part", ".manifest.json.zz9y8x7w.part", ".write-probe-q1w2e3r4.part",
        f"shards/{route}-099.tar", f"shards/{route}-099.tar.idx",
    ]  # fmt: skip
    for name, content in users.items():
        (data / name).write_bytes(content)
    for name in ours:
        (data / name).write_bytes(b"left by a killed run")
    report = run_job(replace(job, out=str(data)), "inline", progress=False)
    assert report.ran == 0
    for name, content in users.items():
        assert (data / name).read_bytes() == content, name
    assert [name for name in ours if (data / name).exists()] == []
    assert shard.is_file()  # the done route's own shard stays


def test_verify_reports_the_jobs_leftovers_not_the_users_files(tiny_dataset, tmp_path, capsys):
    source, _ = tiny_dataset
    data = tmp_path / "data"
    shutil.copytree(source, data)
    (data / "notes.part").write_text("mine")
    assert main(["dataset", "verify", str(data), "--no-progress"]) == 0
    route = next((data / "shards").glob("*.tar")).name.removesuffix("-000.tar")
    (data / "shards" / f"{route}-098.tar.part").write_bytes(b"x")
    assert main(["dataset", "verify", str(data), "--no-progress"]) == 2
    out = capsys.readouterr().out
    assert f"{route}-098.tar.part: a partly written file" in out and "notes.part" not in out


def test_a_benchmark_never_writes_over_its_own_suite_file_or_agent_config(tmp_path, grid_routes, capsys):
    from priboot.benchmark.suite import Condition, Suite, save_suite

    suite = Suite("mine", 1, "a user's suite", (Condition("one", "two grid routes", tuple(grid_routes[:2])),))
    path = tmp_path / "suite.json"
    save_suite(suite, path)
    data = json.loads(path.read_text())
    data["my_notes"] = "kept"  # a key priboot does not know: a rewrite would drop it
    path.write_text(json.dumps(data))
    before = path.read_bytes()
    args = ["benchmark", "--agent", "blind", "--suite", str(path), "--out", str(tmp_path), "--overwrite",
            "--no-progress"]
    assert main(args) == 2
    assert "is this command's own input" in capsys.readouterr().err
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["suite.json"]
    config = tmp_path / "elsewhere" / "one.json"  # an agent's config named like the condition's results file
    config.parent.mkdir()
    config.write_text("{}")
    agent = f"{Path(__file__).parents[1] / 'examples' / 'my_agent.py'}:CarefulFollower"
    args = ["benchmark", "--agent", agent, "--agent-config", str(config), "--suite", str(path), "--out",
            str(config.parent), "--overwrite", "--no-progress"]  # fmt: skip
    assert main(args) == 2 and config.read_text() == "{}"
    assert "is this command's own input" in capsys.readouterr().err


class _Payload:
    """A pickle that creates a file when it is loaded (what a hostile state file would do)."""

    def __init__(self, target: Path) -> None:
        self.target = target

    def __reduce__(self):
        return (Path.write_text, (self.target, "ran"))


def test_a_training_state_is_loaded_without_running_its_code(tmp_path):
    import torch

    from logs.errors import PribootError
    from priboot.expert.resume import FitProgress, Progress, TrainingState, restore_random_states

    state = TrainingState(tmp_path / "e.pt", {"args": {"lr": 1e-3}, "logs": []})
    model = torch.nn.Linear(3, 2)
    optimizer = torch.optim.AdamW(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    optimizer.step()
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda epoch: 0.5**epoch)
    generator = torch.Generator().manual_seed(4)
    np.random.seed(7)
    from priboot.expert.resume import random_states

    fit = FitProgress(1, model.state_dict(), optimizer.state_dict(), scheduler.state_dict(), model.state_dict(), 0.5, 0)
    state.save(Progress(0, False, model.state_dict(), {"train": [1.0]}, random_states(generator), fit))
    draws = (np.random.rand(3), torch.rand(2, generator=generator))
    loaded = state.load()  # weights_only=True: what a run writes loads that way
    restore_random_states(loaded.random_states, generator)
    assert np.array_equal(np.random.rand(3), draws[0]) and torch.equal(torch.rand(2, generator=generator), draws[1])
    assert loaded.fit is not None and loaded.fit.epochs_done == 1
    target = tmp_path / "pwned.txt"
    torch.save({"version": 4, "payload": _Payload(target)}, state.dir / "progress.pt")
    with pytest.raises(PribootError, match="holds objects other than tensors"):
        state.load()
    assert not target.exists()


# ---- a dataset is untrusted bytes: read as its manifest says it was written ----------------
def _forged(tiny_dataset, tmp_path, mutate, sample_index: int = 5) -> Path:
    """A copy of the tiny dataset whose sample `sample_index` is rewritten by `mutate` (its msgpack
    map in, a map out), with the route's record and the manifest updated to the new shards'
    digests: a dataset that `dataset verify` finds whole, as a forger would make it."""
    import msgpack

    from datagen.manifest import read_manifest, read_record, write_manifest, write_record
    from datagen.shards import SHARDS_DIR, RouteShardWriter, iter_shard

    source, job = tiny_dataset
    root = tmp_path / "forged"
    shutil.copytree(source, root)
    manifest = read_manifest(root)
    (record,) = manifest.kept
    samples = [s for name in record.shards for s in iter_shard(root / SHARDS_DIR / name)]
    for name in record.shards:
        (root / SHARDS_DIR / name).unlink()
        (root / SHARDS_DIR / f"{name}.idx").unlink()
    writer = RouteShardWriter(root / SHARDS_DIR, record.id, job.store.frames_per_shard)
    for i, (key, members) in enumerate(samples):
        if i == sample_index:
            members = {"mp": msgpack.packb(mutate(msgpack.unpackb(members["mp"])), use_bin_type=True)}
        writer.add(key, members)
    assert writer.commit() == list(record.shards)
    forged = replace(read_record(root, record.id), shard_digests=tuple(writer.digests), bytes=writer.bytes)
    write_record(root, forged)
    write_manifest(root, replace(manifest, routes=(forged,)))
    return root


def _bev_bomb(sample, content_size: bool = True):
    import zstandard

    field = sample["bev_default"]
    declared = bytes(zstandard.ZstdDecompressor().decompress(field["zstd"]))
    bomb = zstandard.ZstdCompressor(level=1, write_content_size=content_size).compress(b"\0" * (64 << 20))
    assert len(bomb) < len(declared) + 4096  # small on disk
    return {**sample, "bev_default": {**field, "zstd": bomb}}


def _bev_permuted(sample):
    field = sample["bev_default"]
    c, h, w = field["shape"]
    return {**sample, "bev_default": {**field, "shape": [h, w, c]}}


def _measurements_big_endian(sample):
    import numpy as np

    values = np.frombuffer(sample["measurements"]["data"], "<f4").astype(">f4")
    return {**sample, "measurements": {**sample["measurements"], "dtype": ">f4", "data": values.tobytes()}}


def _no_meta(sample):
    return {k: v for k, v in sample.items() if k != "meta"}


def _waypoints_reshaped(sample):
    waypoints = sample["expert"]["waypoints_m"]
    return {**sample, "expert": {**sample["expert"], "waypoints_m": {**waypoints, "shape": [5, 4]}}}


def _nan_target_speed(sample):
    return {**sample, "expert": {**sample["expert"], "target_speed_mps": float("nan")}}


def _nan_measurement(sample):
    import numpy as np

    values = np.frombuffer(sample["measurements"]["data"], "<f4").copy()
    values[0] = np.nan
    return {**sample, "measurements": {**sample["measurements"], "data": values.tobytes()}}


FORGERIES = {
    "zstd bomb": (_bev_bomb, "bev_default .*expands to 67108864 bytes"),
    "zstd bomb, no size in its frame": (lambda s: _bev_bomb(s, False), "bev_default .*expands to more"),
    "permuted BEV": (_bev_permuted, r"bev_default .*shape \[\d+, \d+, 16\], the dataset stores \[16,"),
    "big-endian measurements": (_measurements_big_endian, "measurements .*dtype '>f4', the dataset stores '<f4'"),
    "no meta": (_no_meta, "has no meta"),
    "waypoints of another shape": (_waypoints_reshaped, r"expert .*shape \[5, 4\], the dataset stores \[10, 2\]"),
    "NaN target speed": (_nan_target_speed, "expert .*target speed must be a finite number, got nan"),
    "NaN measurement": (_nan_measurement, "measurements .*NaN or infinite"),
}


@pytest.mark.parametrize("name", sorted(FORGERIES))
def test_a_forged_sample_is_one_line_naming_shard_and_key_and_verify_deep_finds_it(name, tiny_dataset, tmp_path,
                                                                                  capsys):  # fmt: skip
    from datagen.dataset import GeneratedDataset
    from logs.errors import PribootError

    mutate, message = FORGERIES[name]
    root = _forged(tiny_dataset, tmp_path, mutate)
    data = GeneratedDataset(root)
    data[4]  # the samples around it read
    shard, sample = data.samples[5]
    with pytest.raises(PribootError, match=rf"{data.shards[shard].name}: {sample.key}\..*{message}"):
        data[5]
    assert main(["dataset", "verify", str(root), "--no-progress"]) == 0  # the bytes are the ones its record names
    capsys.readouterr()
    assert main(["dataset", "verify", str(root), "--deep", "--no-progress"]) == 2
    out = capsys.readouterr().out
    assert re.search(rf"problem: route .*{sample.key}\..*{message}", out), out


def test_a_report_of_a_dataset_with_a_zstd_bomb_is_one_line(tiny_dataset, tmp_path, capsys):
    root = _forged(tiny_dataset, tmp_path, _bev_bomb, sample_index=0)
    assert main(["report", str(root), "--out", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err
    assert "expands to 67108864 bytes" in err and "Traceback" not in err
    assert not (tmp_path / "r.html").exists()


def test_an_index_that_points_past_its_tar_is_not_believed(tiny_dataset, tmp_path):
    import orjson

    from datagen.dataset import GeneratedDataset
    from datagen.shards import _index_crc

    source, _ = tiny_dataset
    root = tmp_path / "data"
    shutil.copytree(source, root)
    expected = GeneratedDataset(root)[3]
    index_path = next((root / "shards").glob("*-000.tar.idx"))
    index = orjson.loads(index_path.read_bytes())
    index["samples"][3][3][0] = 1 << 40  # a member of a terabyte
    index["crc32"] = _index_crc(index)
    index_path.write_bytes(orjson.dumps(index))
    again = GeneratedDataset(root)[3]  # the tar's own headers are read instead
    assert again["key"] == expected["key"] and np.array_equal(again["measurements"], expected["measurements"])


# ---- the server's memory is bounded: its connections, and the bytes each may buffer ----------
def _zmtp_peer(address: str):
    """A raw TCP peer that speaks ZMTP 3.0 (NULL) as far as the READY command: a client that can
    then send part of a message frame and stop, which no ZeroMQ socket would do."""
    import socket

    host, port = address.removeprefix("tcp://").rsplit(":", 1)
    peer = socket.create_connection((host, int(port)), timeout=5)
    peer.sendall(b"\xff" + bytes(8) + b"\x7f" + b"\x03\x00" + b"NULL".ljust(20, b"\0") + b"\0" + bytes(31))
    ready = b"\x05READY" + b"\x0bSocket-Type" + (6).to_bytes(4, "big") + b"DEALER"
    peer.sendall(b"\x04" + bytes([len(ready)]) + ready)
    return peer


def _rss_bytes() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def _served(max_clients: int):
    import threading

    from priboot.serve.server import make_server

    server = make_server(None, "127.0.0.1", 0, max_batch=8, max_wait_ms=1.0, threads=1, max_clients=max_clients)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    return server, thread


def test_half_sent_frames_cannot_grow_the_servers_memory(tmp_path):
    import contextlib
    import time

    from priboot.serve.client import ExpertClient

    server, thread = _served(max_clients=32)
    try:
        before = _rss_bytes()
        peers = []
        for _ in range(20):  # each declares a 16 MiB frame and sends 4 MiB of it
            peer = _zmtp_peer(server.address)
            with contextlib.suppress(OSError):  # the server may drop it while it sends
                peer.sendall(b"\x02" + (16 << 20).to_bytes(8, "big") + b"\0" * (4 << 20))
            peers.append(peer)
        time.sleep(0.5)
        grown = _rss_bytes() - before
        assert grown < 20 << 20, f"{grown / 2**20:.0f} MiB buffered for 20 half-sent frames"
        for peer in peers:
            peer.close()
        with ExpertClient(server.address) as client:
            info = client.info()  # still serving; its limits are in info
            assert info["max_message_bytes"] == 2 * info["max_request_bytes"] < 2 << 20
    finally:
        server.stop()
        thread.join(10)


def test_a_server_takes_at_most_max_clients_and_says_so(tmp_path):
    import numpy as np

    from logs.errors import PribootError
    from priboot.expert.features import straight_road_measurement
    from priboot.serve.client import ExpertClient

    server, thread = _served(max_clients=2)
    try:
        first, second = ExpertClient(server.address), ExpertClient(server.address)
        assert first.info()["clients"] >= 1 and second.info()["max_clients"] == 2
        with ExpertClient(server.address, timeout_s=1.0, retries=0) as third:
            with pytest.raises(PribootError, match="refused this client.*--max-clients"):
                third.info()
        first.close()
        with ExpertClient(server.address, timeout_s=5.0) as later:  # a place came free
            bev = np.zeros((16, 144, 144), np.uint8)
            assert later.act(bev, straight_road_measurement(5.0)).waypoints_m.shape[1] == 2
            assert later.info()["refused_clients"] >= 1
        second.close()
    finally:
        server.stop()
        thread.join(10)


def test_the_server_refuses_a_yaw_that_is_no_heading_and_a_command_that_is_not_one_hot(grid_town):
    from logs.errors import PribootError
    from logs.mcap_log import LogReader, read_log
    from priboot.expert.features import LAYOUT, straight_road_measurement
    from priboot.serve.client import ExpertClient

    fixture = Path(__file__).parent / "fixtures" / "bev_drive.mcap"
    _, frames = read_log(fixture)
    with LogReader(fixture) as reader:
        route = reader.metadata.route
    frame = frames[40]
    server, thread = _served(max_clients=4)
    try:
        with ExpertClient(server.address) as client:
            for yaw in (1e308, -40.0):
                spun = replace(frame, ego=replace(frame.ego, yaw_rad=yaw))
                with pytest.raises(PribootError, match="yaw .* is not a heading"):
                    client.act_frame("s", "grid", route["edges"], route["start_offset_m"], spun)
            bev = np.zeros((16, 144, 144), np.uint8)
            for command in ([0.5, 0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]):
                meas = straight_road_measurement(5.0)
                meas[LAYOUT.command_start :] = command
                with pytest.raises(PribootError, match="must be one-hot"):
                    client.act(bev, meas)
            assert client.act(bev, straight_road_measurement(5.0, command=2)).waypoints_m.shape[1] == 2
    finally:
        server.stop()
        thread.join(10)


def test_an_int8_calibration_must_show_roads_and_fit_its_declared_sizes(tmp_path):
    import zipfile

    from logs.errors import PribootError
    from priboot.expert.checkpoint import load_checkpoint
    from priboot.expert.features import straight_road_measurement
    from priboot.expert.runtime import load_calibration, save_calibration

    model, _, _ = load_checkpoint(None)
    meas = np.stack([straight_road_measurement(5.0)] * 4)
    empty = tmp_path / "empty.calibration.npz"
    save_calibration(empty, np.zeros((4, 16, 144, 144), np.uint8), meas)
    with pytest.raises(PribootError, match="4 of its 4 BEVs show no road"):
        load_calibration(empty, model.config)
    bev = np.zeros((4, 16, 144, 144), np.uint8)
    bev[:, 0, 60:90, :] = 255  # a road across every picture
    bad_command = meas.copy()
    bad_command[2, -4:] = 0.25
    off = tmp_path / "off.calibration.npz"
    save_calibration(off, bev, bad_command)
    with pytest.raises(PribootError, match="observation 2: .*one-hot"):
        load_calibration(off, model.config)
    good = tmp_path / "good.calibration.npz"
    save_calibration(good, bev, meas)
    assert load_calibration(good, model.config)[0].shape == bev.shape
    # a member whose .npy header claims a terabyte: refused before numpy allocates it
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1, np.uint8))
    header["shape"] = (1 << 40,)
    bomb = tmp_path / "bomb.calibration.npz"
    with zipfile.ZipFile(bomb, "w") as archive:
        import io

        npy = io.BytesIO()
        np.lib.format.write_array_header_1_0(npy, header)
        archive.writestr("bev_u8.npy", npy.getvalue() + b"\0" * 16)
        archive.writestr("measurements.npy", b"")
    with pytest.raises(PribootError, match="claims 1099511627776 bytes"):
        load_calibration(bomb, model.config)


# ---- a scenario is checked against its route; a name has one spelling; ids are unique ------
@pytest.fixture(scope="module")
def scenario_route(grid_town):
    from priboot.scenarios.placement import place_scenarios
    from priboot.sim.routes import route_to_dict, sample_routes

    routes = sample_routes(grid_town, 4, min_length_m=350.0, seed=11, density="regular")
    placed = place_scenarios(grid_town, routes, ["Accident", "HardBreakRoute"], seed=11)
    route = next(r for r in placed if {s.kind for s in r.scenarios} == {"Accident", "HardBreakRoute"})
    return route_to_dict(route)


def _route_file(tmp_path, route: dict) -> Path:
    path = tmp_path / "routes.json"
    path.write_text(json.dumps({"format": "priboot-routes", "version": 2, "routes": [route]}))
    return path


def _scenario(route: dict, kind: str) -> dict:
    return next(s for s in route["scenarios"] if s["kind"] == kind)


SCENARIO_FORGERIES = {
    "an accident 1e9 m ahead": (
        lambda r: {**r, "scenarios": [{**_scenario(r, "Accident"), "params": {"distance_m": 1e9},
                                       "clear_m": _scenario(r, "Accident")["clear_m"]}]},
        "before its scene is passed",
    ),
    "an accident 1e9 m ahead, cleared with it": (
        lambda r: {**r, "scenarios": [{k: v for k, v in _scenario(r, "Accident").items() if k != "clear_m"}
                                      | {"params": {"distance_m": 1e9}}]},
        "beyond the route's end",
    ),
    "a trigger where the kind has no room": (
        lambda r: {**r, "scenarios": [{**_scenario(r, "Accident"), "trigger_m": 0.0, "clear_m":
                                       _scenario(r, "Accident")["clear_m"] - _scenario(r, "Accident")["trigger_m"]}]},
        "has no room at trigger_m 0.0",
    ),
    "1,000 hard brakes at 10.000-10.999 m": (
        lambda r: {**r, "scenarios": [{"kind": "HardBreakRoute", "trigger_m": 10.0 + i / 1000} for i in range(1000)]},
        "overlap",
    ),
    "the same scenario twice": (lambda r: {**r, "scenarios": [_scenario(r, "HardBreakRoute")] * 2}, "overlap"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(SCENARIO_FORGERIES))
def test_a_scenario_must_fit_its_route(name, scenario_route, tmp_path, capsys):
    forge, message = SCENARIO_FORGERIES[name]
    good = _route_file(tmp_path, scenario_route)
    assert main(["routes", "check", str(good)]) == 0
    capsys.readouterr()
    bad = _route_file(tmp_path, forge(scenario_route))
    for args in (["routes", "check", str(bad)], ["drive", "--routes", str(bad), "--out", str(tmp_path / "r.json")]):
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and message in err and scenario_route["id"] in err, err
    assert not (tmp_path / "r.json").exists()


def test_a_scenario_whose_actors_never_showed_is_not_passed(grid_town):
    from logs.mcap_log import LogReader, read_log
    from metrics.context import scenario_spans
    from metrics.monitor import RouteMonitor
    from priboot.map.log_town import route_edges
    from priboot.map.route_path import build_route_path

    fixture = Path(__file__).parent / "fixtures" / "bev_drive.mcap"
    _, frames = read_log(fixture)
    with LogReader(fixture) as reader:
        meta = reader.metadata
    edges, start_m = route_edges(meta, fixture)
    route = {**meta.route, "scenarios": [{"kind": "HardBreakRoute", "trigger_m": 5.0, "clear_m": 40.0,
                                          "timeout_s": 600.0, "params": {}}]}  # fmt: skip

    def outcome(frames_seen):
        monitor = RouteMonitor(grid_town, build_route_path(grid_town, edges, start_m), "r", edges, "leaderboard",
                               scenario_spans(route))  # fmt: skip
        for frame in frames_seen:
            monitor.update(frame)
        return monitor.finish().scenarios[0]

    unstaged = outcome(frames)
    assert unstaged.cleared_s is not None and not unstaged.timed_out and not unstaged.passed
    with_leader = [replace(f, actors=replace(f.actors, ids=np.array(["scenario0-leader"] + f.actors.ids.tolist()[1:])))
                   if i == 60 and len(f.actors) else f for i, f in enumerate(frames)]  # fmt: skip
    assert any(len(f.actors) for f in frames[60:61]) and outcome(with_leader).passed


def test_a_suite_condition_refuses_a_route_id_twice_and_a_user_suite_is_validated(tmp_path, grid_routes, capsys):
    from priboot.benchmark.suite import Condition, Suite, save_suite

    same_id = replace(grid_routes[1], id=grid_routes[0].id)
    twice = Suite("mine", 1, "", (Condition("one", "", (grid_routes[0], same_id)),))
    path = tmp_path / "twice.json"
    save_suite(twice, path)
    assert main(["benchmark", "--agent", "blind", "--suite", str(path), "--out", str(tmp_path / "o")]) == 2
    assert f"route id {grid_routes[0].id!r} appears twice" in capsys.readouterr().err
    broken = Suite("mine", 1, "", (Condition("one", "", (replace(grid_routes[0], edges=("nowhere",)),)),))
    save_suite(broken, path)
    assert main(["benchmark", "--agent", "blind", "--suite", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "condition 'one': route" in capsys.readouterr().err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("name", ["gen:grid:01", "gen:grid:001", "gen:grid:00-03", "gen:grid:+1"])
def test_a_generated_town_has_one_spelling(name, capsys):
    from logs.errors import PribootError
    from priboot.towns.generated import expand_town_names, parse_generated

    with pytest.raises(PribootError, match="must be gen:<family>:<seed>, the seed without leading zeros"):
        parse_generated(expand_town_names((name,))[0])
    assert parse_generated("gen:grid:0") == ("grid", 0) and parse_generated("gen:grid:10") == ("grid", 10)
    assert expand_town_names(("gen:grid:9-11",)) == ("gen:grid:9", "gen:grid:10", "gen:grid:11")


@pytest.mark.slow
def test_the_shipped_suites_routes_hold_in_their_towns():
    from priboot.benchmark.suite import load_suite, suite_names, validate_suite_routes

    for name in suite_names():
        validate_suite_routes(load_suite(name))


# ---- a log's metadata carries its sha256; a route that its town does not hold is one line ----
def _rewritten_log(source: Path, out: Path, change) -> Path:
    """`source` written again with its priboot.log metadata record changed by `change` (a dict
    in, a dict out), every other record as it was: what editing the file with a tool gives."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(source, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        messages = list(reader.iter_messages())
    with open(out, "wb") as f:
        writer = Writer(f)
        writer.start(profile=header.profile, library=header.library)
        schemas, channels = {}, {}
        for schema, channel, message in messages:
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])  # fmt: skip
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)  # fmt: skip
        for name, record in metadata.items():
            writer.add_metadata(name, change(record) if name == "priboot.log" else record)
        writer.finish()
    return out


def test_a_log_whose_metadata_was_edited_is_refused_and_a_foreign_edge_is_one_line(tmp_path, capsys):
    from logs.mcap_log import LogReader, read_log, write_log

    fixture = Path(__file__).parent / "fixtures" / "bev_drive.mcap"
    meta, frames = read_log(fixture)
    log = write_log(tmp_path / "drive.mcap", meta, frames)  # written now: its metadata carries its sha256
    with LogReader(log) as reader:
        assert reader.metadata == meta

    def moved_start(record):
        return {**record, "route": json.dumps({**json.loads(record["route"]), "start_offset_m": 9.0})}

    edited = _rewritten_log(log, tmp_path / "edited.mcap", moved_start)
    assert main(["score", str(edited), "--out", str(tmp_path / "s.json")]) == 2
    assert "its sha256 does not match" in capsys.readouterr().err

    def foreign_edge(record):  # a log of before the checksum (none), whose route names an edge of no town
        route = json.loads(record["route"])
        plain = {k: v for k, v in record.items() if k != "sha256"}
        return {**plain, "route": json.dumps({**route, "edges": ["no-such-edge", *route["edges"][1:]]})}

    foreign = _rewritten_log(log, tmp_path / "foreign.mcap", foreign_edge)
    commands = [["score", str(foreign), "--out", str(tmp_path / "s.json")],
                ["logs", "foxglove", str(foreign), "--out", str(tmp_path / "f.mcap")],
                ["export", "rosbag", str(foreign), "--out", str(tmp_path / "bag"), "--no-bev"]]  # fmt: skip
    for args in commands:
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert "names edge 'no-such-edge'" in err and "Traceback" not in err, (args, err)
