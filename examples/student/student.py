"""A student that drives from the semantic camera alone, taught by priboot's expert: behaviour
cloning on a generated dataset, then DAgger rounds in which the student drives and the expert
labels the states it visits (LBC's and Roach's recipe). One file, read top to bottom.

    # 1. a dataset: the expert drives, every stored frame has the camera, measurements, the label
    priboot generate examples/student/expert-data.toml
    # 2. behaviour cloning
    python examples/student/student.py train --data student-data/expert --out student.pt --epochs 6
    # 3. a DAgger round: the student drives, the expert labels (generate stores its label beside
    #    whatever drives), then train again on everything
    priboot generate examples/student/dagger-data.toml --agent-config student.pt
    python examples/student/student.py train --data student-data/expert,student-data/dagger1 --out student1.pt \
        --init student.pt --epochs 3
    # 4. the closed loop, beside the expert
    priboot benchmark --agent examples/student/student.py:Student --agent-config student1.pt --suite standard --out b
    # 5. more rounds on new routes: generate ... --agent-config student1.pt --seeds 3 --out student-data/dagger2

Every `train` writes <checkpoint>.curves.png beside its checkpoint (`curves CKPT` draws it again).

What it sees (never the Frame's privileged state): the camera's semantic labels, halved to
64 x 128 and one-hot, and the measurements (speed, steering, acceleration, the route's centre
line ahead and the navigation command, as a leaderboard agent gets its GPS route). What it says:
the expert's path (its 10 points 1.5-15 m ahead, as offsets from the route's centre line) and
its target speed; the expert's own controllers turn them into a command.
"""

from __future__ import annotations

import argparse
import io
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from datagen.dataset import GeneratedDataset
from logs.atomic import write_atomically
from logs.errors import PribootError
from logs.outputs import PNG, claim_output, torch_file_kind
from priboot.camera.config import Semantic
from priboot.camera.render import SemanticCamera
from priboot.expert.curves import curves_picture
from priboot.expert.device import torch_device
from priboot.expert.features import LAYOUT, MEASUREMENT_SIZE, measurements
from priboot.expert.path import PATH_POINTS
from priboot.expert.policy import LOOKAHEAD_S, STOP_BELOW_MPS, steer_along_path
from priboot.report.png import write_png
from priboot.sim.vehicle import EgoDriver, SpeedSteer, VehicleParams

CLASSES = len(Semantic)
DOWNSAMPLE = 2  # 256 x 128 labels -> 128 x 64
SPEED_WEIGHT = 0.5  # the loss: L1 of the path (m) + this x L1 of the target speed (m/s)


# ---- the network -------------------------------------------------------------------------------
class StudentNet(nn.Module):
    """One-hot labels (CLASSES, 64, 128) and measurements -> path offsets (K, 2) m, target speed."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(CLASSES, 32, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(64, 96, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(96, 128, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d((2, 4)), nn.Flatten(),
        )  # fmt: skip
        self.head = nn.Sequential(
            nn.Linear(128 * 8 + MEASUREMENT_SIZE, 256), nn.ReLU(), nn.Linear(256, 2 * PATH_POINTS + 1)
        )

    def forward(self, labels: torch.Tensor, measurement: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = F.one_hot(labels.long(), CLASSES).permute(0, 3, 1, 2).float()
        out = self.head(torch.cat([self.conv(x), measurement], dim=1))
        return out[:, :-1].reshape(-1, PATH_POINTS, 2), out[:, -1]


def small(labels: np.ndarray) -> np.ndarray:
    return labels[::DOWNSAMPLE, ::DOWNSAMPLE]


# ---- data: what generate stored ----------------------------------------------------------------
def load(dirs: list[str]) -> dict[str, np.ndarray]:
    """Every stored frame of the datasets: labels, measurements and the expert's label (its path
    as offsets from the route points the measurements carry, and its target speed)."""
    labels, meas, offsets, speeds = [], [], [], []
    for d in dirs:
        data = GeneratedDataset(d, fields=["camera_labels", "measurements", "expert"])
        for i in range(len(data)):
            s = data[i]
            route = LAYOUT.route_points(s["measurements"])[1:]  # the centre line at 1.5 ... 15 m
            labels.append(small(s["camera_labels"]))
            meas.append(s["measurements"])
            offsets.append(np.asarray(s["expert"]["waypoints_m"], np.float32) - route)
            speeds.append(s["expert"]["target_speed_mps"])
    return {"labels": np.stack(labels), "measurements": np.stack(meas).astype(np.float32),
            "offsets": np.stack(offsets).astype(np.float32), "speed": np.array(speeds, np.float32)}  # fmt: skip


# ---- training ----------------------------------------------------------------------------------
def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint `train` wrote, or a ValueError of one line naming the file."""
    try:
        checkpoint = torch.load(path, weights_only=True)
        if not isinstance(checkpoint, dict) or "model" not in checkpoint:
            raise ValueError("no 'model' in it")
    except OSError as exc:
        raise ValueError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds for a file it did not write
        why = str(exc) if isinstance(exc, ValueError) else "not a file torch.save wrote"
        raise ValueError(f"{path}: not a student checkpoint ({why})") from None
    return checkpoint


CHECKPOINT = torch_file_kind("a student checkpoint", load_checkpoint)  # what --overwrite may replace


def curves_path(checkpoint: Path) -> Path:
    return checkpoint.with_name(f"{checkpoint.stem}.curves.png")


def train(args: argparse.Namespace) -> None:
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    device = torch_device(args.device)  # a GPU that is not here fails before the data loads
    start = load_checkpoint(args.init) if args.init else None  # a bad one fails before the data loads
    data = load(args.data.split(","))
    n = len(data["speed"])
    order = np.random.default_rng(args.seed).permutation(n)
    val, fit = order[: max(1, n // 10)], order[max(1, n // 10) :]
    tensors = {k: torch.from_numpy(v).to(device) for k, v in data.items()}  # all of it: ~3 KB a sample
    model = StudentNet()
    history: dict[str, list] = {"train loss": [], "validation loss": [], "path L1 (cm)": [], "speed L1 (m/s)": [],
                                "stages": []}  # fmt: skip
    if start is not None:
        model.load_state_dict(start["model"])
        history = start.get("history", history)  # a DAgger round's curves go on from the offline stage's
    stage = f"round {len(history['stages'])}" if history["stages"] else "offline"
    history["stages"].append([len(history["validation loss"]), f"{stage}: {n} samples"])
    model.to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=args.lr)

    def loss_of(rows: np.ndarray) -> tuple[torch.Tensor, float, float]:
        idx = torch.from_numpy(rows).to(device)
        offsets, speed = model(tensors["labels"][idx], tensors["measurements"][idx])
        path_l1 = (offsets - tensors["offsets"][idx]).abs().mean()
        speed_l1 = (speed - tensors["speed"][idx]).abs().mean()
        return path_l1 + SPEED_WEIGHT * speed_l1, path_l1.item(), speed_l1.item()

    print(f"{n} samples ({len(fit)} to fit, {len(val)} held out) from {args.data}")
    for epoch in range(1, args.epochs + 1):
        started = time.perf_counter()
        model.train()
        shuffled = np.random.default_rng(args.seed + epoch).permutation(fit)
        fit_losses = []
        for b in range(0, len(shuffled), args.batch_size):
            loss, _, _ = loss_of(shuffled[b : b + args.batch_size])
            fit_losses.append(loss.item())
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        model.eval()
        with torch.no_grad():
            val_loss, path_l1, speed_l1 = loss_of(val)
        print(f"epoch {epoch}: validation loss {float(val_loss):.3f} (path L1 {path_l1:.3f} m, speed L1 "
              f"{speed_l1:.3f} m/s), {len(fit) / (time.perf_counter() - started):.0f} samples/s")  # fmt: skip
        history["train loss"].append(float(np.mean(fit_losses)))
        history["validation loss"].append(float(val_loss))
        history["path L1 (cm)"].append(100 * path_l1)  # centimetres: on the losses' scale in one picture
        history["speed L1 (m/s)"].append(speed_l1)
    out = Path(args.out)
    buffer = io.BytesIO()
    weights = {k: v.cpu() for k, v in model.state_dict().items()}  # loads where no GPU is
    torch.save({"model": weights, "samples": n, "data": args.data, "history": history}, buffer)
    write_atomically(out, buffer.getvalue())  # whole, then renamed: a cut-off run leaves no half file
    curves = write_curves(history, out)
    print(f"wrote {out} and its training curves {curves}")


def write_curves(history: dict[str, list], checkpoint: Path) -> Path:
    """<checkpoint>.curves.png: the held-out losses over every epoch so far, one marker per stage
    (the offline stage, then each DAgger round), since each held-out set is that stage's data."""
    series = {k: v for k, v in history.items() if k != "stages"}
    markers = [(int(epoch), label) for epoch, label in history["stages"]]
    title = f"{checkpoint.name}: losses per epoch (validation: held-out frames of each stage's data)"
    picture = curves_picture(series, title, markers)
    path = curves_path(checkpoint)
    write_png(path, picture)
    return path


# ---- the agent: what priboot drive / benchmark / generate run ----------------------------------
class Student:
    """`--agent examples/student/student.py:Student --agent-config student.pt`."""

    driver = EgoDriver.EXTERNAL
    sensors = ("user.camera.semantic", "user.speedometer", "user.route")

    def __init__(self) -> None:
        self.model: StudentNet | None = None
        self.vehicle = VehicleParams()
        self.cameras: dict[str, SemanticCamera] = {}

    def setup(self, config_path: str | None) -> None:
        checkpoint = Path(config_path) if config_path else Path(__file__).with_name("student.pt")
        torch.set_num_threads(1)
        self.model = StudentNet()
        self.model.load_state_dict(load_checkpoint(checkpoint)["model"])
        self.model.eval()

    def reset(self, town, path) -> None:  # noqa: ANN001 - a Town and a RoutePath
        if town.network_hash not in self.cameras:
            self.cameras[town.network_hash] = SemanticCamera(town)
        self.camera, self.path = self.cameras[town.network_hash], path

    def act(self, frame) -> SpeedSteer:  # noqa: ANN001 - a Frame
        labels = small(self.camera.render(frame).labels)
        meas = measurements(frame, self.path)
        with torch.no_grad():
            offsets, speed = self.model(torch.from_numpy(np.ascontiguousarray(labels))[None],
                                        torch.from_numpy(meas)[None])  # fmt: skip
        path = LAYOUT.route_points(meas)[1:] + offsets[0].numpy()
        target = min(max(0.0, float(speed[0])), self.vehicle.max_speed_mps)
        target = 0.0 if target < STOP_BELOW_MPS else target
        steer = steer_along_path(path, LAYOUT.speed_mps(meas), self.vehicle, LOOKAHEAD_S)
        return SpeedSteer(target, steer)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="behaviour cloning on generated datasets (comma-separated)")
    t.add_argument("--data", required=True)
    t.add_argument("--out", required=True)
    t.add_argument("--init", default=None, help="start from this student checkpoint (a DAgger round)")
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--batch-size", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--device", default="cpu", help="where it trains: cpu (default), or cuda[:N] where a GPU is")
    t.add_argument("--overwrite", action="store_true",
                   help="replace --out and its curves picture if they exist (only a student checkpoint and a PNG)")
    c = sub.add_parser("curves", help="draw a checkpoint's training curves again: <checkpoint>.curves.png")
    c.add_argument("checkpoint")
    c.add_argument("--overwrite", action="store_true", help="replace the picture if it exists")
    args = parser.parse_args()
    try:
        run(parser, args)
    except (ValueError, PribootError) as exc:  # a bad checkpoint or dataset: one line, exit status 2
        parser.exit(2, f"student.py: error: {exc}\n")


def run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.command == "curves":
        history = load_checkpoint(args.checkpoint).get("history")
        if history is None:
            parser.error(f"{args.checkpoint} holds no training history (written before the student kept one)")
        claim_output(curves_path(Path(args.checkpoint)), PNG, args.overwrite, [Path(args.checkpoint)], "curves")
        print(f"wrote {write_curves(history, Path(args.checkpoint))}")
        return
    if not math.isfinite(args.lr) or args.epochs < 1:
        parser.error("--lr must be finite and --epochs >= 1")
    # priboot's one overwrite policy (logs.outputs): every output checked before any training
    out, inputs = Path(args.out), [Path(d) for d in args.data.split(",")] + ([Path(args.init)] if args.init else [])
    claim_output(out, CHECKPOINT, args.overwrite, inputs)
    claim_output(curves_path(out), PNG, args.overwrite, inputs, "--out's curves")
    train(args)


if __name__ == "__main__":
    main()
