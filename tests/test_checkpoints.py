"""policies.checkpoints: checkpoint folders are complete or absent, the latest is found."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import contact_gym
from policies.checkpoints import PeriodicCheckpoint, latest_checkpoint, write_checkpoint


@pytest.fixture()
def agent():
    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    yield model, venv
    venv.close()


def test_write_keeps_only_the_latest_and_latest_finds_it(agent, tmp_path):
    model, venv = agent
    assert latest_checkpoint(tmp_path / "none") is None
    model.num_timesteps = 32
    first = write_checkpoint(model, venv, tmp_path, {"settings": {"seed": 0}})
    model.num_timesteps = 64
    second = write_checkpoint(model, venv, tmp_path, {"settings": {"seed": 0}})
    assert not first.exists() and second.name == "step_64"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_64"]
    found = latest_checkpoint(tmp_path)
    assert found.path == second and found.timesteps == 64
    assert found.record == {
        "settings": {"seed": 0},
        "timesteps_done": 64,
        "package_version": contact_gym.__version__,
    }
    loaded = PPO.load(found.path / "model.zip", device="cpu")
    assert loaded.num_timesteps == 64
    stats = VecNormalize.load(str(found.path / "vecnormalize.pkl"), venv)
    np.testing.assert_allclose(stats.obs_rms.mean, venv.obs_rms.mean)


def test_an_interrupted_write_leaves_the_previous_checkpoint(agent, tmp_path, monkeypatch):
    model, venv = agent
    model.num_timesteps = 32
    write_checkpoint(model, venv, tmp_path, {})

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(venv, "save", interrupted)
    model.num_timesteps = 64
    with pytest.raises(KeyboardInterrupt):
        write_checkpoint(model, venv, tmp_path, {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_32"]  # no partial step_64
    assert latest_checkpoint(tmp_path).timesteps == 32
    # A hidden temporary folder a killed process left is ignored, then cleared.
    (tmp_path / ".tmp-step_96-x").mkdir()
    assert latest_checkpoint(tmp_path).timesteps == 32
    monkeypatch.undo()
    write_checkpoint(model, venv, tmp_path, {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_64"]


def test_a_checkpoint_changed_by_hand_is_named(agent, tmp_path):
    model, venv = agent
    model.num_timesteps = 32
    path = write_checkpoint(model, venv, tmp_path, {})
    (path / "vecnormalize.pkl").unlink()
    with pytest.raises(ValueError, match="step_32 lacks vecnormalize.pkl"):
        latest_checkpoint(tmp_path)
    model.num_timesteps = 64
    path = write_checkpoint(model, venv, tmp_path, {})
    (path / "run.json").write_text("{")
    with pytest.raises(ValueError, match="run.json does not parse"):
        latest_checkpoint(tmp_path)


def test_the_callback_writes_every_interval_between_rollouts(agent, tmp_path):
    model, _ = agent
    with pytest.raises(ValueError, match="must be > 0 env steps"):
        PeriodicCheckpoint(0, tmp_path, {})
    callback = PeriodicCheckpoint(64, tmp_path, {"settings": {"n": 1}})
    model.learn(total_timesteps=160, callback=callback)
    # Rollouts start at 0, 32, ..., 128: 64 and 128 are 64 apart from the last written;
    # the end of training at 160 is written too.
    assert callback.written == [64, 128, 160]
    found = latest_checkpoint(tmp_path)
    assert found.timesteps == 160
    assert json.loads((found.path / "run.json").read_text())["settings"] == {"n": 1}
