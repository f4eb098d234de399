"""priboot: a data-driven driving expert from privileged BEV and human-style logs, on SUMO."""

import sys

__version__ = "0.1.0"


ENV_ID = "priboot/UrbanDrive-v0"


def register_env() -> None:
    """Register ENV_ID when gymnasium is already imported (importing it here would cost every
    command 0.45 s; `import priboot.env` registers it in any case): `gym.make(ENV_ID, ...)`, and
    `gym.make_vec(ENV_ID, num_envs=N, vectorization_mode="vector_entry_point", ...)` for N worlds
    in their own processes with one batched expert (priboot.vector_env)."""
    gym = sys.modules.get("gymnasium")
    if gym is not None and ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="priboot.env:UrbanDriveEnv",
                     vector_entry_point="priboot.vector_env:UrbanDriveVectorEnv")  # fmt: skip


register_env()
