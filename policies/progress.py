"""Progress of a training as log lines, for runs whose output goes to a file.

SB3's progress bar (rich) draws only on a terminal; written to a log it shows nothing until
the run ends, so a run left in the background for hours gives no sign of how far it is.
:class:`ProgressLog` prints one line every so many seconds instead.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback


class ProgressLog(BaseCallback):
    """An SB3 callback that prints, at most every ``every_s`` seconds (checked between
    rollouts) and at the end, the env steps done of the run's total, the steps per second
    since the start, the time left at that rate and the success rate of the latest episodes
    (SB3's ``ep_success_buffer``: the last 100 episodes whose final ``info`` had
    ``is_success``).

    Parameters
    ----------
    every_s : float
        Seconds between lines, > 0.
    stream : text stream, optional
        Where the lines go (default ``sys.stderr`` at the time of printing).
    """

    def __init__(self, every_s: float = 60.0, stream: TextIO | None = None):
        super().__init__()
        if not every_s > 0:
            raise ValueError(f"every_s must be > 0 seconds, got {every_s}")
        self.every_s, self.stream = float(every_s), stream
        self.lines: list[str] = []

    def _on_training_start(self) -> None:
        self._t0 = self._last = time.perf_counter()
        self._start_steps = int(self.model.num_timesteps)
        # learn() has set its total: the resumed part's end for a resumed run.
        self._total = int(self.model._total_timesteps)

    def _on_rollout_start(self) -> None:
        due = time.perf_counter() - self._last >= self.every_s
        if due and self.model.num_timesteps > self._start_steps:
            self._print()

    def _on_training_end(self) -> None:
        self._print()

    def _on_step(self) -> bool:
        return True

    def _print(self) -> None:
        now = time.perf_counter()
        self._last = now
        steps = int(self.model.num_timesteps)
        rate = (steps - self._start_steps) / max(now - self._t0, 1e-9)
        # SB3 collects whole rollouts, so a run ends past its total (40,960 of 40,000): the
        # count stays the true one, the fraction and the time left stop at done.
        left = max(self._total - steps, 0) / rate if rate > 0 else float("inf")
        done = min(steps / max(self._total, 1), 1.0)
        line = (
            f"{steps:,}/{self._total:,} steps ({done:.0%}), "
            f"{rate:.1f} steps/s, {_duration(left)} left"
        )
        successes = self.model.ep_success_buffer
        if successes:
            line += f", success {np.mean(successes):.0%} of the last {len(successes)} episodes"
        self.lines.append(line)
        print(line, file=self.stream or sys.stderr, flush=True)


def _duration(seconds: float) -> str:
    if not np.isfinite(seconds):
        return "?"
    minutes = int(round(seconds / 60))
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"
