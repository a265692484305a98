"""Evaluating a trained SB3 agent on held-out seeds, with a video of the first episode."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import torch
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from contact_gym.wrappers import BlindContacts, Im2ContactObservation
from perception.atomic import atomic_path
from policies.agent_env import vector_keys
from policies.outcomes import EpisodeOutcome


def space_mismatch(trained: gym.Space, given: gym.Space) -> str | None:
    """What ``given`` has other than the ``trained`` observation space (missing or extra
    keys, other shapes), or None if they agree."""
    if isinstance(trained, gym.spaces.Dict) and isinstance(given, gym.spaces.Dict):
        missing = sorted(set(trained.spaces) - set(given.spaces))
        extra = sorted(set(given.spaces) - set(trained.spaces))
        shapes = [
            f"{key} {given[key].shape} instead of {trained[key].shape}"
            for key in trained.spaces
            if key in given.spaces and given[key].shape != trained[key].shape
        ]
        parts = [f"lacks {missing}"] * bool(missing) + [f"adds {extra}"] * bool(extra) + shapes
        return "; ".join(parts) or None
    return None if trained == given else f"{given} instead of {trained}"


def overlay(rgb: np.ndarray, heatmap: np.ndarray | None, scale: int = 2, gain: float = 5.0):
    """Camera image with a full-frame heatmap blended on top (jet colours).

    ``gain`` makes weak predictions visible: probabilities >= 1/gain show at full colour.
    """
    img = rgb.astype(np.float32)
    if heatmap is not None:
        shown = np.clip(heatmap * gain, 0, 1)
        colour = cv2.applyColorMap((shown * 255).astype(np.uint8), cv2.COLORMAP_JET)
        alpha = shown[..., None] * 0.7
        img = img * (1 - alpha) + colour[..., ::-1].astype(np.float32) * alpha
    img = img.clip(0, 255).astype(np.uint8)
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def shown_contact_map(env: gym.Env) -> np.ndarray | None:
    """The full-frame contact map the agent was given this frame, if any."""
    while isinstance(env, gym.Wrapper):
        if isinstance(env, BlindContacts):
            return None  # the agent was shown no contact
        if isinstance(env, Im2ContactObservation):
            if env.source == "ground_truth":
                return env._info.get("contact_heatmap")
            return env.last_probability
        env = env.env
    return None


def evaluate_policy(
    model: PPO | RecurrentPPO,
    stats: VecNormalize,
    make_env: Callable[[], gym.Env],
    seeds: Sequence[int],
    video: Path | None = None,
    deterministic: bool = False,
) -> dict:
    """Run ``model`` for one episode per seed in ``make_env()``'s env, observations
    normalized by ``stats`` (frozen); the first episode is recorded to ``video`` (mp4).

    The stochastic policy is what PPO trains; its mean action (``deterministic=True``) can
    stall where the task needs a search, so both are worth reporting. Its samples are seeded
    by the episode's seed, so evaluating a saved agent again gives the same result. A
    recurrent policy carries its LSTM state through each episode and starts every episode
    from zeros. Returns the success rate, the mean return and, per seed, the success and
    the :class:`~policies.outcomes.EpisodeOutcome`.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("evaluate_policy needs at least one seed")
    venv = DummyVecEnv([make_env])
    mismatch = space_mismatch(model.observation_space, venv.observation_space)
    if mismatch is not None:
        venv.close()
        raise ValueError(
            f"the env to evaluate in gives other observations than the policy was trained "
            f"on: its observation space {mismatch}"
        )
    venv = VecNormalize(
        venv, training=False, norm_reward=False, norm_obs_keys=vector_keys(venv.observation_space)
    )
    venv.obs_rms = stats.obs_rms
    env = venv.envs[0]
    successes, returns, frames, outcomes = [], [], [], []
    try:
        for i, seed in enumerate(seeds):
            venv.seed(seed)
            # The stochastic policy samples from torch's global generator: seeded per episode, a
            # saved agent's figure is the same at every evaluation and pairs up seed by seed.
            torch.manual_seed(seed)
            obs = venv.reset()
            done, total = False, 0.0
            state, episode_start = None, np.ones((1,), dtype=bool)
            outcome = EpisodeOutcome()
            while not done:
                if video is not None and i == 0:
                    rgb = env.unwrapped.render_depth_rgb(True)[0]
                    frames.append(overlay(rgb, shown_contact_map(env)))
                action, state = model.predict(
                    obs, state=state, episode_start=episode_start, deterministic=deterministic
                )
                obs, reward, dones, infos = venv.step(action)
                episode_start = dones
                total += float(reward[0])
                done = bool(dones[0])
                outcome.step(infos[0])
            successes.append(bool(infos[0].get("is_success", False)))
            returns.append(total)
            outcomes.append(outcome.result())
    finally:
        venv.close()  # its renderer and model, also when an episode raises
    if video is not None and frames:
        with atomic_path(video) as tmp:
            imageio.mimsave(tmp, frames, fps=10, macro_block_size=1)
    return {
        "episodes": len(seeds),
        "success_rate": float(np.mean(successes)),
        "mean_return": float(np.mean(returns)),
        "seeds": seeds,
        # Per seed, so that runs evaluated on the same seeds can be compared pairwise.
        "successes": successes,
        # What each episode ended with (policies.outcomes), to read why one failed.
        "outcomes": outcomes,
    }
