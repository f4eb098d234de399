"""Hardening II: the newer surfaces held to the old ones' standard. Every value read from a file or
the wire is checked as strictly as on the command line, every name read from a file stays inside
the place that file describes, and every writer follows the one overwrite policy (logs.outputs)."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import orjson
import pytest

from logs.errors import PribootError
from priboot.cli import main
from priboot.expert.features import LAYOUT

FIXTURES = Path(__file__).parent / "fixtures"
FIXTURE_LOG = FIXTURES / "bev_drive.mcap"


def one_line_error(capsys) -> str:
    """The command's one error line (progress bars may share stderr, a traceback may not)."""
    err = capsys.readouterr().err
    errors = [line for line in err.replace("\r", "\n").splitlines() if line.strip().startswith("priboot: error: ")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0].strip()


@pytest.fixture(scope="module")
def results_file(tmp_path_factory):
    """A results file of one scored drive (the blind agent), with its log beside it."""
    where = tmp_path_factory.mktemp("results")
    args = ["drive", "--agent", "blind", "--count", "1", "--min-length-m", "150", "--seed", "2"]
    assert main([*args, "--log-dir", str(where / "logs"), "--out", str(where / "drive.json")]) == 0
    return where / "drive.json"


# ---- security and data loss ----------------------------------------------------------------
@pytest.mark.parametrize("name", ["../escaped", "/tmp/absolute", ".hidden", "a/b"])
def test_a_suite_condition_name_is_a_file_name_never_a_path(name, tmp_path, capsys):
    from priboot.benchmark.suite import load_suite

    suite = load_suite("small").to_dict()
    suite["conditions"] = suite["conditions"][:1]
    suite["conditions"][0]["name"] = name
    path = tmp_path / "suite.json"
    path.write_text(json.dumps(suite))
    victim = tmp_path / "escaped.json"
    victim.write_text("mine")
    out = tmp_path / "out"
    assert main(["benchmark", "--suite", str(path), "--out", str(out), "--agent", "idle", "--no-progress"]) == 2
    assert "condition name" in one_line_error(capsys)
    assert victim.read_text() == "mine" and not out.exists()


@pytest.mark.parametrize("where", ["record", "manifest"])
def test_shard_names_in_a_dataset_never_open_a_file_outside_it(where, tiny_dataset, tmp_path, capsys):
    from datagen.dataset import GeneratedDataset

    source, _ = tiny_dataset
    data = tmp_path / "data"
    shutil.copytree(source, data)
    victim = tmp_path / "victim.tar"
    shutil.copy(next((data / "shards").glob("*.tar")), victim)  # a readable tar, so only the name can stop it
    manifest = orjson.loads((data / "manifest.json").read_bytes())
    route_id = manifest["routes"][0]["id"]
    if where == "manifest":
        manifest["routes"][0]["shards"] = ["../../victim.tar"]
        manifest["routes"][0]["shard_digests"][0]["name"] = "../../victim.tar"
        (data / "manifest.json").write_bytes(orjson.dumps(manifest))
    record_file = data / "routes" / f"{route_id}.json"
    record = orjson.loads(record_file.read_bytes())
    record["shards"] = ["../../victim.tar"]
    record["shard_digests"][0]["name"] = "../../victim.tar"
    record_file.write_bytes(orjson.dumps(record))
    if where == "manifest":  # everything that reads the manifest refuses it, opening nothing
        for command in (["dataset", "verify", str(data), "--no-progress"], ["report", str(data), "--no-clips"]):
            assert main(command) == 2
            assert "shard name '../../victim.tar' cannot name a file" in one_line_error(capsys)
        with pytest.raises(PribootError, match="shard name"):
            GeneratedDataset(data)
        assert not (data / "report.html").exists()
    else:  # verify reads every kept route's own record too
        assert main(["dataset", "verify", str(data), "--no-progress"]) == 2
        assert "shard name '../../victim.tar' cannot name a file" in capsys.readouterr().out


def test_export_rosbag_overwrite_never_deletes_a_folder_that_merely_holds_metadata_yaml(tmp_path, capsys):
    from datagen.rosbag.bag import is_bag

    folder = tmp_path / "drive"  # where `export rosbag drive.mcap --out drive` would put its bag
    folder.mkdir()
    (folder / "metadata.yaml").write_text("title: my notes\n")
    (folder / "settings.yaml").write_text("a: 1\n")
    assert not is_bag(folder)
    assert main(["export", "rosbag", str(FIXTURE_LOG), "--out", str(folder), "--no-bev", "--overwrite"]) == 2
    assert "is not a ROS bag" in one_line_error(capsys)
    assert sorted(p.name for p in folder.iterdir()) == ["metadata.yaml", "settings.yaml"]
    bag = tmp_path / "bag"  # a real bag with one more file than its metadata lists is not replaced either
    assert main(["export", "rosbag", str(FIXTURE_LOG), "--out", str(bag), "--no-bev"]) == 0
    assert is_bag(bag)
    (bag / "extra.mcap").write_bytes(b"mine")
    assert not is_bag(bag)
    assert main(["export", "rosbag", str(FIXTURE_LOG), "--out", str(bag), "--no-bev", "--overwrite"]) == 2
    assert "is not a ROS bag" in one_line_error(capsys) and (bag / "extra.mcap").read_bytes() == b"mine"


def _writer_cases(tmp_path: Path, results: Path) -> list[tuple[str, list[str], Path]]:
    """(what, the command with its output last, the output) for every writer the policy holds."""
    return [
        ("score", ["score", str(FIXTURE_LOG), "--out"], tmp_path / "score.json"),
        ("score --plot", ["score", str(FIXTURE_LOG), "--out", str(tmp_path / "s2.json"), "--plot"],
         tmp_path / "plot.png"),
        ("routes sample", ["routes", "sample", "--count", "1", "--min-length-m", "100", "--out"],
         tmp_path / "routes.json"),
        ("towns show", ["towns", "show", "grid", "--out"], tmp_path / "town.png"),
        ("bev show", ["bev", "show", "--at", "300,245,0", "--out"], tmp_path / "bev.png"),
        ("report", ["report", str(results), "--no-clips", "--out"], tmp_path / "report.html"),
        ("logs foxglove", ["logs", "foxglove", str(FIXTURE_LOG), "--scene-bev", "none", "--out"],
         tmp_path / "scene.mcap"),
    ]  # fmt: skip


def test_every_writer_refuses_an_existing_output_and_overwrite_replaces_only_its_own(tmp_path, results_file, capsys):
    for what, command, out in _writer_cases(tmp_path, results_file):
        out.write_text("a user's notes")  # not what the command writes
        assert main([*command, str(out)]) == 2, what
        assert "already exists; pass --overwrite" in one_line_error(capsys), what
        assert main([*command, str(out), "--overwrite"]) == 2, what
        assert "--overwrite replaces only" in one_line_error(capsys), what
        assert out.read_text() == "a user's notes", what
        out.unlink()
        assert main([*command, str(out)]) == 0, what  # written...
        written = out.read_bytes()
        assert main([*command, str(out), "--overwrite"]) == 0, what  # ... and replaced, being its own
        assert out.stat().st_size > 0 and (what == "report" or len(written) > 0)
        capsys.readouterr()


def test_an_output_is_never_the_commands_own_input(tmp_path, results_file, capsys):
    log = tmp_path / "drive.mcap"
    shutil.copy(FIXTURE_LOG, log)
    for command in (["score", str(log), "--out", str(log), "--overwrite"],
                    ["logs", "foxglove", str(log), "--out", str(log), "--overwrite"],
                    ["report", str(results_file), "--out", str(results_file), "--overwrite"]):  # fmt: skip
        assert main(command) == 2
        assert "is this command's own input" in one_line_error(capsys)
    assert log.read_bytes() == FIXTURE_LOG.read_bytes()
    assert json.loads(results_file.read_text())["_checkpoint"]["records"]


def test_import_osm_never_replaces_its_input_nor_a_users_file(tmp_path, capsys):
    osm_input = _small_osm(tmp_path)
    net = tmp_path / "city.net.xml"
    net.write_text("my own network notes")
    assert main(["towns", "import-osm", str(osm_input), "--out", str(net)]) == 2
    assert "already exists" in one_line_error(capsys)
    assert main(["towns", "import-osm", str(osm_input), "--out", str(net), "--overwrite"]) == 2
    assert "is not a SUMO network" in one_line_error(capsys) and net.read_text() == "my own network notes"
    same = tmp_path / "same.net.xml"
    same.write_bytes(osm_input.read_bytes())
    assert main(["towns", "import-osm", str(same), "--out", str(same), "--overwrite"]) == 2
    assert "own input" in one_line_error(capsys)


def _small_osm(tmp_path: Path) -> Path:
    """A tiny OpenStreetMap extract: two crossing streets."""
    nodes = [(1, 52.5200, 13.4000), (2, 52.5200, 13.4030), (3, 52.5185, 13.4015), (4, 52.5215, 13.4015),
             (5, 52.5200, 13.4015)]  # fmt: skip
    xml = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">',
           '<bounds minlat="52.518" minlon="13.399" maxlat="52.522" maxlon="13.404"/>']  # fmt: skip
    xml += [f'<node id="{i}" lat="{lat}" lon="{lon}" version="1"/>' for i, lat, lon in nodes]
    for way, refs in ((10, (1, 5, 2)), (11, (3, 5, 4))):
        xml.append(f'<way id="{way}" version="1">' + "".join(f'<nd ref="{r}"/>' for r in refs)
                   + '<tag k="highway" v="residential"/><tag k="name" v="Street"/></way>')  # fmt: skip
    xml.append("</osm>")
    path = tmp_path / "map.osm"
    path.write_text("\n".join(xml))
    return path


# ---- one line, not a traceback --------------------------------------------------------------
def _mutated(document: dict, change) -> dict:
    copied = copy.deepcopy(document)
    change(copied)
    return copied


def _set_event(key: str, value: object):
    def change(d: dict) -> None:
        record = d["_checkpoint"]["records"][0]
        record["events"] = record["events"] or [{"kind": "collisions_layout", "time_s": 1.0, "x_m": 0.0, "y_m": 0.0,
                                                 "description": "x", "scored": True}]  # fmt: skip
        record["events"][0][key] = value

    return change


REPORT_CASES = {
    "an unknown event kind": (_set_event("kind", "teleported"), "unknown event kind 'teleported'"),
    "a record without scores": (lambda d: d["_checkpoint"]["records"][0].pop("scores"), "has no scores"),
    "records that are strings": (lambda d: d["_checkpoint"].update(records=["a"]), "is not an object"),
    "a string in x_m": (_set_event("x_m", "east"), "x_m must be a number"),
    "a string in time_s": (_set_event("time_s", "noon"), "time_s must be a number"),
    "score_composed high": (lambda d: d["_checkpoint"]["records"][0]["scores"].update(score_composed="high"),
                            "scores.score_composed must be a number"),  # fmt: skip
    "a NaN score": (lambda d: d["_checkpoint"]["records"][0]["scores"].update(score_composed=float("nan")),
                    "scores.score_composed must be a number within 0-100, got nan"),  # fmt: skip
    "a 1e308 score": (lambda d: d["_checkpoint"]["records"][0]["scores"].update(score_route=1e308),
                      "scores.score_route must be a number within 0-100"),  # fmt: skip
}


@pytest.mark.parametrize("case", sorted(REPORT_CASES))
def test_report_of_a_malformed_results_file_is_one_line_naming_the_record(case, results_file, tmp_path, capsys):
    change, message = REPORT_CASES[case]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_mutated(json.loads(results_file.read_text()), change)))
    assert main(["report", str(bad), "--no-clips"]) == 2
    err = one_line_error(capsys)
    assert message in err and str(bad) in err and "nan" not in err.replace("got nan", "")
    assert not bad.with_suffix(".html").exists()


def test_report_of_a_dataset_with_a_deleted_shard_is_one_line(tiny_dataset, tmp_path, capsys):
    source, _ = tiny_dataset
    data = tmp_path / "data"
    shutil.copytree(source, data)
    shard = next((data / "shards").glob("*.tar"))
    shard.unlink()
    assert main(["report", str(data)]) == 2
    assert f"{shard.name} is missing; run priboot dataset verify" in one_line_error(capsys)


def test_import_osm_bad_out_paths_and_netconverts_own_reason(tmp_path, capsys):
    osm = _small_osm(tmp_path)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    folder = tmp_path / "folder.net.xml"
    folder.mkdir()
    cases = [
        (tmp_path / "a_file" / "city.net.xml", "a_file is a file, not a directory"),
        (folder, "already exists"),
        (Path("/proc/priboot-test/city.net.xml"), "/proc/priboot-test"),
    ]
    for out, message in cases:
        assert main(["towns", "import-osm", str(osm), "--out", str(out)]) == 2
        assert message in one_line_error(capsys), out
    assert main(["towns", "import-osm", str(osm), "--out", str(folder), "--overwrite"]) == 2
    assert "is a directory, not a SUMO network" in one_line_error(capsys)
    broken = tmp_path / "broken.osm"
    broken.write_text('<osm version="0.6"><node id="1" lat="x"/></osm>')
    assert main(["towns", "import-osm", str(broken), "--out", str(tmp_path / "b.net.xml")]) == 2
    err = one_line_error(capsys)
    assert "Attribute 'lon' is missing" in err and "Quitting" not in err
    assert main(["towns", "import-osm", str(osm), "--out", str(tmp_path / "ok.net.xml")]) == 0


@pytest.mark.parametrize("content", [b"hello", b"PK\x03\x04not really a zip", bytes(range(256)) * 4])
def test_a_checkpoint_that_is_not_one_is_one_line_naming_it(content, tmp_path, capsys):
    junk = tmp_path / "text.pt"
    junk.write_bytes(content)
    assert main(["drive", "--agent", "expert", "--checkpoint", str(junk), "--count", "1"]) == 2
    err = one_line_error(capsys)
    assert str(junk) in err and "KeyError" not in err


def test_a_checkpoint_with_a_flipped_byte_is_refused_by_its_crcs(tmp_path):
    from priboot.expert.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint

    data = bytearray(DEFAULT_CHECKPOINT.read_bytes())
    data[len(data) // 2] ^= 0xFF  # inside the weights: torch itself would load it
    flipped = tmp_path / "flipped.pt"
    flipped.write_bytes(bytes(data))
    with pytest.raises(PribootError, match=f"checkpoint {flipped} is damaged"):
        load_checkpoint(flipped)


def test_generate_checks_a_junk_checkpoint_before_driving_any_route(tmp_path, capsys):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"PK\x03\x04" + bytes(300))
    job = tmp_path / "job.toml"
    job.write_text(f'out = "{tmp_path / "data"}"\ncheckpoint = "{junk}"\n')
    assert main(["generate", str(job), "--no-progress"]) == 2
    assert str(junk) in one_line_error(capsys)
    assert not (tmp_path / "data").exists()


@pytest.mark.parametrize("autopilot, message", [
    ("lots", "autopilot figures must be an object"),
    ({"routes": 99, "ds": 90.0, "rc": 100.0, "irs": 90.0, "km": 1.0, "per_km": {}}, "are for 99 routes"),
    ({"routes": 6, "ds": 190.0, "rc": 100.0, "irs": 90.0, "km": 1.0, "per_km": {}}, "ds must be a number within"),
    ({"routes": 6, "ds": 90.0, "rc": 100.0, "irs": 90.0, "km": 1.0, "per_km": {"teleports": 1}}, "per_km"),
])  # fmt: skip
def test_a_suite_whose_stored_autopilot_figures_do_not_fit_is_refused(autopilot, message, tmp_path, capsys):
    from priboot.benchmark.suite import load_suite

    suite = load_suite("small").to_dict()
    suite["conditions"] = suite["conditions"][:1]
    assert len(suite["conditions"][0]["routes"]) == 6
    suite["conditions"][0]["autopilot"] = autopilot
    path = tmp_path / "suite.json"
    path.write_text(json.dumps(suite))
    out = tmp_path / "out"
    assert main(["benchmark", "--suite", str(path), "--out", str(out), "--agent", "idle", "--no-progress"]) == 2
    assert message in one_line_error(capsys) and not out.exists()


def test_foxglove_out_a_directory_or_under_a_file_is_one_line_and_leaves_no_part(tmp_path, capsys):
    folder = tmp_path / "view"
    folder.mkdir()
    assert main(["logs", "foxglove", str(FIXTURE_LOG), "--out", str(folder), "--overwrite"]) == 2
    assert "is a directory, not a priboot log" in one_line_error(capsys)
    (tmp_path / "file.txt").write_text("x")
    assert main(["logs", "foxglove", str(FIXTURE_LOG), "--out", str(tmp_path / "file.txt" / "x.mcap")]) == 2
    assert "file.txt is a file, not a directory" in one_line_error(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt", "view"]


def test_int8_calibration_without_observations_or_cut_short_is_one_line(tmp_path):
    pytest.importorskip("openvino", reason="the openvino-int8 runtime is an extra: pip install 'priboot[openvino]'")
    from priboot.expert.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint
    from priboot.expert.runtime import calibration_path, load_calibration

    model, _, _ = load_checkpoint()
    empty = tmp_path / "empty.npz"
    size = model.config.measurement_size
    np.savez(empty, bev_u8=np.zeros((0, 16, 144, 144), np.uint8), measurements=np.zeros((0, size), np.float32))
    with pytest.raises(PribootError, match=f"calibration {empty}: holds no observations"):
        load_calibration(empty, model.config)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(calibration_path(DEFAULT_CHECKPOINT).read_bytes()[:20000])
    with pytest.raises(PribootError, match=f"calibration {cut}: not an .npz"):
        load_calibration(cut, model.config)


_TWO_ENVS = """
import os, signal, sys, time
import gymnasium as gym
import priboot.env
from logs.errors import PribootError
first = gym.make("priboot/UrbanDrive-v0")
second = gym.make("priboot/UrbanDrive-v0")
first.reset(seed=1)
second.reset(seed=2)
second.step(second.action_space.sample())
print("stepped", type(second.unwrapped.world).__name__)
os.kill(second.unwrapped.world._child.pid, signal.SIGKILL)
time.sleep(0.3)
try:
    second.step(second.action_space.sample())
except PribootError as exc:
    print("after kill -9:", exc)
"""


@pytest.mark.slow  # two interpreters, four SUMO worlds: ~7 s
def test_two_envs_in_a_script_without_a_main_guard_and_a_killed_world_child(tmp_path):
    """The second env's world child is priboot's own module, not a re-import of the script, so
    neither a guard-less script nor `python -` breaks it; a killed child is a PribootError."""
    script = tmp_path / "two_envs.py"  # no `if __name__ == "__main__":`
    script.write_text(_TWO_ENVS)
    for command in ([sys.executable, str(script)], [sys.executable, "-"]):
        stdin = _TWO_ENVS if command[-1] == "-" else None
        done = subprocess.run(command, input=stdin, capture_output=True, text=True, timeout=120, cwd=tmp_path)
        assert done.returncode == 0, done.stderr[-3000:]
        assert "stepped WorldProcess" in done.stdout
        assert "after kill -9: the world process of route" in done.stdout and "died (exit code -9)" in done.stdout


def test_a_world_child_that_dies_at_start_says_its_own_error(grid_routes, monkeypatch):
    import priboot.sim.world_process as world_process
    from priboot.map.town import Town
    from priboot.sim.vehicle import EgoDriver

    monkeypatch.setattr(world_process, "CHILD_MODULE", "priboot.no_such_module")
    town = Town.load("grid")
    with pytest.raises(PribootError, match=r"died \(exit code 1\): .*No module named priboot.no_such_module"):
        world_process.WorldProcess(town, grid_routes[0], EgoDriver.SUMO)


# ---- refused where it was accepted -------------------------------------------------------------
@pytest.fixture(scope="module")
def server():
    import threading

    from priboot.serve.server import make_server

    server = make_server(None, "127.0.0.1", 0, 8, 2.0, 1)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield server
    server.stop()
    thread.join(5)


def _good_observation():
    data = np.load(FIXTURES / "expert_inputs.npz")
    return data["bev_u8"][0], data["measurements"][0]


@pytest.mark.parametrize("slot, value, message", [
    (0, 1e29, "beyond any road vehicle's"),  # a speed of 1e30 m/s
    (2, -40.0, "beyond any road vehicle's"),  # -120 m/s^2
    (3, 100.0, "route point lies beyond"),  # 2 km to the side
    (LAYOUT.command_start + 1, 3.0, "navigation command"),
])  # fmt: skip
def test_the_server_refuses_measurements_outside_their_physical_ranges(server, slot, value, message):
    from priboot.serve.client import ExpertClient

    bev, meas = _good_observation()
    meas = meas.copy()
    meas[slot] = value
    with ExpertClient(server.address) as client:
        with pytest.raises(PribootError, match=message):
            client.act(bev, meas)
        assert client.act(*_good_observation()).waypoints_m.shape[1] == 2  # and serves on


def test_act_frame_refuses_what_a_route_file_or_a_road_could_not_hold(server, grid_routes):
    from dataclasses import replace

    from logs.mcap_log import read_log
    from priboot.serve.client import ExpertClient

    _, frames = read_log(FIXTURE_LOG)
    from logs.mcap_log import LogReader

    with LogReader(FIXTURE_LOG) as reader:
        route = reader.metadata.route
    frame = frames[40]
    edges, start = route["edges"], route["start_offset_m"]
    nan_actors = replace(frame.actors, pose=np.full_like(frame.actors.pose, np.nan))
    cases = [
        ((edges, float("nan"), frame), "start_offset_m must be finite and >= 0"),
        ((edges, 1e308, frame), "is beyond its first edge"),
        ((edges, -5.0, frame), "start_offset_m must be finite and >= 0"),
        ((edges, 1e6, frame), "is beyond its first edge"),
        ((edges, start, replace(frame, ego=replace(frame.ego, length_m=-5.0))), "length -5 m"),
        ((edges, start, replace(frame, actors=nan_actors)), "every actor's pose and velocity must be finite"),
    ]
    assert len(frame.actors) > 0
    with ExpertClient(server.address) as client:
        for (e, s, f), message in cases:
            with pytest.raises(PribootError, match=message):
                client.act_frame("s", "grid", list(e), s, f)
        assert client.act_frame("s", "grid", list(edges), start, frame).waypoints_m.shape[1] == 2


def test_the_client_refuses_a_float_bev_unless_it_is_a_0_255_mask(server):
    from priboot.serve.client import ExpertClient

    bev, meas = _good_observation()
    with ExpertClient(server.address) as client:
        with pytest.raises(PribootError, match="the BEV must be uint8"):
            client.act(bev.astype(np.float32) / 255.0, meas)  # 0-1 floats would arrive as 0s
        with pytest.raises(PribootError, match="the BEV must be uint8"):
            client.act(bev.astype(np.int64) + 256, meas)  # would wrap to the same bytes
        binary = np.where(bev > 0, 255, 0).astype(np.uint8)
        mask = client.act(binary.astype(np.float32), meas)  # 0/255 valued: the same bytes
        assert np.array_equal(mask.waypoints_m, client.act(binary, meas).waypoints_m)


def test_every_error_answer_carries_the_requests_id(server):
    from priboot.serve import protocol as wire
    from priboot.serve.client import ExpertClient

    with ExpertClient(server.address, timeout_s=10.0) as client:
        too_large = wire.pack({"v": 1, "id": 4242, "op": "act", "bev": b"\0" * (server.max_request_bytes + 1)})
        long_session = wire.pack({"v": 1, "id": 4343, "op": "end_session", "session": "s" * (1 << 20)})
        for payload, request_id in ((too_large, 4242), (long_session, 4343)):
            reply = client.request(payload)
            assert reply["id"] == request_id and reply["ok"] is False
        # a request whose id cannot be read: the client reports the server's error as it is
        with pytest.raises(PribootError, match="expert server: not a msgpack message"):
            client._checked(b"\xc1 not msgpack")  # type: ignore[arg-type]


def test_verify_lists_orphan_shards_and_resume_removes_them_first(tiny_dataset, tmp_path, capsys):
    from datagen.generate import run_job

    source, job = tiny_dataset
    data = tmp_path / "data"
    shutil.copytree(source, data)
    shard = next((data / "shards").glob("*.tar"))
    orphan = shard.name.replace("-000.tar", "-097.tar")  # a shard name of the job's route that no record names
    for suffix in ("", ".idx"):  # a whole-looking shard and index
        shutil.copy(Path(f"{shard}{suffix}"), data / "shards" / f"{orphan}{suffix}")
    assert main(["dataset", "verify", str(data), "--no-progress"]) == 2
    out = capsys.readouterr().out
    assert f"shards/{orphan}: no kept route's record names it" in out
    assert f"shards/{orphan}.idx" in out
    from dataclasses import replace

    report = run_job(replace(job, out=str(data)), "inline", progress=False)
    assert report.ran == 0 and not list((data / "shards").glob("*-097.tar*"))
    assert main(["dataset", "verify", str(data), "--no-progress"]) == 0


def test_planning_a_job_shows_a_progress_bar_over_its_towns(capsys):
    from datagen.job import JobSpec, RouteSpec
    from datagen.tasks import plan_tasks

    job = JobSpec(routes=RouteSpec(towns=("grid", "arterial"), densities=("regular",), seeds=(1,), count=1,
                                   min_length_m=100.0))  # fmt: skip
    tasks = plan_tasks(job, progress=True)
    assert len(tasks) == 2
    err = capsys.readouterr().err
    assert "towns" in err and "2/2" in err


# ---- what priboot writes and reads back carries a checksum that the read checks ----------------
def test_a_cached_graph_with_a_flipped_byte_is_exported_again(tmp_path, monkeypatch):
    from priboot.expert.policy import ExpertPolicy
    from priboot.paths import CACHE_ENV

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    bev, meas = _good_observation()
    reference = ExpertPolicy.load(runtime="onnxruntime").predict(bev[None], meas[None])[0]
    (graph,) = (tmp_path / "onnx").glob("expert-*.onnx")
    whole = graph.read_bytes()
    damaged = bytearray(whole)
    damaged[len(damaged) // 2] ^= 0x01  # inside a weight: still a loadable graph, with other outputs
    graph.write_bytes(bytes(damaged))
    again = ExpertPolicy.load(runtime="onnxruntime").predict(bev[None], meas[None])[0]
    np.testing.assert_array_equal(again, reference)
    assert graph.read_bytes() == whole


def test_a_damaged_cached_town_network_is_built_again(tmp_path, monkeypatch):
    from priboot.paths import CACHE_ENV
    from priboot.towns import network_path

    monkeypatch.setenv(CACHE_ENV, str(tmp_path))
    path = network_path("gen:grid:7")
    whole = path.read_bytes()
    damaged = whole.replace(b'speed="', b'speed="9', 1)  # still a network, with another speed limit
    path.write_bytes(damaged)
    assert network_path("gen:grid:7").read_bytes() == whole


def test_a_shard_index_that_fails_its_crc_is_not_trusted(tiny_dataset, tmp_path):
    from datagen.shards import index_shard, scan_shard

    source, _ = tiny_dataset
    shard = tmp_path / "s.tar"
    original = next((source / "shards").glob("*.tar"))
    shutil.copy(original, shard)
    index = orjson.loads(Path(f"{original}.idx").read_bytes())
    assert "crc32" in index
    index["samples"][1][2][0] += 512  # one member's offset moved by a block: the headers checked still agree
    Path(f"{shard}.idx").write_bytes(orjson.dumps(index))
    assert index_shard(shard) == scan_shard(shard)


@pytest.mark.parametrize("command, message", [
    (["serve", "--threads", "0", "--port", "0"], "--threads must be >= 1"),
    (["serve", "--max-wait-ms", "nan", "--port", "0"], "max_wait_ms >= 0"),
    (["routes", "sample", "--min-length-m", "-5", "--out", "r.json"], "a positive number of metres"),
    (["bev", "show", "--at", "nan,0,0", "--out", "b.png"], "three finite numbers"),
])  # fmt: skip
def test_numbers_on_the_command_line_that_no_run_can_use_are_one_line(command, message, tmp_path, monkeypatch,
                                                                        capsys):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    assert main(command) == 2
    assert message in one_line_error(capsys)
    assert not list(tmp_path.iterdir())


def test_a_dataset_record_with_a_nan_or_huge_score_is_refused_not_shown(tiny_dataset, tmp_path, capsys):
    source, _ = tiny_dataset
    for value, message in ((float("nan"), "not valid JSON"), (1e308, "ds must be a number within 0-100")):
        data = tmp_path / f"data-{value}"
        shutil.copytree(source, data)
        manifest = json.loads((data / "manifest.json").read_text())
        manifest["routes"][0]["ds"] = value
        (data / "manifest.json").write_text(json.dumps(manifest))
        assert main(["report", str(data), "--no-clips"]) == 2
        assert message in one_line_error(capsys)
        assert not (data / "report.html").exists()


def test_recording_twice_into_one_directory_adds_to_its_results_and_never_replaces_a_log(tmp_path, capsys):
    out = tmp_path / "logs"
    args = ["logs", "record", "--count", "1", "--min-length-m", "120", "--out", str(out)]
    assert main([*args, "--seed", "1"]) == 0
    assert main([*args, "--seed", "2"]) == 0  # another route: its log and its record join the directory's
    records = json.loads((out / "results.json").read_text())["_checkpoint"]["records"]
    logs = sorted(p.name for p in out.glob("*.mcap"))
    assert len(logs) == 2 and sorted(r["save_name"] for r in records) == logs
    assert [r["route_id"] for r in records] == ["RouteScenario_0_rep0", "RouteScenario_1_rep0"]
    before = (out / logs[0]).read_bytes()
    assert main([*args, "--seed", "1"]) == 2  # the same route again: its log exists
    assert "already exists; pass --overwrite" in one_line_error(capsys)
    assert (out / logs[0]).read_bytes() == before
