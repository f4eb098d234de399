"""Where torch computes: `--device cpu` (the default everywhere) or `cuda[:N]` where a GPU is.

One parser for every command that takes the flag (train, serve, the example learners), so a
name torch cannot use is a one-line error before any work starts, not an AssertionError from
deep inside torch after a dataset has loaded.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from logs.errors import PribootError

if TYPE_CHECKING:
    import torch

DEFAULT_DEVICE = "cpu"
_NAME = re.compile(r"^(cpu|cuda)(?::(\d{1,2}))?$")


def check_device_name(name: str) -> None:
    """Refuses a name that is not cpu, cuda or cuda:N (cheap: no GPU is asked)."""
    if not isinstance(name, str) or _NAME.match(name) is None or name.startswith("cpu:"):
        raise PribootError(f"--device must be cpu, cuda or cuda:N, got {name!r}")


def torch_device(name: str = DEFAULT_DEVICE) -> torch.device:
    """The torch device `name` names, checked to exist here."""
    import torch  # here: the command line validates names without importing torch

    check_device_name(name)
    if name == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        built = "built for the CPU only" if torch.version.cuda is None else f"CUDA {torch.version.cuda}, no GPU visible"
        raise PribootError(f"--device {name}: torch sees no CUDA GPU here (torch {torch.__version__}, {built})")
    device = torch.device(name)
    index = 0 if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise PribootError(f"--device {name}: there are {torch.cuda.device_count()} CUDA GPUs here (cuda:0..)")
    return device


def device_label(device: torch.device) -> str:
    """What a table calls the device: "cpu" or the card's name."""
    import torch

    if device.type != "cuda":
        return "cpu"
    return f"{device} ({torch.cuda.get_device_name(device)})"
