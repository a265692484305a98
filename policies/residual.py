"""Residual actions: an agent that corrects a base controller instead of replacing it.

:class:`ResidualAction` wraps an env so that the agent's action is a bounded correction of
a base policy's (residual policy learning, Silver et al. 2018; Johannink et al. 2019): the
wrapped env receives ``clip(base(obs, info) + scale * bound * action)``, with ``bound`` half
the width of the env's action box. A zero action runs the base controller unchanged, so a
PPO agent, whose Gaussian starts with a mean near zero, starts at the base's success rate and
learns what to change, rather than the whole behaviour from scratch.

The base's action for the coming frame is added to the observation as
``obs["base_action"]`` (in units of ``bound``, so in [-1, 1]): the agent cannot see the
base's internal state (its phase, what it felt), but it sees what the base is about to do.

The base is any object with ``reset()`` and ``__call__(obs, info) -> action`` in the wrapped
env's units. A base that integrates its own commanded target (the scripted controllers of
:mod:`policies.scripted`) exposes ``absorb(delta)``: after each frame it is told how much
more than it asked the env moved (the residual, after clipping), so its target stays the
env's.
"""

from __future__ import annotations

from typing import Any, Protocol

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class BasePolicy(Protocol):
    """What :class:`ResidualAction` needs of a base controller."""

    def reset(self) -> None: ...

    def __call__(self, obs: dict, info: dict) -> np.ndarray: ...


class ResidualAction(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The agent's action corrects a base controller's: the env gets ``base + scale * a``.

    Parameters
    ----------
    env:
        An env with a Box action space and a Dict observation space.
    base:
        The base controller (:class:`BasePolicy`), acting in ``env``'s action units; reset
        with every episode. With an ``absorb(delta)`` method it is told, after each frame,
        the part of the executed action it did not command.
    scale:
        The largest correction, as a fraction of the action box's half width (0 < scale <= 2;
        2 lets the agent override the base anywhere in the box).

    The action space is ``Box(-1, 1)`` of the env's action shape. ``info["base_action"]``
    and ``info["residual_action"]`` give the frame's base and executed-minus-base actions
    in the env's units.
    """

    def __init__(self, env: gym.Env, base: BasePolicy, scale: float = 0.25):
        gym.utils.RecordConstructorArgs.__init__(self, base=base, scale=scale)
        gym.Wrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"ResidualAction needs a Box action space, got {space}")
        if not isinstance(env.observation_space, spaces.Dict):
            raise TypeError(
                f"ResidualAction needs a Dict observation space, got {env.observation_space}"
            )
        if "base_action" in env.observation_space.spaces:
            raise ValueError("the observation already has a 'base_action' key")
        if not (np.isfinite(scale) and 0 < scale <= 2):
            raise ValueError(f"scale must be in (0, 2] (fraction of the action bound), got {scale}")
        self.base, self.scale = base, float(scale)
        self._absorb = getattr(base, "absorb", None)  # looked up once, not every frame
        self.low = np.asarray(space.low, dtype=np.float64)
        self.high = np.asarray(space.high, dtype=np.float64)
        if not np.all(np.isfinite(self.low) & np.isfinite(self.high) & (self.high > self.low)):
            raise ValueError(f"ResidualAction needs a bounded action box, got {space}")
        self.centre, self.half = (self.high + self.low) / 2.0, (self.high - self.low) / 2.0
        self.action_space = spaces.Box(-1.0, 1.0, space.shape, np.float32)
        entries = dict(env.observation_space.spaces)
        entries["base_action"] = spaces.Box(-1.0, 1.0, space.shape, np.float32)
        self.observation_space = spaces.Dict(entries)
        self._base_action = np.zeros(space.shape)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.base.reset()
        return self._plan(obs, info), info

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action has shape {action.shape}, expected {self.action_space.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action contains NaN or inf: {action}")
        correction = self.scale * self.half * np.clip(action, -1.0, 1.0)
        executed = np.clip(self._base_action + correction, self.low, self.high)
        base_action = self._base_action
        obs, reward, terminated, truncated, info = self.env.step(executed.astype(np.float32))
        if self._absorb is not None:
            self._absorb(executed - base_action)
        info["base_action"] = base_action.astype(np.float32)
        info["residual_action"] = (executed - base_action).astype(np.float32)
        return self._plan(obs, info), reward, terminated, truncated, info

    def _plan(self, obs: dict, info: dict[str, Any]) -> dict:
        """The base's action for the coming frame, kept and added to the observation."""
        planned = np.asarray(self.base(obs, info), dtype=np.float64).reshape(self.low.shape)
        self._base_action = np.clip(planned, self.low, self.high)
        out = dict(obs)
        out["base_action"] = ((self._base_action - self.centre) / self.half).astype(np.float32)
        return out
