"""The Gymnasium environment: the checker, episodes with the expert in info, vector envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import priboot.env  # noqa: F401 (registers priboot/UrbanDrive-v0)
from logs.errors import PribootError

SHORT = {"route_length_m": 120.0, "density": "regular"}


def test_the_environment_passes_gymnasiums_checker():
    env = gym.make("priboot/UrbanDrive-v0", **SHORT, action_type="continuous")
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_an_episode_driven_by_the_experts_action_in_info_ends_with_its_scores():
    env = gym.make("priboot/UrbanDrive-v0", **SHORT, expert="local", render_mode="rgb_array")
    obs, info = env.reset(seed=8)
    assert env.observation_space.contains(obs)
    first = obs["bev"].copy()
    total, steps = 0.0, 0
    while True:
        expert = info["expert"]
        assert expert["command"].shape == (2,) and expert["waypoints_m"].shape[1] == 2
        obs, reward, terminated, truncated, info = env.step(expert["command"])
        total, steps = total + reward, steps + 1
        if terminated or truncated:
            break
    assert {"driving_score", "route_completion", "infraction_rate_score"} <= set(info)
    assert 0 <= info["driving_score"] <= 100 and steps > 50
    if info["route_completion"] == 100.0:  # the goal: progress paid more than the small penalties
        assert terminated and total > 0
    else:  # or a terminating infraction
        assert terminated and set(info["infractions"]) & {k.value for k in priboot.env.DEFAULT_TERMINATE_ON}
    assert env.render().shape[2] == 3
    np.testing.assert_array_equal(env.reset(seed=8)[0]["bev"], first)  # seeding follows Gymnasium
    with pytest.raises(PribootError, match="action must be 2 finite numbers"):
        env.step(np.array([np.nan, 0.0]))
    env.close()


def test_a_collision_terminates_with_the_penalty():
    env = gym.make("priboot/UrbanDrive-v0", **SHORT)
    env.reset(seed=1)
    terminated = truncated = False
    rewards = []
    while not (terminated or truncated):  # full speed, full left: off the road soon
        _, reward, terminated, truncated, info = env.step(np.array([15.0, 1.0], np.float32))
        rewards.append(reward)
    assert terminated and "collisions_layout" in info["infractions"] and rewards[-1] < -5
    env.close()


def test_a_vector_env_of_two_processes_steps_and_resets():
    envs = gym.vector.AsyncVectorEnv(
        [lambda: gym.make("priboot.env:priboot/UrbanDrive-v0", **SHORT) for _ in range(2)], context="spawn"
    )
    try:
        obs, _ = envs.reset(seed=[1, 2])
        assert obs["bev"].shape == (2, 16, 144, 144)
        assert not np.array_equal(obs["bev"][0], obs["bev"][1])  # different routes
        for _ in range(5):
            obs, rewards, terminated, truncated, _ = envs.step(np.array([[5.0, 0.0], [5.0, 0.0]], np.float32))
        assert rewards.shape == (2,) and obs["measurements"].shape == (2, 11)
    finally:
        envs.close()


def test_bad_settings_are_refused():
    with pytest.raises(PribootError, match="unknown action_type"):
        gym.make("priboot/UrbanDrive-v0", action_type="teleport")
    with pytest.raises(PribootError, match="needs an expert"):
        gym.make("priboot/UrbanDrive-v0", speed_reference="expert")
    with pytest.raises(PribootError, match="reward speed must be a finite number >= 0"):
        priboot.env.RewardConfig(speed=-1.0)
    with pytest.raises(PribootError, match="unknown kinds"):
        priboot.env.RewardConfig(infraction_penalties={"sneezing": 1.0})
