"""BestCheckpoint keeps the best-scoring policy of a training and leaves the training as is."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from policies.selection import BestCheckpoint

SCORE_SECONDS = 0.05  # a scoring's stand-in cost, so the time spent scoring can be checked


def _model() -> tuple[PPO, VecNormalize]:
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    venv.seed(0)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=2, seed=0)
    return model, venv


def _params(model: PPO) -> list[torch.Tensor]:
    return [p.detach().clone() for p in model.policy.parameters()]


class ScriptedScore:
    """Scores in a set order; draws from torch's and numpy's global generators as an
    evaluation would, and keeps what it scored."""

    def __init__(self, scores: list[float], venv: VecNormalize):
        self.scores, self.venv = list(scores), venv
        self.seen: list[tuple[list[torch.Tensor], np.ndarray]] = []

    def __call__(self, model: PPO) -> float:
        torch.rand(5), np.random.rand(5)
        time.sleep(SCORE_SECONDS)
        self.seen.append((_params(model), self.venv.obs_rms.mean.copy()))
        return self.scores[len(self.seen) - 1]


def test_best_checkpoint_restores_the_best_policy_and_leaves_training_unchanged():
    plain, _ = _model()
    plain.learn(32 * 4)

    model, venv = _model()
    score = ScriptedScore([0.1, 0.6, 0.3, 0.6, 0.2], venv)
    selector = BestCheckpoint(score, every=32, venv=venv)
    start = time.perf_counter()
    model.learn(32 * 4, callback=selector)
    learn_seconds = time.perf_counter() - start
    # Scored before each of the 4 rollouts and after the last update.
    assert [s for s, _ in selector.history] == [0, 32, 64, 96, 128]
    assert [v for _, v in selector.history] == [0.1, 0.6, 0.3, 0.6, 0.2]
    # The scorings' random draws were put back: the same parameters as without them.
    for a, b in zip(_params(plain), _params(model), strict=True):
        assert torch.equal(a, b)
    # A tie keeps the earlier policy.
    assert selector.best_step == 32 and selector.best_score == 0.6
    best_params, best_mean = score.seen[1]
    assert any(not torch.equal(a, b) for a, b in zip(best_params, _params(model), strict=True))
    selector.restore()
    for a, b in zip(best_params, _params(model), strict=True):
        assert torch.equal(a, b)
    np.testing.assert_array_equal(venv.obs_rms.mean, best_mean)
    # The time spent scoring is counted: at least the five scorings' stand-in cost, and
    # less than all of learn(), which also ran four rollouts and updates.
    assert 5 * SCORE_SECONDS <= selector.seconds < learn_seconds
    record = selector.record()
    assert record.pop("seconds") == round(selector.seconds, 1)
    assert record == {
        "every": 32,
        "history": [[0, 0.1], [32, 0.6], [64, 0.3], [96, 0.6], [128, 0.2]],
        "best_step": 32,
        "best_score": 0.6,
    }


def test_best_checkpoint_scores_at_the_first_rollout_past_each_multiple():
    model, venv = _model()
    selector = BestCheckpoint(ScriptedScore([0.0] * 10, venv), every=80, venv=venv)
    model.learn(32 * 6, callback=selector)  # rollouts start at 0, 32, ..., 160
    assert [s for s, _ in selector.history] == [0, 96, 160, 192]
    assert selector.best_step == 0  # all tied: the first


def test_best_checkpoint_rejects_bad_settings():
    with pytest.raises(ValueError, match="every >= 1"):
        BestCheckpoint(lambda m: 0.0, every=0)
    with pytest.raises(RuntimeError, match="nothing scored yet"):
        BestCheckpoint(lambda m: 0.0, every=1).restore()
