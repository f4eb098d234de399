"""Dataset generation: jobs, shards, resume after kill -9, determinism, failures, the reader, Ray."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import orjson
import pytest

from datagen.job import JobSpec, RouteSpec, StoreSpec, job_from_dict, job_toml, load_job
from logs.errors import PribootError

# Three short routes in traffic, every field stored: small, but every path of the job runs.
SMALL = JobSpec(
    workers=2,
    routes=RouteSpec(towns=("grid",), densities=("regular",), seeds=(5,), count=3, min_length_m=150.0),
    store=StoreSpec(fields=("bev", "measurements", "expert", "boxes", "signals", "frame"), frames_per_shard=120),
)


def small_job(out: Path, **changes) -> JobSpec:
    return replace(SMALL, out=str(out), **changes)


def shard_bytes(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "shards").iterdir())}


def write_job(path: Path, job: JobSpec) -> Path:
    path.write_text(job_toml(job))
    return path


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    from datagen.generate import run_job

    out = tmp_path_factory.mktemp("gen") / "data"
    report = run_job(small_job(out), progress=False)
    return out, report


# ---- jobs ---------------------------------------------------------------------------------
def test_the_documented_default_job_reads_back_as_the_default(tmp_path, capsys):
    from priboot.cli import main

    assert main(["generate", "--print-default-job"]) == 0
    text = capsys.readouterr().out
    assert "# who drives" in text and "[store]" in text
    assert job_from_dict(tomllib.loads(text)) == JobSpec()
    assert load_job(write_job(tmp_path / "small.toml", SMALL)) == SMALL
    assert SMALL.fingerprint() == replace(SMALL, out="elsewhere", workers=7).fingerprint()
    assert SMALL.fingerprint() != replace(SMALL, min_ds=50.0).fingerprint()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('agnt = "expert"', "agnt is not a job key"),
        ("workers = 0", "workers must be >= 1"),
        ('workers = "2"', "workers must be int"),
        ("[routes]\ntwons = ['grid']", "routes.twons is not a job key"),
        ("[routes]\ndensities = ['rush']", "routes.densities has unknown density 'rush'"),
        ("[routes]\nscenarios = ['Meteor']", "routes.scenarios has unknown scenario kind 'Meteor'"),
        ("[routes]\ncount = 1.5", "routes.count must be int"),
        ("[routes]\nfiles = ['missing.json']", "routes.files names no file"),
        ("[store]\nfields = ['bev', 'radar']", "store.fields has unknown field 'radar'"),
        ("[store]\nbev_presets = ['huge']", "store.bev_presets has unknown preset 'huge'"),
        ("[store]\nevery_n_steps = 0", "store.every_n_steps must be >= 1"),
        ("store = 3", "store must be a table"),
        ('agent = "teleport"', "agent must be one of"),
        ("min_ds = 120", "min_ds must be within 0-100"),
        ("workers = [", "not valid TOML"),
        ("[routes]\ntowns = ['atlantis']", "atlantis"),
        ("[routes]\nseeds = [-1]", "routes.seeds must be within 0-2147483647, got -1"),
        (f"[routes]\nseeds = [{2**62}]", "routes.seeds must be within 0-2147483647"),
        ("[routes]\nfiles = ['ROUTES']", "seed must be an integer within 0-2147483647"),
    ],
)
def test_malformed_job_files_are_rejected_naming_the_key(tmp_path, capsys, text, message):
    from priboot.cli import main

    routes = tmp_path / "routes.json"  # a route file whose seed SUMO cannot take
    routes.write_text('{"format": "priboot-routes", "version": 1, "routes": [{"id": "a", "town": "grid", '
                      f'"edges": ["A0A1"], "seed": {2**70}}}]}}')  # fmt: skip
    path = tmp_path / "bad.toml"
    path.write_text(text.replace("ROUTES", str(routes)) + "\n")
    assert main(["generate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and (str(path) in err or str(routes) in err)
    assert not (tmp_path / "out").exists()


# ---- a small job ---------------------------------------------------------------------------
def test_small_job_writes_whole_shards_a_manifest_and_the_job(small_dataset):
    from datagen.manifest import read_manifest
    from datagen.shards import index_shard

    out, report = small_dataset
    manifest = read_manifest(out)
    assert [r.status for r in manifest.routes] == ["completed"] * 3
    assert report.ran == 3 and not report.failed
    assert load_job(out / "job.toml") == small_job(out)
    assert not list(out.rglob("*.part"))
    for r in manifest.routes:
        assert r.frames > 100 and 0 <= r.score.ds <= 100 and 0 <= r.score.irs <= 100 and r.town == "grid"
        counts = [len(index_shard(out / "shards" / name)) for name in r.shards]
        assert sum(counts) == r.frames and max(counts) <= 120  # frames_per_shard
    on_disk = orjson.loads((out / "manifest.json").read_bytes())
    assert on_disk["frames"] == sum(r["frames"] for r in on_disk["routes"]) == manifest.frames
    assert [r["seed"] for r in on_disk["routes"]] == [r.route.seed for r in manifest.routes]


def test_dataloader_reads_exactly_what_was_written(small_dataset, grid_town):
    from torch.utils.data import DataLoader

    from datagen.dataset import GeneratedDataset, collate_samples
    from datagen.manifest import read_manifest
    from datagen.samples import BOX_COLUMNS, decode_sample
    from datagen.shards import iter_shard
    from priboot.bev.config import preset
    from priboot.bev.render import BevRenderer
    from priboot.expert.features import MEASUREMENT_SIZE
    from priboot.expert.path import PATH_POINTS
    from priboot.map.route_path import build_route_path

    out, _ = small_dataset
    manifest = read_manifest(out)
    written = [(key, members) for name in manifest.shards for key, members in iter_shard(out / "shards" / name)]
    data = GeneratedDataset(out)
    assert len(data) == len(written) == manifest.frames
    loader = DataLoader(data, batch_size=50, shuffle=False, num_workers=2, collate_fn=collate_samples)
    keys, bevs = [], []
    for batch in loader:
        keys += batch["key"]
        bevs.append(batch["bev_default"].numpy())
        assert batch["measurements"].shape[1:] == (MEASUREMENT_SIZE,)
        assert batch["waypoints_m"].shape[1:] == (PATH_POINTS, 2)
    assert keys == [k for k, _ in written] and len(set(keys)) == len(keys)
    bev = np.concatenate(bevs)
    for i in (0, len(written) // 2, len(written) - 1):  # every member decodes to what was written
        key, members = written[i]
        stored = decode_sample(members)
        np.testing.assert_array_equal(bev[i], stored["bev_default"])
        sample = data[i]
        assert sample["frame"] == stored["frame"]
        assert sample["meta"]["step"] == sample["frame"].step and sample["boxes"].shape == (
            len(sample["frame"].actors), len(BOX_COLUMNS))  # fmt: skip
    # The stored BEV is lossless: the first route's Frames, rendered again in order, give it back.
    route = manifest.routes[0]
    drive = BevRenderer(grid_town, preset("default")).start_drive(
        build_route_path(grid_town, route.route.edges, route.route.start_offset_m)
    )
    for i in range(route.frames):
        np.testing.assert_array_equal(drive.push(data[i]["frame"]), bev[i])


def _legacy_members(sample: dict) -> dict[str, bytes]:
    """A sample as priboot wrote it before one member a sample (abd2472): one member a field."""
    import io

    import zstandard

    from logs.codec import encode_frame

    def npy(array: np.ndarray) -> bytes:
        buffer = io.BytesIO()
        np.save(buffer, array)
        return buffer.getvalue()

    expert = {**sample["expert"], "waypoints_m": sample["expert"]["waypoints_m"].tolist()}
    return {"meta.json": orjson.dumps(sample["meta"]),
            "bev_default.npy.zst": zstandard.ZstdCompressor(level=3).compress(npy(sample["bev_default"])),
            "measurements.npy": npy(sample["measurements"]), "expert.json": orjson.dumps(expert),
            "boxes.npy": npy(sample["boxes"]), "signals.json": orjson.dumps(sample["signals"]),
            "frame.bin": encode_frame(sample["frame"])}  # fmt: skip


def test_a_dataset_in_the_old_layout_one_member_a_field_reads_the_same(small_dataset, tmp_path):
    from datagen.dataset import GeneratedDataset
    from datagen.manifest import read_manifest
    from datagen.shards import RouteShardWriter

    out, _ = small_dataset
    new = GeneratedDataset(out)
    old_root = tmp_path / "old"
    shutil.copytree(out, old_root, ignore=shutil.ignore_patterns("shards"))
    i = 0
    for record in read_manifest(out).kept:
        writer = RouteShardWriter(old_root / "shards", record.id, SMALL.store.frames_per_shard)
        for _ in range(record.frames):
            writer.add(new.samples[i][1].key, _legacy_members(new[i]))
            i += 1
        assert writer.commit() == list(record.shards)
    old = GeneratedDataset(old_root)
    assert len(old) == len(new) == i
    assert "meta.json" in old.samples[0][1].members and "mp" in new.samples[0][1].members
    for k in (0, len(new) // 2, len(new) - 1):
        a, b = old[k], new[k]
        assert a.keys() == b.keys()
        for field in a:
            if isinstance(a[field], np.ndarray):
                np.testing.assert_array_equal(a[field], b[field])
                assert a[field].dtype == b[field].dtype
            elif field == "expert":
                np.testing.assert_array_equal(a[field]["waypoints_m"], b[field]["waypoints_m"])
                assert {**a[field], "waypoints_m": 0} == {**b[field], "waypoints_m": 0}
            else:
                assert a[field] == b[field], field
    picked = GeneratedDataset(old_root, fields=("measurements",))[0]
    assert set(picked) == {"key", "meta", "measurements"}


def test_a_damaged_sample_is_an_error_naming_its_shard_and_key(small_dataset, tmp_path):
    import msgpack

    from datagen.dataset import GeneratedDataset

    out, _ = small_dataset
    root = tmp_path / "copy"
    shutil.copytree(out, root)
    data = GeneratedDataset(root)
    shard, sample = data.samples[3]
    offset, size = sample.members["mp"]
    with open(data.shards[shard], "r+b") as f:  # the same size, so the index still matches
        f.seek(offset)
        f.write(b"\xc1" * size)  # 0xc1: never used in msgpack
    data = GeneratedDataset(root)
    with pytest.raises(PribootError, match=rf"{data.shards[shard].name}: {sample.key}\.member mp: not a msgpack"):
        data[3]
    assert data[4]["key"] != sample.key  # the rest still reads
    from datagen.samples import decode_sample

    future = msgpack.packb({"format": 3, "meta": {}})
    with pytest.raises(PribootError, match="sample format 3, this priboot reads 2"):
        decode_sample({"mp": future})


@pytest.mark.slow
def test_same_shards_whatever_the_worker_count_and_a_rerun_skips_done_routes(small_dataset, tmp_path):
    from datagen.generate import run_job

    out, _ = small_dataset
    one = run_job(small_job(tmp_path / "one", workers=1), progress=False)
    assert shard_bytes(tmp_path / "one") == shard_bytes(out)
    again = run_job(small_job(tmp_path / "one", workers=2), progress=False)
    assert (again.skipped, again.ran) == (3, 0) and again.manifest.frames == one.manifest.frames


def _session_processes(session_id: int) -> list[int]:
    """Pids of the processes in a session (a job started with start_new_session: its workers)."""
    pids = []
    for proc in Path("/proc").iterdir():
        with contextlib.suppress(OSError, IndexError, ValueError):
            if proc.name.isdigit() and int((proc / "stat").read_text().rsplit(")", 1)[1].split()[3]) == session_id:
                pids.append(int(proc.name))
    return pids


@pytest.mark.slow
def test_kill_9_of_the_job_ends_its_workers_and_resume_gives_the_same_bytes(small_dataset, tmp_path):
    from datagen.dataset import GeneratedDataset
    from datagen.generate import run_job
    from datagen.shards import index_shard, scan_shard

    reference, _ = small_dataset
    out = tmp_path / "data"
    job_file = write_job(tmp_path / "job.toml", small_job(out))
    proc = subprocess.Popen([sys.executable, "-m", "priboot", "generate", str(job_file), "--no-progress"],
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:  # kill while a route is half written
            records = list((out / "routes").glob("*.json")) if (out / "routes").is_dir() else []
            if records and list((out / "shards").glob("*.part")):
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the job ended before it could be killed mid-way"
        assert len(_session_processes(proc.pid)) >= 3  # the job and its two workers
        proc.send_signal(signal.SIGKILL)  # the job's process only, as a user's kill -9 <pid> does
        proc.wait()
        deadline = time.monotonic() + 10
        while _session_processes(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _session_processes(proc.pid) == [], "the job's workers outlived it"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    for shard in (out / "shards").glob("*.tar"):  # whatever is named .tar is whole
        assert scan_shard(shard) == index_shard(shard)
    done_before = len(GeneratedDataset(out))  # readable as the routes finished so far
    report = run_job(small_job(out), progress=False)
    assert report.skipped >= 1 and report.ran >= 1 and not report.failed
    assert not list(out.rglob("*.part"))
    data = GeneratedDataset(out, fields=("meta",))
    keys = [data[i]["key"] for i in range(len(data))]
    assert len(keys) == len(set(keys)) == report.manifest.frames > done_before
    assert shard_bytes(out) == shard_bytes(reference)


@pytest.mark.slow
def test_a_damaged_shard_is_found_by_verify_and_its_route_redone_on_resume(small_dataset, tmp_path, capsys):
    from datagen.generate import run_job
    from priboot.cli import main

    reference, _ = small_dataset
    out = tmp_path / "data"
    shutil.copytree(reference, out)
    assert main(["dataset", "verify", str(out), "--no-progress"]) == 0
    assert "OK" in capsys.readouterr().out
    shards = sorted((out / "shards").glob("*.tar"))
    with open(shards[0], "r+b") as f:  # cut short, as an orphaned worker's rename left one
        f.truncate(shards[0].stat().st_size // 2)
    flipped = bytearray(shards[-1].read_bytes())  # same size, one byte different
    flipped[700] ^= 0xFF
    shards[-1].write_bytes(bytes(flipped))
    assert main(["dataset", "verify", str(out), "--no-progress"]) == 2
    captured = capsys.readouterr()
    assert f"{shards[0].name} has" in captured.out and f"{shards[-1].name} does not have the sha256" in captured.out
    assert "problems" in captured.err and len(captured.err.strip().splitlines()) == 1
    report = run_job(small_job(out), progress=False)  # resume redoes exactly the damaged routes
    damaged_routes = {shards[0].name.rsplit("-", 1)[0], shards[-1].name.rsplit("-", 1)[0]}
    assert report.ran == len(damaged_routes) and report.skipped == 3 - len(damaged_routes)
    assert shard_bytes(out) == shard_bytes(reference)
    assert main(["dataset", "verify", str(out), "--no-progress"]) == 0


def test_an_unwritable_output_directory_fails_at_once_in_one_line(tmp_path, capsys):
    from priboot.cli import main

    out = tmp_path / "readonly"
    out.mkdir()
    if subprocess.run(["chattr", "+i", str(out)], capture_output=True).returncode != 0:
        pytest.skip("chattr +i is not available here (needed to make a directory unwritable for root)")
    try:
        started = time.monotonic()
        assert main(["generate", "--out", str(out), "--no-progress"]) == 2
        assert time.monotonic() - started < 30  # no route was driven (one takes longer than this)
    finally:
        subprocess.run(["chattr", "-i", str(out)], check=True)
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot write the dataset there" in err and str(out) in err
    assert list(out.iterdir()) == []
    file_parent = tmp_path / "a-file"
    file_parent.write_text("x")
    assert main(["generate", "--out", str(file_parent / "data"), "--no-progress"]) == 2
    assert "cannot write the dataset there" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_stops_the_job_and_its_workers_at_once(tmp_path):
    out = tmp_path / "data"
    job_file = write_job(tmp_path / "job.toml", small_job(out))
    command = [sys.executable, "-m", "priboot", "generate", str(job_file), "--no-progress"]
    # As in a terminal: SIGINT at its default. A shell ignores it for background jobs (`cmd &`),
    # and the job, honouring that as it should, then ran to its end when this test ran in one.
    proc = subprocess.Popen(
        command, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 240
        # a shard being written (not an index being renamed into place as a route ends), no route done yet
        while time.monotonic() < deadline and not list((out / "shards").glob("*.tar.part")) and proc.poll() is None:
            time.sleep(0.02)
        assert proc.poll() is None and not list(out.glob("routes/*.json")), "the job ended before it could be stopped"
        os.killpg(proc.pid, signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130 and "interrupted" in output, output
    # the routes in flight were stopped, not driven to their end
    assert list((out / "shards").glob("*.part")) and not list(out.glob("routes/*.json"))


@pytest.mark.slow
def test_a_worker_killed_mid_route_is_replaced_and_its_route_retried(small_dataset, tmp_path):
    import multiprocessing

    from datagen.generate import run_job

    reference, _ = small_dataset
    out = tmp_path / "data"
    killed: list[int] = []

    def kill_a_worker() -> None:  # as the OOM killer would: SIGKILL while a route is half written
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not list((out / "shards").glob("*.part")):
            time.sleep(0.02)
        workers = [p for p in multiprocessing.active_children() if "resource_tracker" not in p.name]
        if workers:
            os.kill(workers[0].pid, signal.SIGKILL)
            killed.append(workers[0].pid)

    killer = threading.Thread(target=kill_a_worker)
    killer.start()
    report = run_job(small_job(out), progress=False)
    killer.join()
    assert killed and not report.failed
    assert max(r.attempts for r in report.manifest.routes) == 2  # the routes it held ran again
    assert shard_bytes(out) == shard_bytes(reference)


def test_a_failing_route_is_retried_then_marked_failed_and_the_job_goes_on(tmp_path, monkeypatch, capsys):
    import datagen.backends as backends
    from datagen.generate import run_job
    from datagen.worker import RouteFailed, generate_route
    from priboot.cli import main

    job = small_job(tmp_path / "data", agent="autopilot", retries=1,
                    store=StoreSpec(fields=("measurements", "boxes")))  # fmt: skip
    calls: list[str] = []

    def flaky(task, job, out_dir, attempt=1):
        calls.append(task.id)
        if task.index == 1:
            raise RouteFailed(f"route {task.id}: SUMO world failed to start (injected)")
        return generate_route(task, job, out_dir, attempt)

    monkeypatch.setattr(backends, "generate_route", flaky)
    report = run_job(job, backend="inline", progress=False)
    statuses = [r.status for r in report.manifest.routes]
    assert statuses == ["completed", "failed", "completed"]
    failed = report.manifest.routes[1]
    assert failed.attempts == 2 and "injected" in failed.error and calls.count(failed.id) == 2
    monkeypatch.setattr(backends, "generate_route", generate_route)
    assert main(["dataset", "info", job.out, "--failed"]) == 0
    assert f"failed: {failed.id}: " in capsys.readouterr().out
    rerun = run_job(job, backend="inline", progress=False)  # a rerun retries only the failed route
    assert rerun.ran == 1 and [r.status for r in rerun.manifest.routes] == ["completed"] * 3


def test_min_ds_keeps_only_routes_that_score_and_records_the_others(tmp_path, capsys):
    from datagen.manifest import read_manifest
    from priboot.cli import main

    job = small_job(tmp_path / "elsewhere", agent="idle", store=StoreSpec(fields=("measurements",)),
                    routes=replace(SMALL.routes, count=1, densities=("empty",)))  # fmt: skip
    job_file = write_job(tmp_path / "job.toml", job)
    out = tmp_path / "data"  # the command line's --out and --min-ds win over the job's
    args = ["generate", str(job_file), "--out", str(out), "--min-ds", "1", "--backend", "inline", "--no-progress"]
    assert main(args) == 0
    manifest = read_manifest(out)
    (record,) = manifest.routes
    assert record.status == "filtered" and record.score.ds == 0 and record.shards == ()
    assert manifest.frames == 0 and not list((out / "shards").iterdir())
    assert "filtered" in capsys.readouterr().out and not (tmp_path / "elsewhere").exists()


def test_a_second_job_into_the_same_directory_is_refused(small_dataset, tmp_path):
    from datagen.generate import run_job
    from datagen.manifest import DatasetLock

    out, _ = small_dataset
    with DatasetLock(out), pytest.raises(PribootError, match="being written by another priboot generate"):
        run_job(small_job(out), progress=False)
    with pytest.raises(PribootError, match="holds the dataset of another job"):
        run_job(small_job(out, min_ds=10.0), progress=False)
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "notes.txt").write_text("mine")
    with pytest.raises(PribootError, match="not empty and holds no priboot dataset"):
        run_job(small_job(tmp_path / "stuff"), progress=False)
    assert (tmp_path / "stuff" / "notes.txt").read_text() == "mine"


def test_dataset_info_summarises_and_plots(small_dataset, tmp_path, capsys):
    from priboot.cli import main

    out, report = small_dataset
    assert main(["dataset", "info", str(out), "--plot", str(tmp_path / "scores.png")]) == 0
    text = capsys.readouterr().out
    assert f"{report.manifest.frames} frames" in text and "KB/frame" in text and "grid" in text
    assert (tmp_path / "scores.png").read_bytes().startswith(b"\x89PNG")
    assert main(["dataset", "info", str(tmp_path)]) == 2
    assert "no manifest.json" in capsys.readouterr().err


# ---- Ray -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_cluster():
    """A throwaway loopback cluster of two nodes (two raylets) with one CPU each, as a
    two-machine cluster would schedule the routes."""
    import importlib.util

    from datagen.local_ray import local_cluster

    if importlib.util.find_spec("ray") is None:  # not importorskip: Ray must not be imported before the cluster
        pytest.skip("Ray is not installed (pip install 'priboot[ray]')")

    with local_cluster(nodes=2, cpus_per_node=1) as address:
        yield address


@pytest.mark.slow  # a two-node cluster: ~15 s to start
def test_the_ray_backend_on_a_local_cluster_writes_the_same_dataset(small_dataset, ray_cluster, tmp_path, monkeypatch):
    from datagen.generate import run_job

    out, _ = small_dataset
    monkeypatch.chdir(tmp_path)  # a relative output directory: Ray's workers run in other directories
    report = run_job(small_job(Path("ray")), backend="ray", address=ray_cluster, progress=False)
    assert report.ran == 3 and not report.failed
    assert shard_bytes(tmp_path / "ray") == shard_bytes(out)


def test_shards_are_the_tars_the_standard_library_writes(tmp_path):
    import io
    import tarfile

    from datagen.shards import RouteShardWriter, index_shard, iter_shard, scan_shard

    members = {"meta.json": b'{"step":0}', "bev_default.npy.zst": bytes(range(256)) * 3, "boxes.npy": b""}
    writer = RouteShardWriter(tmp_path, "r", frames_per_shard=2)
    for step in range(3):
        writer.add(f"r-{step:06d}", members)
    assert list(tmp_path.iterdir()) and all(p.suffix == ".part" for p in tmp_path.iterdir())  # not whole yet
    names = writer.commit()
    assert names == ["r-000.tar", "r-001.tar"] and writer.frames == 3
    expected = io.BytesIO()
    with tarfile.open(fileobj=expected, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for step in range(2):
            for name, data in members.items():
                info = tarfile.TarInfo(f"r-{step:06d}.{name}")
                info.size, info.mtime, info.mode, info.uname, info.gname = len(data), 0, 0o644, "", ""
                tar.addfile(info, io.BytesIO(data))
    assert (tmp_path / "r-000.tar").read_bytes() == expected.getvalue()
    assert [len(s.members) for s in index_shard(tmp_path / "r-001.tar")] == [3]
    assert dict(iter_shard(tmp_path / "r-001.tar"))["r-000002"] == members
    # The sidecar index says what a scan of the tar headers says; a stale one is not trusted.
    assert index_shard(tmp_path / "r-000.tar") == scan_shard(tmp_path / "r-000.tar")
    (tmp_path / "r-000.tar.idx").write_bytes((tmp_path / "r-001.tar.idx").read_bytes())
    assert index_shard(tmp_path / "r-000.tar") == scan_shard(tmp_path / "r-000.tar")
    assert [s.key for s in index_shard(tmp_path / "r-000.tar")] == ["r-000000", "r-000001"]
    (tmp_path / "broken.tar").write_bytes(b"not a tar at all" * 40)
    with pytest.raises(PribootError, match="broken.tar"):
        index_shard(tmp_path / "broken.tar")


def test_a_dataset_with_frames_exports_as_ros_bags_with_the_experts_steps(small_dataset, tmp_path, capsys):
    from rosbags.highlevel import AnyReader

    from datagen.dataset import GeneratedDataset
    from datagen.manifest import read_manifest
    from datagen.rosbag.types import typestore
    from priboot.cli import main

    out, _ = small_dataset
    manifest = read_manifest(out)
    assert main(["export", "rosbag", str(out), "--out", str(tmp_path / "bags"), "--no-bev"]) == 0
    first = GeneratedDataset(out, fields=("expert",))[0]["expert"]["waypoints_m"]
    for record in manifest.routes:
        with AnyReader([tmp_path / "bags" / record.id], default_typestore=typestore(False)) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
            (connection,) = [c for c in reader.connections if c.topic == "/expert/waypoints"]
            _, _, raw = next(reader.messages(connections=[connection]))
            path = reader.deserialize(raw, connection.msgtype)
        assert counts["/ego/odom"] == counts["/expert/cmd"] == counts["/expert/waypoints"] == record.frames
        if record is manifest.routes[0]:  # the bag's waypoints are the stored ones
            got = [[p.pose.position.x, p.pose.position.y] for p in path.poses]
            np.testing.assert_allclose(got, first, atol=1e-9)
    assert main(["export", "rosbag", str(out), "--out", str(tmp_path / "bags"), "--no-bev"]) == 2  # exists
    assert "already exists" in capsys.readouterr().err
    # A manifest whose route id walks out of --out (edited, or from elsewhere) names no file there.
    hostile = tmp_path / "hostile"
    shutil.copytree(out, hostile)
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "precious.txt").write_text("mine")
    on_disk = orjson.loads((out / "manifest.json").read_bytes())
    on_disk["routes"][0]["id"] = "../victim"
    (hostile / "manifest.json").write_bytes(orjson.dumps(on_disk))
    assert main(["export", "rosbag", str(hostile), "--out", str(tmp_path / "bags2"), "--no-bev", "--overwrite"]) == 2
    assert "cannot name a file" in capsys.readouterr().err
    assert (victim / "precious.txt").read_text() == "mine" and not (tmp_path / "bags2").exists()


def test_the_fingerprint_covers_the_route_files_content(tmp_path, grid_routes):
    from priboot.sim.routes import save_routes

    routes = tmp_path / "routes.json"
    save_routes(grid_routes[:1], routes)
    job = JobSpec(routes=RouteSpec(count=0, files=(str(routes),)))
    before = job.fingerprint()
    save_routes([replace(grid_routes[0], edges=grid_routes[0].edges[:-1])], routes)  # edited in place
    assert job.fingerprint() != before


def test_a_route_submitted_after_a_worker_died_goes_to_a_fresh_pool(tmp_path):
    """The OOM killer may strike between two submissions: the next route must not see the
    broken pool (it raised BrokenProcessPool out of the job)."""
    from datagen.backends import LocalBackend
    from datagen.tasks import plan_tasks

    job = small_job(tmp_path / "data", workers=1, agent="autopilot", store=StoreSpec(fields=("measurements",)))
    first, second = plan_tasks(job.with_absolute_paths())[:2]
    backend = LocalBackend(job, str(tmp_path / "data"))
    try:
        backend.submit(first, 1)
        pool = backend._pool
        deadline = time.monotonic() + 60
        while not getattr(pool, "_processes", None) and time.monotonic() < deadline:
            time.sleep(0.05)
        for process in list(pool._processes.values()):
            os.kill(process.pid, signal.SIGKILL)
        while not pool._broken and time.monotonic() < deadline:
            time.sleep(0.05)
        backend.submit(second, 1)  # must not raise
        results = {}
        while len(results) < 2:
            for task, _, record, error in backend.finished():
                results[task.id] = (record, error)
        assert "died" in results[first.id][1] and results[second.id][0].status == "completed"
    finally:
        backend.close()


@pytest.mark.slow
def test_the_manifest_is_written_after_the_first_route_then_at_most_every_interval_and_at_the_end(
    tmp_path, monkeypatch
):
    """A job of 100k routes cannot rewrite its whole manifest per route (BENCHMARKS.md)."""
    import datagen.generate as generate

    writes: list[int] = []
    real = generate.write_manifest
    monkeypatch.setattr(generate, "MANIFEST_EVERY_S", 1e9)
    monkeypatch.setattr(generate, "write_manifest", lambda out, m: (writes.append(m.frames), real(out, m)))
    report = generate.run_job(small_job(tmp_path / "d"), backend="inline", progress=False)
    assert report.ran == 3 and len(writes) == 3  # at the start, after the first route, at the end
    assert 0 == writes[0] < writes[1] < writes[2] == report.manifest.frames
    assert orjson.loads((tmp_path / "d" / "manifest.json").read_bytes())["frames"] == report.manifest.frames


def test_route_records_round_trip_and_a_damaged_manifest_names_its_file_and_key(tmp_path, grid_routes):
    from datagen.manifest import MANIFEST, read_manifest
    from datagen.records import Manifest, RouteRecord, RouteScore, RouteStatus
    from datagen.shards import ShardDigest
    from datagen.tasks import RouteTask

    score = RouteScore(ds=71.5, rc=100.0, irs=64.0, km=0.52, infractions={"min_speed": 1}, end="completed",
                       frames_driven=400, duration_s=2.5)  # fmt: skip
    kept = RouteRecord(RouteTask(0, "a", grid_routes[0], "sampled", 520.0), RouteStatus.COMPLETED, attempts=1,
                       frames=40, shards=("a-000000.tar",), bytes=10, score=score, town="grid",
                       shard_digests=(ShardDigest("a-000000.tar", 10, "f" * 64),))  # fmt: skip
    failed = RouteRecord(RouteTask(1, "b", grid_routes[1], "sampled", 480.0), RouteStatus.FAILED, attempts=2,
                         error="no world")
    manifest = Manifest("x" * 16, "autopilot", ("frame",), (), 1, ("x",), (kept, failed))
    again = Manifest.from_dict(orjson.loads(orjson.dumps(manifest.to_dict())), "m")
    assert again == manifest and again.frames == 40 and again.shards == ("a-000000.tar",)
    assert again.kept == (kept,) and not failed.done and kept.done
    data = manifest.to_dict()
    del data["routes"][1]["status"]
    (tmp_path / MANIFEST).write_bytes(orjson.dumps(data))
    with pytest.raises(PribootError, match=r"manifest.json: route #1: the route record lacks 'status'"):
        read_manifest(tmp_path)
    data["routes"][1]["status"] = "lost"
    (tmp_path / MANIFEST).write_bytes(orjson.dumps(data))
    with pytest.raises(PribootError, match=r"route #1: a damaged route record \('lost' is not a valid RouteStatus\)"):
        read_manifest(tmp_path)
