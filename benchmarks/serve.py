"""The expert server on loopback: actions/s and latency with 1, 8 and 32 concurrent clients;
and the Gymnasium environment's steps/s with and without the expert in info.

    python benchmarks/serve.py [--seconds 10] [--clients 1,8,32] [--threads 2] [--max-batch 32]

`--transport-only` serves a constant action instead of running the network: what the server's
loop, msgpack and ZeroMQ allow on this machine, the bound on serving whatever the runtime.
`--act-frame`: each client streams the Frames of a recorded dense drive (tests/fixtures,
654 Frames, ~1 KB each) in its own session and the server renders the BEV (`act_frame`).
`--bev-encoding bits`: `act` sends the bit-packed BEV (what a client on another machine sends).

The server runs as `priboot serve` in its own process (CPU inference, --threads
threads, --runtime); the clients are threads of one other process, each a synchronous trainer with one
request out at a time, sending an observation already rasterised (the `act` call). Both share
the machine's cores.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import threading
import time

import numpy as np

from priboot.expert.features import straight_road_measurement
from priboot.serve.client import ExpertClient


def _observation(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    bev = (rng.random((16, 144, 144)) < 0.05).astype(np.uint8) * 255
    return bev, straight_road_measurement(5.0)


def _recorded_drive() -> tuple[str, list[str], float, list]:
    from pathlib import Path

    from logs.mcap_log import read_log
    from priboot.map.log_town import route_edges

    path = Path(__file__).resolve().parents[1] / "tests" / "fixtures" / "bev_drive.mcap"
    meta, frames = read_log(path)
    edges, start_m = route_edges(meta, path)
    return meta.town, list(edges), start_m, frames


def load(address: str, clients: int, seconds: float, act_frame: bool = False,
         bev_encoding: str = "auto") -> tuple[float, float, float, float]:  # fmt: skip
    latencies: list[list[float]] = [[] for _ in range(clients)]
    start = threading.Barrier(clients + 1)
    stop_at = [0.0]
    drive = _recorded_drive() if act_frame else None

    def trainer(i: int) -> None:
        bev, meas = _observation(i)
        with ExpertClient(address, timeout_s=30, bev_encoding=bev_encoding) as client:
            if drive is not None:
                town, edges, start_m, frames = drive
                offset = 37 * i  # the clients are at different places of the drive
                ask = lambda k: client.act_frame(f"c{i}", town, edges, start_m, frames[(offset + k) % len(frames)])  # noqa: E731
            else:
                ask = lambda k: client.act(bev, meas)  # noqa: E731
            ask(0)
            start.wait()
            k = 1
            while time.perf_counter() < stop_at[0]:
                t = time.perf_counter()
                ask(k)
                latencies[i].append(time.perf_counter() - t)
                k += 1

    threads = [threading.Thread(target=trainer, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    stop_at[0] = time.perf_counter() + seconds + 1e3  # set properly once everyone is connected
    start.wait()
    began = time.perf_counter()
    stop_at[0] = began + seconds
    for t in threads:
        t.join()
    elapsed = time.perf_counter() - began
    every = np.concatenate([np.array(x) for x in latencies]) * 1e3
    batch = ExpertClient(address).info()["stats"]["mean_batch_recent"]
    return len(every) / elapsed, float(np.percentile(every, 50)), float(np.percentile(every, 99)), batch


def env_steps(expert: str | None, steps: int) -> float:
    import gymnasium as gym

    import priboot.env  # noqa: F401

    env = gym.make("priboot/UrbanDrive-v0", density="regular", expert=expert)
    _, info = env.reset(seed=0)
    cruise = np.array([6.0, 0.0], np.float32)  # without an expert: drive straight on at 6 m/s
    t = time.perf_counter()
    for _ in range(steps):
        action = info["expert"]["command"] if "expert" in info else cruise
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            _, info = env.reset()
    rate = steps / (time.perf_counter() - t)
    env.close()
    return rate


_TRANSPORT_ONLY_SERVER = """
import numpy as np
from priboot.expert.path import PATH_POINTS
from priboot.expert.policy import ExpertAction, ExpertPolicy
from priboot.serve.server import ExpertServer
from priboot.sim.vehicle import SpeedSteer
policy = ExpertPolicy.load(runtime="torch")
constant = ExpertAction(SpeedSteer(1.0, 0.0), np.zeros((PATH_POINTS, 2), np.float32), 1.0)
policy.act = lambda bev, meas: [constant for _ in bev]
server = ExpertServer(policy, "tcp://127.0.0.1:0", max_batch=MAX_BATCH)
print(f"serving a constant action on {server.address}; no network", flush=True)
server.serve_forever()
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--clients", default="1,8,32")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--max-batch", type=int, default=32)
    parser.add_argument("--env-steps", type=int, default=600)
    parser.add_argument("--runtime", default=None, help="the server's --runtime (default: priboot serve's)")
    parser.add_argument("--transport-only", action="store_true", help="a constant action instead of the network")
    parser.add_argument("--act-frame", action="store_true", help="clients send Frames; the server renders the BEV")
    parser.add_argument("--bev-encoding", default="auto", help="how act sends the BEV: auto, raw, bits")
    args = parser.parse_args()
    cmd = [sys.executable, "-m", "priboot", "serve", "--port", "0", "--threads", str(args.threads),
           "--max-batch", str(args.max_batch)] + (["--runtime", args.runtime] if args.runtime else [])  # fmt: skip
    if args.transport_only:
        cmd = [sys.executable, "-c", _TRANSPORT_ONLY_SERVER.replace("MAX_BATCH", str(args.max_batch))]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        address = line.split(" on ")[1].split(";")[0]
        print(f"server: {line.strip()}")
        for clients in (int(c) for c in args.clients.split(",")):
            rate, p50, p99, batch = load(address, clients, args.seconds, args.act_frame, args.bev_encoding)
            print(f"{clients:3d} clients: {rate:7.0f} actions/s  p50 {p50:6.2f} ms  p99 {p99:6.2f} ms  "
                  f"mean batch {batch:.1f}")  # fmt: skip
    finally:
        server.terminate()
        server.wait(30)
    import torch

    torch.set_num_threads(1)
    for expert in (None, "local"):
        print(f"env steps/s, expert={expert}: {env_steps(expert, args.env_steps):.0f} (one torch thread)")


if __name__ == "__main__":
    main()
