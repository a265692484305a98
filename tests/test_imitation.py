"""Behaviour cloning of a teacher into a PPO policy (policies.imitation)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from policies.imitation import (
    CloneRegularizer,
    CriticWarmup,
    Demonstrations,
    behaviour_clone,
    collect_demonstrations,
    dagger,
    fit_normalizer,
    merge,
    normalize_vectors,
)


class DriftEnv(gym.Env):
    """A point in 2D whose best action (in units of 0.1 m) is minus its offset from 5 m:
    the teacher's action depends on the observation, and the observation is far from zero
    mean, so the normalization matters. Ends after ``length`` frames; reward -|offset|."""

    def __init__(self, length: int = 5):
        self.observation_space = spaces.Dict(
            {"pos": spaces.Box(-100.0, 100.0, (2,), np.float32), "t": spaces.Box(0, 10, (1,))}
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.length = length

    def _obs(self):
        return {"pos": self.pos.astype(np.float32), "t": np.array([self.t], np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.t = 5.0 + self.np_random.uniform(-0.5, 0.5, 2), 0
        return self._obs(), {"offset": self.pos - 5.0}

    def step(self, action):
        self.pos = self.pos + 0.1 * np.asarray(action, float)
        self.t += 1
        reward = -float(np.abs(self.pos - 5.0).sum())
        return self._obs(), reward, False, self.t >= self.length, {"offset": self.pos - 5.0}


def teacher(obs, info):
    """In metres per frame: the agent's unit is 0.1 m (``action_scale``)."""
    return -0.5 * info["offset"]


def test_demonstrations_hold_the_observation_each_action_was_taken_in():
    env = DriftEnv(length=4)
    demos = collect_demonstrations(env, teacher, [3, 4, 5], action_scale=0.1, progress=False)
    assert len(demos) == 12 and demos.seeds == [3, 4, 5]
    assert demos.episode_ends.tolist() == [False, False, False, True] * 3
    assert not demos.terminated.any()  # truncated only
    obs, info = env.reset(seed=3)
    np.testing.assert_allclose(demos.obs["pos"][0], obs["pos"])
    # Scaled into the agent's units: -0.5 * offset / 0.1, clipped to [-1, 1].
    np.testing.assert_allclose(demos.actions[0], np.clip(-5.0 * info["offset"], -1, 1), atol=1e-6)
    obs, *_ = env.step(demos.actions[0])
    np.testing.assert_allclose(demos.obs["pos"][1], obs["pos"])


def test_returns_to_go_restart_at_episode_ends():
    demos = Demonstrations(
        obs={},
        actions=np.zeros((4, 1)),
        rewards=np.array([1.0, 2.0, 3.0, 4.0]),
        episode_ends=np.array([False, True, False, True]),
        terminated=np.array([False, True, False, True]),
        successes=[True, True],
        seeds=[0, 1],
    )
    np.testing.assert_allclose(demos.returns_to_go(0.5), [2.0, 2.0, 5.0, 4.0])


def test_collect_demonstrations_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one seed"):
        collect_demonstrations(DriftEnv(), teacher, [], progress=False)
    with pytest.raises(ValueError, match="action_scale must be positive"):
        collect_demonstrations(DriftEnv(), teacher, [0], action_scale=0.0, progress=False)


def test_collection_refuses_a_run_that_would_not_fit_in_memory():
    # 5 frames of 12 bytes ("pos" float32 x2, "t" float32) an episode: 60 bytes each.
    fits = collect_demonstrations(
        DriftEnv(), teacher, range(20), 0.1, progress=False, memory_budget=20 * 60
    )
    assert len(fits) == 100
    with pytest.raises(MemoryError, match="20 episodes would hold .* GiB of observations"):
        collect_demonstrations(
            DriftEnv(), teacher, range(20), 0.1, progress=False, memory_budget=20 * 60 - 1
        )


def test_normalize_vectors_leaves_other_keys_uncopied():
    demos = collect_demonstrations(DriftEnv(), teacher, range(20), 0.1, progress=False)
    venv = VecNormalize(DummyVecEnv([lambda: DriftEnv()]), norm_obs_keys=["pos"], gamma=0.9)
    fit_normalizer(venv, demos, gamma=0.9)
    out = normalize_vectors(venv, demos.obs)
    assert out["t"] is demos.obs["t"]
    np.testing.assert_allclose(out["pos"], venv.normalize_obs(demos.obs)["pos"])
    assert abs(out["pos"].mean()) < 0.1  # normalized, unlike the raw ~5 m


def _model(seed: int = 0):
    venv = VecNormalize(DummyVecEnv([lambda: DriftEnv(length=5)]), gamma=0.9)
    model = PPO("MultiInputPolicy", venv, n_steps=16, batch_size=16, gamma=0.9, seed=seed)
    return model, venv


def test_fit_normalizer_takes_the_demonstrations_statistics():
    demos = collect_demonstrations(DriftEnv(), teacher, range(20), 0.1, progress=False)
    _, venv = _model()
    fit_normalizer(venv, demos, gamma=0.9)
    np.testing.assert_allclose(venv.obs_rms["pos"].mean, demos.obs["pos"].mean(0), rtol=1e-3)
    np.testing.assert_allclose(venv.obs_rms["pos"].var, demos.obs["pos"].var(0), rtol=0.05)
    assert venv.ret_rms.var > 1e-3  # no longer the initial ones


def test_behaviour_clone_makes_the_policy_act_as_the_teacher():
    demos = collect_demonstrations(DriftEnv(), teacher, range(200), 0.1, progress=False)
    model, venv = _model()
    fresh = collect_demonstrations(DriftEnv(), teacher, range(1000, 1020), 0.1, progress=False)

    def action_error() -> float:
        obs = venv.normalize_obs({k: fresh.obs[k] for k in ("pos", "t")})
        action, _ = model.predict(obs, deterministic=True)
        return float(np.abs(action - fresh.actions).mean())

    def value_error() -> float:
        obs = venv.normalize_obs({k: fresh.obs[k] for k in ("pos", "t")})
        with torch.no_grad():
            values = model.policy.predict_values(model.policy.obs_to_tensor(obs)[0]).flatten()
        target = fresh.returns_to_go(0.9) / np.sqrt(venv.ret_rms.var + venv.epsilon)
        return float(np.abs(values.numpy() - target).mean())

    before = action_error()
    report = behaviour_clone(model, venv, demos, epochs=60, batch_size=64, progress=False)
    after = action_error()
    assert after < 0.1 < before, (before, after)
    assert report.policy_nll[-1] < report.policy_nll[0]
    assert report.action_std[-1] < report.action_std[0]  # the Gaussian narrows to the teacher
    assert value_error() < 0.3 * np.abs(fresh.returns_to_go(0.9)).mean() / np.sqrt(
        venv.ret_rms.var + venv.epsilon
    )


def test_cosine_schedule_anneals_the_cloning_step_size_to_zero():
    demos = collect_demonstrations(DriftEnv(), teacher, range(50), 0.1, progress=False)
    model, venv = _model()
    constant = behaviour_clone(model, venv, demos, epochs=4, batch_size=64, progress=False)
    assert constant.learning_rate == [1e-3] * 4
    model, venv = _model()
    report = behaviour_clone(
        model, venv, demos, epochs=4, batch_size=64, progress=False, lr_schedule="cosine"
    )
    # Half-cosine over the batches: past the peak, falling every epoch, 0 at the last batch.
    assert 1e-3 > report.learning_rate[0] > report.learning_rate[1] > report.learning_rate[2]
    assert report.learning_rate[1] == pytest.approx(0.5e-3, rel=0.05)
    assert report.learning_rate[-1] == pytest.approx(0.0, abs=1e-12)
    assert report.policy_nll[-1] < report.policy_nll[0]
    with pytest.raises(ValueError, match="lr_schedule must be one of"):
        behaviour_clone(model, venv, demos, progress=False, lr_schedule="linear")


def test_behaviour_clone_rejects_mismatched_demonstrations():
    model, venv = _model()
    demos = collect_demonstrations(DriftEnv(), teacher, [0], 0.1, progress=False)
    del demos.obs["t"]
    with pytest.raises(ValueError, match="lack the observation keys \\['t'\\]"):
        behaviour_clone(model, venv, demos, progress=False)
    demos = collect_demonstrations(DriftEnv(), teacher, [0], 0.1, progress=False)
    demos.actions = demos.actions[:, :1]
    with pytest.raises(ValueError, match="action space"):
        behaviour_clone(model, venv, demos, progress=False)


def test_an_actor_drives_the_episode_and_the_teacher_labels_its_frames():
    synced = []
    demos = collect_demonstrations(
        DriftEnv(length=4),
        teacher,
        [7],
        0.1,
        progress=False,
        actor=lambda obs: np.ones(2, np.float32),
        sync_teacher=lambda: synced.append(True),
    )
    pos = demos.obs["pos"]
    np.testing.assert_allclose(np.diff(pos, axis=0), 0.1, atol=1e-5)  # the actor's +1 steps
    # The labels are the teacher's answers in those states, not the executed actions.
    np.testing.assert_allclose(demos.actions, np.clip(-5.0 * (pos - 5.0), -1, 1), atol=1e-4)
    assert len(synced) == len(demos) == 4


def test_episodes_keeps_the_frames_of_the_chosen_episodes_in_order():
    a = collect_demonstrations(DriftEnv(length=3), teacher, [0, 1, 2], 0.1, progress=False)
    a.successes = [True, False, True]
    kept = a.successful()
    assert len(kept) == 6 and kept.seeds == [0, 2] and kept.successes == [True, True]
    for key in a.obs:
        np.testing.assert_array_equal(kept.obs[key], a.obs[key][np.r_[0:3, 6:9]])
    np.testing.assert_array_equal(kept.actions, a.actions[np.r_[0:3, 6:9]])
    assert kept.episode_ends.tolist() == [False, False, True] * 2
    # Returns restart at each kept episode's end, as in the whole set.
    np.testing.assert_allclose(kept.returns_to_go(0.9)[3:], a.returns_to_go(0.9)[6:])
    only_second = a.episodes([False, True, False])
    np.testing.assert_array_equal(only_second.rewards, a.rewards[3:6])
    with pytest.raises(ValueError, match="no episode kept"):
        a.episodes([False] * 3)
    with pytest.raises(ValueError, match="2 flags for 3 episodes"):
        a.episodes([True, True])


def test_merge_keeps_every_frame_in_order():
    a = collect_demonstrations(DriftEnv(length=3), teacher, [0], 0.1, progress=False)
    b = collect_demonstrations(DriftEnv(length=2), teacher, [1], 0.1, progress=False)
    both = merge([a, b])
    assert len(both) == 5 and both.seeds == [0, 1]
    np.testing.assert_array_equal(both.obs["pos"][3:], b.obs["pos"])
    assert both.episode_ends.tolist() == [False, False, True, False, True]
    with pytest.raises(ValueError, match="at least one"):
        merge([])
    size = sum(x.nbytes for d in (a, b) for x in (*d.obs.values(), d.actions, d.rewards))
    assert len(merge([a, b], memory_budget=size)) == 5
    with pytest.raises(MemoryError, match="5 frames of demonstrations would take"):
        merge([a, b], memory_budget=size - 1)


def test_dagger_adds_the_policy_driven_episodes_and_fits_again():
    demos = collect_demonstrations(DriftEnv(), teacher, range(20), 0.1, progress=False)
    model, venv = _model()
    behaviour_clone(model, venv, demos, epochs=5, batch_size=32, progress=False)
    mean_before = venv.obs_rms["pos"].mean.copy()
    grown, log = dagger(
        model, venv, DriftEnv(), teacher, demos, 2, 10, 100, 0.1, epochs=5, progress=False
    )
    assert [r.round for r in log] == [1, 2]
    assert log[0].seeds == list(range(100, 110)) and log[1].seeds == list(range(110, 120))
    assert len(grown) == len(demos) + 2 * 10 * 5 == log[-1].frames
    np.testing.assert_array_equal(venv.obs_rms["pos"].mean, mean_before)  # scale kept
    with pytest.raises(ValueError, match="rounds >= 0 and episodes >= 1"):
        dagger(model, venv, DriftEnv(), teacher, demos, 1, 0, 0, progress=False)


def test_clone_regularizer_pulls_ppo_toward_the_teacher_with_a_decaying_weight():
    """Between PPO updates the regularizer takes BC steps on the demonstrations, weighted
    coef x decay^k at the k-th update; without it PPO alone does not clone the teacher."""
    demos = collect_demonstrations(DriftEnv(), teacher, range(100), 0.1, progress=False)
    fresh = collect_demonstrations(DriftEnv(), teacher, range(1000, 1020), 0.1, progress=False)
    errors = {}
    for coef in (0.0, 1.0):
        venv = VecNormalize(DummyVecEnv([lambda: DriftEnv(length=5)]), gamma=0.9)
        model = PPO(
            "MultiInputPolicy",
            venv,
            n_steps=16,
            batch_size=16,
            gamma=0.9,
            seed=0,
            learning_rate=1e-3,
        )
        fit_normalizer(venv, demos, 0.9)
        regularizer = CloneRegularizer(demos, venv, coef, decay=0.9, batches=40, batch_size=64)
        model.learn(16 * 9, callback=regularizer)  # 9 rollouts and updates
        obs = venv.normalize_obs({k: fresh.obs[k] for k in ("pos", "t")})
        action, _ = model.predict(obs, deterministic=True)
        errors[coef] = float(np.abs(action - fresh.actions).mean())
        assert regularizer.updates == 8  # after each update but the last
        if coef:
            weights = [w for w, _ in regularizer.history]
            np.testing.assert_allclose(weights, 0.9 ** np.arange(8))
            assert regularizer.history[-1][1] < regularizer.history[0][1]  # NLL fell
        else:
            assert regularizer.history == []
    assert errors[1.0] < 0.5 * errors[0.0], errors


def _warmup_model() -> tuple[PPO, VecNormalize]:
    venv = VecNormalize(DummyVecEnv([lambda: DriftEnv(length=5)]), gamma=0.9)
    model = PPO("MultiInputPolicy", venv, n_steps=16, batch_size=16, seed=0, learning_rate=1e-2)
    return model, venv


def _snapshot(params) -> list[torch.Tensor]:
    return [p.detach().clone() for p in params]


def _moved(before, params) -> bool:
    return any(not torch.equal(a, p.detach()) for a, p in zip(before, params, strict=True))


def test_critic_warmup_trains_the_value_function_alone_then_hands_back():
    model, venv = _warmup_model()
    policy = model.policy
    critic = [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]
    warmup = CriticWarmup(steps=100, venv=venv)
    model.learn(16 * 3, callback=warmup)  # 3 rollouts, all inside the warm-up
    actor = warmup.actor_parameters()
    actor_ids, critic_ids = {id(p) for p in actor}, {id(p) for p in critic}
    assert id(policy.log_std) in actor_ids and not actor_ids & critic_ids
    assert len(actor_ids) + len(critic_ids) == len(list(policy.parameters()))
    actor_before, critic_before = _snapshot(actor), _snapshot(critic)
    count = venv.obs_rms["pos"].count
    warmup = CriticWarmup(steps=100, venv=venv)
    model.learn(16 * 3, callback=warmup)
    assert warmup.updates == 3
    assert not _moved(actor_before, actor)  # the policy is the one it started as
    assert _moved(critic_before, critic)  # the critic learnt
    # Held, then handed back; the one observation counted is the reset learn() starts
    # with, before any callback runs.
    assert venv.obs_rms["pos"].count == count + 1 and venv.training
    assert all(p.requires_grad for p in policy.parameters())
    # Past the warm-up PPO moves the policy again, and the statistics update.
    warmup = CriticWarmup(steps=16, venv=venv)
    model.learn(16 * 3, callback=warmup)
    assert warmup.updates == 1 and not warmup.warming
    assert _moved(actor_before, actor) and venv.obs_rms["pos"].count > count + 2
    with pytest.raises(ValueError, match="steps >= 1"):
        CriticWarmup(0)


def test_clone_regularizer_rejects_bad_settings():
    demos = collect_demonstrations(DriftEnv(), teacher, range(2), 0.1, progress=False)
    _, venv = _model()
    for kwargs in ({"coef": -1.0}, {"decay": 1.5}, {"batches": 0}, {"batch_size": 0}):
        with pytest.raises(ValueError, match="CloneRegularizer needs"):
            CloneRegularizer(demos, venv, **kwargs)
    with pytest.raises(ValueError, match="at least one demonstration frame"):
        CloneRegularizer(_empty(demos), venv)


def _empty(demos: Demonstrations) -> Demonstrations:
    return Demonstrations(
        {k: v[:0] for k, v in demos.obs.items()},
        demos.actions[:0],
        demos.rewards[:0],
        demos.episode_ends[:0],
        demos.terminated[:0],
        [],
        [],
    )
