"""The RLfOLD learner's policy: what it sees, its network, and the agent that drives it.

    priboot benchmark --agent examples/rlfold/agent.py:RLfOLD --agent-config rl.pt --suite standard --out b

What it sees is never privileged (the Frame's state goes only through the sensors a car has):
  - the range scan (360 beams, metres; priboot.camera.lidar), scaled to 0..1 of its range;
  - the semantic camera's labels at a coarse 32 x 64, one-hot: the range scan cannot see a
    traffic light or a stop sign, the camera can;
  - the measurements (speed, steering, acceleration, the route's centre line ahead and the
    navigation command, as a leaderboard agent gets its GPS route).
What it says: a normalised action in [-1, 1]^2, (target speed, steer); target speed =
(a + 1) / 2 x max_speed_mps, and the car's speed loop tracks it (the env's `speed_steer` action).

The speed half of the actor has RLfOLD's two deviations: `log_std` (SAC's exploration, of a
tanh-Gaussian) and `il_std` (a truncated normal on [-1, 1] about the same mean, that the imitation
loss fits to the expert's target speed). train.py trains it; this file only drives it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from priboot.camera.config import CameraConfig, Semantic
from priboot.camera.lidar import RangeScanner
from priboot.camera.render import SemanticCamera
from priboot.expert.features import MEASUREMENT_SIZE, measurements
from priboot.sim.vehicle import EgoDriver, SpeedSteer

KIND = "priboot.rlfold"  # in every checkpoint train.py writes: what a checkpoint of another kind lacks
CLASSES = len(Semantic)
LABELS_SHAPE = (32, 64)  # the camera's 128 x 256 labels, every 4th pixel
OBSERVATIONS = ("camera", "lidar", "measurements")  # what the env gives the learner
LOG_STD_RANGE = (-20.0, 2.0)  # SAC's exploration deviation, pre-tanh (RLfOLD's clamp)
MIN_IL_STD = 0.1  # the imitation deviation is 0.1 + 2 sigmoid(x / 2): 0.1 .. 2.1
DEFAULT_MAX_SPEED_MPS = 15.0  # above any urban limit here (50 km/h), well below the car's top speed


def coarse(labels: np.ndarray) -> np.ndarray:
    """(..., 128, 256) labels -> (..., 32, 64)."""
    step_y, step_x = labels.shape[-2] // LABELS_SHAPE[0], labels.shape[-1] // LABELS_SHAPE[1]
    return np.ascontiguousarray(labels[..., ::step_y, ::step_x][..., : LABELS_SHAPE[0], : LABELS_SHAPE[1]])


def observation(obs: dict[str, np.ndarray], lidar_range_m: float) -> dict[str, np.ndarray]:
    """The env's (batched) observation as the networks take it."""
    return {"labels": coarse(obs["camera"]), "scan": (obs["lidar"] / lidar_range_m).astype(np.float16),
            "measurements": obs["measurements"].astype(np.float32)}  # fmt: skip


class Encoder(nn.Module):
    """Coarse labels, range scan and measurements -> a feature vector."""

    def __init__(self, beams: int, features: int = 256) -> None:
        super().__init__()
        self.camera = nn.Sequential(
            nn.Conv2d(CLASSES, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d((2, 4)), nn.Flatten(),
        )  # fmt: skip
        self.scan = nn.Sequential(nn.Linear(beams, 128), nn.ReLU())
        self.out = nn.Sequential(nn.Linear(64 * 8 + 128 + MEASUREMENT_SIZE, features), nn.ReLU())

    def forward(self, o: dict[str, torch.Tensor]) -> torch.Tensor:
        x = F.one_hot(o["labels"].long(), CLASSES).permute(0, 3, 1, 2).float()
        return self.out(torch.cat([self.camera(x), self.scan(o["scan"].float()), o["measurements"]], dim=1))


class Actor(nn.Module):
    """Heads on the encoder's (detached) features: the mean action in [-1, 1]^2, SAC's log_std
    (pre-tanh) for both halves, and the speed's imitation deviation."""

    def __init__(self, features: int = 256, hidden: int = 256) -> None:
        super().__init__()
        self.base = nn.Sequential(nn.Linear(features, hidden), nn.LayerNorm(hidden), nn.ReLU(),
                                  nn.Linear(hidden, hidden), nn.LayerNorm(hidden), nn.ReLU())  # fmt: skip
        self.mean, self.log_std, self.il_std = nn.Linear(hidden, 2), nn.Linear(hidden, 2), nn.Linear(hidden, 1)

    def forward(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.base(state)
        il_std = 2 * torch.sigmoid(self.il_std(x)[:, 0] / 2) + MIN_IL_STD
        return torch.tanh(self.mean(x)), self.log_std(x).clamp(*LOG_STD_RANGE), il_std

    def sample(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A sampled action in [-1, 1]^2 (tanh of a Gaussian about the mean), its log-probability,
        and the Gaussian's deviations (what RLfOLD's gate reads)."""
        mean, log_std, _ = self(state)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        action = torch.tanh(u)
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(1)
        log_prob = log_prob - torch.log(1 - action.pow(2) + 1e-6).sum(1)  # the tanh's change of variables
        return action, log_prob, std


class Policy(nn.Module):
    """What drives: the encoder and the actor. Its action is the actor's mean (as RLfOLD evaluates)."""

    def __init__(self, beams: int) -> None:
        super().__init__()
        self.encoder, self.actor = Encoder(beams), Actor()

    def forward(self, o: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.actor(self.encoder(o))[0]


def to_command(action: np.ndarray, max_speed_mps: float) -> np.ndarray:
    """(B, 2) normalised actions -> the env's speed_steer actions [target speed m/s, steer]."""
    command = np.asarray(action, np.float32).copy()
    command[:, 0] = (np.clip(command[:, 0], -1, 1) + 1) / 2 * max_speed_mps
    return command


def from_speed(speed_mps: np.ndarray, max_speed_mps: float) -> np.ndarray:
    """Target speeds (m/s) -> the speed half of a normalised action."""
    return np.clip(2 * np.asarray(speed_mps, np.float32) / max_speed_mps - 1, -1, 1)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A checkpoint train.py wrote, or a ValueError of one line naming the file."""
    try:
        checkpoint = torch.load(path, weights_only=True, map_location="cpu")
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except Exception:  # noqa: BLE001 - torch raises many kinds for a file it did not write
        raise ValueError(f"{path}: not an RLfOLD checkpoint (not a file torch.save wrote)") from None
    if not isinstance(checkpoint, dict) or checkpoint.get("kind") != KIND:
        raise ValueError(f"{path}: not an RLfOLD checkpoint (a checkpoint of another kind: no kind {KIND!r})")
    return checkpoint


def load_policy(checkpoint: dict[str, Any]) -> Policy:
    policy = Policy(int(checkpoint["config"]["beams"]))
    policy.load_state_dict(checkpoint["policy"])
    return policy.eval()


class RLfOLD:
    """`--agent examples/rlfold/agent.py:RLfOLD --agent-config CKPT`: the actor's mean action."""

    driver = EgoDriver.EXTERNAL
    sensors = ("user.camera.semantic", "user.lidar", "user.speedometer", "user.route")

    def __init__(self) -> None:
        self.policy: Policy | None = None
        self.cameras: dict[str, tuple[SemanticCamera, RangeScanner]] = {}

    def setup(self, config_path: str | None) -> None:
        if not config_path:
            raise ValueError("the RLfOLD agent needs its checkpoint: --agent-config CKPT")
        torch.set_num_threads(1)
        checkpoint = load_checkpoint(config_path)
        self.policy, self.max_speed_mps = load_policy(checkpoint), float(checkpoint["config"]["max_speed_mps"])
        self.camera_config = CameraConfig()

    def reset(self, town, path) -> None:  # noqa: ANN001 - a Town and a RoutePath
        if town.network_hash not in self.cameras:
            self.cameras[town.network_hash] = (SemanticCamera(town, self.camera_config),
                                               RangeScanner(town, self.camera_config))  # fmt: skip
        (self.camera, self.scanner), self.path = self.cameras[town.network_hash], path

    def act(self, frame) -> SpeedSteer:  # noqa: ANN001 - a Frame
        assert self.policy is not None
        obs = {"camera": self.camera.render(frame).labels[None], "lidar": self.scanner.scan(frame)[None],
               "measurements": measurements(frame, self.path)[None]}  # fmt: skip
        o = {k: torch.from_numpy(v) for k, v in observation(obs, self.camera_config.lidar_range_m).items()}
        with torch.no_grad():
            action = self.policy(o).numpy()
        speed, steer = to_command(action, self.max_speed_mps)[0]
        return SpeedSteer(float(speed), float(steer))
