"""policies.saved_agent: a train_ppo.py agent loaded from its directory acts and evaluates
as it did in the script."""

from __future__ import annotations

import json
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from sb3_contrib import RecurrentPPO

from policies.saved_agent import load_agent

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import train_ppo  # noqa: E402

TINY_RUN = ["--timesteps", "64", "--n-steps", "64", "--batch-size", "64", "--n-envs", "1"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("agent")
    train_ppo.main(
        ["--task", "ToolPoke-v0", *TINY_RUN, "--eval-episodes", "2", "--no-video"]
        + ["--out", str(out)]
    )
    return out


def test_loaded_agent_evaluates_to_its_record_and_acts_as_evaluated(trained):
    agent = load_agent(trained)
    record = json.loads((trained / "eval.json").read_text())
    assert (agent.task, agent.contact) == ("ToolPoke-v0", "ground_truth")
    assert agent.env_options()["image_size"] == tuple(record["image_size"]) == (120, 160)
    # The record's held-out seeds, the samples seeded per episode: the script's figures.
    again = agent.evaluate()
    assert again["seeds"] == record["seeds"]
    assert again["successes"] == record["successes"]
    assert again["mean_return"] == pytest.approx(record["mean_return"], rel=1e-6)
    mean_action = agent.evaluate(deterministic=True)
    assert mean_action["successes"] == record["successes_mean_action"]
    # predict() on the raw observations of make_env() is the policy the evaluation ran.
    seed = record["seeds"][0]
    env = agent.make_env()
    obs, _ = env.reset(seed=seed)
    total, done, frames = 0.0, False, 0
    while not done:
        action, _ = agent.predict(obs, deterministic=True)
        assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1)
        obs, reward, terminated, truncated, _ = env.step(action)
        total, done, frames = total + float(reward), terminated or truncated, frames + 1
    env.close()
    first = agent.evaluate(seeds=[seed], deterministic=True)
    assert frames == first["outcomes"][0]["frames"]
    assert total == pytest.approx(first["mean_return"], rel=1e-5)


def test_changes_that_keep_the_observations_run_and_others_are_refused(trained):
    agent = load_agent(trained)
    blind = agent.evaluate(seeds=[7], blind_contacts=True)
    assert blind["seeds"] == [7] and blind["episodes"] == 1
    with pytest.raises(ValueError, match="other observations .* lacks \\['contact_heatmap'"):
        agent.make_env(contact="none")
    with pytest.raises(ValueError, match="other observations"):
        agent.evaluate(seeds=[7], observe_target=True)
    with pytest.raises(ValueError, match="unknown make_agent_env arguments \\['camera'\\]"):
        agent.make_env(camera="left")


def test_a_recurrent_agent_loads_as_one_and_carries_its_state(tmp_path):
    train_ppo.main(
        ["--task", "ToolPoke-v0", "--contact", "none", "--recurrent", *TINY_RUN]
        + ["--eval-episodes", "1", "--no-video", "--out", str(tmp_path)]
    )
    agent = load_agent(tmp_path)
    assert isinstance(agent.model, RecurrentPPO)
    assert agent.evaluate()["successes"] == agent.record["successes"]
    env = agent.make_env()
    obs, _ = env.reset(seed=3)
    _, state = agent.predict(obs)
    _, later = agent.predict(env.step(env.action_space.sample())[0], state)
    assert not np.allclose(later[0], state[0])  # the LSTM state moved on
    env.close()


def test_load_agent_names_what_is_missing(tmp_path, trained):
    with pytest.raises(FileNotFoundError, match="lacks model.zip, vecnormalize.pkl, eval.json"):
        load_agent(tmp_path)
    for name in ("model.zip", "vecnormalize.pkl"):
        (tmp_path / name).write_bytes((trained / name).read_bytes())
    (tmp_path / "eval.json").write_text(json.dumps({"task": "ToolPoke-v0"}))
    with pytest.raises(ValueError, match="does not record \\['contact'\\]"):
        load_agent(tmp_path)


def test_statistics_of_another_agent_are_refused(trained, tmp_path):
    other = tmp_path / "none"
    train_ppo.main(
        ["--task", "ToolPoke-v0", "--contact", "none", *TINY_RUN]
        + ["--eval-episodes", "1", "--no-video", "--out", str(other)]
    )
    mixed = tmp_path / "mixed"
    shutil.copytree(trained, mixed)
    shutil.copy(other / "vecnormalize.pkl", mixed / "vecnormalize.pkl")
    with pytest.raises(ValueError, match="does not belong to .*model.zip.*lacks \\['contact_"):
        load_agent(mixed)
    # --eval-only reads the statistics as load_agent does, without building an env for them
    with pytest.raises(ValueError, match="does not belong to .*model.zip.*lacks \\['contact_"):
        train_ppo.main(["--eval-only", "--out", str(mixed), "--eval-episodes", "1", "--no-video"])
    (mixed / "vecnormalize.pkl").write_bytes(pickle.dumps({"not": "stats"}))
    with pytest.raises(ValueError, match="holds a dict, not the VecNormalize"):
        load_agent(mixed)


def test_a_checkpoint_of_a_training_loads_as_an_agent(tmp_path):
    """A --checkpoint-every folder loads with its run.json as the record; the one of a
    training's end is the agent the training saved."""
    out = tmp_path / "run"
    train_ppo.main(
        ["--task", "ToolPoke-v0", "--timesteps", "64", "--n-steps", "32", "--batch-size", "32"]
        + ["--n-envs", "1", "--checkpoint-every", "32", "--eval-episodes", "1", "--no-video"]
        + ["--out", str(out)]
    )
    checkpoint = load_agent(out / "checkpoints" / "step_64")
    final = load_agent(out)
    assert checkpoint.task == "ToolPoke-v0" and checkpoint.record["timesteps_done"] == 64
    assert checkpoint.model.num_timesteps == 64
    with pytest.raises(ValueError, match="records none"):
        checkpoint.evaluate()  # no held-out seeds in a checkpoint's record
    result = checkpoint.evaluate(seeds=final.record["seeds"])
    assert result["successes"] == final.record["successes"]
    obs, _ = checkpoint.make_env().reset(seed=3)
    np.testing.assert_array_equal(
        checkpoint.predict(obs, deterministic=True)[0], final.predict(obs, deterministic=True)[0]
    )
