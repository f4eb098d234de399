"""Many envs, one expert: N worlds in their own processes, stepped together, the expert batched."""

from __future__ import annotations

import os
import signal

import gymnasium as gym
import numpy as np
import pytest

import priboot.env  # noqa: F401 - registers the env and its vector entry point
from logs.errors import PribootError
from priboot.env import UrbanDriveEnv
from priboot.vector_env import UrbanDriveVectorEnv

STEPS = 12


@pytest.mark.slow  # two worlds and the expert, then the single env again: ~7 s
def test_each_world_of_a_vector_env_is_its_single_env_and_the_expert_runs_once_a_step_for_all():
    envs = gym.make_vec("priboot/UrbanDrive-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        town="grid", expert="local", route_length_m=200)  # fmt: skip
    batches: list[int] = []
    ask = envs.unwrapped.expert.act_batch
    envs.unwrapped.expert.act_batch = lambda bev, m: batches.append(len(bev)) or ask(bev, m)
    try:
        obs, infos = envs.reset(seed=3)
        assert obs["bev"].shape[0] == 2 and obs["measurements"].shape == (2, 31)
        assert infos["expert"]["command"].shape == (2, 2)
        assert infos["route"][0] != infos["route"][1]  # independent: each env its own route and traffic
        commands = []
        for _ in range(STEPS):
            commands.append(infos["expert"]["command"].copy())
            obs, rewards, terminated, truncated, infos = envs.step(infos["expert"]["command"])
        assert not terminated.any() and not truncated.any() and np.all(np.isfinite(rewards))
        assert batches == [2] * (STEPS + 1)  # one network call a step, for both envs
    finally:
        envs.close()
    single = UrbanDriveEnv(town="grid", expert="local", route_length_m=200)  # env 1 is seeded 3 + 1
    try:
        o, info = single.reset(seed=4)
        assert info["route"] == infos["route"][1]
        for t in range(STEPS):
            np.testing.assert_array_equal(info["expert"]["command"], commands[t][1])
            o, *_, info = single.step(info["expert"]["command"])
        np.testing.assert_array_equal(o["measurements"], obs["measurements"][1])
        np.testing.assert_array_equal(o["bev"], obs["bev"][1])
    finally:
        single.close()


def test_an_env_that_ends_starts_again_on_the_next_step_with_reward_zero():
    envs = UrbanDriveVectorEnv(2, town="grid", route_length_m=200)
    try:
        _, infos = envs.reset(seed=3)
        first_routes = list(infos["route"])
        actions = np.array([[10.0, 1.0], [5.0, 0.0]], np.float32)  # env 0 turns hard into the kerb
        for _ in range(100):
            _, rewards, terminated, truncated, infos = envs.step(actions)
            if terminated[0]:
                break
        assert terminated[0] and "collisions_layout" in infos["infractions"][0]
        assert infos["_driving_score"][0] and not infos["_driving_score"][1]  # the final figures, env 0 only
        _, rewards, terminated, truncated, infos = envs.step(actions)
        assert rewards[0] == 0.0 and not terminated[0] and not truncated[0]
        assert infos["route"][0] != first_routes[0] and infos["route"][1] == first_routes[1]
    finally:
        envs.close()


def test_bad_input_to_a_vector_env_is_one_line_and_a_dead_world_names_its_env():
    for n in (0, -1, 1.5, True):
        with pytest.raises(PribootError, match="num_envs must be a whole number"):
            UrbanDriveVectorEnv(n)
    with pytest.raises(PribootError, match="no_such_town"):
        UrbanDriveVectorEnv(2, town="no_such_town")
    with pytest.raises(PribootError, match="unexpected keyword argument 'colour'"):
        UrbanDriveVectorEnv(1, colour="red")
    envs = UrbanDriveVectorEnv(2, town="grid", route_length_m=200)
    try:
        envs.reset(seed=0)
        for actions in (np.zeros((3, 2)), np.full((2, 2), np.nan)):
            with pytest.raises(PribootError, match=r"actions must be \(2, 2\) finite numbers"):
                envs.step(actions)
        envs.step(np.zeros((2, 2)))  # refused actions changed nothing
        os.kill(envs._children[1].pid, signal.SIGKILL)
        with pytest.raises(PribootError, match=r"vector env 1's process died \(exit code -9\)"):
            envs.step(np.zeros((2, 2)))
        with pytest.raises(PribootError, match="the vector env is closed"):
            envs.step(np.zeros((2, 2)))
    finally:
        envs.close()
