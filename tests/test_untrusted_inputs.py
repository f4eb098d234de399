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
