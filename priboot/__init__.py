"""priboot: a data-driven driving expert from privileged BEV and human-style logs, on SUMO."""

import sys

__version__ = "0.1.0"


def _register_env() -> None:
    """Register priboot/UrbanDrive-v0 when gymnasium is already imported (importing it here
    would cost every command 0.45 s; `import priboot.env` registers it in any case)."""
    gym = sys.modules.get("gymnasium")
    if gym is not None and "priboot/UrbanDrive-v0" not in gym.registry:
        gym.register("priboot/UrbanDrive-v0", entry_point="priboot.env:UrbanDriveEnv")


_register_env()
