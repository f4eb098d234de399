"""RLfOLD + PRIBOOT: a reinforcement learner from online demonstrations, with priboot's expert as
its demonstrator (the thesis's future work). SAC with twin critics and an auto-tuned temperature;
the speed half of the actor also imitates the expert, and where it is unsure the expert's speed
is driven instead of its own. Read top to bottom; agent.py holds what drives.

    python examples/rlfold/train.py --out rl.pt                      # RLfOLD, the shipped expert
    python examples/rlfold/train.py --out sac.pt --expert off        # plain SAC: same code, no expert
    python examples/rlfold/train.py --out rl.pt --resume             # go on after a cut
    priboot benchmark --agent examples/rlfold/agent.py:RLfOLD --agent-config rl.pt --suite standard --out b

What RLfOLD does (DanielCoelho112/rlfold), and what this does the same:
  - every transition stores the expert's target speed for its state (`info["expert"]`);
  - each update: the critics' TD loss (it trains the shared encoder), the actor's SAC loss on
    detached features, the temperature's loss, and the imitation loss -log p(expert's speed | s)
    under a truncated normal on [-1, 1] (it trains the speed head and the encoder);
  - the gate: while training, where the speed's SAC deviation is above --gate-threshold (0.8),
    the expert's target speed is executed instead of the policy's; the steer is always the
    policy's. `--gate always|never` executes the expert's speed everywhere or nowhere;
    `expert-spread` where the expert's own speed spread is above --spread-threshold-mps (an
    expert with spread heads: `priboot spread-heads`).
  - gamma 0.85, tau 0.01, batch 128, a replay of 100k; the camera + route + speed it sees.
Different here: N worlds stepped together (priboot.vector_env), one action a step at 10 Hz
(RLfOLD repeats each twice), the range scan and coarse semantic labels instead of RGB.

Every --eval-every env steps the policy (its mean action) drives --eval-routes fixed routes, scored
as the leaderboard does (lb2 DS). <out>.curves.png shows episode return, validation DS, the query
rate (the share of env steps whose speed was the expert's), the imitation loss and env steps/s
against env steps.
The run keeps its state in <out>.state/ (networks, optimisers, replay, counters) every
--save-every env steps, so `--resume` loses at most that much.
"""

from __future__ import annotations

import argparse
import copy
import io
import math
import os
import sys
import time
import zipfile
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))  # agent.py, beside this file
from agent import (  # noqa: E402
    DEFAULT_MAX_SPEED_MPS,
    KIND,
    LABELS_SHAPE,
    OBSERVATIONS,
    Policy,
    from_speed,
    load_checkpoint,
    observation,
    to_command,
)

from logs.atomic import write_atomically  # noqa: E402
from logs.errors import PribootError  # noqa: E402
from logs.outputs import PNG, claim_output, torch_file_kind  # noqa: E402
from priboot.camera.config import CameraConfig  # noqa: E402
from priboot.env import UrbanDriveEnv  # noqa: E402
from priboot.expert.curves import curves_picture  # noqa: E402
from priboot.expert.device import check_device_name, torch_device  # noqa: E402
from priboot.expert.features import MEASUREMENT_SIZE  # noqa: E402
from priboot.report.png import write_png  # noqa: E402
from priboot.vector_env import UrbanDriveVectorEnv  # noqa: E402

GATES = ("rl-std", "expert-spread", "always", "never")
CURVES = ("episode return", "validation DS", "query rate", "imitation loss", "env steps/s")  # <out>.curves.png
HELP = {
    "steps": "env steps in all (each vector step is --envs of them)", "envs": "worlds stepped together",
    "town": "the training town", "density": "traffic: sparse, regular or dense",
    "route_length_m": "each episode's route at least this long (m)",
    "expert": "the demonstrator: local (the shipped checkpoint), a checkpoint, tcp://host:port, or off (plain SAC)",
    "gate": "where the expert's speed is driven instead of the policy's",
    "gate_threshold": "rl-std: the speed's SAC deviation (pre-tanh) above which the expert's speed is driven",
    "spread_threshold_mps": "expert-spread: the expert's speed spread (m/s) above which its speed is driven",
    "gamma": "discount", "tau": "target critics' soft update", "batch_size": "transitions an update",
    "replay": "transitions kept", "learning_starts": "env steps of uniform random actions before updates",
    "updates_per_step": "gradient updates an env step", "lr": "Adam's learning rate (every optimiser)",
    "imitation_weight": "the imitation loss's weight (0: no imitation)", "grad_clip": "gradient norm clip",
    "max_speed_mps": "the action's top target speed (m/s)", "eval_every": "env steps between validations",
    "eval_routes": "fixed routes each validation drives (0: none)", "save_every": "env steps between saved states",
    "seed": "the run's seed (networks, actions, envs' routes and traffic)", "device": "cpu, or cuda[:N] where a GPU is",
    "threads": "torch threads of this process",
}  # fmt: skip
# what a resume may change: how long, how often it looks and saves, where it runs (not what it learns)
BOOKKEEPING = frozenset({"steps", "eval_every", "eval_routes", "save_every", "device", "threads"})
LIDAR_RANGE_M = CameraConfig().lidar_range_m  # the env's range scan: what the scan is scaled by
EVAL_SEED = 10**6  # validation routes' seeds: EVAL_SEED + k, apart from the training envs' (seed + i)


@dataclass(frozen=True)
class Config:
    steps: int = 1_000_000  # env steps in all (N a vector step)
    envs: int = 4
    town: str = "grid"
    density: str = "regular"
    route_length_m: float = 400.0
    expert: str = "local"  # "local", a checkpoint, tcp://host:port, or "off" (plain SAC)
    gate: str = "rl-std"
    gate_threshold: float = 0.8  # rl-std: the speed's SAC deviation (pre-tanh) above which the expert drives
    spread_threshold_mps: float = 1.0  # expert-spread: the expert's speed spread above which it drives
    gamma: float = 0.85
    tau: float = 0.01
    batch_size: int = 128
    replay: int = 100_000
    learning_starts: int = 2_000  # env steps of random actions (the gate still applies) before updates
    updates_per_step: float = 0.25  # gradient updates per env step
    lr: float = 3e-4
    imitation_weight: float = 1.0
    grad_clip: float = 10.0
    max_speed_mps: float = DEFAULT_MAX_SPEED_MPS
    eval_every: int = 20_000
    eval_routes: int = 4
    save_every: int = 10_000
    seed: int = 0
    device: str = "cpu"
    threads: int = 1

    def __post_init__(self) -> None:
        whole = {"steps": 1, "envs": 1, "batch_size": 1, "replay": 1, "learning_starts": 0, "eval_every": 1,
                 "eval_routes": 0, "save_every": 1, "threads": 1}  # fmt: skip
        for name, low in whole.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise PribootError(f"{name} must be a whole number >= {low}, got {value!r}")
        positive = ("gate_threshold", "spread_threshold_mps", "gamma", "tau", "lr", "max_speed_mps", "route_length_m",
                    "grad_clip")  # fmt: skip
        for name in (*positive, "updates_per_step", "imitation_weight"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise PribootError(f"{name} must be a finite number >= 0, got {value!r}")
        if any(getattr(self, n) == 0 for n in positive) or self.gamma >= 1 or self.tau > 1:
            raise PribootError("gamma must lie in (0, 1), tau in (0, 1], and the others named here be > 0")
        if self.gate not in GATES:
            raise PribootError(f"unknown gate {self.gate!r}; choose one of {', '.join(GATES)}")
        if not self.with_expert and self.gate not in ("rl-std", "never"):
            raise PribootError(f"--gate {self.gate} executes the expert's speed: it needs an expert, not --expert off")
        check_device_name(self.device)

    @property
    def with_expert(self) -> bool:
        return self.expert != "off"


# ---- the critics and the update -----------------------------------------------------------------
class Critics(nn.Module):
    """Twin Q heads on the shared encoder's features."""

    def __init__(self, features: int = 256, hidden: int = 256) -> None:
        super().__init__()

        def q() -> nn.Sequential:
            return nn.Sequential(nn.Linear(features + 2, hidden), nn.LayerNorm(hidden), nn.ReLU(),
                                 nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))  # fmt: skip

        self.q1, self.q2 = q(), q()

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([state, action], dim=1)
        return self.q1(x)[:, 0], self.q2(x)[:, 0]


def truncated_normal_nll(x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """-log p(x) under a normal (mean, std) truncated to [-1, 1]."""
    z = (x - mean) / std
    mass = torch.special.ndtr((1 - mean) / std) - torch.special.ndtr((-1 - mean) / std)
    return 0.5 * z**2 + torch.log(std) + 0.5 * math.log(2 * math.pi) + torch.log(mass.clamp_min(1e-6))


class Learner:
    """The networks, their optimisers and one gradient update (critics, actor, temperature, imitation)."""

    def __init__(self, config: Config, beams: int) -> None:
        self.config, self.device = config, torch_device(config.device)
        self.policy = Policy(beams).to(self.device)
        self.critics = Critics().to(self.device)
        self.target = copy.deepcopy(self.critics).requires_grad_(False)
        self.log_alpha = torch.zeros((), device=self.device, requires_grad=True)
        self.target_entropy = -2.0  # -|A|
        lr = config.lr
        self._encoder_critic_params = [*self.policy.encoder.parameters(), *self.critics.parameters()]
        self.encoder_critic_opt = torch.optim.Adam(self._encoder_critic_params, lr)
        self.actor_opt = torch.optim.Adam(self.policy.actor.parameters(), lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr)
        self.imitation_opt = torch.optim.Adam(self.policy.parameters(), lr)

    def act(self, o: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Sampled actions (B, 2) in [-1, 1] and the speed's SAC deviation (B,)."""
        with torch.no_grad():
            action, _, std = self.policy.actor.sample(self.policy.encoder(self._tensors(o)))
        return action.cpu().numpy(), std[:, 0].cpu().numpy()

    def _tensors(self, o: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.ascontiguousarray(v)).to(self.device) for k, v in o.items()}

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        c, b = self.config, {k: torch.from_numpy(v).to(self.device) for k, v in batch.items()}
        obs = {k: b[k] for k in ("labels", "scan", "measurements")}
        next_obs = {k: b["next_" + k] for k in ("labels", "scan", "measurements")}
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_state = self.policy.encoder(next_obs)
            next_action, next_log_prob, _ = self.policy.actor.sample(next_state)
            q1_next, q2_next = self.target(next_state, next_action)
            soft_q_next = torch.min(q1_next, q2_next) - alpha * next_log_prob
            target = b["reward"] + c.gamma * (1 - b["terminated"]) * soft_q_next
        q1, q2 = self.critics(self.policy.encoder(obs), b["action"])
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self._step(self.encoder_critic_opt, critic_loss, self._encoder_critic_params)

        state = self.policy.encoder(obs).detach()
        action, log_prob, _ = self.policy.actor.sample(state)
        q1_pi, q2_pi = self.critics(state, action)
        actor_loss = (alpha * log_prob - torch.min(q1_pi, q2_pi)).mean()
        self._step(self.actor_opt, actor_loss, list(self.policy.actor.parameters()))
        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self._step(self.alpha_opt, alpha_loss, [self.log_alpha])

        figures = {"critic loss": critic_loss.item(), "actor loss": actor_loss.item(), "alpha": alpha.item()}
        labelled = b["has_expert"] > 0
        if c.with_expert and c.imitation_weight > 0 and bool(labelled.any()):
            mean, _, il_std = self.policy.actor(self.policy.encoder(obs))
            nll = truncated_normal_nll(b["expert_speed"], mean[:, 0], il_std)[labelled].mean()
            self._step(self.imitation_opt, c.imitation_weight * nll, list(self.policy.parameters()))
            figures["imitation loss"] = nll.item()
        with torch.no_grad():
            for t, s in zip(self.target.parameters(), self.critics.parameters(), strict=True):
                t.mul_(1 - c.tau).add_(c.tau * s)
        return figures

    def _step(self, optimiser: torch.optim.Optimizer, loss: torch.Tensor, params: list[torch.Tensor]) -> None:
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(params, self.config.grad_clip)
        optimiser.step()

    def state_dict(self) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "critics": self.critics.state_dict(),
                "target": self.target.state_dict(), "log_alpha": self.log_alpha.detach().cpu(),
                "optimisers": [o.state_dict() for o in self._optimisers()]}  # fmt: skip

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.critics.load_state_dict(state["critics"])
        self.target.load_state_dict(state["target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        for optimiser, saved in zip(self._optimisers(), state["optimisers"], strict=True):
            optimiser.load_state_dict(saved)

    def _optimisers(self) -> list[torch.optim.Optimizer]:
        return [self.encoder_critic_opt, self.actor_opt, self.alpha_opt, self.imitation_opt]


# ---- the gate -------------------------------------------------------------------------------------
def gate(config: Config, rl_std: np.ndarray, infos: dict[str, Any]) -> np.ndarray:
    """Which envs execute the expert's speed this step (B,) bool."""
    n = len(rl_std)
    if not config.with_expert or config.gate == "never":
        return np.zeros(n, bool)
    if config.gate == "always":
        return np.ones(n, bool)
    if config.gate == "expert-spread":
        spread = infos.get("expert", {}).get("spread")
        if spread is None:
            raise PribootError(f"--gate expert-spread needs an expert with spread heads (priboot spread-heads); "
                               f"{config.expert!r} reports no spread")  # fmt: skip
        return np.asarray(spread, np.float32).reshape(n, 2)[:, 0] > config.spread_threshold_mps
    return rl_std > config.gate_threshold


# ---- the replay -----------------------------------------------------------------------------------
class Replay:
    """Transitions in preallocated arrays, the oldest overwritten first."""

    def __init__(self, capacity: int, beams: int) -> None:
        self.capacity, self.size, self.next = capacity, 0, 0
        shapes = {"labels": ((*LABELS_SHAPE,), np.uint8), "scan": ((beams,), np.float16),
                  "measurements": ((MEASUREMENT_SIZE,), np.float32)}  # fmt: skip
        self.specs = {**shapes, **{"next_" + k: v for k, v in shapes.items()}, "action": ((2,), np.float32),
                      "reward": ((), np.float32), "terminated": ((), np.float32), "expert_speed": ((), np.float32),
                      "has_expert": ((), np.float32)}  # fmt: skip
        self.arrays = {k: np.zeros((capacity, *shape), dtype) for k, (shape, dtype) in self.specs.items()}

    def add(self, rows: dict[str, np.ndarray]) -> None:
        n = len(rows["reward"])
        slots = (self.next + np.arange(n)) % self.capacity
        for k, a in self.arrays.items():
            a[slots] = rows[k]
        self.next = (self.next + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, n)
        return {k: a[idx] for k, a in self.arrays.items()}

    def save(self, path: Path) -> None:
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, size=self.size, next=self.next, **{k: a[: self.size] for k, a in self.arrays.items()})
        os.replace(tmp, path)

    def load(self, path: Path) -> None:
        """A saved replay, every array checked against this replay's shapes before it is read."""
        try:
            with np.load(path, allow_pickle=False) as saved:
                size, nxt = int(saved["size"]), int(saved["next"])
                if not (0 <= size <= self.capacity and 0 <= nxt < max(1, self.capacity)):
                    raise PribootError(f"{path}: a replay of {size} transitions does not fit this run's "
                                       f"{self.capacity}")  # fmt: skip
                for k, (shape, dtype) in self.specs.items():
                    found = _header(saved, k)  # read before the array: a wrong shape allocates nothing
                    if found != ((size, *shape), np.dtype(dtype)):
                        raise PribootError(f"{path}: {k!r} is {found}, expected {np.dtype(dtype)}{[size, *shape]}")
                    self.arrays[k][:size] = saved[k]
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise PribootError(f"{path}: not a whole saved replay ({type(exc).__name__})") from None
        self.size, self.next = size, nxt


def _header(saved: Any, key: str) -> tuple[tuple[int, ...], np.dtype] | None:
    """(shape, dtype) of one array of an open .npz, from its header alone; None if it is missing."""
    if key + ".npy" not in saved.zip.namelist():
        return None
    with saved.zip.open(key + ".npy") as f:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(f)
    return tuple(shape), dtype


# ---- files: the checkpoint, the state, the curves --------------------------------------------------
CHECKPOINT = torch_file_kind("an RLfOLD checkpoint", load_checkpoint)


def curves_path(out: Path) -> Path:
    return out.with_name(f"{out.stem}.curves.png")


def state_dir(out: Path) -> Path:
    return out.with_name(out.name + ".state")


def write_checkpoint(out: Path, learner: Learner, config: Config, history: dict[str, list], beams: int) -> None:
    buffer = io.BytesIO()
    torch.save({"kind": KIND, "policy": learner.policy.state_dict(), "history": history,
                "config": {**asdict(config), "beams": beams}}, buffer)  # fmt: skip
    write_atomically(out, buffer.getvalue())


def write_curves(out: Path, history: dict[str, list]) -> Path:
    """A panel a curve against env steps, each on its own scale."""
    ticks = [f"{s / 1000:.0f}k" if s >= 1000 else str(s) for s in history["env steps"]]
    panels = [curves_picture({name: history[name]}, f"{out.name}: {name}", size=(900, 260), x_label="env steps",
                             x_ticks=ticks) for name in CURVES]  # fmt: skip
    path = curves_path(out)
    write_png(path, np.vstack(panels))
    return path


def save_state(out: Path, learner: Learner, replay: Replay, counters: dict[str, Any], history: dict) -> None:
    d = state_dir(out)
    d.mkdir(exist_ok=True)
    replay.save(d / "replay.npz")
    buffer = io.BytesIO()
    torch.save({"kind": KIND + ".state", "learner": learner.state_dict(), "counters": counters, "history": history,
                "torch_rng": torch.get_rng_state()}, buffer)  # fmt: skip
    write_atomically(d / "learner.pt", buffer.getvalue())  # last: it says the replay beside it is whole


def clear_state(out: Path, overwrite: bool) -> None:
    """A new run: an earlier run's state goes only with --overwrite, and only if it is an RLfOLD
    run's (its learner.pt says so), so that a cut before the first save cannot resume the old one."""
    d = state_dir(out)
    if not d.exists():
        return
    if not overwrite:
        raise PribootError(f"{d} exists: --resume to go on with that run, or --overwrite to start again")
    ours = {"learner.pt", "replay.npz", "replay.npz.tmp"}
    names = {p.name for p in d.iterdir()}
    learner = d / "learner.pt"
    if not d.is_dir() or names - ours or (learner.is_file() and not _is_state(learner)):
        raise PribootError(f"{d} is not an RLfOLD run's state; not replaced")
    for name in names:
        (d / name).unlink()
    d.rmdir()


def _is_state(path: Path) -> bool:
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except Exception:  # noqa: BLE001 - whatever it is, it is not ours
        return False
    return isinstance(state, dict) and state.get("kind") == KIND + ".state"


def load_state(out: Path, config: Config, learner: Learner, replay: Replay) -> tuple[dict[str, Any], dict]:
    d = state_dir(out)
    path = d / "learner.pt"
    try:
        state = torch.load(path, weights_only=True, map_location=config.device)
    except Exception as exc:  # noqa: BLE001 - a missing, cut or foreign file: one line
        raise PribootError(f"{path}: cannot resume from it ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(state, dict) or state.get("kind") != KIND + ".state":
        raise PribootError(f"{path}: not the state of an RLfOLD run")
    saved = {k: v for k, v in state["counters"]["config"].items() if k not in BOOKKEEPING}
    ours = {k: v for k, v in asdict(config).items() if k not in BOOKKEEPING}
    if saved != ours:
        changed = sorted(k for k in ours if saved.get(k) != ours[k])
        raise PribootError(f"{d}: the run was started with other settings ({', '.join(changed)}); resume with them")
    learner.load_state_dict(state["learner"])
    replay.load(d / "replay.npz")
    torch.set_rng_state(state["torch_rng"])
    return state["counters"], state["history"]


# ---- validation: the policy drives fixed routes -----------------------------------------------------
def validation_ds(learner: Learner, config: Config) -> float:
    """Mean lb2 DS of the policy's mean action on eval_routes fixed routes, driven to their end
    as the leaderboard drives them (no infraction ends the episode)."""
    env = UrbanDriveEnv(town=config.town, density=config.density, route_length_m=config.route_length_m,
                        observations=OBSERVATIONS, terminate_on=(), max_speed_mps=config.max_speed_mps)  # fmt: skip
    scores = []
    try:
        for k in range(config.eval_routes):
            obs, info = env.reset(seed=EVAL_SEED + k)
            done = False
            while not done:
                o = learner._tensors({key: v[None] for key, v in batched_observation(obs).items()})
                with torch.no_grad():
                    action = learner.policy(o).cpu().numpy()
                obs, _, terminated, truncated, info = env.step(to_command(action, config.max_speed_mps)[0])
                done = terminated or truncated
            scores.append(info["driving_score"])
    finally:
        env.close()
    return float(np.mean(scores)) if scores else float("nan")


# ---- the run ----------------------------------------------------------------------------------------
def batched_observation(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return observation(obs, LIDAR_RANGE_M)


def train(config: Config, out: Path, resume: bool, progress: bool = True) -> None:
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    beams = CameraConfig().lidar_beams
    learner, replay = Learner(config, beams), Replay(config.replay, beams)
    counters: dict[str, Any] = {"env_steps": 0, "updates": 0, "next_eval": config.eval_every,
                                "next_save": config.save_every, "config": asdict(config)}  # fmt: skip
    history: dict[str, list] = {name: [] for name in ("env steps", *CURVES)}
    if resume:
        counters, history = load_state(out, config, learner, replay)
        counters["config"] = asdict(config)  # BOOKKEEPING may have changed
        print(f"resumed at {counters['env_steps']} env steps ({replay.size} transitions in the replay)")
    rng = np.random.default_rng([config.seed, counters["env_steps"]])
    envs = UrbanDriveVectorEnv(config.envs, expert=config.expert if config.with_expert else None,
                               town=config.town, density=config.density, route_length_m=config.route_length_m,
                               observations=OBSERVATIONS, max_speed_mps=config.max_speed_mps)  # fmt: skip
    try:
        run_loop(config, out, envs, learner, replay, rng, counters, history, beams, progress)
    finally:
        envs.close()


def run_loop(config: Config, out: Path, envs: UrbanDriveVectorEnv, learner: Learner, replay: Replay,
             rng: np.random.Generator, counters: dict[str, Any], history: dict[str, list], beams: int,
             progress: bool) -> None:  # fmt: skip
    n = config.envs
    obs, infos = envs.reset(seed=config.seed + counters["env_steps"])
    o = batched_observation(obs)
    just_reset = np.zeros(n, bool)  # envs whose last step ended an episode: this step starts the next one
    returns, finished, imitation, gated, stepped, debt = np.zeros(n), [], [], 0, 0, 0.0
    window_started, figures = time.perf_counter(), {}
    bar = tqdm(total=config.steps, initial=counters["env_steps"], unit="step", disable=not progress)
    while counters["env_steps"] < config.steps:
        action, rl_std = learner.act(o)
        if counters["env_steps"] < config.learning_starts:
            action = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        expert_speed = from_speed(infos["expert"]["command"][:, 0], config.max_speed_mps) if config.with_expert \
            else np.zeros(n, np.float32)  # fmt: skip
        use_expert = gate(config, rl_std, infos)
        action[use_expert, 0] = expert_speed[use_expert]
        next_obs, rewards, terminated, truncated, next_infos = envs.step(to_command(action, config.max_speed_mps))
        next_o = batched_observation(next_obs)
        keep = ~just_reset  # a reset step's action was not driven: no transition
        rows = {**o, **{"next_" + k: v for k, v in next_o.items()}, "action": action, "reward": rewards,
                "terminated": terminated.astype(np.float32), "expert_speed": expert_speed,
                "has_expert": np.full(n, float(config.with_expert), np.float32)}  # fmt: skip
        replay.add({k: np.asarray(v)[keep] for k, v in rows.items()})
        returns[keep] += rewards[keep]
        for i in np.flatnonzero((terminated | truncated) & keep):
            finished.append(returns[i])
            returns[i] = 0.0
        gated, stepped = gated + int(use_expert[keep].sum()), stepped + int(keep.sum())
        just_reset = terminated | truncated
        o, infos = next_o, next_infos
        counters["env_steps"] += n
        bar.update(n)
        if counters["env_steps"] >= config.learning_starts and replay.size >= config.batch_size:
            debt += config.updates_per_step * n
            while debt >= 1:
                figures = learner.update(replay.sample(rng, config.batch_size))
                imitation += [figures["imitation loss"]] if "imitation loss" in figures else []
                counters["updates"] += 1
                debt -= 1
        if counters["env_steps"] >= counters["next_eval"] or counters["env_steps"] >= config.steps:
            rate = stepped / max(1e-9, time.perf_counter() - window_started)
            ds = validation_ds(learner, config) if config.eval_routes else float("nan")
            history["env steps"].append(counters["env_steps"])
            history["episode return"].append(float(np.mean(finished)) if finished else float("nan"))
            history["validation DS"].append(ds)
            history["query rate"].append(gated / max(1, stepped))
            history["imitation loss"].append(float(np.mean(imitation)) if imitation else float("nan"))
            history["env steps/s"].append(rate)
            tqdm.write(f"{counters['env_steps']} env steps: validation DS {ds:.1f}, episode return "
                       f"{history['episode return'][-1]:.2f} ({len(finished)} episodes), query rate "
                       f"{history['query rate'][-1]:.2f}, {rate:.0f} env steps/s, "
                       + ", ".join(f"{k} {v:.3g}" for k, v in figures.items()))  # fmt: skip
            finished, imitation, gated, stepped = [], [], 0, 0
            counters["next_eval"] += config.eval_every
            write_checkpoint(out, learner, config, history, beams)
            write_curves(out, history)
            window_started = time.perf_counter()
        if counters["env_steps"] >= counters["next_save"] or counters["env_steps"] >= config.steps:
            save_state(out, learner, replay, counters, history)
            counters["next_save"] += config.save_every
    bar.close()
    print(f"wrote {out}, its curves {curves_path(out)} and its state {state_dir(out)}/")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="the checkpoint (the policy), written at every evaluation")
    for f in fields(Config):
        flag = "--" + f.name.replace("_", "-")
        choices = GATES if f.name == "gate" else None
        parser.add_argument(flag, type=type(f.default), default=f.default, choices=choices,
                            help=f"{HELP.get(f.name, '')} (default {f.default})".strip())  # fmt: skip
    parser.add_argument("--resume", action="store_true", help="go on from <out>.state/ with the same settings "
                        f"(these may change: {', '.join(sorted(BOOKKEEPING))})")  # fmt: skip
    parser.add_argument("--overwrite", action="store_true", help="replace --out, its curves and its state if "
                        "they are an RLfOLD run's")  # fmt: skip
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        config = Config(**{f.name: getattr(args, f.name) for f in fields(Config)})
        out = Path(args.out)
        if not args.resume:
            claim_output(out, CHECKPOINT, args.overwrite, [])
            claim_output(curves_path(out), PNG, args.overwrite, [], "--out's curves")
            clear_state(out, args.overwrite)
        elif not (state_dir(out) / "learner.pt").is_file():
            raise PribootError(f"{state_dir(out)}/learner.pt: no run to resume there")
        train(config, out, args.resume, progress=not args.no_progress)
    except (ValueError, PribootError) as exc:  # bad settings, a foreign checkpoint or state: one line, exit 2
        parser.exit(2, f"train.py: error: {exc}\n")


if __name__ == "__main__":
    main()
