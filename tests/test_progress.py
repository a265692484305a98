"""policies.progress: a training's progress as log lines."""

from __future__ import annotations

import io

import gymnasium as gym
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv

from policies.progress import ProgressLog


def test_lines_tell_steps_rate_time_left_and_recent_successes():
    with pytest.raises(ValueError, match="every_s must be > 0"):
        ProgressLog(every_s=0)
    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    stream = io.StringIO()
    log = ProgressLog(every_s=1e-9, stream=stream)  # a line at every rollout boundary
    model.learn(total_timesteps=96, callback=log)
    # Rollouts start at 0 (nothing done: no line), 32 and 64; then the end at 96.
    assert [line.split(" steps")[0] for line in log.lines] == ["32/96", "64/96", "96/96"]
    assert log.lines[-1].startswith("96/96 steps (100%), ") and "0 min left" in log.lines[-1]
    assert stream.getvalue().splitlines() == log.lines
    assert "success" not in log.lines[-1]  # Pendulum reports no is_success
    model.ep_success_buffer.extend([True, False, True, True])
    log._print()
    assert log.lines[-1].endswith("success 75% of the last 4 episodes")
    venv.close()


def test_a_run_that_ends_past_its_total_reads_100_percent_and_nothing_left():
    # SB3 rounds the total up to whole rollouts: 2 rollouts of 32 for a total of 40.
    venv = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    log = ProgressLog(every_s=1e9, stream=io.StringIO())  # only the final line
    model.learn(total_timesteps=40, callback=log)
    assert model.num_timesteps == 64
    assert len(log.lines) == 1 and log.lines[0].startswith("64/40 steps (100%), ")
    assert "0 min left" in log.lines[-1]
    venv.close()
