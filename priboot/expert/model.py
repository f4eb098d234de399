"""The expert network: a compact CNN on the BEV plus a measurement encoder, predicting the
path's lateral offsets from the route's centre line and a target speed.

    BEV (C, H, W) /255 -> 4x4 stride-4 stem (patchify) -> three 3x3 stride-2 conv blocks
      (BatchNorm, ReLU) -> flatten -> 256
    measurements (31,) -> 64
    concat -> 256 -> path offsets (K,) in metres (+ left of the centre line, at
      priboot.expert.path's PATH_DISTANCES_M) and target speed (m/s)
            [-> speed profile (P,) m/s: training only, an auxiliary head (speed_profile_points)]
            [-> stop point: whether the car must stand within samples.STOP_RANGE_M, and where
                (stop_point); the target speed is then at most the one that stands there]

The policy composes the offsets with the route's centre line (carried in the measurements)
into the path it steers along (priboot.expert.path), so the network cannot cut a corner by
mistake: a zero offset is the centre line itself.

With the `default` preset (16 x 144 x 144) it has about 1.0 M parameters, costs about 30 M
multiply-adds a sample, and trains at about 290-300 samples/s on 2 CPU cores, channels-last (BENCHMARKS.md).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from logs.errors import PribootError
from priboot.expert.features import LAYOUT
from priboot.expert.samples import STOP_LABEL_MOVING_MPS, TARGET_SPEED_AHEAD_S

OFFSET_SCALE_M = 1.0  # outputs are learned in these units
SPEED_SCALE_MPS = 10.0
# The target speed as classes plus a residual (TransFuser++'s 0/2/5/8 m/s, on to this project's
# 50-70 km/h): class 0 is the brake class, a target below STOP_CLASS_BELOW_MPS. A regression of a
# target that is zero only for a moment averages the stop away; a class says it.
SPEED_CLASSES_MPS = (0.0, 2.0, 5.0, 8.0, 11.0, 14.0, 17.0)
STOP_CLASS_BELOW_MPS = 1.0  # the policy's STOP_BELOW_MPS: what it drives as a stop anyway
STOP_POINT_SCALE_M = 10.0
STOP_POINT_STAND_M = 0.3  # a stop point this near: stand now
MAX_SPREAD_HEADS = 16
MAX_SPREAD_HIDDEN = 512
SPREAD_INPUTS = ("fused", "trunk")


@dataclass(frozen=True)
class ModelConfig:
    channels: int
    height_px: int
    width_px: int
    measurement_size: int
    path_points: int
    widths: tuple[int, ...] = (32, 64, 96, 128)
    hidden: int = 256
    measurement_hidden: int = 64
    # > 0: an auxiliary head learns the speeds at priboot.expert.samples' SPEED_PROFILE_TIMES_S
    # (training only; what drives is the target-speed head). 0 in checkpoints from before it.
    speed_profile_points: int = 0
    # True: the target speed as SPEED_CLASSES_MPS plus a residual each (a brake class), not one
    # regression; False in checkpoints from before it
    speed_classes: bool = False
    # True: a stop-point head (the distance to where the car must stand, if it must within
    # STOP_RANGE_M); the target speed is capped by the braking that stands there
    # (cap_at_stop_point). False in checkpoints from before it
    stop_point: bool = False
    # How sure the stop-point head must be that the car must stand before its point caps the
    # speed. Below one half it calls a stand earlier, at the price of braking for some that the
    # teacher drove through (a decode setting: the weights are the same)
    stop_call_probability: float = 0.5
    # > 0: that many spread heads, each a (path offsets, target speed) head of its own on the
    # same features, fitted after training with the network frozen (priboot.expert.spread). Their
    # disagreement is the network's uncertainty; what drives stays the driving heads' output.
    spread_heads: int = 0
    # What the spread heads read: "fused", the features the driving heads read; or "trunk", the
    # conv trunk's flattened map with the measurements' encoding (before the layers that make
    # familiar-looking features of unfamiliar maps). spread_hidden > 0: each head has a hidden
    # layer of that width (heads that start apart and stay apart where no sample pulls them
    # together); 0: each head is linear, as in checkpoints from before these fields.
    spread_input: str = "fused"
    spread_hidden: int = 0

    def __post_init__(self) -> None:
        if min(self.channels, self.height_px, self.width_px, self.measurement_size, self.path_points) < 1:
            raise PribootError(f"model config sizes must be positive: {self}")
        if self.speed_profile_points < 0:
            raise PribootError(f"model config speed_profile_points must be >= 0, got {self.speed_profile_points}")
        if len(self.widths) < 2:
            raise PribootError("model config needs at least two conv widths")
        if not 0 <= self.spread_heads <= MAX_SPREAD_HEADS:
            raise PribootError(f"model config spread_heads must be 0..{MAX_SPREAD_HEADS}, got {self.spread_heads}")
        if self.spread_input not in SPREAD_INPUTS:
            raise PribootError(f"model config spread_input must be one of {', '.join(SPREAD_INPUTS)}, "
                               f"got {self.spread_input!r}")  # fmt: skip
        if not 0 <= self.spread_hidden <= MAX_SPREAD_HIDDEN:
            raise PribootError(f"model config spread_hidden must be 0..{MAX_SPREAD_HIDDEN}, got {self.spread_hidden}")
        if not 0.0 < self.stop_call_probability < 1.0:
            p = self.stop_call_probability
            raise PribootError(f"model config stop_call_probability must be within (0, 1), got {p}")

    def to_dict(self) -> dict:
        return {**asdict(self), "widths": list(self.widths)}

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        try:
            return cls(**{**data, "widths": tuple(data["widths"])})
        except (TypeError, KeyError) as exc:
            raise PribootError(f"model config is malformed: {exc}") from None


def check_inputs(c: ModelConfig, bev_shape: tuple[int, ...], measurement_shape: tuple[int, ...]) -> None:
    """A clear error for a batch the network cannot take (every runtime checks the same)."""
    if len(bev_shape) != 4 or tuple(bev_shape[1:]) != (c.channels, c.height_px, c.width_px):
        raise PribootError(f"BEV batch must be (B, {c.channels}, {c.height_px}, {c.width_px}), got {bev_shape}")
    if len(measurement_shape) != 2 or measurement_shape[1] != c.measurement_size:
        raise PribootError(f"measurements must be (B, {c.measurement_size}), got {measurement_shape}")
    if bev_shape[0] != measurement_shape[0]:
        raise PribootError(f"BEV batch of {bev_shape[0]} but {measurement_shape[0]} measurement rows")


def _block(c_in: int, c_out: int, kernel: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride, padding=(kernel - 1) // 2 if stride < kernel else 0, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class ExpertNet(nn.Module):
    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.config = config
        w = config.widths
        layers = [_block(config.channels, w[0], 4, 4)]
        layers += [_block(a, b, 3, 2) for a, b in zip(w[:-1], w[1:], strict=True)]
        self.trunk = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.trunk(torch.zeros(1, config.channels, config.height_px, config.width_px)).numel()
        self.bev_head = nn.Sequential(nn.Flatten(), nn.Linear(flat, config.hidden), nn.ReLU(inplace=True))
        self.measurement_encoder = nn.Sequential(
            nn.Linear(config.measurement_size, config.measurement_hidden), nn.ReLU(inplace=True)
        )
        self.fuse = nn.Sequential(
            nn.Linear(config.hidden + config.measurement_hidden, config.hidden), nn.ReLU(inplace=True)
        )
        self.path_head = nn.Linear(config.hidden, config.path_points)
        classes = len(SPEED_CLASSES_MPS)
        self.speed_head = nn.Linear(config.hidden, 2 * classes if config.speed_classes else 1)
        self.register_buffer("speed_centres_mps", torch.tensor(SPEED_CLASSES_MPS), persistent=False)
        if config.speed_profile_points:
            self.speed_profile_head = nn.Linear(config.hidden, config.speed_profile_points)
        if config.stop_point:
            self.stop_head = nn.Linear(config.hidden, 2)
        if config.spread_heads:
            k, size = config.spread_heads, config.path_points + 1
            read = config.hidden if config.spread_input == "fused" else flat + config.measurement_hidden
            if config.spread_hidden:
                self.spread_bank = HeadBank(k, read, config.spread_hidden, size)
            else:
                self.spread_head = nn.Linear(read, k * size)

    def _encode(self, bev_u8: torch.Tensor, measurements: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the fused features (B, hidden) the driving heads read, the spread heads' input)."""
        check_inputs(self.config, tuple(bev_u8.shape), tuple(measurements.shape))
        mapped = self.trunk(bev_u8.float().div_(255.0))
        encoded = self.measurement_encoder(measurements)
        h = self.fuse(torch.cat([self.bev_head(mapped), encoded], dim=1))
        if self.config.spread_input == "trunk":
            return h, torch.cat([mapped.flatten(1), encoded], dim=1)
        return h, h

    def features(self, bev_u8: torch.Tensor, measurements: torch.Tensor) -> torch.Tensor:
        """The fused features (B, hidden) every driving head reads."""
        return self._encode(bev_u8, measurements)[0]

    def spread_features(self, bev_u8: torch.Tensor, measurements: torch.Tensor) -> torch.Tensor:
        """What the spread heads read (ModelConfig.spread_input)."""
        return self._encode(bev_u8, measurements)[1]

    def spread_parameters(self) -> list[nn.Parameter]:
        return list((self.spread_bank if self.config.spread_hidden else self.spread_head).parameters())

    def forward(self, bev_u8: torch.Tensor, measurements: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """bev_u8: (B, C, H, W) uint8; measurements: (B, M) float32. Returns the path's lateral
        offsets (B, K) m and the target speed (B,) m/s; with spread heads also their spread (B, 2):
        the standard deviation over the heads of the target speed (m/s) and of the path's offsets
        (m, the mean over its points)."""
        h, spread_in = self._encode(bev_u8, measurements)
        offsets, speed = self._driving_heads(h)
        if self.config.stop_point:
            logit, stop_m = self._stop_outputs(h)
            speed = cap_at_stop_point(speed, logit - self._stop_call_logit, stop_m, LAYOUT.speeds_mps(measurements))
        if self.config.spread_heads:
            offsets_k, speed_k = self.spread_outputs(spread_in)
            return offsets, speed, torch.stack([speed_k.std(dim=1), offsets_k.std(dim=1).mean(dim=1)], dim=1)
        return offsets, speed

    def spread_outputs(self, spread_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each spread head's path offsets (B, heads, K) m and target speed (B, heads) m/s, from
        what they read (spread_features)."""
        c = self.config
        out = self.spread_bank(spread_in) if c.spread_hidden else self.spread_head(spread_in)
        out = out.reshape(-1, c.spread_heads, c.path_points + 1)
        return out[..., :-1] * OFFSET_SCALE_M, out[..., -1] * SPEED_SCALE_MPS

    @property
    def _stop_call_logit(self) -> float:
        p = self.config.stop_call_probability
        return math.log(p / (1.0 - p))

    def _stop_outputs(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the logit that the car must stand within STOP_RANGE_M (B,), where, m ahead (B,))."""
        out = self.stop_head(h)
        return out[:, 0], out[:, 1] * STOP_POINT_SCALE_M

    def _driving_heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        speed = self.speed_head(h)
        if self.config.speed_classes:
            return self.path_head(h) * OFFSET_SCALE_M, decode_speed_classes(*self._class_outputs(speed),
                                                                            self.speed_centres_mps)  # fmt: skip
        return self.path_head(h) * OFFSET_SCALE_M, speed.squeeze(1) * SPEED_SCALE_MPS

    def _class_outputs(self, speed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(class logits (B, K), each class's residual (B, K) m/s) of the speed head."""
        k = len(SPEED_CLASSES_MPS)
        return speed[:, :k], speed[:, k:] * (0.1 * SPEED_SCALE_MPS)

    def forward_training(
        self, bev_u8: torch.Tensor, measurements: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, tuple[torch.Tensor, torch.Tensor] | None,
               tuple[torch.Tensor, torch.Tensor] | None]:  # fmt: skip
        """The path offsets and the speed head's target speed (uncapped by a stop point), the
        auxiliary speed profile (B, P) m/s (None without its head), for a classes head its
        logits and residuals (`_class_outputs`; None otherwise), and for a stop-point head its
        logit and distance (`_stop_outputs`; None otherwise)."""
        h = self.features(bev_u8, measurements)
        profile = self.speed_profile_head(h) * SPEED_SCALE_MPS if self.config.speed_profile_points else None
        classes = self._class_outputs(self.speed_head(h)) if self.config.speed_classes else None
        stop = self._stop_outputs(h) if self.config.stop_point else None
        return *self._driving_heads(h), profile, classes, stop


class HeadBank(nn.Module):
    """K independent heads of one hidden layer each, evaluated together: (B, in) -> (B, K, out).
    Each head starts from its own draw of PyTorch's Linear initialisation."""

    def __init__(self, heads: int, in_size: int, hidden: int, out_size: int) -> None:
        super().__init__()
        self.w1 = nn.Parameter(torch.empty(heads, in_size, hidden))
        self.b1 = nn.Parameter(torch.empty(heads, hidden))
        self.w2 = nn.Parameter(torch.empty(heads, hidden, out_size))
        self.b2 = nn.Parameter(torch.empty(heads, out_size))
        with torch.no_grad():
            for w, b in ((self.w1, self.b1), (self.w2, self.b2)):
                bound = 1.0 / math.sqrt(w.shape[1])
                w.uniform_(-bound, bound)
                b.uniform_(-bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        k, in_size, hidden = self.w1.shape
        h = torch.relu((x @ self.w1.transpose(0, 1).reshape(in_size, k * hidden)).view(-1, k, hidden) + self.b1)
        return torch.matmul(h.transpose(0, 1), self.w2).transpose(0, 1) + self.b2  # (B, K, out)


def decode_speed_classes(logits: torch.Tensor, residuals: torch.Tensor, centres_mps: torch.Tensor) -> torch.Tensor:
    """The target speed (B,) m/s of a classes head: 0 where the brake class is at least as likely
    as all others together, else the moving classes' centres plus residuals, blended by their
    probabilities (a blend over the brake class too would average the stop away again)."""
    p = torch.softmax(logits, dim=1)
    moving = p[:, 1:]
    speed = (moving * (centres_mps[1:] + residuals[:, 1:])).sum(dim=1) / moving.sum(dim=1).clamp_min(1e-6)
    return torch.where(p[:, 0] >= 0.5, torch.zeros_like(speed), speed.clamp_min(0.0))


def cap_at_stop_point(
    target_mps: torch.Tensor, stop_logit: torch.Tensor, stop_m: torch.Tensor, speed_mps: torch.Tensor
) -> torch.Tensor:
    """The target speed no higher than the one TARGET_SPEED_AHEAD_S into a steady braking that
    stands at the stop point (the labeller's law: the speed a second ahead), where the head says
    the car must stand (logit > 0) and the car is moving (a standing car's stop point is not
    learned: when to go is the target speed's business)."""
    v = speed_mps.clamp_min(0.0)
    room = (stop_m - STOP_POINT_STAND_M).clamp_min(1e-3)
    braking = (v - v * v / (2.0 * room) * TARGET_SPEED_AHEAD_S).clamp_min(0.0)
    braking = torch.where(stop_m <= STOP_POINT_STAND_M, torch.zeros_like(braking), braking)
    applies = (stop_logit > 0.0) & (v > STOP_LABEL_MOVING_MPS)
    return torch.where(applies, torch.minimum(target_mps, braking), target_mps)


def speed_class_targets(target_mps: torch.Tensor, centres_mps: torch.Tensor) -> torch.Tensor:
    """(B,) the class of each target speed: the brake class below STOP_CLASS_BELOW_MPS, else the
    nearest moving centre."""
    nearest = (target_mps[:, None] - centres_mps[None, 1:]).abs().argmin(dim=1) + 1
    return torch.where(target_mps < STOP_CLASS_BELOW_MPS, torch.zeros_like(nearest), nearest)


def for_inference(model: ExpertNet) -> ExpertNet:
    """An eval-mode copy that computes the same function faster on CPU (about 8 % at batch 1,
    measured): each BatchNorm folded into its convolution, weights in channels-last layout.
    Outputs agree with the original to float rounding (~1e-6)."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    fast = copy.deepcopy(model).eval()
    for block in fast.trunk:
        block[0] = fuse_conv_bn_eval(block[0], block[1])
        block[1] = nn.Identity()
    return fast.to(memory_format=torch.channels_last)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def multiply_adds_per_sample(model: ExpertNet) -> int:
    """Multiply-adds of one forward pass (conv and linear layers)."""
    total = 0
    hooks = []

    def conv_hook(module: nn.Conv2d, _inp: tuple, out: torch.Tensor) -> None:
        nonlocal total
        k = module.kernel_size[0] * module.kernel_size[1] * module.in_channels // module.groups
        total += out.numel() * k

    def linear_hook(module: nn.Linear, _inp: tuple, out: torch.Tensor) -> None:
        nonlocal total
        total += out.numel() * module.in_features

    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            hooks.append(m.register_forward_hook(linear_hook))
    c = model.config
    was_training = model.training
    model.eval()
    with torch.no_grad():
        model(
            torch.zeros(1, c.channels, c.height_px, c.width_px, dtype=torch.uint8), torch.zeros(1, c.measurement_size)
        )
    model.train(was_training)
    for h in hooks:
        h.remove()
    return total
