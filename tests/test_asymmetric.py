"""PrivilegedState and the asymmetric actor-critic policy: the critic reads the simulator's
task state, the actor never does."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

import contact_gym  # noqa: F401  (registers the envs)
from contact_gym.envs import ContactPandaEnv, EnvConfig
from contact_gym.envs.book_insertion import BookInsertionEnv
from contact_gym.envs.tool_poke import ToolPokeEnv
from contact_gym.envs.tool_push import ToolPushEnv
from contact_gym.wrappers import PRIVILEGED_KEY, Im2ContactObservation, PrivilegedState
from policies.asymmetric import AsymmetricPolicy
from policies.extractors import ContactFeaturesExtractor

SMALL = {"width": 160, "height": 120}


def test_book_privileged_state_is_the_gap_from_the_book_and_the_episode_so_far():
    env = PrivilegedState(BookInsertionEnv(**SMALL))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    fields = env.unwrapped.PRIVILEGED_FIELDS
    assert env.observation_space[PRIVILEGED_KEY].shape == (len(fields),) == (7,)
    for _ in range(6):
        obs, _, _, _, info = env.step(np.array([0.0, 0.02, -0.02], np.float32))
        state = dict(zip(fields, obs[PRIVILEGED_KEY], strict=True))
        assert obs[PRIVILEGED_KEY].dtype == np.float32
        np.testing.assert_allclose(
            state["goal_dy"], info["gap_y"] - info["book_bottom"][1], atol=1e-6
        )
        np.testing.assert_allclose(
            state["goal_dz"],
            info["row_top"] - env.unwrapped.task_cfg.insert_depth - info["book_bottom"][2],
            atol=1e-6,
        )
        np.testing.assert_allclose(
            [state["gap_width"], state["book_tilt"], state["slide"], state["peak_force"]],
            [info["gap_width"], info["book_tilt"], info["slide"], info["peak_force"]],
            rtol=1e-6,
            atol=1e-6,
        )
    assert abs(state["goal_dy"]) > 0  # the gap is off the book's start in y
    env.close()


@pytest.mark.parametrize("env_class", [ToolPokeEnv, ToolPushEnv])
def test_tool_tasks_have_a_privileged_state_of_their_fields(env_class):
    env = PrivilegedState(env_class(**SMALL))
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.zeros(3, np.float32))
    assert obs[PRIVILEGED_KEY].shape == (len(env.unwrapped.PRIVILEGED_FIELDS),)
    assert np.isfinite(obs[PRIVILEGED_KEY]).all() and obs[PRIVILEGED_KEY].any()
    env.close()


def test_privileged_state_rejects_envs_without_one():
    plain = ContactPandaEnv(**SMALL, env_config=EnvConfig(action_mode="tick"))
    with pytest.raises(TypeError, match="ContactPandaEnv has no privileged state"):
        PrivilegedState(plain)
    with pytest.raises(TypeError, match="needs a Dict observation"):
        PrivilegedState(gym.make("CartPole-v1"))
    wrapped = PrivilegedState(BookInsertionEnv(**SMALL))
    with pytest.raises(ValueError, match="already has 'privileged'"):
        PrivilegedState(wrapped)
    plain.close()
    wrapped.close()


def _agent(env_fn) -> PPO:
    venv = DummyVecEnv([env_fn])
    return PPO(
        AsymmetricPolicy,
        venv,
        n_steps=16,
        batch_size=16,
        device="cpu",
        seed=0,
    )


def test_actor_ignores_the_privileged_state_and_the_critic_reads_it():
    model = _agent(lambda: PrivilegedState(Im2ContactObservation(BookInsertionEnv(**SMALL))))
    policy = model.policy
    assert isinstance(policy.pi_features_extractor, ContactFeaturesExtractor)  # the default
    assert PRIVILEGED_KEY not in policy.pi_features_extractor.vec_keys
    assert PRIVILEGED_KEY in policy.vf_features_extractor.vec_keys
    obs = model.env.reset()
    other = {k: v.copy() for k, v in obs.items()}
    other[PRIVILEGED_KEY] = obs[PRIVILEGED_KEY] + 5.0
    t_obs, _ = policy.obs_to_tensor(obs)
    t_other, _ = policy.obs_to_tensor(other)
    with torch.no_grad():
        mean = policy.get_distribution(t_obs).distribution.mean
        mean_other = policy.get_distribution(t_other).distribution.mean
        value, value_other = policy.predict_values(t_obs), policy.predict_values(t_other)
    torch.testing.assert_close(mean, mean_other, rtol=0, atol=0)
    assert not torch.allclose(value, value_other)
    # Training moves the two extractors apart: the actor's gets no critic gradient.
    model.learn(32)
    saved = model.policy.state_dict()
    assert any(k.startswith("vf_features_extractor.") for k in saved)
    model.env.close()


def test_asymmetric_policy_needs_the_privileged_key_and_its_own_extractors():
    with pytest.raises(ValueError, match=r"privileged keys \['privileged'\] are not in"):
        _agent(lambda: Im2ContactObservation(BookInsertionEnv(**SMALL)))
    env = PrivilegedState(BookInsertionEnv(**SMALL))
    with pytest.raises(ValueError, match="share_features_extractor=False"):
        PPO(
            AsymmetricPolicy,
            DummyVecEnv([lambda: env]),
            policy_kwargs={"share_features_extractor": True},
            device="cpu",
        )
    env.close()
