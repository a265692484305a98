"""Keep the best policy a training passed through, judged on validation episodes.

PPO fine-tuning a cloned policy at a small step size wanders: on the NoSlide warm start
the rollout success rate moved between about 0.5 and 0.85 over 100,000 steps
(docs/rl_results.md), so the last policy is one draw among them. ``BestCheckpoint``
evaluates the policy every ``every`` env steps on episodes apart from training and
held-out evaluation (the caller's ``score``), keeps a copy of the best, and puts it back
when asked: model selection on a validation set, as SB3's ``EvalCallback`` does by mean
return, here by whatever ``score`` measures (success rate). Measured there, 50 validation
episodes a scoring were too few: the kept policies did worse on the held-out seeds than the
last ones (docs/rl_results.md).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize


class BestCheckpoint(BaseCallback):
    """Score the policy at the start, every ``every`` env steps and at the end of
    ``learn()``; keep the best-scoring policy (and ``venv``'s normalization statistics with
    it) for ``restore()``.

    The policy is scored before the rollout that follows an update, with the statistics it
    will act on. Scoring leaves the training as it would be without it: torch's and numpy's
    global random states are put back afterwards, so a training scored along the way ends
    with the same parameters as one that is not. Ties keep the earlier policy.

    Parameters
    ----------
    score:
        ``score(model) -> float``, higher is better (e.g. the success rate on validation
        seeds, evaluated with ``venv``'s current statistics).
    every:
        Env steps (all envs together) between scorings; rollouts are whole, so a scoring
        falls at the first rollout start at or past each multiple.
    venv:
        The training's VecNormalize whose statistics go with each policy; None: no
        normalization to keep.
    """

    def __init__(
        self,
        score: Callable[[BaseAlgorithm], float],
        every: int,
        venv: VecNormalize | None = None,
    ):
        super().__init__()
        if every < 1:
            raise ValueError(f"BestCheckpoint needs every >= 1 env step, got {every}")
        self.score, self.every, self.venv = score, int(every), venv
        #: (env steps, score) of every scoring, in order.
        self.history: list[tuple[int, float]] = []
        self.best_step: int | None = None
        self.best_score = -np.inf
        #: Wall-clock seconds spent scoring, which a training's own time then includes.
        self.seconds = 0.0
        self._best: dict | None = None
        self._next = 0

    def _evaluate(self) -> None:
        steps = int(self.model.num_timesteps)
        torch_state, np_state = torch.get_rng_state(), np.random.get_state()
        start = time.perf_counter()
        try:
            value = float(self.score(self.model))
        finally:
            self.seconds += time.perf_counter() - start
            torch.set_rng_state(torch_state)
            np.random.set_state(np_state)
        self.history.append((steps, value))
        self.logger.record("select/score", value)
        if value > self.best_score:
            self.best_score, self.best_step = value, steps
            self._best = {
                "policy": copy.deepcopy(self.model.policy.state_dict()),
                "obs_rms": copy.deepcopy(getattr(self.venv, "obs_rms", None)),
                "ret_rms": copy.deepcopy(getattr(self.venv, "ret_rms", None)),
            }

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self._next:
            self._evaluate()
            self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if not self.history or self.history[-1][0] != self.model.num_timesteps:
            self._evaluate()

    def restore(self) -> None:
        """Put the best policy (and its statistics) back into the model (and ``venv``)."""
        if self._best is None:
            raise RuntimeError("BestCheckpoint.restore: nothing scored yet (learn() not run)")
        self.model.policy.load_state_dict(self._best["policy"])
        if self.venv is not None:
            self.venv.obs_rms = copy.deepcopy(self._best["obs_rms"])
            self.venv.ret_rms = copy.deepcopy(self._best["ret_rms"])

    def record(self) -> dict:
        """What was scored and chosen, for a results file."""
        return {
            "every": self.every,
            "history": [[s, v] for s, v in self.history],
            "best_step": self.best_step,
            "best_score": None if self.best_step is None else self.best_score,
            "seconds": round(self.seconds, 1),
        }
