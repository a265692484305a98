"""The shipped im2contact weights load without arguments and run inside the env wrapper."""

from __future__ import annotations

import numpy as np
import pytest

from contact_gym.envs import ContactPandaEnv
from contact_gym.wrappers import Im2ContactObservation
from perception.predictor import Im2Contact


@pytest.fixture(scope="module")
def shipped():
    return Im2Contact.from_pretrained(threads=1)


def test_shipped_checkpoint_is_the_full_im2contact(shipped):
    cfg = shipped.model.config
    assert (cfg.crop, cfg.obj_ref, cfg.flow) == (True, True, True)
    assert tuple(cfg.image_size) == (240, 320)


def test_shipped_model_predicts_a_crop_probability_map(shipped):
    env = ContactPandaEnv()
    obs, info = env.reset(seed=3)
    ref, ref_uv, prev = env.render_object_reference(), info["ee_pixel"], obs["depth"]
    obs, _, _, _, info = env.step(np.array([0.0, 0.0, -0.03]))
    prob = shipped.predict(
        obs["depth"], obs["ee_pixel"], prev_depth=prev, obj_ref=ref, obj_ref_ee_uv=ref_uv
    )
    env.close()
    assert prob.shape == (240, 320) and prob.dtype == np.float32
    assert np.isfinite(prob).all() and prob.min() >= 0.0 and prob.max() <= 1.0
    # Outside the 90 x 110 window around the EE pixel the probability is exactly zero.
    assert np.count_nonzero(prob) <= 90 * 110
    u, v = obs["ee_pixel"]
    rows, cols = np.nonzero(prob)
    assert np.all(np.abs(rows - v) <= 90) and np.all(np.abs(cols - u) <= 110)


def test_shipped_variants_by_name():
    from perception.predictor import PRETRAINED, default_weights_path

    tof = Im2Contact.from_pretrained("im2contact_small_tof", threads=1)
    assert tof.train_info["train_config"]["depth_noise"] == "tof"
    clean = Im2Contact.from_pretrained("im2contact_small", threads=1)
    assert clean.train_info["train_config"].get("depth_noise") is None
    assert tof.model.config == clean.model.config  # the same network, other training data
    for name in PRETRAINED:
        assert default_weights_path(name).with_suffix(".json").is_file(), name
    with pytest.raises(ValueError, match="unknown shipped weights"):
        default_weights_path("im2contact_large")


def test_model_source_wrapper_steps(shipped):
    env = Im2ContactObservation(ContactPandaEnv(), source="model", predictor=shipped)
    obs, info = env.reset(seed=5)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.array([0.0, 0.0, -0.03]))
        assert env.observation_space.contains(obs)
    metrics = info["contact_metrics"]
    assert set(metrics) == {"tp", "fp", "fn", "precision", "recall"}
    assert 0.0 <= metrics["precision"] <= 1.0 and 0.0 <= metrics["recall"] <= 1.0
    assert env.last_probability.shape == (240, 320)
    env.close()


def test_shipped_toolpoke_model_finds_the_stick_better_than_the_default(tmp_path):
    """``im2contact_small_poke`` (the default fine-tuned on ToolPoke-v0) on unseen episodes."""
    from perception.evaluate import evaluate_checkpoints
    from perception.generate import main as generate
    from perception.predictor import default_weights_path

    data = tmp_path / "poke"
    # One episode (60 frames) is enough to tell the two apart; each frame costs both networks.
    argv = ["--task", "ToolPoke-v0", "--episodes", "1", "--seed", "5", "--out", str(data)]
    assert generate([*argv, "--no-progress"]) == 0
    paths = [default_weights_path(n) for n in ("im2contact_small", "im2contact_small_poke")]
    report = evaluate_checkpoints(paths, str(data), episodes=[0], bf16=True, progress=False)
    default, poke = report["results"]["sim"].values()
    assert poke["tp"] + poke["fn"] > 10  # the stick touched the table
    assert poke["f1"] >= 0.8 and poke["f1"] > default["f1"] + 0.1, (poke, default)
    tuned = Im2Contact.from_pretrained("im2contact_small_poke", threads=1)
    assert tuned.train_info["data_task"] == "ToolPoke-v0"
    assert tuned.train_info["init"]["path"].endswith("im2contact_small.pt")
