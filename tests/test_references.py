"""Tests for the continuous Cart-Pole and the reference controllers."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from gpc.cartpole import ContinuousCartPoleEnv
from teachers.references import (
    REFERENCES,
    cartpole_lqr,
    lunarlander_heuristic,
    pendulum_swingup,
)

SEEDS = (0, 1, 2)


def make_cartpole() -> gym.Env:
    return gym.wrappers.TimeLimit(ContinuousCartPoleEnv(), 200)


def make_env(name: str) -> gym.Env:
    if name == "pendulum":
        return gym.make("Pendulum-v1")
    if name == "cartpole":
        return make_cartpole()
    if name == "lunarlander":
        return gym.make("LunarLander-v3", continuous=True)
    raise KeyError(name)


def rollout(env: gym.Env, policy, seed: int) -> tuple[float, int, list[np.ndarray]]:
    """Run one episode; return (return, length, actions)."""
    obs, _ = env.reset(seed=seed)
    total, steps, actions = 0.0, 0, []
    while True:
        action = policy(obs)
        actions.append(action)
        obs, reward, terminated, truncated, _ = env.step(action.astype(np.float32))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            return total, steps, actions


# ------------------------------------------------------------------ cart-pole environment


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_cartpole_check_env_unwrapped():
    env = ContinuousCartPoleEnv()
    check_env(env.unwrapped)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_cartpole_check_env_time_limit():
    check_env(make_cartpole())


def test_cartpole_spaces():
    env = ContinuousCartPoleEnv()
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
    assert env.observation_space.shape == (4,)
    assert env.observation_space.dtype == np.float32
    assert env.metadata == {"render_modes": ["human", "rgb_array"], "render_fps": 50}


def test_cartpole_reset_is_seeded_and_small():
    env = ContinuousCartPoleEnv()
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32
    assert np.all(np.abs(a) <= 0.05)


def test_cartpole_push_right_accelerates_right():
    env = ContinuousCartPoleEnv()
    env.reset(seed=0)
    env.state = np.zeros(4)
    x_dots = []
    for _ in range(5):
        obs, reward, terminated, truncated, _ = env.step(np.array([1.0], dtype=np.float32))
        x_dots.append(obs[1])
        assert reward == 1.0
        assert not terminated and not truncated
    assert x_dots[0] > 0.0
    assert all(later > earlier for earlier, later in zip(x_dots, x_dots[1:], strict=False))


def test_cartpole_force_scales_with_action_and_clips():
    env = ContinuousCartPoleEnv()

    def x_dot_after(action: float) -> float:
        env.reset(seed=0)
        env.state = np.zeros(4)
        env.step(np.array([action], dtype=np.float32))  # Euler: x_dot changes on the first step
        return float(env.state[1])

    assert x_dot_after(0.5) == pytest.approx(0.5 * x_dot_after(1.0))
    assert x_dot_after(-1.0) == pytest.approx(-x_dot_after(1.0))
    assert x_dot_after(3.0) == pytest.approx(x_dot_after(1.0))
    assert x_dot_after(0.0) == 0.0


def test_cartpole_terminates_beyond_40_degrees():
    env = ContinuousCartPoleEnv()
    env.reset(seed=0)
    env.state = np.array([0.0, 0.0, math.radians(39.5), 1.0])  # falling right, 0.02 rad per step
    _, _, terminated, _, _ = env.step(np.array([0.0], dtype=np.float32))
    assert terminated
    assert env.state[2] > math.radians(40)

    env.reset(seed=0)
    env.state = np.array([0.0, 0.0, math.radians(38.0), 0.0])
    _, _, terminated, _, _ = env.step(np.array([0.0], dtype=np.float32))
    assert not terminated  # beyond gymnasium's 12 degrees but within the COACH-gym 40


def test_cartpole_terminates_beyond_track():
    env = ContinuousCartPoleEnv()
    env.reset(seed=0)
    env.state = np.array([2.39, 1.0, 0.0, 0.0])
    _, _, terminated, _, _ = env.step(np.array([0.0], dtype=np.float32))
    assert terminated


def test_cartpole_no_internal_time_limit():
    env = ContinuousCartPoleEnv()
    env.reset(seed=0)
    for _ in range(300):
        _, _, terminated, truncated, _ = env.step(cartpole_lqr(np.asarray(env.state)).astype(np.float32))
        assert not terminated and not truncated


def test_cartpole_rgb_render():
    env = ContinuousCartPoleEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (400, 600, 3)
    assert frame.dtype == np.uint8


# ------------------------------------------------------------------ references reach their targets


def test_pendulum_reference_target():
    env = make_env("pendulum")
    returns = [rollout(env, pendulum_swingup, s)[0] for s in SEEDS]
    assert np.mean(returns) >= -200.0, returns


def test_cartpole_reference_target():
    env = make_cartpole()
    for s in SEEDS:
        total, steps, _ = rollout(env, cartpole_lqr, s)
        assert steps == 200, (s, steps)
        assert total == 200.0


def test_lunarlander_reference_target():
    env = make_env("lunarlander")
    returns = [rollout(env, lunarlander_heuristic, s)[0] for s in SEEDS]
    assert np.mean(returns) >= 200.0, returns


# ------------------------------------------------------------------ references' interface


def test_references_registry():
    assert set(REFERENCES) == {"pendulum", "cartpole", "lunarlander"}
    assert REFERENCES["pendulum"] is pendulum_swingup
    assert REFERENCES["cartpole"] is cartpole_lqr
    assert REFERENCES["lunarlander"] is lunarlander_heuristic


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_reference_actions_shape_and_bounds(name):
    env = make_env(name)
    space = env.action_space
    ref = REFERENCES[name]
    _, _, actions = rollout(env, ref, seed=0)
    rng = np.random.default_rng(0)
    # Also far outside the visited states (the observation bounds may be infinite).
    low = np.maximum(env.observation_space.low, -10.0)
    high = np.minimum(env.observation_space.high, 10.0)
    actions += [ref(rng.uniform(low, high).astype(np.float32)) for _ in range(200)]
    for a in actions:
        assert isinstance(a, np.ndarray)
        assert a.dtype == np.float64
        assert a.shape == space.shape
        assert np.all(np.isfinite(a))
        assert np.all(a >= space.low) and np.all(a <= space.high)


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_reference_deterministic_and_stateless(name):
    env = make_env(name)
    obs, _ = env.reset(seed=5)
    ref = REFERENCES[name]
    first = ref(obs)
    rollout(env, ref, seed=1)  # any hidden state would be disturbed by this
    np.testing.assert_array_equal(ref(obs), first)
    np.testing.assert_array_equal(ref(obs.astype(np.float64)), first)
