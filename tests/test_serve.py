"""The expert server: round trips equal the local policy, concurrency, malformed requests,
timeouts, SIGTERM, and the environment with a remote expert."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from dataclasses import replace

import msgpack
import numpy as np
import pytest

from logs.errors import PribootError
from priboot.expert.features import MEASUREMENT_SIZE, straight_road_measurement
from priboot.expert.path import PATH_POINTS
from priboot.expert.policy import ExpertAgent, ExpertPolicy
from priboot.serve.client import ExpertClient
from priboot.serve.protocol import SCHEMA_VERSION, pack
from priboot.serve.server import make_server
from priboot.towns import recipe_names


@pytest.fixture(scope="module")
def server():
    srv = make_server(None, "127.0.0.1", 0, max_batch=32, max_wait_ms=2.0, threads=1)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.stop()
    thread.join(10)


@pytest.fixture(scope="module")
def policy():
    return ExpertPolicy.load()


def observation(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    bev = (rng.random((16, 144, 144)) < 0.05).astype(np.uint8) * 255
    return bev, straight_road_measurement(10.0 * rng.random())


def test_a_round_trip_returns_exactly_what_the_local_policy_returns(server, policy):
    with ExpertClient(server.address) as client:
        info = client.info()
        assert info["schema"] == SCHEMA_VERSION and info["bev_config"]["name"] == "default"
        assert info["model"] == server.model_hash and len(info["model"]) == 16
        for seed in range(3):
            bev, meas = observation(seed)
            reply = client.act(bev, meas)
            local = policy.act(bev[None], meas[None])[0]
            np.testing.assert_array_equal(reply.waypoints_m, local.waypoints_m)
            assert (reply.target_speed_mps, reply.steer) == (local.command.target_speed_mps, local.command.steer)
            assert reply.network_target_speed_mps == local.target_speed_mps and reply.model == server.model_hash


def test_frames_rasterised_by_the_server_give_the_experts_own_actions(server, grid_town, grid_routes):
    from priboot.sim.world import World

    route = grid_routes[0]
    agent = ExpertAgent()
    frames, actions = [], []
    with World(grid_town, route, agent.driver) as world:
        agent.reset(grid_town, world.path)
        for _ in range(25):  # long enough for the history channels to fill
            frame = world.frame()
            command = agent.act(frame)
            frames.append(frame)
            actions.append(agent.last[2])
            world.step(command)
    with ExpertClient(server.address) as client:
        for frame, action in zip(frames, actions, strict=True):
            reply = client.act_frame("episode-1", "grid", list(route.edges), route.start_offset_m, frame)
            np.testing.assert_array_equal(reply.waypoints_m, action.waypoints_m)
            assert reply.steer == action.command.steer
        client.end_session("episode-1")
        far = replace(frames[-1], ego=replace(frames[-1].ego, x_m=1e308))  # finite, but no place on earth
        with pytest.raises(PribootError, match="ego.s pose, speed, acceleration, yaw rate and steer must be finite"):
            client.act_frame("episode-2", "grid", list(route.edges), route.start_offset_m, far)


def test_the_bit_packed_bev_is_lossless_and_a_version_1_raw_bev_is_served_the_same(server, policy):
    from priboot.serve.protocol import pack_bev, unpack_bev

    bev, meas = observation(3)
    bev[15, 10:20, 10:40] = 80  # the traffic-light channel's green and yellow: graded, not 0/255
    bev[15, 30:40, 10:40] = 170
    bev[1, 50:60] = 120
    fields = pack_bev(bev)
    assert sorted(fields["bev_levels"]) == ["1", "15"] and len(fields["bev_bits"]) == bev.size // 8
    np.testing.assert_array_equal(unpack_bev({"v": SCHEMA_VERSION, **fields}, bev.shape), bev)
    expected = policy.act(bev[None], meas[None])[0]
    with ExpertClient(server.address, bev_encoding="bits") as client:
        assert ExpertClient(server.address).bev_encoding == "raw"  # loopback: copying beats packing
        assert ExpertClient("tcp://10.0.0.7:7701").bev_encoding == "bits"  # a link between machines
        with pytest.raises(PribootError, match="bev_encoding must be one of auto, raw, bits, got 'png'"):
            ExpertClient(server.address, bev_encoding="png")
        packed = client.act(bev, meas)
        raw = client.request({"v": 1, "id": 3, "op": "act", "bev": bev.tobytes(), "bev_shape": list(bev.shape),
                              "measurements": meas.tobytes()})  # fmt: skip
        assert raw["ok"] and packed.steer == raw["command"]["steer"] == expected.command.steer
        np.testing.assert_array_equal(packed.waypoints_m, np.frombuffer(raw["waypoints_m"], "<f4").reshape(-1, 2))
        for request, message in (
            ({**fields, "bev_bits": b"\x00" * 10}, "bev_bits has 10 bytes"),
            ({**fields, "bev_levels": {"99": b""}}, "bev_levels: '99' is not a channel index"),
            ({**fields, "bev_levels": {"1": b"\x00" * 5}}, "bev_levels[1] has 5 bytes"),
        ):
            reply = client.request(_request(**request, measurements=meas.tobytes()))
            assert reply["ok"] is False and message in reply["error"], (message, reply)
        reply = client.request({**_request(**fields, measurements=meas.tobytes()), "v": 1})
        assert reply["ok"] is False and "field 'bev'" in reply["error"]  # bits came with version 2


def test_32_concurrent_clients_all_get_their_answers_batched(server, policy):
    expected = {seed: policy.act(*(x[None] for x in observation(seed)))[0] for seed in range(32)}
    results: dict[int, list] = {}

    def trainer(seed: int) -> None:
        with ExpertClient(server.address, timeout_s=30) as client:
            bev, meas = observation(seed)
            results[seed] = [client.act(bev, meas) for _ in range(8)]

    threads = [threading.Thread(target=trainer, args=(s,)) for s in range(32)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(results) == list(range(32))
    for seed, replies in results.items():
        for reply in replies:  # batched or not, each gets its own answer (to float rounding)
            np.testing.assert_allclose(reply.waypoints_m, expected[seed].waypoints_m, atol=1e-4)
    assert max(r.batch_size for replies in results.values() for r in replies) > 1
    assert server.stats.largest_batch > 1


def test_the_server_answers_others_while_the_network_computes_and_stops_after_its_batch():
    """The network runs on its own thread: an `info` sent while a slow batch computes is answered
    before it, and a stop asked meanwhile still answers the batch."""
    import time

    from priboot.serve.server import ExpertServer

    slow = ExpertPolicy.load()
    act, started = slow.act, threading.Event()

    def slow_act(bev, meas):
        started.set()
        time.sleep(1.0)
        return act(bev, meas)

    slow.act = slow_act
    srv = ExpertServer(slow, "tcp://127.0.0.1:0", max_batch=4, max_wait_ms=1.0)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    replies = []
    try:
        acting = threading.Thread(target=lambda: replies.append(ExpertClient(srv.address, timeout_s=30).act(
            *observation(0))))  # fmt: skip
        acting.start()
        assert started.wait(30)
        asked = time.perf_counter()
        with ExpertClient(srv.address, timeout_s=30) as client:
            assert client.info()["stats"]["requests"] >= 1
        assert time.perf_counter() - asked < 0.5 and not replies  # answered while the batch computed
        srv.stop()
        acting.join(30)
        assert len(replies) == 1 and replies[0].batch_size == 1
    finally:
        srv.stop()
        thread.join(30)
    assert not thread.is_alive()


def _request(**fields) -> dict:
    return {"v": SCHEMA_VERSION, "id": 7, "op": "act", **fields}


def test_malformed_requests_get_errors_and_the_server_goes_on(server):
    bev, meas = observation(0)
    good = {"bev": bev.tobytes(), "bev_shape": [16, 144, 144], "measurements": meas.tobytes()}
    rng = np.random.default_rng(0)
    bad = [
        (rng.bytes(300), "not a msgpack message"),
        (msgpack.packb([1, 2, 3]), "must be a msgpack map"),
        (pack({**_request(**good), "v": 99}), "schema version"),
        (pack({"v": SCHEMA_VERSION, "op": "act"}), "field 'id'"),
        (pack(_request(op="fly")), "unknown op"),
        (pack(_request(**{**good, "bev_shape": [3, 64, 64]})), "bev_shape"),
        (pack(_request(**{**good, "bev": b"\x00" * 100})), "bev has 100 bytes"),
        (pack(_request(**{**good, "measurements": np.zeros(3, np.float32).tobytes()})), "measurements has 12 bytes"),
        (pack(_request(**{**good, "measurements": np.full(MEASUREMENT_SIZE, np.nan, np.float32).tobytes()})), "finite"),
        (pack(_request(**{**good, "bev": b"\x00" * (server.max_request_bytes + 1)})), "over the limit"),
        (
            pack(
                {
                    **_request(op="act_frame"),
                    "session": "s",
                    "town": "atlantis",
                    "frame": b"{}",
                    "route": {"edges": ["a"], "start_offset_m": 0.0},
                }
            ),
            "atlantis",
        ),  # fmt: skip
        (
            pack(
                {
                    **_request(op="act_frame"),
                    "session": "s",
                    "town": "grid",
                    "frame": b"{}",
                    "route": {"edges": ["nowhere"], "start_offset_m": 0.0},
                }
            ),
            "edge 'nowhere' is not in town 'grid'",
        ),  # fmt: skip
    ]
    with ExpertClient(server.address) as client:
        errors_before = client.info()["stats"]["errors"]
        for payload, message in bad:
            reply = client.request(payload)
            assert reply["ok"] is False and message in reply["error"], (message, reply)
        for _ in range(50):  # fuzz: random mutations of a good request
            data = bytearray(pack(_request(**good)))
            for i in rng.integers(0, len(data), 8):
                data[i] = rng.integers(0, 256)
            reply = client.request(bytes(data))
            assert "ok" in reply
        assert client.info()["stats"]["errors"] >= errors_before + len(bad)
        reply = client.act(bev, meas)  # still serving
        assert reply.waypoints_m.shape == (PATH_POINTS, 2)


def test_hostile_requests_get_short_errors_the_served_towns_only_and_never_nan(server, tmp_path):
    bev, meas = observation(0)
    good = {"bev": bev.tobytes(), "bev_shape": [16, 144, 144], "measurements": meas.tobytes()}
    frame_request = {**_request(op="act_frame"), "session": "s", "frame": b"{}",
                     "route": {"edges": ["a"], "start_offset_m": 0.0}}  # fmt: skip
    with ExpertClient(server.address) as client:
        long = 200_000  # over the 64 KiB a string field may have, within a request
        for request in (_request(op="x" * long), {**_request(**good), "v": "v" * long},
                        {**_request(**good), "bev_shape": ["s" * long]}):  # fmt: skip
            reply = client.request(pack(request))
            assert reply["ok"] is False and len(reply["error"]) <= 300 and len(pack(reply)) < 1024
        # act_frame opens no file a client names: a real file, a missing one and a spelling of a
        # built-in town all get the same answer, and nothing is loaded
        (tmp_path / "real.net.xml").write_text("<net></net>")
        answers = set()
        for town in (str(tmp_path / "real.net.xml"), str(tmp_path / "missing.net.xml"), "./grid", "/etc/passwd"):
            reply = client.request(pack({**frame_request, "town": town}))
            assert reply["ok"] is False and "is not served here" in reply["error"]
            answers.add(reply["error"].split(" is not served")[1])
        assert len(answers) == 1 and set(client.info()["towns"]) <= set(recipe_names())
        # finite inputs far out of range: refused by their physical ranges, never answered (nor NaN)
        for value in (3e38, -3e38):
            huge = np.full(MEASUREMENT_SIZE, value, np.float32)
            reply = client.request(pack(_request(**{**good, "measurements": huge.tobytes()})))
            assert reply["ok"] is False and "beyond any road vehicle's" in reply["error"]
        with pytest.raises(PribootError, match="over the server's limit"):  # ZeroMQ would drop it unanswered
            client.request(pack(_request(**{**good, "bev": b"\0" * (17 << 20)})))
        assert client.act(bev, meas).waypoints_m.shape == (PATH_POINTS, 2)  # still serving


def test_a_client_times_out_then_reconnects():
    with ExpertClient("tcp://127.0.0.1:9", timeout_s=0.2, retries=1) as client:
        with pytest.raises(PribootError, match="did not answer within 0.2 s"):
            client.info()
    with pytest.raises(PribootError, match="tcp://HOST:PORT"):
        ExpertClient("localhost:7701")


def test_priboot_serve_answers_and_stops_on_sigterm():
    command = [sys.executable, "-m", "priboot", "serve", "--port", "0", "--threads", "1", "--towns", "grid",
               "--max-batch", "8", "--max-wait-ms", "1"]  # fmt: skip
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "serving the expert" in line, line + proc.stderr.read()
        address = line.split(" on ")[1].split(";")[0]
        assert address.startswith("tcp://127.0.0.1:")  # loopback unless told otherwise
        with ExpertClient(address) as client:
            info = client.info()
            assert info["ok"] and info["towns"] == ["grid"] and (info["max_batch"], info["max_wait_ms"]) == (8, 1.0)
            client.act(*observation(1))
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0 and "stopped: " in out and "1 batches" in out
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)


def test_the_environment_takes_a_remote_expert(server, policy):
    import gymnasium as gym

    import priboot.env  # noqa: F401

    env = gym.make("priboot/UrbanDrive-v0", route_length_m=120.0, density="empty", expert=server.address)
    try:
        obs, info = env.reset(seed=2)
        local = policy.act(obs["bev"][None], obs["measurements"][None])[0]
        np.testing.assert_array_equal(info["expert"]["waypoints_m"], local.waypoints_m)
        _, _, _, _, info = env.step(info["expert"]["command"])
        assert info["expert"]["waypoints_m"].shape == (PATH_POINTS, 2)
    finally:
        env.close()
