"""The Gymnasium environment: the checker, episodes with the expert in info, vector envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import priboot.env  # noqa: F401 (registers priboot/UrbanDrive-v0)
from logs.errors import PribootError
from priboot.expert.features import MEASUREMENT_SIZE

SHORT = {"route_length_m": 120.0, "density": "regular"}


@pytest.mark.parametrize("action_type", ["speed_steer", "continuous"])
def test_the_environment_passes_gymnasiums_checker_with_no_checks_skipped(action_type):
    env = gym.make("priboot/UrbanDrive-v0", **SHORT, action_type=action_type, render_mode="rgb_array")
    try:
        check_env(env.unwrapped)  # its render check opens a second env while this one is open
    finally:
        env.close()


def test_a_second_environment_in_one_process_runs_beside_the_first():
    """A training env and an evaluation env in one process (SB3's EvalCallback): the second's
    world runs in a child process, and both give what each would give alone."""
    from priboot.sim.world import world_is_open

    alone = gym.make("priboot/UrbanDrive-v0", **SHORT)
    alone_obs = [alone.reset(seed=3)[0]["measurements"]]
    for _ in range(20):
        alone_obs.append(alone.step(np.array([6.0, 0.0], np.float32))[0]["measurements"])
    alone.close()
    assert not world_is_open()
    train = gym.make("priboot/UrbanDrive-v0", **SHORT)
    evaluation = gym.make("priboot/UrbanDrive-v0", **SHORT)
    try:
        train.reset(seed=4)
        beside = [evaluation.reset(seed=3)[0]["measurements"]]
        for _ in range(20):
            train.step(np.array([5.0, 0.0], np.float32))
            beside.append(evaluation.step(np.array([6.0, 0.0], np.float32))[0]["measurements"])
        assert type(evaluation.unwrapped.world).__name__ == "WorldProcess"
        np.testing.assert_array_equal(np.stack(beside), np.stack(alone_obs))  # the same drive, in a child
    finally:
        evaluation.close()
        train.close()


def test_an_episode_driven_by_the_experts_action_in_info_ends_with_its_scores():
    env = gym.make("priboot/UrbanDrive-v0", **SHORT, expert="local", render_mode="rgb_array")
    obs, info = env.reset(seed=8)
    assert env.observation_space.contains(obs)
    first = obs["bev"].copy()
    total, steps = 0.0, 0
    while True:
        expert = info["expert"]
        assert expert["command"].shape == (2,) and expert["waypoints_m"].shape[1] == 2
        assert env.action_space.contains(expert["command"])  # the expert's action is always a valid one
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


@pytest.mark.slow
def test_episodes_may_hold_scenarios_and_info_says_which_is_under_way():
    env = gym.make("priboot/UrbanDrive-v0", town="grid", route_length_m=300.0, expert="local",
                   scenarios="HardBreakRoute")  # fmt: skip
    seed = next(s for s in range(20) if env.reset(seed=s) and env.unwrapped.world.route.scenarios)
    _, info = env.reset(seed=seed)
    (spec,) = env.unwrapped.world.route.scenarios
    seen = set()
    while True:
        seen.add(info["scenario"])
        assert info["scenario"] == (spec.kind if spec.trigger_m <= info["progress_m"] < spec.clear_m else "")
        _, _, terminated, truncated, info = env.step(info["expert"]["command"])
        if terminated or truncated or info["progress_m"] > spec.clear_m:
            break
    assert seen == {"", "HardBreakRoute"}
    env.close()
    with pytest.raises(PribootError, match="unknown scenario kind 'Sneeze'"):
        gym.make("priboot/UrbanDrive-v0", scenarios="Sneeze")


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
        assert rewards.shape == (2,) and obs["measurements"].shape == (2, MEASUREMENT_SIZE)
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
