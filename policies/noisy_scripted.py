"""Exploration around a task's scripted baseline: perception data from task envs.

The OU policy of Appendix A (:mod:`policies.exploration`) wanders through the workspace, which
suits ContactPanda-v0's clutter but rarely does what a task makes a robot do (press a stick
onto a table, slide a book along a row). :class:`NoisyScriptedPolicy` runs the task's scripted
baseline (:data:`policies.scripted.SCRIPTED_POLICIES`) and perturbs it:

* each frame's action gets temporally correlated Gaussian noise, an AR(1) process
  ``n_t = corr * n_{t-1} + sqrt(1 - corr**2) * std * e_t`` per axis (m), so the motion
  drifts off the script the way an exploring agent's does;
* with probability ``blind_prob`` an episode's scripted policy gets no contact signal, so it
  acts on proprioception alone and touches where the script would not (a blind ToolPoke
  press lands wherever the stick's tilt puts its tip).

All randomness comes from the seed given to :meth:`NoisyScriptedPolicy.reset`, never from
the env's stream.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policies.scripted import SCRIPTED_POLICIES, ground_truth_contacts, no_contacts


@dataclass(frozen=True)
class ScriptedNoiseConfig:
    """Perturbation of a scripted baseline (metres per frame, probabilities).

    Attributes
    ----------
    noise_std:
        Stationary standard deviation of the noise added to each axis of a frame action, m.
    noise_corr:
        AR(1) coefficient of the noise from one frame to the next (0: white noise).
    blind_prob:
        Probability that an episode runs the scripted policy without contacts.
    """

    noise_std: float = 0.006
    noise_corr: float = 0.7
    blind_prob: float = 0.3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"noise_std must be >= 0 m, got {self.noise_std}")
        if not 0 <= self.noise_corr < 1:
            raise ValueError(f"noise_corr must be in [0, 1), got {self.noise_corr}")
        if not 0 <= self.blind_prob <= 1:
            raise ValueError(f"blind_prob must be in [0, 1], got {self.blind_prob}")


class NoisyScriptedPolicy:
    """A task env's scripted baseline with correlated action noise and blind episodes.

    Parameters
    ----------
    env:
        The task env (a registered id of :data:`SCRIPTED_POLICIES`), possibly wrapped; its
        raw action space (metres per frame) bounds the noisy actions.
    task:
        The env id, e.g. ``"ToolPoke-v0"``.
    config:
        :class:`ScriptedNoiseConfig`.
    """

    def __init__(self, env, task: str, config: ScriptedNoiseConfig | None = None):
        if task not in SCRIPTED_POLICIES:
            raise ValueError(
                f"no scripted policy for {task!r}; tasks with one: {sorted(SCRIPTED_POLICIES)}"
            )
        self.cfg = config or ScriptedNoiseConfig()
        space = env.unwrapped.action_space
        self.low, self.high = np.asarray(space.low, float), np.asarray(space.high, float)
        self._scripted = {
            blind: SCRIPTED_POLICIES[task].for_env(
                env, contact_fn=no_contacts if blind else ground_truth_contacts
            )
            for blind in (False, True)
        }
        self.rng = np.random.default_rng(0)
        self.blind = False
        self.noise = np.zeros_like(self.low)

    @property
    def scripted(self):
        """The scripted policy of the current episode."""
        return self._scripted[self.blind]

    def reset(self, seed: int | None = None) -> None:
        """Start an episode: draw whether it is blind and restart the noise."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.blind = bool(self.rng.random() < self.cfg.blind_prob)
        self.noise = np.zeros_like(self.low)
        self.scripted.reset()

    def __call__(self, obs: dict, info: dict) -> np.ndarray:
        cfg = self.cfg
        innovation = self.rng.standard_normal(self.noise.shape)
        self.noise = cfg.noise_corr * self.noise + np.sqrt(1.0 - cfg.noise_corr**2) * (
            cfg.noise_std * innovation
        )
        action = np.asarray(self.scripted(obs, info), float) + self.noise
        return np.clip(action, self.low, self.high).astype(np.float32)
