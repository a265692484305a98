"""ResidualAction: the agent corrects a base controller; a zero correction is the base."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import contact_gym  # noqa: F401  (registers the envs)
from policies.residual import ResidualAction
from policies.scripted import BookInsertionPolicy, ground_truth_contacts, observed_contacts


class _Line(gym.Env):
    """A point on a line moved by its action (bound 0.5); observes its position."""

    observation_space = spaces.Dict({"x": spaces.Box(-100.0, 100.0, (1,), np.float32)})
    action_space = spaces.Box(-0.5, 0.5, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return {"x": np.array([self.x], np.float32)}, {}

    def step(self, action):
        self.x += float(np.clip(action, -0.5, 0.5)[0])
        return {"x": np.array([self.x], np.float32)}, 0.0, False, False, {}


class _Constant:
    """A base that always asks for ``value`` and records what it is told it did not ask."""

    def __init__(self, value: float):
        self.value, self.absorbed, self.resets = value, [], 0

    def reset(self):
        self.resets += 1

    def __call__(self, obs, info):
        return np.array([self.value])

    def absorb(self, delta):
        self.absorbed.append(float(delta[0]))


def test_the_correction_is_scaled_clipped_and_told_to_the_base():
    base = _Constant(0.2)
    env = ResidualAction(_Line(), base, scale=0.5)
    obs, _ = env.reset(seed=0)
    assert base.resets == 1
    assert obs["base_action"] == pytest.approx([0.4])  # 0.2 of a 0.5 bound
    _, _, _, _, info = env.step(np.array([0.4], np.float32))  # + 0.5 * 0.5 * 0.4 = 0.1
    assert env.env.x == pytest.approx(0.3)
    assert info["base_action"] == pytest.approx([0.2])
    assert info["residual_action"] == pytest.approx([0.1])
    env.step(np.array([1.0], np.float32))  # 0.2 + 0.25 = 0.45
    env.step(np.array([5.0], np.float32))  # the agent's action is clipped to 1 first
    assert env.env.x == pytest.approx(0.3 + 0.45 + 0.45)
    base.value = 0.45  # planned after the next step, for the one after
    env.step(np.zeros(1, np.float32))  # 0.2 as planned
    env.step(np.array([1.0], np.float32))  # 0.45 + 0.25 is clipped to the bound 0.5
    assert env.env.x == pytest.approx(1.2 + 0.2 + 0.5)
    assert base.absorbed == pytest.approx([0.1, 0.25, 0.25, 0.0, 0.05])


def test_bad_scales_actions_and_spaces_are_refused():
    for scale in (0.0, -0.1, 2.5, float("nan")):
        with pytest.raises(ValueError, match="scale must be in"):
            ResidualAction(_Line(), _Constant(0.0), scale=scale)
    env = ResidualAction(_Line(), _Constant(0.0))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan], np.float32))
    flat = _Line()
    flat.observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
    with pytest.raises(TypeError, match="Dict observation"):
        ResidualAction(flat, _Constant(0.0))
    with pytest.raises(ValueError, match="already has a 'base_action'"):
        ResidualAction(ResidualAction(_Line(), _Constant(0.0)), _Constant(0.0))


def _book():
    env = gym.make("BookInsertionNoSlide-v0", width=160, height=120)
    return env, BookInsertionPolicy.for_env(env, contact_fn=ground_truth_contacts)


def test_a_zero_correction_runs_the_scripted_baseline_unchanged():
    env, policy = _book()
    obs, info = env.reset(seed=7)
    policy.reset()
    alone, done = [], False
    while not done:
        action = policy(obs, info)
        alone.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    success_alone = info["is_success"]
    env2, base = _book()
    wrapped = ResidualAction(env2, base, scale=0.1)
    obs, _ = wrapped.reset(seed=7)
    bound = env2.action_space.high
    executed, done = [], False
    while not done:
        executed.append(obs["base_action"] * bound)
        obs, _, terminated, truncated, info = wrapped.step(np.zeros(3, np.float32))
        done = terminated or truncated
        assert info["residual_action"] == pytest.approx(np.zeros(3))
    assert len(executed) == len(alone)
    np.testing.assert_allclose(np.array(executed), np.array(alone), atol=1e-6)
    assert info["is_success"] == success_alone


def test_the_base_integrates_the_correction_into_its_target():
    env, base = _book()
    wrapped = ResidualAction(env, base, scale=0.5)
    wrapped.reset(seed=1)
    base_target, planned = base.target.copy(), wrapped._base_action.copy()
    env_target = env.unwrapped.controller.target_pos(env.unwrapped.data)
    _, _, _, _, info = wrapped.step(np.array([0.0, 1.0, 0.0], np.float32))
    residual = info["residual_action"]
    assert residual[1] == pytest.approx(0.5 * env.action_space.high[1])
    moved = env.unwrapped.controller.target_pos(env.unwrapped.data) - env_target
    np.testing.assert_allclose(moved, planned + residual, atol=1e-6)
    # Its target took the correction too (then the step it planned for the next frame).
    np.testing.assert_allclose(
        base.target - wrapped._base_action, base_target + residual, atol=1e-6
    )


def test_wrapped_task_env_passes_the_env_checker():
    env, base = _book()
    check_env(ResidualAction(env, base, scale=0.1), skip_render_check=True)


def test_observed_contacts_are_the_scored_rows_of_contact_points():
    rows = np.zeros((5, 6), np.float32)
    rows[0] = [0.1, 0.2, 1.0, 0.5, -0.1, 0.3]
    rows[2] = [0.3, 0.4, 0.5, 0.6, 0.0, 0.2]
    points = observed_contacts({"contact_points": rows}, {})
    np.testing.assert_allclose(points, [[0.5, -0.1, 0.3], [0.6, 0.0, 0.2]], atol=1e-6)
    assert observed_contacts({"contact_points": np.zeros((5, 6))}, {}).shape == (0, 3)
