"""Im2ContactObservation and the SB3 features extractor."""

from __future__ import annotations

import subprocess
import sys

import cv2
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy.spatial.transform import Rotation

import contact_gym  # noqa: F401
from contact_gym.envs import ContactPandaEnv, EnvConfig
from contact_gym.envs.book_insertion import BookInsertionEnv
from contact_gym.envs.contact_panda import PROPRIO_SLICES
from contact_gym.wrappers import (
    CONTACT_KEYS,
    CROP_SIZE,
    BlindContacts,
    ContactMemory,
    ContactOffsets,
    FrameStackKeys,
    Im2ContactObservation,
    MaskProprio,
)
from perception.crop import crop_window, window_top_left
from policies.exploration import OUExplorationPolicy

SMALL = {"width": 160, "height": 120}


def _wrapped(**kw):
    env = ContactPandaEnv(**SMALL, env_config=EnvConfig(action_mode="tick"))
    return Im2ContactObservation(env, **kw)


def _explore_until_touch(env, touched, frames: int = 80, episodes: int = 4):
    """``(obs, info)`` of OU-exploration frames, episodes of seeds 0, 1, ... in turn, ending
    with the last frame of the first episode in which ``touched(info)`` held. Which seed
    touches early depends on the simulator's numerics (seed 0 first touched at frame 100
    with the packages of 2026-12-19, within 80 frames before), so no test pins one."""
    for seed in range(episodes):
        obs, info = env.reset(seed=seed)
        policy = OUExplorationPolicy(seed=seed)
        policy.reset(env.unwrapped.ee_pose()[0])
        seen = False
        for _ in range(frames):
            obs, _, terminated, truncated, info = env.step(policy.act(env))
            seen |= bool(touched(info))
            yield obs, info
            if terminated or truncated:
                break
        if seen:
            return


def test_ground_truth_wrapper_observation_and_metrics():
    env = _wrapped(source="ground_truth", top_k=4, drop_keys=("depth",))
    obs, info = env.reset(seed=0)
    assert "depth" not in obs and env.observation_space.contains(obs)
    assert obs["contact_heatmap"].shape == (45, 55)
    assert obs["contact_points"].shape == (4, 6)
    seen = False
    for obs, info in _explore_until_touch(env, lambda i: i["contacts"].in_image.any()):
        assert env.observation_space.contains(obs)
        contacts = info["contacts"]
        if contacts.in_image.any():
            seen = True
            # Ground-truth points are the env's own contacts: perfect online metrics.
            row = obs["contact_points"][0]
            assert row[2] == 1.0
            hits = np.isclose(contacts.pos_world, row[3:], atol=1e-5).all(axis=1)
            assert hits.any()
            top, left = crop_window(info["ee_pixel"], (120, 160), CROP_SIZE)
            uv = contacts.pixel[contacts.in_image]
            in_crop = (uv[:, 1] >= top) & (uv[:, 1] < top + 90)
            in_crop &= (uv[:, 0] >= left) & (uv[:, 0] < left + 110)
            if in_crop.any():
                assert obs["contact_heatmap"].max() > 0.1
    assert seen, "no contact in four episodes of 80 exploration frames"
    metrics = info["contact_metrics"]
    assert metrics["fn"] == 0 and metrics["fp"] == 0 and metrics["recall"] == 1.0
    env.close()


def test_wrapper_passes_env_checker():
    env = _wrapped(source="ground_truth", heatmap="full", heatmap_size=(30, 40))
    check_env(env, skip_render_check=True)
    env.close()


def test_wrapper_rejects_bad_arguments():
    env = ContactPandaEnv(**SMALL)
    with pytest.raises(ValueError, match="source"):
        Im2ContactObservation(env, source="oracle")
    with pytest.raises(ValueError, match="heatmap"):
        Im2ContactObservation(env, heatmap="half")
    with pytest.raises(ValueError, match=r"crop_size .* within the 120x160 image"):
        Im2ContactObservation(env, crop_size=(130, 50))
    with pytest.raises(ValueError, match="crop_size"):
        Im2ContactObservation(env, crop_size=(0, 50))
    for size in ((0, 55), (45,), (-1, -1)):
        with pytest.raises(ValueError, match="heatmap_size must be \\(rows, cols\\), each >= 1"):
            Im2ContactObservation(env, heatmap_size=size)
    with pytest.raises(ValueError, match=r"drop_keys \['detph'\] are not in the observation"):
        Im2ContactObservation(env, drop_keys=("detph",))  # a typo would keep the depth
    env.close()


def test_contact_memory_keeps_the_latest_touch_after_lift_off():
    """Down onto the row, then up: the memory holds the last frame's points that had any,
    its age counts 0.1 s a frame from lift-off up to the cap, and reset forgets it."""
    env = ContactMemory(Im2ContactObservation(BookInsertionEnv(**SMALL)), max_age=0.5)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert not obs["contact_memory"].any() and obs["contact_memory_age"][0] == 0.5
    last_touch, ages = None, []
    for t in range(30):
        down = t < 12
        obs, *_ = env.step(np.array([0.0, 0.0, -0.02 if down else 0.02], np.float32))
        assert env.observation_space.contains(obs)
        if (obs["contact_points"][:, 2] > 0).any():
            last_touch = obs["contact_points"].copy()
            assert obs["contact_memory_age"][0] == 0.0
        elif last_touch is not None:
            ages.append(float(obs["contact_memory_age"][0]))
        if last_touch is not None:
            np.testing.assert_array_equal(obs["contact_memory"], last_touch)
    assert last_touch is not None, "the book never touched the row"
    assert ages[:6] == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5, 0.5])
    assert not obs["contact_points"].any() and obs["contact_memory"][:, 2].max() == 1.0
    obs, _ = env.reset(seed=1)
    assert not obs["contact_memory"].any() and obs["contact_memory_age"][0] == 0.5
    env.close()


def test_contact_offsets_are_the_points_in_the_ee_frame_and_are_remembered():
    """Set down on the row and lifted: each offset row is its point seen from the EE (the
    proprio pose, rotated back, gives the world point again); the book's bottom touches at
    one EE-frame height however the arm moves; the memory keeps the last touch's offsets."""
    env = ContactMemory(ContactOffsets(Im2ContactObservation(BookInsertionEnv(**SMALL))))
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs["contact_offsets"].shape == (5, 4) and not obs["contact_offsets"].any()
    assert not obs["contact_offsets_memory"].any()
    heights, last_touch = [], None
    for t in range(30):
        obs, *_ = env.step(np.array([0.0, 0.004 if t % 2 else -0.004, -0.02 if t < 12 else 0.02]))
        points, offsets = obs["contact_points"], obs["contact_offsets"]
        used = points[:, 2] > 0
        np.testing.assert_array_equal(offsets[:, 0], points[:, 2])
        assert not offsets[~used].any()
        if used.any():
            proprio = obs["proprio"].astype(np.float64)
            w, x, y, z = proprio[PROPRIO_SLICES["ee_quat"]]
            world = Rotation.from_quat([x, y, z, w]).apply(offsets[used, 1:])
            world += proprio[PROPRIO_SLICES["ee_pos"]]
            np.testing.assert_allclose(world, points[used, 3:], atol=1e-4)
            heights.extend(offsets[used, 3])
            last_touch = offsets.copy()
        elif last_touch is not None:
            np.testing.assert_array_equal(obs["contact_offsets_memory"], last_touch)
    assert last_touch is not None and len(heights) >= 5, "the book never touched the row"
    # Past the fingers (EE z points along them), at one height on the book whatever the
    # frame: a rigid grasp.
    assert min(heights) > 0.05 and np.ptp(heights) < 0.01
    env.close()


def test_contact_offsets_leave_a_point_without_depth_at_zero():
    env = ContactOffsets(Im2ContactObservation(BookInsertionEnv(**SMALL)))
    obs, _ = env.reset(seed=0)
    points = np.zeros((5, 6), np.float32)
    points[0] = (0.5, 0.5, 0.8, 0.6, 0.1, 0.3)  # a located peak
    points[1, :3] = (0.4, 0.4, 0.6)  # a peak on a pixel with no depth return
    offsets = env.observation({**obs, "contact_points": points})["contact_offsets"]
    assert offsets[0, 0] == pytest.approx(0.8) and np.abs(offsets[0, 1:]).sum() > 0
    np.testing.assert_array_equal(offsets[1], np.float32([0.6, 0.0, 0.0, 0.0]))
    assert not offsets[2:].any()
    env.close()


def test_frame_stack_keys_stacks_as_gymnasium_does_and_leaves_the_rest_current():
    """Step for step, the stacked keys equal gymnasium's FrameStackObservation of the same
    episode (values and spaces), and the excluded heatmap is the current frame's."""
    stacked = FrameStackKeys(
        Im2ContactObservation(BookInsertionEnv(**SMALL)), 3, exclude=("contact_heatmap",)
    )
    reference = gym.wrappers.FrameStackObservation(
        Im2ContactObservation(BookInsertionEnv(**SMALL)), 3, padding_type="reset"
    )
    check_env(stacked, skip_render_check=True)
    assert "contact_heatmap" not in stacked.keys and "proprio" in stacked.keys
    for key in stacked.keys:
        assert stacked.observation_space[key] == reference.observation_space[key], key
    assert (
        stacked.observation_space["contact_heatmap"]
        == stacked.env.observation_space["contact_heatmap"]
    )
    obs, _ = stacked.reset(seed=3)
    ref, _ = reference.reset(seed=3)
    touched = False
    for t in range(12):
        for key in stacked.keys:
            np.testing.assert_array_equal(obs[key], ref[key], err_msg=f"{key} at frame {t}")
        np.testing.assert_array_equal(obs["contact_heatmap"], ref["contact_heatmap"][-1])
        assert stacked.observation_space.contains(obs)
        touched |= bool(obs["contact_heatmap"].any())
        newest = stacked.newest(obs)
        np.testing.assert_array_equal(newest["proprio"], ref["proprio"][-1])
        assert newest["contact_heatmap"] is obs["contact_heatmap"]
        action = np.array([0.0, 0.01 * (t % 3 - 1), -0.02], np.float32)
        obs, *_ = stacked.step(action)
        ref, *_ = reference.step(action)
    assert touched, "the book never touched the row: the heatmap was never checked"
    # The vectors carry the history: 3 proprio frames, all different once the arm moved.
    assert not np.array_equal(obs["proprio"][0], obs["proprio"][2])
    stacked.close()
    reference.close()


def test_frame_stack_keys_rejects_bad_arguments():
    env = Im2ContactObservation(BookInsertionEnv(**SMALL))
    with pytest.raises(ValueError, match="stack_size must be an integer of at least 2"):
        FrameStackKeys(env, 1)
    with pytest.raises(ValueError, match="no observation key 'heatmap'"):
        FrameStackKeys(env, 2, exclude=("heatmap",))
    with pytest.raises(ValueError, match="no key left to stack"):
        FrameStackKeys(env, 2, keys=("proprio",), exclude=("proprio",))
    with pytest.raises(TypeError, match="needs a Dict observation space"):
        FrameStackKeys(gym.make("CartPole-v1"), 2)
    env.close()


def test_mask_proprio_zeroes_the_joint_velocities_and_keeps_the_rest():
    """Step for step the masked env's proprio equals the plain env's but for the joint
    velocities, which are zero though the arm moves."""
    masked = MaskProprio(Im2ContactObservation(BookInsertionEnv(**SMALL)))
    plain = Im2ContactObservation(BookInsertionEnv(**SMALL))
    check_env(masked, skip_render_check=True)
    qvel = PROPRIO_SLICES["qvel"]
    obs, _ = masked.reset(seed=2)
    ref, _ = plain.reset(seed=2)
    moved = 0.0
    for _ in range(5):
        assert not obs["proprio"][qvel].any()
        keep = np.ones(21, bool)
        keep[qvel] = False
        np.testing.assert_array_equal(obs["proprio"][keep], ref["proprio"][keep])
        np.testing.assert_array_equal(obs["contact_points"], ref["contact_points"])
        moved = max(moved, float(np.abs(ref["proprio"][qvel]).max()))
        obs, *_ = masked.step(np.array([0.01, 0.0, -0.02], np.float32))
        ref, *_ = plain.step(np.array([0.01, 0.0, -0.02], np.float32))
    assert moved > 0.01, "the arm never moved: nothing was masked"
    with pytest.raises(ValueError, match="parts must be some of"):
        MaskProprio(plain, ("velocity",))
    with pytest.raises(TypeError, match="needs a Dict observation with 'proprio'"):
        MaskProprio(gym.make("CartPole-v1"))
    masked.close()
    plain.close()


def test_contact_memory_rejects_bad_arguments():
    env = ContactPandaEnv(**SMALL)
    with pytest.raises(TypeError, match="contact_points"):
        ContactMemory(env)
    with pytest.raises(ValueError, match="max_age"):
        ContactMemory(Im2ContactObservation(env), max_age=0.0)
    with pytest.raises(TypeError, match="ContactOffsets needs .*contact_points"):
        ContactOffsets(env)
    env.close()


def test_heatmap_is_the_crop_size_window_around_the_ee_resized():
    env = _wrapped(source="ground_truth", crop_size=(60, 80), heatmap_size=(30, 40))
    compared_with_contact = 0

    def window_of(info):
        top, left = crop_window(info["ee_pixel"], (120, 160), (60, 80))
        return info["contact_heatmap"][top : top + 60, left : left + 80]

    for obs, info in _explore_until_touch(env, lambda i: window_of(i).max() > 0.1):
        window = window_of(info)
        expected = cv2.resize(window, (40, 30), interpolation=cv2.INTER_AREA)
        np.testing.assert_allclose(obs["contact_heatmap"], np.clip(expected, 0, 1), atol=1e-6)
        compared_with_contact += bool(window.max() > 0.1)
    assert compared_with_contact, "no contact inside the window in four exploration episodes"
    env.close()


def test_ground_truth_wrapper_runs_without_torch():
    # the ground-truth source is the torch-free path (data generation, CPU-only RL): importing
    # the wrapper and stepping it must not load torch
    code = (
        "import sys, gymnasium as gym, contact_gym\n"
        "from contact_gym.wrappers import Im2ContactObservation\n"
        "env = Im2ContactObservation(gym.make('BookInsertion-v0'), source='ground_truth')\n"
        "env.reset(seed=0)\n"
        "env.step(env.action_space.sample())\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr


def test_crop_window_clamped():
    assert crop_window(np.array([0.0, 0.0]), (240, 320), CROP_SIZE) == (0, 0)
    assert crop_window(np.array([319.0, 239.0]), (240, 320), CROP_SIZE) == (150, 210)
    assert crop_window(np.array([160.0, 120.0]), (240, 320), CROP_SIZE) == (75, 105)
    # the wrapper's unchecked per-step form agrees with it, borders and outside included
    for u in (-30.0, 0.0, 54.5, 160.4, 319.0, 400.0):
        for v in (-10.0, 0.0, 44.5, 120.6, 239.0, 300.0):
            assert window_top_left(u, v, (240, 320), CROP_SIZE) == crop_window(
                (u, v), (240, 320), CROP_SIZE
            )


def test_vector_env_and_sb3_ppo_with_extractor():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from policies.extractors import ContactFeaturesExtractor

    def make():
        return _wrapped(source="ground_truth", drop_keys=("depth",))

    venv = gym.vector.SyncVectorEnv([make, make])
    obs, _ = venv.reset(seed=[1, 2])
    assert obs["contact_heatmap"].shape == (2, 45, 55)
    venv.close()

    vec = DummyVecEnv([make])
    model = PPO(
        "MultiInputPolicy",
        vec,
        n_steps=16,
        batch_size=16,
        n_epochs=1,
        policy_kwargs={"features_extractor_class": ContactFeaturesExtractor},
        seed=0,
        device="cpu",
    )
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=16)
    after = list(model.policy.parameters())
    assert any(
        not np.allclose(a.detach().numpy(), b.numpy()) for a, b in zip(after, before, strict=True)
    )
    extractor = model.policy.features_extractor
    assert set(extractor.map_keys) == {"contact_heatmap"}
    assert {"proprio", "contact_points"} <= set(extractor.vec_keys)
    vec.close()


def test_extractor_takes_stacked_frames_as_channels():
    """A (C, H, W) entry of up to MAX_MAP_CHANNELS frames goes to the CNN as C channels; a
    stacked (C, K, 6) points table and (C, D) vectors go to the MLP."""
    import torch

    from policies.extractors import MAX_MAP_CHANNELS, ContactFeaturesExtractor

    def space(frames):
        return gym.spaces.Dict(
            {
                "contact_heatmap": gym.spaces.Box(0, 1, (frames, 45, 55), np.float32),
                "contact_points": gym.spaces.Box(-1, 1, (frames, 5, 6), np.float32),
                "proprio": gym.spaces.Box(-1, 1, (frames, 21), np.float32),
            }
        )

    # By shape alone 8 stacked proprio vectors, (8, 21), pass for an image: name the maps.
    assert ContactFeaturesExtractor(space(8)).map_keys == ["contact_heatmap", "proprio"]
    ex = ContactFeaturesExtractor(space(8), map_keys=("contact_heatmap",))
    assert ex.map_keys == ["contact_heatmap"]
    assert ex.cnns["contact_heatmap"][0].in_channels == 8
    assert ex.mlp[0].in_features == 8 * (5 * 6 + 21)
    sample = {k: torch.as_tensor(v.sample()[None]) for k, v in space(8).spaces.items()}
    assert ex(sample).shape == (1, ex.features_dim)
    assert ContactFeaturesExtractor(space(4)).map_keys == ["contact_heatmap"]
    too_many = ContactFeaturesExtractor(space(MAX_MAP_CHANNELS + 1))
    assert "contact_heatmap" not in too_many.map_keys  # by shape no longer an image
    with pytest.raises(ValueError, match="'depth' is not a used observation key"):
        ContactFeaturesExtractor(space(1), map_keys=("depth",))
    with pytest.raises(ValueError, match="expected \\(H, W\\) or \\(C, H, W\\)"):
        flat = gym.spaces.Dict({"task": gym.spaces.Box(-1, 1, (4,), np.float32)})
        ContactFeaturesExtractor(flat, map_keys=("task",))


def test_extractor_bf16_cnn_matches_float32_and_is_switched_on_a_policy():
    """bf16=True runs the heatmap CNN under bfloat16 autocast: float32 features within
    bfloat16's rounding of the float32 run's, gradients reach the CNN's float32 weights, and
    set_bf16 switches every extractor of a policy (actor's and critic's)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from policies.extractors import ContactFeaturesExtractor, set_bf16

    space = gym.spaces.Dict(
        {
            "contact_heatmap": gym.spaces.Box(0, 1, (45, 55), np.float32),
            "proprio": gym.spaces.Box(-1, 1, (21,), np.float32),
        }
    )
    torch.manual_seed(0)
    ex = ContactFeaturesExtractor(space)
    assert not ex.bf16
    rng = np.random.default_rng(0)
    batch = {
        k: torch.as_tensor(rng.random((8, *v.shape), dtype=np.float32))
        for k, v in space.spaces.items()
    }
    exact = ex(batch)
    ex.bf16 = True
    approx = ex(batch)
    assert approx.dtype == torch.float32
    scale = float(exact.detach().abs().max())
    assert scale > 0
    error = float((approx - exact).detach().abs().max()) / scale
    assert 0 < error < 0.02  # bfloat16 rounds (8 bits of mantissa): close, not equal
    approx.sum().backward()
    weight = ex.cnns["contact_heatmap"][0].weight
    assert weight.dtype == torch.float32 and weight.grad is not None
    assert float(weight.grad.abs().sum()) > 0
    assert ContactFeaturesExtractor(space, bf16=True).bf16

    def make():
        return _wrapped(source="ground_truth", drop_keys=("depth",))

    vec = DummyVecEnv([make])
    model = PPO(
        "MultiInputPolicy",
        vec,
        policy_kwargs={
            "features_extractor_class": ContactFeaturesExtractor,
            "share_features_extractor": False,
        },
        n_steps=16,
        batch_size=16,
        device="cpu",
    )
    assert set_bf16(model.policy, True) == 2  # the actor's and the critic's
    assert all(m.bf16 for m in model.policy.modules() if isinstance(m, ContactFeaturesExtractor))
    obs = vec.reset()
    action, _ = model.predict(obs)
    assert np.isfinite(action).all()
    assert set_bf16(model.policy, False) == 2
    assert not model.policy.pi_features_extractor.bf16
    vec.close()


class _OnePeak:
    """A stand-in predictor whose map has one weak peak, as a calibrated network's are."""

    def __init__(self, uv: tuple[int, int], value: float):
        self.uv, self.value = uv, value

    def predict(self, depth, ee_uv, **kwargs):
        prob = np.zeros(depth.shape, np.float32)
        prob[self.uv[1], self.uv[0]] = self.value
        return prob


def test_model_map_peaks_has_ground_truths_scale():
    from contact_gym.contacts import heatmap

    full = {"heatmap": "full", "heatmap_size": (120, 160)}
    fake = _OnePeak((80, 60), 0.02)
    raw = _wrapped(source="model", predictor=fake, **full)
    peaks = _wrapped(source="model", predictor=fake, model_map="peaks", **full)
    a, _ = raw.reset(seed=1)
    b, _ = peaks.reset(seed=1)
    assert a["contact_heatmap"].max() == pytest.approx(0.02)
    assert a["contact_points"][0, 2] == pytest.approx(0.02)
    binary = np.zeros((120, 160), np.uint8)
    binary[60, 80] = 1
    expected = heatmap(binary, peaks.unwrapped.cfg.heatmap_sigma)
    np.testing.assert_allclose(b["contact_heatmap"], expected, atol=1e-6)
    assert b["contact_heatmap"][60, 80] == pytest.approx(1.0)
    assert b["contact_points"][0, 2] == 1.0 and b["contact_points"][1, 2] == 0.0
    np.testing.assert_array_equal(a["contact_points"][:, :2], b["contact_points"][:, :2])
    assert peaks.observation_space.contains(b)
    # No peak above the NMS threshold: an empty map, as ground truth's without contact.
    quiet = _wrapped(source="model", predictor=_OnePeak((80, 60), 0.005), model_map="peaks", **full)
    c, _ = quiet.reset(seed=1)
    assert not c["contact_heatmap"].any() and not c["contact_points"].any()
    with pytest.raises(ValueError, match="model_map"):
        _wrapped(source="model", predictor=fake, model_map="logits")
    for env in (raw, peaks, quiet):
        env.close()


def test_blind_contacts_shows_no_contact_while_the_stick_presses():
    """Pressing a held stick on the table, the plain wrapper sees the touch and the blind one
    shows the no-contact zeros; the other keys, the spaces and the ground truth in ``info``
    are the plain env's, and a ContactMemory above it remembers nothing."""
    from contact_gym.envs.tool_poke import ToolPokeEnv

    blind = ContactMemory(BlindContacts(Im2ContactObservation(ToolPokeEnv(**SMALL))))
    plain = Im2ContactObservation(ToolPokeEnv(**SMALL))
    check_env(blind, skip_render_check=True)
    assert blind.observation_space == ContactMemory(plain).observation_space
    obs, _ = blind.reset(seed=3)
    ref, _ = plain.reset(seed=3)
    touched = 0
    for _ in range(12):
        for key in CONTACT_KEYS + ("contact_memory",):
            assert not obs[key].any(), key
        for key in ("proprio", "ee_pixel", "task"):
            np.testing.assert_array_equal(obs[key], ref[key])
        touched += int(ref["contact_points"][:, 2].any() and ref["contact_heatmap"].any())
        down = np.array([0.0, 0.0, -0.02], np.float32)
        obs, _, _, _, info = blind.step(down)
        ref, _, _, _, ref_info = plain.step(down)
        assert len(info["contacts"]) == len(ref_info["contacts"])
    assert touched >= 3, "the stick never touched the table: nothing was blanked"
    with pytest.raises(TypeError, match="lacks \\['contact_heatmap', 'contact_points'\\]"):
        BlindContacts(ToolPokeEnv(**SMALL))
    blind.close()
    plain.close()
