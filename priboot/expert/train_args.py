"""How the expert is trained: the training arguments and how samples are cut from logs.

Light on purpose (no torch): the command line builds its `train` options from these fields,
their defaults and their `help`, so a default changes here and nowhere else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from logs.errors import PribootError
from priboot.cli_options import option
from priboot.expert.device import DEFAULT_DEVICE, check_device_name
from priboot.scenarios.placement import parse_kinds


@dataclass(frozen=True)
class SampleConfig:
    every: int = 2  # sample every Nth frame (neighbours are near duplicates)
    perturb_fraction: float = 0.5  # share of moving frames that also get a perturbed copy
    lateral_m: float = 1.0
    heading_deg: float = 12.0
    perturbed_weight: float = 0.5
    min_speed_to_perturb_mps: float = 1.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.every < 1:
            raise PribootError(f"sample every must be >= 1, got {self.every}")
        if not 0.0 <= self.perturb_fraction <= 1.0:
            raise PribootError(f"perturb_fraction must lie in [0, 1], got {self.perturb_fraction}")
        if self.lateral_m < 0 or self.heading_deg < 0:
            raise PribootError("perturbation ranges must be >= 0")


@dataclass(frozen=True)
class TrainArgs:
    logs: Path
    out: Path
    preset: str = option("default", "BEV preset: default, default-obstacles (a channel of static obstacles "
                                  "beside), default-wide-pedestrians (people drawn at least 1 m square), "
                                  "roach or priboot")
    epochs: int = option(8, "behaviour-cloning epochs at most")
    rounds: int = option(0, "bootstrapping rounds after it")
    seed: int = option(0, "seed of everything random")
    batch_size: int = option(64, "batch size")
    lr: float = option(1e-3, "learning rate")
    weight_decay: float = 1e-4
    patience: int = 2  # epochs without a better validation loss before stopping
    val_fraction: float = 0.15  # share of logs held out (at least one)
    speed_loss_weight: float = 1.0
    speed_profile: bool = option(False, "an auxiliary head learns the speeds 0.5-2 s ahead (training only)")
    speed_classes: bool = option(False, "the target speed as classes (0 a brake class, 2, 5, ... 17 m/s) plus a "
                                 "residual each, instead of one regression")  # fmt: skip
    stop_point: bool = option(False, "a stop-point head learns how far ahead the car must stand (a stop line, "
                              "a yield, a standing leader), and caps the target speed by the braking that stands "
                              "there")  # fmt: skip
    round_routes: int = option(12, "routes the expert drives per bootstrapping round")
    round_epochs: int = option(3, "epochs per round")
    round_density: str = "regular"
    round_scenarios: str = option("", "scenario kinds (comma-separated, priboot scenarios list) placed on the "
                                   "rounds' routes where they have room")  # fmt: skip
    moment_weight: float = option(1.0, "loss weight of the rounds' samples at rare moments: approaching a stop, "
                                  "a slower leader, a pedestrian; the teacher's speed 1 m/s off the car's; a detour; "
                                  "moving in a scenario's stretch (1: as the rest)")  # fmt: skip
    # 0.5: the floor the shipped checkpoint was trained with (the deployed one, policy.STOP_BELOW_MPS,
    # was raised to 1.0 after that training, measured on it); the README's commands reproduce it
    round_stop_below_mps: float = option(0.5, "the rounds' expert stands below this target speed (the deployed "
                                         "policy's floor is 1.0)")  # fmt: skip
    threads: int = option(2, "torch threads")
    device: str = option(DEFAULT_DEVICE, "where the network trains: cpu, or cuda[:N] where a GPU is (the rounds' "
                         "drives run it on the CPU, as a deployed expert does)")  # fmt: skip
    render_workers: int = 2
    sample: SampleConfig = field(default_factory=SampleConfig)
    resume: bool = False  # go on from `<out>.state/` (priboot.expert.resume)

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "round_routes", "round_epochs", "threads", "render_workers"):
            if getattr(self, name) < 1:
                raise PribootError(f"{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        check_device_name(self.device)
        if self.rounds < 0:
            raise PribootError(f"rounds must be >= 0, got {self.rounds}")
        if self.round_scenarios:
            parse_kinds(self.round_scenarios)  # a one-line error naming an unknown kind
        if not 0.0 <= self.round_stop_below_mps <= 5.0:
            raise PribootError(f"round-stop-below-mps must lie in [0, 5], got {self.round_stop_below_mps}")
        if not 0.0 < self.moment_weight < 1e3:
            raise PribootError(f"moment-weight must lie in (0, 1000), got {self.moment_weight}")
        if not 0.0 < self.val_fraction < 1.0:
            raise PribootError(f"val-fraction must lie in (0, 1), got {self.val_fraction}")
