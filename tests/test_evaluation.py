"""policies.agent_env and policies.evaluation: the agent's env and its held-out evaluation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from contact_gym.wrappers import BlindContacts, Im2ContactObservation
from perception.predictor import cpu_has_bf16_units
from policies import agent_env
from policies.agent_env import make_agent_env, vector_keys
from policies.evaluation import evaluate_policy, overlay, shown_contact_map


def _agent(contact: str):
    def make():
        return make_agent_env("BookInsertion-v0", contact, (120, 160))

    venv = DummyVecEnv([make])
    stats = VecNormalize(venv, norm_obs_keys=vector_keys(venv.observation_space))
    return PPO("MultiInputPolicy", stats, n_steps=16, batch_size=16, seed=0, device="cpu"), make


def test_evaluation_repeats_itself_and_records_the_first_episode(tmp_path):
    model, make = _agent("ground_truth")
    stats = model.get_env()
    video = tmp_path / "eval.mp4"
    first = evaluate_policy(model, stats, make, [7, 8], video)
    again = evaluate_policy(model, stats, make, [7, 8], None)
    assert first["seeds"] == [7, 8] and first["episodes"] == 2
    assert first["successes"] == again["successes"]
    assert first["outcomes"] == again["outcomes"]
    assert first["mean_return"] == pytest.approx(again["mean_return"])
    assert video.stat().st_size > 0
    assert not (tmp_path / "none.mp4").exists()


def test_evaluation_needs_seeds():
    model, make = _agent("none")
    with pytest.raises(ValueError, match="at least one seed"):
        evaluate_policy(model, model.get_env(), make, [])


def test_evaluation_refuses_an_env_with_other_observations():
    model, _ = _agent("ground_truth")
    blind = lambda: make_agent_env("BookInsertion-v0", "none", (120, 160))  # noqa: E731
    with pytest.raises(ValueError, match="other observations.*lacks \\['contact_"):
        evaluate_policy(model, model.get_env(), blind, [0])


def test_shown_contact_map_is_what_the_agent_was_shown():
    env = make_agent_env("BookInsertion-v0", "ground_truth", (120, 160))
    env.reset(seed=0)
    shown = shown_contact_map(env)
    assert shown is not None and shown.shape == (120, 160)
    assert shown_contact_map(make_agent_env("BookInsertion-v0", "none", (120, 160))) is None
    blind = BlindContacts(make_agent_env("BookInsertion-v0", "ground_truth", (120, 160)))
    assert shown_contact_map(blind) is None


def test_overlay_colours_only_where_the_heatmap_is():
    rgb = np.full((6, 8, 3), 100, np.uint8)
    heat = np.zeros((6, 8), np.float32)
    heat[2, 3] = 1.0
    out = overlay(rgb, heat, scale=2)
    assert out.shape == (12, 16, 3) and out.dtype == np.uint8
    assert (out[4:6, 6:8] != 100).any()  # the contact's pixel, scaled
    mask = np.ones((12, 16), bool)
    mask[4:6, 6:8] = False
    assert (out[mask] == 100).all()
    np.testing.assert_array_equal(overlay(rgb, None, scale=1), rgb)


def test_model_contacts_run_in_bf16_only_where_the_cpu_has_bf16_units(monkeypatch):
    for has_units in (False, True):
        monkeypatch.setattr(agent_env, "cpu_has_bf16_units", lambda has=has_units: has)
        env = make_agent_env("BookInsertion-v0", "model", (240, 320))
        wrapper = env
        while not isinstance(wrapper, Im2ContactObservation):
            wrapper = wrapper.env
        assert wrapper.predictor.bf16 is has_units
        env.close()


def test_cpu_has_bf16_units_reads_torch_and_says_no_where_torch_cannot_tell(monkeypatch):
    assert isinstance(cpu_has_bf16_units(), bool)
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        monkeypatch.setattr(torch.cpu, name, lambda: False, raising=False)
    assert cpu_has_bf16_units() is False
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)
    assert cpu_has_bf16_units() is True
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        monkeypatch.delattr(torch.cpu, name)
    assert cpu_has_bf16_units() is False
