"""Perception data from task envs (``perception.generate --task``) and fine-tuning on it."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from perception.data import GenerationConfig, Manifest, generate_chunk
from perception.generate import main as generate_main

W, H = 80, 60
TASK = "ToolPoke-v0"
SMALL = dict(base_channels=4, depth=2, crop_size=(30, 40), obj_ref_size=(30, 40))
#: One tiny epoch on the poke data's episodes 0-1, validated on episode 2 (TrainConfig fields).
TINY_TRAINING = dict(
    epochs=1, batch_size=6, val_episodes=[2], progress=False, norm_frames=8, threads=1
)


@pytest.fixture(scope="module")
def poke_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("poke") / "data"
    argv = ["--task", TASK, "--episodes", "3", "--frames-per-episode", "6", "--width", str(W)]
    argv += ["--height", str(H), "--episodes-per-shard", "3", "--out", str(out), "--no-progress"]
    assert generate_main(argv) == 0
    return out


def test_task_generation_records_the_env_and_its_policy(poke_data: Path, capsys) -> None:
    manifest = Manifest.load(poke_data)
    env = manifest.config["environment"]
    assert manifest.config["task"] == TASK and env["env_id"] == TASK
    assert "task_config" in env and "scripted_noise_config" in env and "ou_config" not in env
    # The task's own timing (10 Hz frame actions), not ContactPanda-v0's tick actions.
    assert env["env_config"]["action_mode"] == "frame"
    assert env["env_config"]["episode_seconds"] == 6.0
    with h5py.File(poke_data / "shard-00000.h5") as f:
        for g in f["episodes"].values():
            assert 1 <= g.attrs["num_frames"] <= 6
            assert g["depth"].shape[1:] == (H, W)
            # The held stick is in the image: the scripted policy works above the table.
            assert g["ee_uv"][:, 0].min() >= 0 and g["ee_uv"][:, 0].max() < W
    # ContactPanda-v0 data cannot be added to it, and the error says why first.
    argv = ["--episodes", "3", "--frames-per-episode", "6", "--width", str(W), "--height", str(H)]
    argv += ["--episodes-per-shard", "3", "--out", str(poke_data), "--no-progress"]
    assert generate_main(argv) == 2
    err = capsys.readouterr().err
    assert "different config (task: 'ToolPoke-v0' != None; environment." in err


def test_task_generation_is_seeded_and_differs_from_contact_panda(
    poke_data: Path, tmp_path: Path
) -> None:
    cfg = GenerationConfig(
        episodes=3, episodes_per_shard=3, frames_per_episode=6, width=W, height=H, task=TASK
    )
    rec = generate_chunk(cfg, [0, 1, 2], tmp_path / "again")
    panda = generate_chunk(
        GenerationConfig(episodes=1, frames_per_episode=2, width=W, height=H), [0], tmp_path / "p"
    )
    with (
        h5py.File(poke_data / rec.filename) as a,
        h5py.File(tmp_path / "again" / rec.filename) as b,
        h5py.File(tmp_path / "p" / panda.filename) as c,
    ):
        for name in a["episodes"]:
            for key in ("depth", "flow", "proprio", "contact_uv"):
                np.testing.assert_array_equal(a["episodes"][name][key], b["episodes"][name][key])
        first = a["episodes/000000/depth"][0]
        assert not np.array_equal(first, c["episodes/000000/depth"][0])


def test_task_config_validation() -> None:
    with pytest.raises(ValueError, match="task must be None"):
        GenerationConfig(task="NoSuchTask-v0")
    with pytest.raises(ValueError, match="size_range applies to ContactPanda"):
        GenerationConfig(task=TASK, size_range=(0.05, 0.1))
    with pytest.raises(ValueError, match=r"frames_per_episode must be in \[1, 60\]"):
        GenerationConfig(task=TASK, frames_per_episode=61)
    assert GenerationConfig(task=TASK).frames_per_episode == 60
    assert GenerationConfig(task="BookInsertion-v0").frames_per_episode == 100


def test_noisy_scripted_policy_is_seeded_bounded_and_sometimes_blind() -> None:
    from contact_gym.envs.tool_poke import ToolPokeEnv
    from policies.noisy_scripted import NoisyScriptedPolicy, ScriptedNoiseConfig

    env = ToolPokeEnv(width=W, height=H, obs_keys=("proprio",))

    def rollout(policy, seed, steps=8):
        obs, info = env.reset(seed=3)
        policy.reset(seed=seed)
        actions = []
        for _ in range(steps):
            actions.append(policy(obs, info))
            obs, _, _, _, info = env.step(actions[-1])
        return np.array(actions)

    policy = NoisyScriptedPolicy(env, TASK)
    a, b, c = rollout(policy, 1), rollout(policy, 1), rollout(policy, 2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    high = env.action_space.high
    assert np.all(np.abs(a) <= high + 1e-7) and np.all(np.abs(c) <= high + 1e-7)
    # Without noise the actions are the scripted policy's own.
    quiet = NoisyScriptedPolicy(env, TASK, ScriptedNoiseConfig(noise_std=0.0, blind_prob=0.0))
    scripted = rollout(quiet, 1)
    obs, info = env.reset(seed=3)
    quiet.scripted.reset()
    np.testing.assert_allclose(scripted[0], quiet.scripted(obs, info), atol=1e-7)
    blind = NoisyScriptedPolicy(env, TASK, ScriptedNoiseConfig(blind_prob=1.0))
    blind.reset(seed=0)
    assert blind.blind and blind.scripted.contact_fn.__name__ == "no_contacts"
    draws = []
    for seed in range(40):
        policy.reset(seed=seed)
        draws.append(policy.blind)
    assert 0 < sum(draws) < 40  # blind_prob 0.3
    with pytest.raises(ValueError, match="no scripted policy"):
        NoisyScriptedPolicy(env, "ContactPanda-v0")
    with pytest.raises(ValueError, match="noise_corr"):
        ScriptedNoiseConfig(noise_corr=1.0)
    env.close()


def test_fine_tuning_starts_from_the_checkpoint(poke_data: Path, tmp_path: Path) -> None:
    from perception.checkpoint import load_checkpoint
    from perception.train import TrainConfig, train

    common = dict(data=str(poke_data), **TINY_TRAINING)
    base = train(TrainConfig(**common, model_overrides=SMALL, out_dir=str(tmp_path / "base")))
    base_ckpt = load_checkpoint(base["checkpoint"])
    # A vanishing lr: the weights stay those of the checkpoint, so they were loaded.
    frozen = train(
        TrainConfig(
            **common,
            lr=1e-12,
            weight_decay=0.0,
            init_checkpoint=base["checkpoint"],
            out_dir=str(tmp_path / "ft"),
        )
    )
    tuned = load_checkpoint(frozen["checkpoint"])
    # (Parameters only: batch-norm statistics move in training whatever the lr.)
    tuned_params = dict(tuned.build_model().named_parameters())
    for name, value in base_ckpt.build_model().named_parameters():
        torch.testing.assert_close(tuned_params[name], value)
    assert tuned.model_config == base_ckpt.model_config
    assert tuned.normalization.to_dict() == base_ckpt.normalization.to_dict()
    init = tuned.train_info["init"]
    assert init["path"] == base["checkpoint"] and init["data_task"] == TASK
    assert init["train_episodes"] == base["train_episodes"]
    assert tuned.train_info["data_task"] == TASK
    json.dumps(init)  # a plain record
    with pytest.raises(ValueError, match="architecture from the checkpoint"):
        train(
            TrainConfig(
                **common,
                model_overrides={"base_channels": 8},
                init_checkpoint=base["checkpoint"],
                out_dir=str(tmp_path / "bad"),
            )
        )
    # Data whose flow was computed otherwise than the checkpoint's training data's.
    other = tmp_path / "noflow"
    argv = ["--task", TASK, "--episodes", "3", "--frames-per-episode", "2", "--width", str(W)]
    argv += ["--height", str(H), "--flow", "none", "--out", str(other), "--no-progress"]
    assert generate_main(argv) == 0
    with pytest.raises(ValueError, match="trained on dis_depth flow"):
        train(
            TrainConfig(
                **{**common, "data": str(other)},
                init_checkpoint=base["checkpoint"],
                out_dir=str(tmp_path / "flow"),
            )
        )
    with pytest.raises(FileNotFoundError, match="no checkpoint file"):
        train(TrainConfig(**common, init_checkpoint=str(tmp_path / "nope.pt")))


def test_training_mixes_datasets_and_records_them(poke_data: Path, tmp_path: Path) -> None:
    from torch.utils.data import ConcatDataset

    from perception.cache import CropCache
    from perception.checkpoint import load_checkpoint
    from perception.data import ContactFrameDataset
    from perception.evaluate import held_out_episodes
    from perception.model import ModelConfig
    from perception.train import SourceTagged, TrainConfig, train
    from perception.train import main as train_main

    panda = tmp_path / "panda"
    argv = ["--episodes", "2", "--frames-per-episode", "6", "--width", str(W), "--height", str(H)]
    assert generate_main([*argv, "--out", str(panda), "--no-progress"]) == 0
    common = dict(data=str(poke_data), model_overrides=SMALL, **TINY_TRAINING)
    own = len(ContactFrameDataset(poke_data, episodes=[0, 1]))
    for cache in (False, True):  # frames read from the shards each time, or cached crops
        result = train(
            TrainConfig(
                **common, mix=[(str(panda), None)], cache_crops=cache, out_dir=str(tmp_path / "mix")
            )
        )
        assert result["train_frames"] == own + len(ContactFrameDataset(panda))
    info = load_checkpoint(result["checkpoint"]).train_info
    assert info["mix"] == [
        {"data": str(panda), "data_seed": 0, "data_task": None, "train_episodes": [0, 1]}
    ]
    # Its ContactPanda-v0 episodes are training episodes: no test set may hold them.
    ckpt = load_checkpoint(result["checkpoint"])
    with pytest.raises(ValueError, match="trained on test episodes"):
        held_out_episodes([ckpt], [1], data_seed=0, data_task=None)
    assert held_out_episodes([ckpt], [5], data_seed=0, data_task=None) == [5]

    # Both datasets number their episodes from 0: the cached object references of episode 0
    # of each are kept apart.
    config = ModelConfig.from_name("im2contact", image_size=(H, W), **SMALL)
    parts = [
        ContactFrameDataset(root, episodes=[0], load_flow=True, load_obj_ref=True)
        for root in (poke_data, panda)
    ]
    cache = CropCache(
        ConcatDataset([SourceTagged(p, k) for k, p in enumerate(parts)]), config, progress=False
    )
    assert cache.obj_refs.shape[0] == 2
    assert not torch.equal(cache[0]["obj_ref"], cache[len(parts[0])]["obj_ref"])

    bad = [
        ([(str(poke_data), None)], "is TrainConfig.data itself"),
        ([(str(panda), [0, 7])], r"episodes \[7\] are not in"),
    ]
    noflow = tmp_path / "noflow"
    assert generate_main([*argv, "--flow", "none", "--out", str(noflow), "--no-progress"]) == 0
    bad.append(([(str(noflow), None)], "has flow none"))
    for mix, message in bad:
        with pytest.raises(ValueError, match=message):
            train(TrainConfig(**common, mix=mix, out_dir=str(tmp_path / "bad")))
    with pytest.raises(SystemExit):
        train_main(["--data", str(poke_data), "--mix", str(panda), "0-x"])
