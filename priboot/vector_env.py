"""Many envs, one expert: N `priboot/UrbanDrive-v0` worlds, each in its own process, stepped
together, with the expert run once a step for all N (one batched network call).

    import gymnasium as gym
    import priboot.env

    envs = gym.make_vec("priboot/UrbanDrive-v0", num_envs=8, vectorization_mode="vector_entry_point",
                        town="grid", expert="local", observations=("camera", "measurements"))
    obs, infos = envs.reset(seed=0)      # env i is seeded seed + i
    obs, rewards, terminated, truncated, infos = envs.step(actions)   # actions: (8, 2)
    infos["expert"]["command"]           # (8, 2): the expert's [target speed, steer] per env

or `UrbanDriveVectorEnv(num_envs, expert=..., **the single env's arguments)`. It follows
Gymnasium's VectorEnv API and its default autoreset ("next step": the step after an episode
ends resets that env and returns its first observation, with reward 0). Each env is what
UrbanDriveEnv would be with the same seed (its world, route, traffic, reward and `info`); its
expert's raster and measurements are sent here, and the command goes back before the env
computes its reward, so `speed_reference="expert"` works as in one env.

Each world lives in a fresh interpreter (priboot.sim.child_process): no `__main__` guard is
needed, a child that dies or hangs past `step_timeout_s` is a one-line PribootError naming its
env, and after one the vector env is closed (its worlds would no longer be in step).
"""

from __future__ import annotations

import sys
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from logs.errors import PribootError
from priboot.bev.config import preset as bev_preset
from priboot.env import ExpertAnswer, UrbanDriveEnv, make_expert
from priboot.sim.child_process import ChildProcess, child_connection

CHILD_MODULE = __name__
DEFAULT_STEP_TIMEOUT_S = 120.0  # a world step is milliseconds; a reset loads a town and inserts traffic
MAX_ENVS = 256


class UrbanDriveVectorEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self, num_envs: int, expert: Any = None, step_timeout_s: float = DEFAULT_STEP_TIMEOUT_S, **env_kwargs: Any
    ) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or not 1 <= num_envs <= MAX_ENVS:
            raise PribootError(f"num_envs must be a whole number from 1 to {MAX_ENVS}, got {num_envs!r}")
        if not (isinstance(step_timeout_s, int | float) and step_timeout_s > 0):
            raise PribootError(f"step_timeout_s must be a number of seconds > 0, got {step_timeout_s!r}")
        if env_kwargs.get("render_mode") is not None:
            raise PribootError("the vector env does not render; make one UrbanDriveEnv with render_mode to look")
        self.num_envs, self.step_timeout_s = num_envs, float(step_timeout_s)
        self._children: list[ChildProcess] = []
        self.expert = make_expert(expert)  # here, once, for all N
        preset = None if self.expert is None else self.expert.bev_config.name
        try:
            for i in range(num_envs):
                self._children.append(ChildProcess(CHILD_MODULE, f"vector env {i}'s process"))
                self._children[-1].send((env_kwargs, preset))
            spaces = [child.receive(self.step_timeout_s) for child in self._children]
        except BaseException:
            self.close()
            raise
        self.single_observation_space, self.single_action_space = spaces[0]
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._autoreset = np.zeros(num_envs, bool)

    # ---- the VectorEnv API -----------------------------------------------------------------
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None) -> tuple[dict, dict]:
        if seed is None or isinstance(seed, int) and not isinstance(seed, bool):
            seeds = [None if seed is None else seed + i for i in range(self.num_envs)]
        elif isinstance(seed, list | tuple) and len(seed) == self.num_envs:
            seeds = list(seed)
        else:
            raise PribootError(f"seed must be None, an int or a list of {self.num_envs} seeds, got {seed!r}")
        results = self._call([("reset", (s, options)) for s in seeds])
        self._autoreset[:] = False
        return self._batch([obs for obs, _ in results]), self._infos([info for _, info in results])

    def step(self, actions: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions, np.float32)
        if actions.shape != (self.num_envs, 2) or not np.all(np.isfinite(actions)):
            raise PribootError(f"actions must be ({self.num_envs}, 2) finite numbers, got shape {actions.shape}")
        requests = [("reset", (None, None)) if self._autoreset[i] else ("step", actions[i])
                    for i in range(self.num_envs)]  # fmt: skip
        results = self._call(requests)
        rewards = np.zeros(self.num_envs, np.float64)
        terminated = np.zeros(self.num_envs, bool)
        truncated = np.zeros(self.num_envs, bool)
        observations, infos = [], []
        for i, result in enumerate(results):
            if self._autoreset[i]:  # the env that ended last step starts again: reward 0, not done
                obs, info = result
            else:
                obs, rewards[i], terminated[i], truncated[i], info = result
            observations.append(obs)
            infos.append(info)
        self._autoreset = terminated | truncated
        return self._batch(observations), rewards, terminated, truncated, self._infos(infos)

    def close_extras(self, **kwargs: Any) -> None:
        for child in self._children:
            child.close()
        self._children = []
        if getattr(self, "expert", None) is not None:
            self.expert.close()
            self.expert = None

    # ---- the worlds and the expert ---------------------------------------------------------
    def _call(self, requests: list[tuple[str, Any]]) -> list[Any]:
        """Send each env its request, answer their expert questions in one batch, and collect
        their replies. Any failure closes the vector env: its worlds are no longer in step."""
        if not self._children:
            raise PribootError("the vector env is closed")
        try:
            for child, request in zip(self._children, requests, strict=True):
                child.send(request)
            results: list[Any] = [None] * self.num_envs
            asking: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            for i, child in enumerate(self._children):
                tag, value = child.receive_tagged(self.step_timeout_s)
                if tag == "expert":
                    asking[i] = value
                else:
                    results[i] = value
            if asking:
                for i, answer in zip(asking, self._expert_answers(list(asking.values())), strict=True):
                    self._children[i].send(("ok", answer))
                for i in asking:
                    results[i] = self._children[i].receive(self.step_timeout_s)
        except BaseException:
            self.close()
            raise
        return results

    def _expert_answers(self, inputs: list[tuple[np.ndarray, np.ndarray]]) -> list[ExpertAnswer]:
        if self.expert is None:
            raise PribootError("an env asked for the expert, but the vector env has none")
        bevs = np.stack([bev for bev, _ in inputs])
        measurements = np.stack([m for _, m in inputs])
        return self.expert.act_batch(bevs, measurements)

    def _batch(self, observations: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        return {key: np.stack([obs[key] for obs in observations]) for key in self.single_observation_space}

    def _infos(self, infos: list[dict[str, Any]]) -> dict[str, Any]:
        batched: dict[str, Any] = {}
        for i, info in enumerate(infos):
            batched = self._add_info(batched, info, i)
        return batched


# ---- the child: one UrbanDriveEnv ------------------------------------------------------------
class RelayExpert:
    """The env's expert, in the child: its raster and measurements go to the vector env, which
    answers every env's question in one network call."""

    def __init__(self, conn: Connection, preset: str) -> None:
        self.conn, self.bev_config = conn, bev_preset(preset)

    def act(self, bev_u8: np.ndarray, measurement: np.ndarray) -> ExpertAnswer:
        self.conn.send(("expert", (bev_u8, measurement)))
        tag, answer = self.conn.recv()
        if tag != "ok":
            raise PribootError(f"the vector env did not answer for the expert ({tag!r})")
        return answer

    def close(self) -> None:
        pass


def _host_env(conn: Connection) -> None:
    """The child: an UrbanDriveEnv, reset and stepped on request until told to close."""
    try:
        env_kwargs, preset = conn.recv()
    except (EOFError, OSError):
        return
    try:
        env = UrbanDriveEnv(**env_kwargs, expert=None if preset is None else RelayExpert(conn, preset))
    except (PribootError, TypeError) as exc:  # TypeError: an argument the env does not take
        conn.send(("error", str(exc).splitlines()[0]))
        return
    try:
        conn.send(("ok", (env.observation_space, env.action_space)))
        while True:
            request, argument = conn.recv()
            if request == "close":
                return
            try:
                if request == "reset":
                    seed, options = argument
                    conn.send(("ok", env.reset(seed=seed, options=options)))
                else:
                    conn.send(("ok", env.step(argument)))
            except PribootError as exc:
                conn.send(("error", str(exc)))
    except (EOFError, OSError):  # the parent went away
        return
    finally:
        env.close()


if __name__ == "__main__":  # the child: python -m priboot.vector_env FD PARENT_PID
    sys.exit(_host_env(child_connection()))
