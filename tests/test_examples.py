"""The examples run end to end on tiny budgets and write what they promise."""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
import sys
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from contact_gym.wrappers import BlindContacts
from perception.predictor import cpu_has_bf16_units
from policies import extractors
from policies.agent_env import contact_model_uses_bf16, make_agent_env, newest_frame

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import gap_side_probe  # noqa: E402
import rollout  # noqa: E402
import train_ppo  # noqa: E402

# 64 steps in one rollout of 64 frames: with the default rollout (512 frames an env) PPO
# would collect 512 frames before its first update, whatever --timesteps asks for.
TINY_RUN = ["--timesteps", "64", "--n-steps", "64", "--batch-size", "64"]


def test_rollout_writes_video_and_contact_sheet(tmp_path):
    rollout.main(["--frames", "6", "--tiles", "4", "--scale", "1", "--out", str(tmp_path)])
    assert (tmp_path / "rollout.mp4").stat().st_size > 0
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    sheet = cv2.imread(str(tmp_path / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[1] == 4 * 320


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--frames", "0"], "--frames, --scale and --tiles must be at least 1"),
        (["--tiles", "0"], "--frames, --scale and --tiles must be at least 1"),
        (["--scale", "0"], "--frames, --scale and --tiles must be at least 1"),
        (["--seed", "-1"], "--seed -1: must be at least 0"),
    ],
)
def test_rollout_refuses_bad_options_before_writing(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as stop:
        rollout.main([*argv, "--out", str(tmp_path / "out")])
    assert stop.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_train_ppo_names_bad_options_and_env_errors_of_its_subprocesses(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # the default output folder is under outputs/
    for argv, message in (
        (["--task", "Nope-v0"], "--task Nope-v0: no such registered environment; contact-gym's"),
        (["--task", "ContactPanda-v0"], "the exploration env has no reward or success to learn"),
        (["--seed", "-1"], "--seed -1: must be at least 0"),
        (["--n-envs", "0"], "--n-envs 0: must be at least 1"),
        (["--image-size", "0", "-3"], "--image-size 0 -3: rows and columns must be at least 1"),
    ):
        with pytest.raises(SystemExit) as stop:
            train_ppo.main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err
        assert not (tmp_path / "outputs").exists()  # no output folder for a run refused
    nowhere = tmp_path / "nowhere"  # --eval-only of a folder no training wrote
    with pytest.raises(SystemExit) as stop:
        train_ppo.main(["--eval-only", "--out", str(nowhere)])
    assert stop.value.code == 2
    assert "has no model.zip and no vecnormalize.pkl" in capsys.readouterr().err
    assert not nowhere.exists()
    # An env that fails to build in the training's subprocesses: its own error, not the
    # broken pipe SB3 reports.
    with pytest.raises(SystemExit) as stop:
        train_ppo.main(["--heatmap-crop", "500", "500", "--n-envs", "2", *TINY_RUN])
    assert stop.value.code == 2
    assert "crop_size must be (rows, cols) within the 120x160 image" in capsys.readouterr().err


def test_train_ppo_trains_evaluates_and_saves(tmp_path, monkeypatch, capsys):
    result = train_ppo.main(
        [*TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", "--out", str(tmp_path)]
    )
    for name in ("model.zip", "vecnormalize.pkl", "eval.json", "eval.mp4"):
        assert (tmp_path / name).is_file(), name
    # Written under temporary names (perception.atomic) and renamed: none is left behind.
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    saved = json.loads((tmp_path / "eval.json").read_text())
    assert saved["episodes"] == 1 and 0.0 <= saved["success_rate"] <= 1.0
    assert saved["success_rate"] == result["success_rate"]
    for key in ("successes", "successes_mean_action", "outcomes", "outcomes_mean_action"):
        assert len(saved[key]) == len(saved["seeds"]) == 1  # one per held-out seed
    assert float(saved["successes"][0]) == saved["success_rate"]
    # What each episode ended with, the success flag among it.
    for outcome, success in zip(saved["outcomes"], saved["successes"], strict=True):
        assert outcome["is_success"] == success and 0 < outcome["frames"] <= 100  # 10 s
        assert outcome["peak_contact_force"] == outcome["peak_force"]  # the same frame-end sums
    assert saved["bf16"] is False
    switched = []

    def spy(policy, enabled):
        switched.append((extractors.set_bf16(policy, enabled), enabled))

    monkeypatch.setattr(train_ppo, "set_bf16", spy)
    again = train_ppo.main(
        ["--eval-only", "--bf16", "--eval-episodes", "1", "--no-video", "--out", str(tmp_path)]
    )
    assert again["timesteps"] == 64 and again["observe_target"] is False
    # The loaded policy's extractor ran the CNN in bfloat16; the record tells both runs'.
    assert switched == [(1, True)]
    assert again["bf16"] is True and again["train_bf16"] is False
    # A second evaluation reads that record: the training's setting is still the one kept.
    third = train_ppo.main(
        ["--eval-only", "--eval-episodes", "1", "--no-video", "--out", str(tmp_path)]
    )
    assert third["bf16"] is False and third["train_bf16"] is False
    refused = ["--eval-only", "--observe-target", "--no-video", "--out", str(tmp_path)]
    with pytest.raises(ValueError, match="trained without obs\\['target_offset'\\]"):
        train_ppo.main(refused)
    # Run as a script, the same mismatch is a usage error that names it, not a traceback.
    with pytest.raises(SystemExit) as stop:
        train_ppo.cli(refused)
    assert stop.value.code == 2
    assert "--observe-target: the agent in" in capsys.readouterr().err


def test_observe_target_is_recorded_and_kept_by_eval_only(tmp_path):
    out = ["--out", str(tmp_path)]
    trained = train_ppo.main(
        ["--observe-target", *TINY_RUN, "--n-envs", "1", "--eval-episodes", "1"]
        + ["--no-video", *out]
    )
    assert trained["observe_target"] is True
    # The saved policy takes a 3-vector more; evaluating it without the key would fail.
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["observe_target"] is True
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    # The stochastic policy's samples are seeded per episode: the same figure again.
    assert again["mean_return"] == trained["mean_return"]
    assert again["successes"] == trained["successes"]


def test_frame_stack_is_recorded_and_kept_by_eval_only(tmp_path):
    """``--frame-stack 3``: every key holds the last 3 frames (the heatmap as 3 CNN
    channels); eval.json records it, ``--eval-only`` takes it and refuses another."""
    env = make_agent_env("BookInsertion-v0", "ground_truth", (120, 160), frame_stack=3)
    assert env.observation_space["contact_heatmap"].shape[0] == 3
    assert env.observation_space["proprio"].shape[0] == 3
    obs, _ = env.reset(seed=0)
    assert np.array_equal(obs["proprio"][0], obs["proprio"][2])  # the first frame repeated
    first = obs["proprio"][2].copy()
    obs, *_ = env.step(np.ones(3, np.float32))
    assert np.array_equal(obs["proprio"][1], first) and not np.array_equal(obs["proprio"][2], first)
    env.close()
    out = ["--out", str(tmp_path)]
    trained = train_ppo.main(
        ["--frame-stack", "3", *TINY_RUN, "--n-envs", "1", "--eval-episodes", "1"]
        + ["--no-video", *out]
    )
    assert trained["frame_stack"] == 3
    model = PPO.load(tmp_path / "model.zip", device="cpu")
    assert model.policy.features_extractor.cnns["contact_heatmap"][0].in_channels == 3
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["frame_stack"] == 3
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    with pytest.raises(ValueError, match="trained on 3 stacked frames"):
        train_ppo.main(["--eval-only", "--frame-stack", "1", "--no-video", *out])
    with pytest.raises(ValueError, match="frame_stack must be at least 1"):
        make_agent_env("BookInsertion-v0", "none", (120, 160), frame_stack=0)


def test_stack_vectors_only_is_recorded_kept_by_eval_only_and_needs_a_stack(tmp_path, capsys):
    """``--frame-stack 3 --stack-vectors-only``: the vectors hold 3 frames, the heatmap only
    the current one (one CNN channel), in a fraction of the bytes; recorded, kept and
    checked like the other switches; refused without a stack."""
    env = make_agent_env(
        "BookInsertion-v0", "ground_truth", (120, 160), frame_stack=3, stack_vectors_only=True
    )
    space = env.observation_space
    assert space["contact_heatmap"].shape == (45, 55) and space["proprio"].shape == (3, 21)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.ones(3, np.float32))
    newest = newest_frame(env, obs)
    assert newest["proprio"].shape == (21,) and newest["contact_heatmap"].shape == (45, 55)
    env.close()

    def frame_bytes(env) -> int:
        return sum(
            int(np.prod(box.shape)) * box.dtype.itemsize for box in env.observation_space.values()
        )

    every = make_agent_env("BookInsertion-v0", "ground_truth", (120, 160), frame_stack=8)
    vectors = make_agent_env(
        "BookInsertion-v0", "ground_truth", (120, 160), frame_stack=8, stack_vectors_only=True
    )
    assert frame_bytes(vectors) * 5 < frame_bytes(every)
    every.close()
    vectors.close()
    with pytest.raises(ValueError, match="stack_vectors_only .* needs frame_stack >= 2"):
        make_agent_env("BookInsertion-v0", "none", (120, 160), stack_vectors_only=True)
    out = ["--out", str(tmp_path)]
    base = [*TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    with pytest.raises(SystemExit):
        train_ppo.main(["--stack-vectors-only", *base, "--out", str(tmp_path / "bad")])
    assert "--stack-vectors-only chooses what --frame-stack stacks" in capsys.readouterr().err
    trained = train_ppo.main(["--frame-stack", "3", "--stack-vectors-only", *base, *out])
    assert trained["frame_stack"] == 3 and trained["stack_vectors_only"] is True
    model = PPO.load(tmp_path / "model.zip", device="cpu")
    assert model.policy.features_extractor.cnns["contact_heatmap"][0].in_channels == 1
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["stack_vectors_only"] is True and again["frame_stack"] == 3
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    # An agent trained on every key stacked refuses the switch, and --init-from checks it.
    full = tmp_path / "full"
    train_ppo.main(["--frame-stack", "3", *base, "--out", str(full)])
    with pytest.raises(ValueError, match="trained with every key stacked"):
        train_ppo.main(["--eval-only", "--stack-vectors-only", "--no-video", "--out", str(full)])
    with pytest.raises(SystemExit):
        train_ppo.main(
            ["--frame-stack", "3", "--stack-vectors-only", "--init-from", str(full), *base]
            + ["--out", str(tmp_path / "init")]
        )
    assert "stack_vectors_only=False" in capsys.readouterr().err
    # The scripted teacher acts on the newest frame of the stacked vectors.
    cloned = train_ppo.main(
        ["--bc-episodes", "1", "--bc-epochs", "1", "--timesteps", "0", "--frame-stack", "2"]
        + ["--stack-vectors-only", "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
        + ["--out", str(tmp_path / "cloned")]
    )
    assert cloned["bc"]["frames"] > 0 and cloned["bc"]["teacher_success_rate"] == 1.0


def test_hide_joint_velocities_is_recorded_and_kept_by_eval_only(tmp_path):
    env = make_agent_env("BookInsertion-v0", "none", (120, 160), hide_joint_velocities=True)
    env.reset(seed=0)
    obs, *_ = env.step(np.ones(3, np.float32))
    assert not obs["proprio"][7:14].any() and obs["proprio"][14:17].any()
    env.close()
    out = ["--out", str(tmp_path)]
    base = [*TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    trained = train_ppo.main(["--hide-joint-velocities", "--contact", "none", *base, *out])
    assert trained["hide_joint_velocities"] is True
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["hide_joint_velocities"] is True
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    plain = tmp_path / "plain"
    train_ppo.main(["--contact", "none", *base, "--out", str(plain)])
    with pytest.raises(ValueError, match="trained with the joint velocities"):
        train_ppo.main(
            ["--eval-only", "--hide-joint-velocities", "--no-video", "--out", str(plain)]
        )


def test_contact_memory_and_offsets_are_recorded_kept_by_eval_only_and_need_contacts(
    tmp_path, capsys
):
    env = make_agent_env(
        "BookInsertion-v0", "ground_truth", (120, 160), contact_memory=True, contact_offsets=True
    )
    assert env.observation_space["contact_memory"].shape == (5, 6)
    assert env.observation_space["contact_offsets"].shape == (5, 4)
    assert env.observation_space["contact_offsets_memory"].shape == (5, 4)
    env.close()
    for flag in ("contact_memory", "contact_offsets"):
        with pytest.raises(ValueError, match=f"{flag} needs contact observations"):
            make_agent_env("BookInsertion-v0", "none", (120, 160), **{flag: True})
        with pytest.raises(SystemExit):
            train_ppo.main(
                ["--contact", "none", f"--{flag.replace('_', '-')}", "--out", str(tmp_path / "x")]
            )
    out = ["--out", str(tmp_path)]
    trained = train_ppo.main(
        ["--contact-memory", "--contact-offsets", *TINY_RUN, "--n-envs", "1"]
        + ["--eval-episodes", "1", "--no-video", *out]
    )
    assert trained["contact_memory"] is True and trained["contact_offsets"] is True
    model = PPO.load(tmp_path / "model.zip", device="cpu")
    keys = model.policy.features_extractor.vec_keys
    assert {"contact_memory", "contact_offsets", "contact_offsets_memory"} <= set(keys)
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["contact_memory"] is True and again["contact_offsets"] is True
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    record = json.loads((tmp_path / "eval.json").read_text())
    for key in ("contact_memory", "contact_offsets"):
        (tmp_path / "eval.json").write_text(json.dumps({**record, key: False}))
        with pytest.raises(ValueError, match=f"trained without obs\\['{key}'\\]"):
            train_ppo.main(["--eval-only", f"--{key.replace('_', '-')}", "--no-video", *out])
    (tmp_path / "eval.json").write_text(json.dumps(record))
    with pytest.raises(SystemExit):
        train_ppo.main(["--init-from", str(tmp_path), "--contact-memory", *TINY_RUN]
                       + ["--out", str(tmp_path / "y")])  # fmt: skip
    assert "trained with contact_offsets=True" in capsys.readouterr().err


def test_privileged_critic_is_recorded_kept_by_eval_only_and_only_the_critic_reads_it(
    tmp_path, capsys
):
    out = ["--out", str(tmp_path)]
    base = [*TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    with pytest.raises(SystemExit):
        train_ppo.main(["--privileged-critic", "--recurrent", *base, "--out", str(tmp_path / "x")])
    assert "not with --recurrent" in capsys.readouterr().err
    trained = train_ppo.main(["--privileged-critic", "--contact", "none", *base, *out])
    assert trained["privileged_critic"] is True
    policy = PPO.load(tmp_path / "model.zip", device="cpu").policy
    assert type(policy).__name__ == "AsymmetricPolicy"
    assert "privileged" in policy.vf_features_extractor.vec_keys
    assert "privileged" not in policy.pi_features_extractor.vec_keys
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["privileged_critic"] is True
    assert again["successes_mean_action"] == trained["successes_mean_action"]


def assert_extractors_are_separate(policy) -> None:
    """The actor's and the critic's features extractors: two networks on the same keys."""
    actor, critic = policy.pi_features_extractor, policy.vf_features_extractor
    assert actor is not critic and actor.vec_keys == critic.vec_keys
    assert not {id(p) for p in actor.parameters()} & {id(p) for p in critic.parameters()}


def test_separate_critic_has_its_own_extractor_on_the_actors_inputs_and_is_kept(tmp_path, capsys):
    out = ["--out", str(tmp_path)]
    base = [*TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    with pytest.raises(SystemExit):
        train_ppo.main(
            ["--separate-critic", "--privileged-critic", *base, "--out", str(tmp_path / "x")]
        )
    assert "already gives the critic its own" in capsys.readouterr().err
    trained = train_ppo.main(["--separate-critic", "--contact", "none", *base, *out])
    assert trained["separate_critic"] is True and trained["privileged_critic"] is False
    policy = PPO.load(tmp_path / "model.zip", device="cpu").policy
    assert type(policy).__name__ == "MultiInputActorCriticPolicy"
    assert policy.share_features_extractor is False
    assert_extractors_are_separate(policy)
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["separate_critic"] is True
    assert again["successes_mean_action"] == trained["successes_mean_action"]


def test_separate_critic_gives_the_recurrent_policy_its_own_extractor_too(tmp_path):
    args = train_ppo.build_parser().parse_args(["--separate-critic", "--recurrent"])
    venv = DummyVecEnv([lambda: make_agent_env("BookInsertion-v0", "none", (120, 160))])
    model, venv = train_ppo.new_agent(venv, args, tmp_path)
    policy = model.policy
    assert type(policy).__name__ == "RecurrentMultiInputActorCriticPolicy"
    assert_extractors_are_separate(policy)
    venv.close()


def test_eval_only_refuses_each_switch_the_agent_was_trained_without(tmp_path):
    parser = train_ppo.build_parser()
    for key, trained_as in train_ppo.SWITCH_SETTINGS.items():
        flag = "--" + key.replace("_", "-")
        args = parser.parse_args(["--eval-only", flag])  # each switch is a flag of main
        with pytest.raises(ValueError, match=f"^{flag}: .* trained {re.escape(trained_as)}"):
            train_ppo.fill_from_training(args, {"task": "BookInsertion-v0"}, tmp_path)
        # One trained with it keeps it, typed or not; the other switches stay off.
        for argv in ([], [flag]):
            args = parser.parse_args(["--eval-only", *argv])
            train_ppo.fill_from_training(args, {key: True}, tmp_path)
            assert [k for k in train_ppo.SWITCH_SETTINGS if getattr(args, k)] == [key]


def test_residual_agent_corrects_the_scripted_baseline_and_is_evaluated_so(tmp_path, capsys):
    env = make_agent_env("BookInsertion-v0", "none", (120, 160), residual=0.1)
    assert env.observation_space["base_action"].shape == (3,)
    assert env.action_space.low.tolist() == [-1.0] * 3
    env.close()
    with pytest.raises(ValueError, match="no scripted baseline"):
        make_agent_env("ContactPanda-v0", "none", (120, 160), residual=0.1)
    for argv in (
        ["--residual", "0"],
        ["--residual", "0.1", "--bc-episodes", "2"],
        ["--residual-blind-base"],
    ):
        with pytest.raises(SystemExit):
            train_ppo.main([*argv, "--out", str(tmp_path / "x")])
    out = ["--out", str(tmp_path)]
    trained = train_ppo.main(
        ["--residual", "0.1", "--residual-blind-base", *TINY_RUN, "--n-envs", "1"]
        + ["--eval-episodes", "1", "--no-video", *out]
    )
    assert trained["residual"] == 0.1 and trained["residual_blind_base"] is True
    model = PPO.load(tmp_path / "model.zip", device="cpu")
    assert "base_action" in model.policy.features_extractor.vec_keys
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["residual"] == 0.1 and again["residual_blind_base"] is True
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    with pytest.raises(ValueError, match="trained with --residual 0.1"):
        train_ppo.main(["--eval-only", "--residual", "0.2", "--no-video", *out])
    with pytest.raises(SystemExit):  # an agent acting alone would not fit its network
        train_ppo.main(["--init-from", str(tmp_path), *TINY_RUN, "--out", str(tmp_path / "y")])
    assert "trained with residual=0.1" in capsys.readouterr().err


def test_recurrent_policy_carries_its_state_through_evaluation_episodes(tmp_path, monkeypatch):
    """``--recurrent`` trains sb3-contrib's RecurrentPPO; evaluation passes the LSTM state
    from step to step and restarts it at each episode; ``--eval-only`` loads it as trained
    and refuses the flag for a feed-forward agent."""
    from sb3_contrib import RecurrentPPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    out = ["--out", str(tmp_path), "--no-video"]
    trained = train_ppo.main(
        ["--recurrent", *TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", *out]
    )
    assert trained["recurrent"] is True
    model = RecurrentPPO.load(tmp_path / "model.zip", device="cpu")
    assert model.policy.lstm_actor.hidden_size == 128
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", *out])
    assert again["recurrent"] is True
    assert again["successes_mean_action"] == trained["successes_mean_action"]

    calls = []
    predict = model.predict

    def recording(obs, state=None, episode_start=None, deterministic=False):
        calls.append((state is None, bool(episode_start[0])))
        return predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)

    monkeypatch.setattr(model, "predict", recording)
    args = train_ppo.with_training_defaults(train_ppo.build_parser().parse_args([]))
    stats = VecNormalize.load(
        str(tmp_path / "vecnormalize.pkl"), DummyVecEnv([lambda: train_ppo.env_from_args(args)])
    )
    train_ppo.evaluate(model, stats, args, 2, None, deterministic=True)
    starts = [i for i, (_, start) in enumerate(calls) if start]
    assert len(starts) == 2 and starts[0] == 0
    # Each episode starts from no state (zeros) and carries the returned one after that.
    assert all(fresh == (i in starts) for i, (fresh, _) in enumerate(calls))

    record = json.loads((tmp_path / "eval.json").read_text())
    (tmp_path / "eval.json").write_text(json.dumps({**record, "recurrent": False}))
    with pytest.raises(ValueError, match="trained with a feed-forward policy"):
        train_ppo.main(["--eval-only", "--recurrent", *out])


def test_task_and_env_config_change_fields_of_the_registered_configs(tmp_path, capsys):
    """``--task-config slide_weight=0`` trains on the no-slide task without the charge and
    ``--env-config joint_velocity_noise_std=0.05`` with noisy joint velocities, each keeping
    the rest of its registered config; eval.json records them, ``--eval-only`` takes them,
    refuses another task config and evaluates under other sensor noise apart."""
    from contact_gym.envs.book_insertion import gentle_env_config, no_slide_task_config

    env = make_agent_env(
        "BookInsertionNoSlide-v0", "none", (120, 160), task_config={"slide_weight": "0"},
        env_config={"joint_velocity_noise_std": "0.05"},
    )  # fmt: skip
    assert env.unwrapped.task_cfg == no_slide_task_config(slide_weight=0.0)
    assert env.unwrapped.cfg == dataclasses.replace(
        gentle_env_config(), joint_velocity_noise_std=0.05
    )
    env.close()
    out = ["--out", str(tmp_path), "--no-video"]
    trained = train_ppo.main(
        ["--task", "BookInsertionNoSlide-v0", "--contact", "none", *TINY_RUN]
        + ["--n-envs", "1", "--eval-episodes", "1", "--task-config", "slide_weight=0"]
        + ["--env-config", "joint_velocity_noise_std=0.05", *out]
    )
    assert trained["task_config"] == {"slide_weight": "0"}
    assert trained["env_config"] == {"joint_velocity_noise_std": "0.05"}
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", *out])
    assert again["task_config"] == {"slide_weight": "0"}
    assert again["env_config"] == {"joint_velocity_noise_std": "0.05"}
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    with pytest.raises(ValueError, match="was trained on {'slide_weight': '0'}"):
        train_ppo.main(["--eval-only", "--task-config", "slide_weight=1", *out])
    # The sensors may differ in an evaluation, stored apart; the task's timing may not.
    record = (tmp_path / "eval.json").read_text()
    exact = train_ppo.main(
        ["--eval-only", "--eval-episodes", "1", "--env-config", "joint_velocity_noise_std=0", *out]
    )
    assert exact["env_config"] == {"joint_velocity_noise_std": "0"}
    assert exact["trained_env_config"] == {"joint_velocity_noise_std": "0.05"}
    saved = json.loads((tmp_path / "eval_none_joint_velocity_noise_std-0.json").read_text())
    assert saved["successes"] == exact["successes"]
    assert (tmp_path / "eval.json").read_text() == record
    with pytest.raises(ValueError, match="only the sensors' .* not \\['episode_seconds'\\]"):
        train_ppo.main(["--eval-only", "--env-config", "episode_seconds=3", *out])
    # Another spelling of the trained values is the same agent and sensors: eval.json is
    # updated, nothing is stored apart and nothing refused.
    respelt = train_ppo.main(
        ["--eval-only", "--eval-episodes", "1", "--task-config", "slide_weight=0.0"]
        + ["--env-config", "joint_velocity_noise_std=5e-2", *out]
    )
    assert "trained_env_config" not in respelt
    # A typed field equal to the registered config's value (max_slide 2 cm, 6 s episodes,
    # clean depth) is the config the agent trained with: evaluated as eval.json, as
    # trained; another value of the same field still is not.
    defaults = train_ppo.main(
        ["--eval-only", "--eval-episodes", "1", "--task-config", "max_slide=0.02"]
        + ["--env-config", "episode_seconds=6", "depth_noise=None", *out]
    )
    assert defaults["task_config"] == {"slide_weight": "0"}
    assert defaults["env_config"] == {"joint_velocity_noise_std": "0.05"}
    assert "trained_env_config" not in defaults
    with pytest.raises(ValueError, match="was trained on {'slide_weight': '0'}"):
        train_ppo.main(["--eval-only", "--task-config", "max_slide=0.03", *out])
    assert sorted(p.name for p in tmp_path.glob("eval*.json")) == [
        "eval.json",
        "eval_none_joint_velocity_noise_std-0.json",
    ]
    # Trained on with other sensors (a curriculum: noisy joint velocities, then exact ones),
    # recording what the saved agent was trained with.
    exact_on = train_ppo.main(
        ["--init-from", str(tmp_path), "--task", "BookInsertionNoSlide-v0"]
        + ["--contact", "none", "--task-config", "slide_weight=0", *TINY_RUN]
        + ["--n-envs", "1", "--eval-episodes", "1", "--no-video", "--out", str(tmp_path / "y")]
    )
    assert not exact_on["env_config"] and exact_on["task_config"] == {"slide_weight": "0"}
    assert exact_on["init_env_config"] == {"joint_velocity_noise_std": "0.05"}
    assert "init_task_config" not in exact_on
    for bad, message in (
        (["joint_velocity_noise=0.05"], "--env-config joint_velocity_noise: EnvConfig has no"),
        (["joint_velocity_noise_std=-1"], "joint_velocity_noise_std must be a finite std"),
        (["joint_velocity_noise_std"], "--env-config 'joint_velocity_noise_std': expected"),
    ):
        with pytest.raises(SystemExit):
            train_ppo.main(["--env-config", *bad, "--out", str(tmp_path / "bad")])
        assert message in capsys.readouterr().err


def test_config_overrides_compare_by_the_values_they_spell():
    assert train_ppo.changed_fields({"a": "0", "b": "[1, 2]"}, {"a": "0.0", "b": "(1, 2.0)"}) == []
    assert train_ppo.changed_fields({"a": "'tof'"}, {"a": '"tof"'}) == []
    assert train_ppo.changed_fields({"a": "1", "b": "0.02"}, {"a": "True", "b": "0.2"}) == [
        "a",
        "b",
    ]
    assert train_ppo.changed_fields({}, {"c": "None"}) == ["c"]
    assert train_ppo.override_values({"d": "tof"}) == {"d": "tof"}  # not a literal: its text


def test_bc_episodes_clone_the_scripted_baseline_before_ppo(tmp_path, capsys, monkeypatch):
    # A task a user registered has no scripted baseline to clone.
    custom = gym.spec("BookInsertion-v0")
    monkeypatch.setitem(gym.registry, "CustomBook-v0", custom)
    out = ["--out", str(tmp_path)]
    base = ["--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    for bad, message in (
        (["--bc-episodes", "2", "--recurrent"], "not with --recurrent"),
        (["--timesteps", "0"], "0 only with --bc-episodes"),
        (["--bc-episodes", "-1"], "--bc-episodes must be at least 0"),
        (["--task", "CustomBook-v0", "--bc-episodes", "2"], "no scripted baseline"),
        (["--dagger-rounds", "1"], "it needs --bc-episodes"),
        (["--bc-successful-only"], "filters the --bc-episodes demonstrations: it needs them"),
        (["--critic-warmup", "10"], "it needs --bc-episodes or --init-from"),
        (["--bc-episodes", "1", "--timesteps", "9", "--critic-warmup", "9"], "below --timesteps"),
        (["--bc-episodes", "9000", "--dagger-rounds", "6"], "must be at most 10000"),
        (["--bc-coef", "1"], "it needs --bc-episodes and --timesteps > 0"),
        (["--bc-episodes", "2", "--timesteps", "0", "--bc-coef", "1"], "--timesteps > 0"),
        (["--bc-episodes", "2", "--bc-coef", "-1"], "--bc-coef must be at least 0"),
        (["--bc-episodes", "2", "--bc-coef", "1", "--bc-coef-decay", "2"], "in [0, 1]"),
    ):
        with pytest.raises(SystemExit):
            train_ppo.main([*bad, *base, "--out", str(tmp_path / "bad")])
        assert message in capsys.readouterr().err
    dagger = ["--dagger-rounds", "2", "--dagger-episodes", "1", "--dagger-epochs", "1"]
    result = train_ppo.main(
        ["--bc-episodes", "2", "--bc-epochs", "3", "--timesteps", "0", *dagger, *base, *out]
    )
    bc = result["bc"]
    assert result["bc_episodes"] == 2 and bc["episodes"] == 2 and bc["epochs"] == 3
    assert bc["lr_schedule"] == "constant"
    assert result["dagger_rounds"] == 2 and [r["round"] for r in bc["dagger"]] == [1, 2]
    assert bc["dagger"][0]["frames"] > bc["frames"]  # the policy-driven episode was added
    assert 0 < bc["frames"] and 0.0 <= bc["teacher_success_rate"] <= 1.0
    assert bc["final_policy_nll"] < bc["first_epoch_policy_nll"]
    assert json.loads((tmp_path / "eval.json").read_text())["bc"] == bc
    # The normalization the clone was fitted in is the one saved with it.
    stats = VecNormalize.load(str(tmp_path / "vecnormalize.pkl"), DummyVecEnv([_book_env]))
    assert stats.obs_rms["proprio"].count >= bc["frames"]
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["successes_mean_action"] == result["successes_mean_action"]
    # With stacked frames the scripted teacher acts on the newest; the agent sees the stack.
    stacked = train_ppo.main(
        ["--bc-episodes", "1", "--bc-epochs", "1", "--timesteps", "0", "--frame-stack", "2"]
        + ["--bc-successful-only", *base, "--out", str(tmp_path / "stacked")]
    )
    assert stacked["frame_stack"] == 2 and stacked["bc"]["frames"] > 0
    # The teacher's one episode succeeded (v0's default seed): filtering keeps all of it.
    assert stacked["bc"]["successful_only"] is True and stacked["bc"]["teacher_success_rate"] == 1
    assert stacked["bc"]["cloned_frames"] == stacked["bc"]["frames"]
    assert stacked["bc"]["cloned_episodes"] == 1 and bc["successful_only"] is False


def test_reactive_teacher_and_pooled_touch_memory(tmp_path, capsys):
    """--teacher reactive clones policies.reactive's controller; --pool-touch gives the
    agent the pooled touch it reads (cloned here with the cosine step size); all are
    recorded and --eval-only keeps the memory."""
    base = ["--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    for bad, message in (
        (["--teacher", "reactive"], "it needs --bc-episodes"),
        (["--task", "ToolPoke-v0", "--teacher", "reactive", "--bc-episodes", "1"], "book tasks"),
        (["--pool-touch"], "it needs it"),
        (["--bc-lr-schedule", "cosine"], "it needs --bc-episodes"),
    ):
        with pytest.raises(SystemExit):
            train_ppo.main([*bad, *base, "--out", str(tmp_path / "bad")])
        assert message in capsys.readouterr().err
    with pytest.raises(ValueError, match="pool_touch .* needs it"):
        make_agent_env("BookInsertion-v0", "ground_truth", (120, 160), pool_touch=True)
    out = ["--out", str(tmp_path)]
    clone = ["--bc-episodes", "2", "--bc-epochs", "1", "--timesteps", "0", "--teacher", "reactive"]
    options = ["--contact-memory", "--pool-touch", "--bc-lr-schedule", "cosine"]
    result = train_ppo.main([*clone, *options, *base, *out])
    assert result["teacher"] == "reactive" and result["pool_touch"] is True
    assert result["bc"]["lr_schedule"] == "cosine"
    assert result["bc"]["frames"] > 0 and result["bc"]["teacher_success_rate"] == 1.0
    again = train_ppo.main(["--eval-only", *base, *out])
    assert again["pool_touch"] is True
    assert again["successes_mean_action"] == result["successes_mean_action"]
    env = make_agent_env(
        "BookInsertion-v0", "ground_truth", (120, 160), contact_memory=True, pool_touch=True
    )
    memory = env
    while not hasattr(memory, "pool_touch"):
        memory = memory.env
    assert memory.pool_touch is True
    env.close()


def test_bc_coef_keeps_cloning_between_ppo_updates(tmp_path):
    """Two rollouts of 512 frames: PPO updates twice, the cloning step runs between them."""
    result = train_ppo.main(
        ["--bc-episodes", "1", "--bc-epochs", "1", "--bc-coef", "0.5", "--bc-batches", "2"]
        + ["--timesteps", "1024", "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
        + ["--out", str(tmp_path)]
    )
    reg = result["bc_regularizer"]
    assert reg["updates"] == 1 and reg["final_weight"] == pytest.approx(0.5)
    assert reg["coef"] == 0.5 and reg["decay"] == 0.95 and reg["batches"] == 2
    assert np.isfinite(reg["final_policy_nll"])
    again = train_ppo.main(
        ["--eval-only", "--eval-episodes", "1", "--no-video"] + ["--out", str(tmp_path)]
    )
    assert again["bc_regularizer"] == reg


def test_critic_warmup_holds_the_clone_through_its_first_update(tmp_path):
    """Two rollouts of 512 frames: the first ends inside the warm-up, so its update trains
    the critic alone and the cloning term waits; the second update is PPO's own."""
    result = train_ppo.main(
        ["--bc-episodes", "1", "--bc-epochs", "1", "--bc-coef", "0.5", "--critic-warmup", "512"]
        + ["--timesteps", "1024", "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
        + ["--out", str(tmp_path)]
    )
    assert result["critic_warmup"] == 512 and result["critic_warmup_updates"] == 1
    assert result["bc_regularizer"]["updates"] == 0  # after the one update, the warm-up's
    again = train_ppo.main(
        ["--eval-only", "--eval-episodes", "1", "--no-video", "--out", str(tmp_path)]
    )
    assert again["critic_warmup_updates"] == 1


def test_select_best_keeps_the_best_scored_policy_on_validation_seeds(
    tmp_path, capsys, monkeypatch
):
    """One rollout of 512 frames: scored before it and after its update, on validation
    seeds apart from the held-out ones; the kept policy is the one saved."""
    scored = []
    real = train_ppo.evaluate

    def spy(model, stats, args, episodes, video, deterministic=False, **kwargs):
        result = real(model, stats, args, episodes, video, deterministic, **kwargs)
        scored.append((result["seeds"], [p.detach().clone() for p in model.policy.parameters()]))
        return result

    monkeypatch.setattr(train_ppo, "evaluate", spy)
    out = ["--out", str(tmp_path)]
    base = ["--timesteps", "64", "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    result = train_ppo.main([*base, "--select-best", "2", "--select-every", "256", *out])
    selection = result["selection"]
    assert selection["episodes"] == 2 and selection["every"] == 256
    assert [s for s, _ in selection["history"]] == [0, 512]
    assert selection["best_step"] in (0, 512)
    best = [s for s, _ in selection["history"]].index(selection["best_step"])
    assert selection["best_score"] == selection["history"][best][1]
    # The scorings' time is recorded apart, and is part of the training's.
    assert 0 < selection["seconds"] <= result["train_seconds"]
    validation = [seeds for seeds, _ in scored[:2]]
    assert validation == [[train_ppo.VALIDATION_SEED_BASE + i for i in range(2)]] * 2
    assert scored[2][0] == [train_ppo.EVAL_SEED_BASE]  # then the held-out seed
    # The update moved the policy, so the saved one tells which was kept.
    assert any(not torch.equal(a, b) for a, b in zip(*(p for _, p in scored[:2]), strict=True))
    saved = PPO.load(tmp_path / "model.zip", device="cpu")
    for a, b in zip(scored[best][1], saved.policy.parameters(), strict=True):
        assert torch.equal(a, b.detach())
    assert f"kept the policy of step {selection['best_step']}" in capsys.readouterr().out
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    assert again["selection"] == selection
    for bad in (["--select-best", "-1"], ["--select-best", "2", "--select-every", "0"]):
        with pytest.raises(SystemExit):
            train_ppo.main([*base, *bad, "--out", str(tmp_path / "bad")])
    with pytest.raises(SystemExit):
        train_ppo.main(["--eval-only", "--select-best", "2", *out])
    assert "--select-best" in capsys.readouterr().err


def test_init_from_trains_on_from_a_saved_agent_with_the_same_settings(tmp_path, capsys):
    first, second = tmp_path / "first", tmp_path / "second"
    base = ["--timesteps", "64", "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    train_ppo.main([*base, "--out", str(first)])
    for bad, message in (
        (["--observe-target"], "trained with observe_target=False"),
        (["--contact", "none"], "trained with contact='ground_truth'"),
        (["--bc-episodes", "1"], "not with --bc-episodes"),
        (["--batch-size", "513"], "more than a rollout holds (--n-steps 512 x --n-envs 1"),
        (["--n-epochs", "0"], "--n-epochs must be at least 1"),
        (["--n-steps", "1"], "--n-steps x --n-envs must be at least 2"),
    ):
        with pytest.raises(SystemExit):
            train_ppo.main([*base, *bad, "--init-from", str(first), "--out", str(second)])
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_ppo.main([*base, "--init-from", str(tmp_path / "nothing"), "--out", str(second)])
    assert "--init-from needs" in capsys.readouterr().err
    result = train_ppo.main(
        [*base, "--init-from", str(first), "--learning-rate", "1e-5", "--target-kl", "0.01"]
        + ["--lr-schedule", "linear", "--n-steps", "256", "--batch-size", "64"]
        + ["--n-epochs", "3", "--out", str(second)]
    )
    assert result["init_from"] == str(first) and result["learning_rate"] == 1e-5
    assert result["target_kl"] == 0.01 and result["lr_schedule"] == "linear"
    assert (result["n_steps"], result["batch_size"], result["n_epochs"]) == (256, 64, 3)
    assert "init_task_config" not in result and "init_env_config" not in result
    loaded = PPO.load(second / "model.zip", device="cpu")
    assert loaded.target_kl == 0.01 and loaded.lr_schedule(1.0) == pytest.approx(1e-5)
    # The saved agent's rollout size (512) gave way to this run's.
    assert (loaded.n_steps, loaded.batch_size, loaded.n_epochs) == (256, 64, 3)
    assert PPO.load(first / "model.zip", device="cpu").n_steps == train_ppo.PPO_N_STEPS
    # Annealed over this run's steps, not the first run's.
    assert loaded.lr_schedule(0.25) == pytest.approx(2.5e-6)
    assert loaded.lr_schedule(0.0) == 0.0
    assert train_ppo.step_size(train_ppo.build_parser().parse_args([])) == 3e-4
    # The normalization went on from the first run's (one more rollout of n_steps=256
    # frames), not from scratch.
    frozen = tmp_path / "frozen"
    kept = train_ppo.main(
        [*base, "--init-from", str(first), "--freeze-normalization", "--out", str(frozen)]
    )
    assert kept["freeze_normalization"] is True and result["freeze_normalization"] is False
    stats = {
        d: VecNormalize.load(str(d / "vecnormalize.pkl"), DummyVecEnv([_book_env]))
        for d in (first, second, frozen)
    }
    counts = [stats[d].obs_rms["proprio"].count for d in (first, second)]
    assert counts[1] - counts[0] == pytest.approx(256, abs=2) and counts[0] > 500
    # --freeze-normalization: PPO trained on in the first run's scale, which did not move.
    for key in ("proprio", "contact_points"):
        assert stats[frozen].obs_rms[key].count == stats[first].obs_rms[key].count
        np.testing.assert_array_equal(stats[frozen].obs_rms[key].var, stats[first].obs_rms[key].var)
    assert stats[frozen].ret_rms.count == stats[first].ret_rms.count
    assert (
        not PPO.load(frozen / "model.zip", device="cpu")
        .policy.state_dict()["action_net.weight"]
        .equal(PPO.load(first / "model.zip", device="cpu").policy.state_dict()["action_net.weight"])
    )
    with pytest.raises(SystemExit):
        train_ppo.main([*base, "--freeze-normalization", "--out", str(tmp_path / "fresh")])
    assert "it needs --bc-episodes or --init-from" in capsys.readouterr().err


def _book_env():
    return make_agent_env("BookInsertion-v0", "ground_truth", (120, 160))


def test_init_from_may_change_the_task_config_while_the_spaces_stay(tmp_path, capsys, monkeypatch):
    """A curriculum: the agent trained on the book task goes on under a slide allowance;
    a config that gave another observation space would be refused, naming the flag."""
    first, slide = tmp_path / "first", ["--task-config", "max_slide=0.04"]
    base = [*TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
    train_ppo.main([*base, "--out", str(first)])
    result = train_ppo.main(
        [*base, *slide, "--init-from", str(first), "--out", str(tmp_path / "s")]
    )
    assert result["task_config"] == {"max_slide": "0.04"} and result["init_task_config"] == {}
    assert "init_env_config" not in result
    again = train_ppo.main(
        ["--eval-only", "--eval-episodes", "1", "--no-video"] + ["--out", str(tmp_path / "s")]
    )
    assert again["task_config"] == {"max_slide": "0.04"} and again["init_task_config"] == {}

    saved_load = train_ppo.load_from_zip_file

    def saved_with_another_space(path, **kwargs):
        data, params, variables = saved_load(path, **kwargs)
        data["observation_space"] = gym.spaces.Dict({"proprio": gym.spaces.Box(-1, 1, (3,))})
        return data, params, variables

    monkeypatch.setattr(train_ppo, "load_from_zip_file", saved_with_another_space)
    with pytest.raises(SystemExit):
        train_ppo.main([*base, *slide, "--init-from", str(first), "--out", str(tmp_path / "x")])
    assert "--task-config give another observation space" in capsys.readouterr().err
    assert not (tmp_path / "x" / "model.zip").exists()


def test_eval_only_with_another_contact_source_keeps_the_training_result(tmp_path):
    out = ["--out", str(tmp_path)]
    # 3 s episodes, which --eval-only keeps: each evaluation frame runs the network.
    train_ppo.main(
        [*TINY_RUN, "--n-envs", "1", "--eval-episodes", "1", "--no-video"]
        + ["--image-size", "240", "320", "--env-config", "episode_seconds=3", *out]
    )
    trained = json.loads((tmp_path / "eval.json").read_text())
    assert trained["image_size"] == [240, 320] and trained["contact"] == "ground_truth"
    # The ground-truth agent fed the model's contacts, at its own image size.
    swapped = train_ppo.main(
        ["--eval-only", "--contact", "model", "--model-map", "peaks", "--eval-episodes", "1"]
        + ["--no-video", *out]
    )
    saved = json.loads((tmp_path / "eval_model_peaks.json").read_text())
    assert saved["trained_contact"] == "ground_truth" and saved["model_map"] == "peaks"
    assert saved["contact_model_bf16"] is cpu_has_bf16_units()
    assert trained["contact_model_bf16"] is None
    assert saved["success_rate"] == swapped["success_rate"] and saved["timesteps"] == 64
    assert json.loads((tmp_path / "eval.json").read_text()) == trained
    # The model forced to float32, whatever this CPU has: recorded as run.
    train_ppo.main(
        ["--eval-only", "--contact", "model", "--model-map", "peaks", "--eval-episodes", "1"]
        + ["--contact-model-precision", "fp32", "--no-video", *out]
    )
    saved = json.loads((tmp_path / "eval_model_peaks.json").read_text())
    assert saved["contact_model_bf16"] is False
    # Taken from the training, the source is ground truth: no network to run.
    with pytest.raises(train_ppo.EvalOnlyMismatch, match="precision needs --contact model"):
        train_ppo.main(["--eval-only", "--contact-model-precision", "fp32", "--no-video", *out])
    # Another checkpoint (here the shipped one by path) is another source, named after it.
    weights = (
        Path(train_ppo.__file__).resolve().parents[1] / "perception/weights/im2contact_small.pt"
    )
    train_ppo.main(
        ["--eval-only", "--contact", "model", "--model-map", "peaks", "--eval-episodes", "1"]
        + ["--model-weights", str(weights), "--no-video", *out]
    )
    named = json.loads((tmp_path / "eval_model_peaks_im2contact_small.json").read_text())
    assert named["model_weights"] == str(weights) and named["successes"] == saved["successes"]
    for bad in (["--contact", "ground_truth"], ["--contact", "model"]):
        missing = str(tmp_path / "none.pt") if bad[1] == "model" else str(weights)
        with pytest.raises(SystemExit):
            train_ppo.main(["--eval-only", *bad, "--model-weights", missing, "--no-video", *out])
    with pytest.raises(ValueError, match="trained with 240x320"):
        train_ppo.main(["--eval-only", "--image-size", "120", "160", "--no-video", *out])
    with pytest.raises(ValueError, match="trained with --contact ground_truth"):
        train_ppo.main(["--eval-only", "--contact", "none", "--no-video", *out])
    with pytest.raises(ValueError, match="trained on BookInsertion-v0"):
        train_ppo.main(["--eval-only", "--task", "ToolPoke-v0", "--no-video", *out])
    with pytest.raises(ValueError, match="--model-weights needs --contact model"):
        train_ppo.main(["--eval-only", "--model-weights", str(weights), "--no-video", *out])


def test_eval_only_blind_contacts_blanks_them_and_keeps_the_training_result(
    tmp_path, monkeypatch, capsys
):
    """``--blind-contacts`` evaluates the saved agent on the same seeds with its contact
    heatmap and points blank at every frame, stored apart; it needs --eval-only and an agent
    that has contact observations."""
    out = ["--out", str(tmp_path / "gt")]
    tiny = ["--task", "ToolPoke-v0", *TINY_RUN, "--n-envs", "1", "--eval-episodes"]
    train_ppo.main([*tiny, "1", "--no-video", *out])
    trained = json.loads((tmp_path / "gt" / "eval.json").read_text())
    touched, shown = [], []  # per frame: the source's heatmap, the policy's input
    observe = BlindContacts.observation

    def counted(self, observation):
        touched.append(observation["contact_heatmap"].any())
        return observe(self, observation)

    predict = PPO.predict

    def seen(self, observation, *args, **kwargs):
        shown.append(np.asarray(observation["contact_heatmap"]).any())
        action, state = predict(self, observation, *args, **kwargs)
        # Straight down, so that the stick presses the table and there is a touch to blank.
        return np.tile(np.array([0.0, 0.0, -1.0], np.float32), (len(action), 1)), state

    monkeypatch.setattr(BlindContacts, "observation", counted)
    monkeypatch.setattr(PPO, "predict", seen)
    blind = train_ppo.main(["--eval-only", "--blind-contacts", "--eval-episodes", "1", *out])
    monkeypatch.undo()
    assert "contact=ground_truth blinded (trained with ground_truth)" in capsys.readouterr().out
    saved = json.loads((tmp_path / "gt" / "eval_ground_truth_blind.json").read_text())
    assert saved["blind_contacts"] is True and saved["success_rate"] == blind["success_rate"]
    assert saved["seeds"] == trained["seeds"] and saved["timesteps"] == 64
    assert (tmp_path / "gt" / "eval_ground_truth_blind.mp4").stat().st_size > 0
    assert json.loads((tmp_path / "gt" / "eval.json").read_text()) == trained
    # Every frame of both evaluations (stochastic, mean action) went through the blanking
    # (each reset's too) and the policy saw no contact, though the stick pressed the table.
    assert len(touched) > len(shown) >= 2 and not any(shown)
    assert any(touched), "the stick never touched the table: nothing was blanked"
    with pytest.raises(SystemExit):
        train_ppo.main([*tiny, "1", "--blind-contacts", "--no-video", *out])
    assert "--blind-contacts blanks a trained agent's contacts" in capsys.readouterr().err
    none = ["--out", str(tmp_path / "none")]
    train_ppo.main([*tiny, "1", "--contact", "none", "--no-video", *none])
    with pytest.raises(ValueError, match="--blind-contacts: .* trained with --contact none"):
        train_ppo.main(["--eval-only", "--blind-contacts", "--no-video", *none])
    assert not (tmp_path / "none" / "eval_none_blind.json").exists()
    with pytest.raises(ValueError, match="residual's baseline would still read them"):
        make_agent_env("ToolPoke-v0", "ground_truth", None, residual=0.2, blind_contacts=True)
    with pytest.raises(ValueError, match="contact='none' has none"):
        make_agent_env("ToolPoke-v0", "none", None, blind_contacts=True)


def test_eval_only_evaluates_as_trained_by_default(tmp_path):
    """Left-out options are the training's: task, seed, contact source, map and weights."""
    out = ["--out", str(tmp_path)]
    trained = train_ppo.main(
        ["--task", "ToolPoke-v0", "--contact", "model", "--model-map", "peaks"]
        + ["--model-weights", "im2contact_small_poke", "--seed", "3", *TINY_RUN]
        + ["--n-envs", "1", "--eval-episodes", "1", "--no-video", *out]
        + ["--env-config", "episode_seconds=2"]  # 20 frames an episode, each run by the network
    )
    assert trained["seeds"] == [train_ppo.EVAL_SEED_BASE + 3000]
    again = train_ppo.main(["--eval-only", "--eval-episodes", "1", "--no-video", *out])
    keys = ("task", "contact", "model_map", "model_weights", "seed", "seeds", "image_size")
    for key in (*keys, "env_config"):
        assert again[key] == trained[key], key
    assert again["successes_mean_action"] == trained["successes_mean_action"]
    assert "trained_contact" not in again  # the same source: eval.json itself was updated
    assert not list(tmp_path.glob("eval_*.json"))


def test_rollout_with_model_predictions(tmp_path):
    rollout.main(
        ["--frames", "4", "--tiles", "2", "--scale", "1", "--predict", "--out", str(tmp_path)]
    )
    assert (tmp_path / "rollout.mp4").stat().st_size > 0
    assert cv2.imread(str(tmp_path / "contact_sheet.png")) is not None


def test_gap_side_probe_separates_what_tells_the_side_from_what_does_not(capsys):
    """The probe's cross-validated accuracy is ~1 where a feature decides the label and ~0.5
    on noise; the first touches it collects hold the agent's proprioception."""
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(60), 2)
    signal = rng.normal(size=(120, 3))
    labels = signal[:, 1] > 0
    assert gap_side_probe.probe_accuracy(signal, labels, groups) > 0.95
    noise = rng.normal(size=(120, 3))
    assert 0.3 < gap_side_probe.probe_accuracy(noise, labels, groups) < 0.7
    with pytest.raises(ValueError, match="both labels"):
        gap_side_probe.probe_accuracy(signal, np.ones(120, bool), groups)
    touches = gap_side_probe.first_edge_touches(
        "BookInsertionNoSlide-v0", list(range(6)), progress=False
    )
    n = len(touches.seeds)
    assert 0 < n <= 6 and touches.features.shape == (n, 28)
    assert touches.gap_plus_y.shape == touches.contacts_plus_y.shape == (n,)
    assert np.abs(touches.features[:, 17:21]).max() <= 1.0  # an EE quaternion in the proprio
    # --velocity-noise: noise on the joint velocities only, which hides what they tell.
    rng = np.random.default_rng(1)
    assert np.array_equal(
        gap_side_probe.with_velocity_noise(touches.features, 0.0, rng), touches.features
    )
    noisy = gap_side_probe.with_velocity_noise(touches.features, 0.5, rng)
    changed = np.flatnonzero((noisy != touches.features).any(axis=0))
    assert changed.tolist() == list(range(7, 14))
    deciding = np.zeros((120, 28))
    deciding[:, 7] = np.where(labels, 0.01, -0.01)  # a side told by 0.01 rad/s
    synthetic = gap_side_probe.FirstTouches(deciding, labels, labels, groups)
    clean = gap_side_probe.probe_with_velocity_noise(synthetic, 0.0, rng)
    assert list(clean) == list(gap_side_probe.NOISY_GROUPS) and min(clean.values()) > 0.95
    hidden = gap_side_probe.probe_with_velocity_noise(synthetic, 1.0, rng)
    assert max(hidden.values()) < 0.75
    with pytest.raises(ValueError, match="velocity noise std"):
        gap_side_probe.with_velocity_noise(touches.features, -0.1, rng)
    with pytest.raises(SystemExit):
        gap_side_probe.main(["--velocity-noise", "-1"])
    with pytest.raises(SystemExit):
        gap_side_probe.main(["--episodes", "1"])
    with pytest.raises(SystemExit):
        gap_side_probe.main(["--first-seed", "-1"])
    assert "--first-seed at least 0" in capsys.readouterr().err


def test_contact_model_precision_chooses_the_predictors_autocast(monkeypatch):
    assert contact_model_uses_bf16("fp32") is False and contact_model_uses_bf16("bf16") is True
    for has_units in (False, True):
        monkeypatch.setattr("policies.agent_env.cpu_has_bf16_units", lambda h=has_units: h)
        assert contact_model_uses_bf16("auto") is has_units
    with pytest.raises(ValueError, match="contact_model_precision must be one of auto, fp32"):
        contact_model_uses_bf16("fp16")
    with pytest.raises(ValueError, match="got 'half'"):
        make_agent_env(
            "BookInsertion-v0", "ground_truth", (120, 160), contact_model_precision="half"
        )
    for precision, bf16 in (("fp32", False), ("bf16", True)):
        env = make_agent_env(
            "ToolPoke-v0", "model", (240, 320), model_map="peaks", contact_model_precision=precision
        )
        wrapper = env
        while not hasattr(wrapper, "predictor"):
            wrapper = wrapper.env
        assert wrapper.predictor.bf16 is bf16
        env.close()


def test_contact_model_precision_without_the_model_is_refused(capsys):
    with pytest.raises(SystemExit):
        train_ppo.main(["--contact", "ground_truth", "--contact-model-precision", "fp32"])
    assert "--contact ground_truth runs none" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        train_ppo.main(["--contact-model-precision", "bf16"])  # the default source: ground truth
    assert "--contact-model-precision bf16" in capsys.readouterr().err


def test_every_agent_env_keyword_is_a_script_option():
    """A make_agent_env option the script forgot would silently keep its default."""
    args = train_ppo.with_training_defaults(train_ppo.build_parser().parse_args([]))
    keywords = set(inspect.signature(make_agent_env).parameters) - {"task", "contact", "image_size"}
    assert keywords == set(train_ppo.AGENT_ENV_OPTIONS)
    assert all(hasattr(args, name) for name in train_ppo.AGENT_ENV_OPTIONS)


@pytest.mark.parametrize("episodes", ["0", "1001"])
def test_eval_episodes_outside_one_training_seeds_held_out_seeds_is_refused(
    episodes, tmp_path, capsys
):
    with pytest.raises(SystemExit):
        train_ppo.main([*TINY_RUN, "--eval-episodes", episodes, "--out", str(tmp_path)])
    assert "--eval-episodes must be in [1, 1000]" in capsys.readouterr().err
    assert not (tmp_path / "model.zip").exists()


def test_an_interrupted_training_resumes_from_its_checkpoint(tmp_path, monkeypatch, capsys):
    """--checkpoint-every writes the agent between rollouts; a run killed after one goes on
    from it with --resume, to the same total of steps and the same step-size schedule."""
    out = ["--out", str(tmp_path)]
    run = ["--n-envs", "1", "--n-steps", "32", "--batch-size", "32", "--n-epochs", "1"]
    run += ["--lr-schedule", "linear", "--eval-episodes", "1", "--no-video", "--timesteps", "96"]
    updates = []
    train = PPO.train

    def killed_at_the_second_update(self):
        updates.append(self.num_timesteps)
        if len(updates) == 2:
            raise KeyboardInterrupt
        train(self)

    monkeypatch.setattr(PPO, "train", killed_at_the_second_update)
    with pytest.raises(KeyboardInterrupt):
        train_ppo.main([*run, "--checkpoint-every", "32", *out])
    monkeypatch.undo()
    assert updates == [32, 64]
    assert "the latest checkpoint is" in capsys.readouterr().err  # and how to go on from it
    # Killed before its end: no agent in --out, the checkpoint of step 32 in its folder.
    assert not (tmp_path / "model.zip").exists()
    assert [p.name for p in (tmp_path / "checkpoints").iterdir()] == ["step_32"]
    for argv, message in (
        ([*run, "--learning-rate", "1e-4"], "learning_rate=0.0003 (now 0.0001)"),
        ([*run, "--bc-episodes", "2"], "a run with --bc-episodes keeps state outside"),
        ([*run[:-1], "16"], "has trained 32 steps, more than --timesteps 16"),
    ):
        with pytest.raises(SystemExit) as stop:
            train_ppo.main([*argv, "--resume", *out])
        assert stop.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        train_ppo.main([*run, "--resume", "--out", str(tmp_path / "elsewhere")])
    assert "holds no checkpoint (a run writes them with --checkpoint-every)" in (
        capsys.readouterr().err
    )
    result = train_ppo.main([*run, "--resume", *out])
    assert result["timesteps"] == 96 and result["resumed_from"] == 32
    # Not on a terminal (pytest's capture): progress as log lines, not a progress bar.
    assert "96/96 steps (100%)" in capsys.readouterr().err
    saved = PPO.load(tmp_path / "model.zip", device="cpu")
    # The step count went on from 32, so the linear schedule reached its end at 96 steps.
    assert saved.num_timesteps == 96 and saved._total_timesteps == 96
    assert saved._current_progress_remaining == pytest.approx(0.0)


def test_the_command_line_ends_an_interrupt_with_status_130(monkeypatch):
    def interrupted(argv=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_ppo, "main", interrupted)
    with pytest.raises(SystemExit) as stop:
        train_ppo.cli([])
    assert stop.value.code == 130
