"""A trained agent of ``examples/train_ppo.py``, loaded from its output directory.

The script saves ``model.zip`` (the SB3 policy), ``vecnormalize.pkl`` (the observation
statistics it acted on) and ``eval.json`` (its settings and held-out result). The agent's
env is rebuilt from that record (:func:`~policies.agent_env.make_agent_env`), so a
saved agent can be run, evaluated again or probed from Python with the observations it was
trained on::

    from policies.saved_agent import load_agent
    agent = load_agent("outputs/ppo_BookInsertion-v0_ground_truth_seed0")
    result = agent.evaluate()  # the record's held-out seeds: its success rate again
    blind = agent.evaluate(blind_contacts=True)  # the same seeds, no contact shown
    env = agent.make_env()
    obs, info = env.reset(seed=1)
    action, _ = agent.predict(obs)
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from policies.agent_env import AGENT_ENV_OPTIONS, default_image_size, make_agent_env
from policies.checkpoints import CHECKPOINT_FILES
from policies.evaluation import evaluate_policy, space_mismatch
from policies.extractors import set_bf16

#: The files a training run leaves in its directory, all needed to load it.
AGENT_FILES = ("model.zip", "vecnormalize.pkl", "eval.json")


def env_options(record: dict[str, Any]) -> dict[str, Any]:
    """:func:`make_agent_env`'s arguments that rebuild the env a training record describes
    (its ``eval.json``); the options it lacks (older records) take their defaults."""
    options = {key: record[key] for key in AGENT_ENV_OPTIONS if record.get(key) is not None}
    if "heatmap_crop" in options:
        options["heatmap_crop"] = tuple(options["heatmap_crop"])
    image_size = record.get("image_size")
    return {
        "task": record["task"],
        "contact": record["contact"],
        "image_size": tuple(image_size) if image_size else default_image_size(record["contact"]),
        **options,
    }


@dataclass
class SavedAgent:
    """A loaded agent: its policy, observation statistics and training record.

    Attributes
    ----------
    directory : Path
        Where it was loaded from.
    model : PPO or RecurrentPPO
        The policy (on the CPU).
    normalization : VecNormalize
        The training's observation statistics (frozen: ``training=False``); the policy acts
        on observations normalized by them.
    record : dict
        Its ``eval.json``: the settings it was trained with and its held-out result.
    """

    directory: Path
    model: PPO | RecurrentPPO
    normalization: VecNormalize
    record: dict[str, Any]

    @property
    def task(self) -> str:
        """The registered task id it was trained on."""
        return self.record["task"]

    @property
    def contact(self) -> str:
        """The contact source it was trained with (``none``, ``ground_truth``, ``model``)."""
        return self.record["contact"]

    def env_options(self) -> dict[str, Any]:
        """:func:`make_agent_env`'s arguments that rebuild the training's env."""
        return env_options(self.record)

    def make_env(self, **changes: Any) -> gym.Env:
        """The agent's env as it was trained (:meth:`env_options`), with ``changes`` to
        :func:`make_agent_env`'s arguments (e.g. ``contact="model"`` to feed a ground-truth
        agent the model's contacts, ``blind_contacts=True``, or an ``env_config`` with other
        sensor noise).

        Raises
        ------
        ValueError
            An unknown argument, or changes that give the agent other observations than
            it was trained on (their keys or shapes), which its policy cannot read.
        """
        unknown = sorted(set(changes) - {"task", "contact", "image_size", *AGENT_ENV_OPTIONS})
        if unknown:
            raise ValueError(
                f"unknown make_agent_env arguments {unknown}; known: task, contact, "
                f"image_size, {', '.join(AGENT_ENV_OPTIONS)}"
            )
        env = make_agent_env(**{**env_options(self.record), **changes})
        mismatch = space_mismatch(self.model.observation_space, env.observation_space)
        if mismatch is not None:
            env.close()
            raise ValueError(
                f"{changes} gives the agent in {self.directory} other observations than it "
                f"was trained on: the env's observation space {mismatch}"
            )
        return env

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """The policy's action for one observation of :meth:`make_env`'s env (not
        normalized: the training's statistics are applied here).

        ``state`` and ``episode_start`` carry a recurrent policy's LSTM state (as SB3's
        ``predict``); ``deterministic`` gives the mean action. Returns the action, in
        [-1, 1] per axis as the env takes it, and the next state.
        """
        batch = {key: np.asarray(value)[None] for key, value in observation.items()}
        normalized = self.normalization.normalize_obs(batch)
        if episode_start is None:
            episode_start = np.array([state is None])
        action, state = self.model.predict(
            normalized, state=state, episode_start=episode_start, deterministic=deterministic
        )
        return action[0], state

    def evaluate(
        self,
        seeds: Sequence[int] | None = None,
        video: str | Path | None = None,
        deterministic: bool = False,
        **changes: Any,
    ) -> dict:
        """:func:`~policies.evaluation.evaluate_policy` in :meth:`make_env`'s env (with
        ``changes``); ``seeds`` default to the record's held-out seeds, on which the result
        is the record's own when nothing is changed (the policy's samples are seeded per
        episode). Changes that give other observations are refused (:meth:`make_env`) when
        the evaluation builds its env, before any episode."""
        seeds = self.record.get("seeds") if seeds is None else seeds
        if not seeds:
            raise ValueError(f"no seeds given and {self.directory / 'eval.json'} records none")
        return evaluate_policy(
            self.model,
            self.normalization,
            lambda: self.make_env(**changes),
            seeds,
            None if video is None else Path(video),
            deterministic=deterministic,
        )


def load_agent(directory: str | Path, *, bf16: bool = False) -> SavedAgent:
    """Load the agent ``examples/train_ppo.py`` saved in ``directory``.

    Parameters
    ----------
    directory : str or Path
        The training's ``--out``: it holds ``model.zip``, ``vecnormalize.pkl`` and
        ``eval.json``. Or one of its checkpoints (``--out/checkpoints/step_<n>``, written
        with ``--checkpoint-every``), whose ``run.json`` stands for ``eval.json``: the
        record then holds the settings and ``timesteps_done`` but no held-out seeds, so
        :meth:`SavedAgent.evaluate` needs ``seeds``.
    bf16 : bool
        Run the heatmap CNN under bfloat16 autocast (a compute setting; fast only on CPUs
        with bfloat16 units).

    Raises
    ------
    FileNotFoundError
        The directory or one of its files is missing.
    ValueError
        ``eval.json`` does not say which task and contact source the agent was trained on,
        or ``vecnormalize.pkl`` is not the statistics of this policy's observations.
    """
    directory = Path(directory)
    missing = [name for name in AGENT_FILES if not (directory / name).is_file()]
    is_checkpoint = all((directory / name).is_file() for name in CHECKPOINT_FILES)
    if missing and not is_checkpoint:
        raise FileNotFoundError(
            f"{directory} is not a saved agent: it lacks {', '.join(missing)} (the files "
            "examples/train_ppo.py writes to its --out; a checkpoint folder of its "
            f"--checkpoint-every holds {', '.join(CHECKPOINT_FILES)})"
        )
    if missing:  # a checkpoint: its run.json holds the training's settings
        source = directory / "run.json"
        run = json.loads(source.read_text())
        record = {**run.get("settings", {}), "timesteps_done": run.get("timesteps_done")}
    else:
        source = directory / "eval.json"
        record = json.loads(source.read_text())
    absent = [key for key in ("task", "contact") if key not in record]
    if absent:
        raise ValueError(f"{source} does not record {absent}")
    algorithm = RecurrentPPO if record.get("recurrent") else PPO
    model = algorithm.load(directory / "model.zip", device="cpu")
    set_bf16(model.policy, bf16)
    # make_env checks the env it builds against the policy.
    normalization = load_normalization(
        directory / "vecnormalize.pkl", model.observation_space, str(directory / "model.zip")
    )
    return SavedAgent(directory, model, normalization, record)


def load_normalization(
    path: str | Path, observation_space: gym.Space, policy: str = "its policy"
) -> VecNormalize:
    """The observation statistics ``train_ppo.py`` saved to ``path`` (``vecnormalize.pkl``),
    frozen (``training=False``, rewards not normalized), without an env attached.

    ``VecNormalize.load`` wants an env to attach them to; unpickled as it does, they are
    checked against the policy's ``observation_space`` instead, so loading them builds no
    env (for an agent with the model's contacts that would load the predictor). ``policy``
    names the policy in the error (e.g. its ``model.zip``).

    Raises
    ------
    ValueError
        The file holds no ``VecNormalize``, or statistics of other observations.
    """
    path = Path(path)
    with open(path, "rb") as f:
        normalization = pickle.load(f)
    if not isinstance(normalization, VecNormalize):
        raise ValueError(
            f"{path} holds a {type(normalization).__name__}, not the VecNormalize statistics "
            "train_ppo.py saves"
        )
    mismatch = space_mismatch(observation_space, normalization.observation_space)
    if mismatch is not None:
        raise ValueError(f"{path} does not belong to {policy}: its observation space {mismatch}")
    normalization.training = False
    normalization.norm_reward = False
    return normalization
