"""Tests for perception.predictor (Im2Contact inference API)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import perception.predictor as predictor_mod
from perception.checkpoint import Normalization, full_frame_probs, model_inputs, save_checkpoint
from perception.model import Im2ContactNet, ModelConfig
from perception.predictor import Contacts, Im2Contact, contacts_from_prob

H, W = 60, 80
SMALL = dict(base_channels=4, depth=2, crop_size=(30, 40), obj_ref_size=(30, 40))
NORM = Normalization(depth_mean=1.1, depth_std=0.2, flow_scale=2.0)


def small_cfg(name: str = "im2contact") -> ModelConfig:
    return ModelConfig.from_name(name, image_size=(H, W), **SMALL)


def random_model(cfg: ModelConfig, seed: int = 0) -> Im2ContactNet:
    """A model with random weights and non-trivial BatchNorm statistics, in eval mode."""
    torch.manual_seed(seed)
    model = Im2ContactNet(cfg)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.2, 0.2)
                m.running_var.uniform_(0.5, 1.5)
        model.head.bias.fill_(-1.0)  # probabilities well above the NMS threshold
    return model.eval()


def frames(n: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    depth = (1.0 + 0.3 * rng.random((n, H, W))).astype(np.float32)
    depth[:, :3, :3] = 0.0  # no return
    ee = np.stack([rng.uniform(10, 70, n), rng.uniform(10, 50, n)], 1).astype(np.float32)
    flow = rng.normal(0, 1, (n, H, W, 2)).astype(np.float32)
    ref = np.zeros((H, W), np.float32)
    ref[20:40, 30:50] = 0.9
    return depth, ee, flow, ref, np.array([40.0, 30.0], np.float32)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    cfg = small_cfg()
    model = random_model(cfg)
    path = save_checkpoint(
        tmp_path_factory.mktemp("ckpt") / "m.pt",
        model,
        normalization=NORM,
        train_info={"flow_source": "dis_depth"},
    )
    return model, path, Im2Contact.from_pretrained(path)


def test_checkpoint_round_trip_gives_identical_predictions(setup):
    model, path, im2c = setup
    depth, ee, flow, ref, ref_uv = frames(2)
    inputs = model_inputs(
        model.config,
        NORM,
        torch.from_numpy(depth)[:, None],
        torch.from_numpy(ee),
        torch.from_numpy(np.moveaxis(flow, 3, 1).copy()),
        torch.from_numpy(ref)[None, None].expand(2, -1, -1, -1),
        torch.from_numpy(ref_uv)[None].expand(2, -1),
    )
    with torch.no_grad():
        expected = full_frame_probs(model, inputs).numpy()
    got = im2c.predict(depth, ee, flow=flow, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    # The obj-ref is encoded once for the batch here: same math, last-bit differences only.
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-6)
    single = im2c.predict(depth[1], ee[1], flow=flow[1], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    np.testing.assert_allclose(single, expected[1], rtol=0, atol=1e-6)
    # The in-memory model and the reloaded checkpoint give bit-identical predictions.
    in_memory = Im2Contact(model, NORM).predict(
        depth, ee, flow=flow, obj_ref=ref, obj_ref_ee_uv=ref_uv
    )
    np.testing.assert_array_equal(in_memory, got)


def test_channels_last_gives_the_same_predictions(setup):
    model, _, _ = setup
    depth, ee, flow, ref, ref_uv = frames(2)
    inputs = dict(flow=flow, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    default = Im2Contact(model, NORM)
    contiguous = Im2Contact(model, NORM, channels_last=False)
    conv = next(m for m in default.model.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous(memory_format=torch.channels_last)
    conv = next(m for m in contiguous.model.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.is_contiguous()
    np.testing.assert_allclose(
        default.predict(depth, ee, **inputs), contiguous.predict(depth, ee, **inputs), atol=1e-6
    )


def test_single_and_batch_predictions_agree(setup):
    _, _, im2c = setup
    depth, ee, flow, ref, ref_uv = frames(3)
    batch = im2c.predict(depth, ee, flow=flow, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    assert batch.shape == (3, H, W) and batch.dtype == np.float32
    assert batch.min() >= 0.0 and batch.max() <= 1.0
    for i in range(3):
        single = im2c.predict(depth[i], ee[i], flow=flow[i], obj_ref=ref, obj_ref_ee_uv=ref_uv)
        assert single.shape == (H, W)
        np.testing.assert_allclose(single, batch[i], atol=1e-5)
    # Exactly zero outside the 30 x 40 crop around the EE pixel.
    u, v = np.rint(ee[0]).astype(int)
    top, left = min(max(v - 15, 0), H - 30), min(max(u - 20, 0), W - 40)
    inside = np.zeros((H, W), bool)
    inside[top : top + 30, left : left + 40] = True
    assert np.all(batch[0][~inside] == 0.0) and np.all(batch[0][inside] > 0.0)
    # (2, H, W) flow layout and torch inputs give the same result.
    alt = im2c.predict(
        torch.from_numpy(depth[0]),
        ee[0],
        flow=np.moveaxis(flow[0], 2, 0),
        obj_ref=ref,
        obj_ref_ee_uv=ref_uv,
    )
    np.testing.assert_allclose(alt, batch[0], atol=1e-5)


def test_obj_ref_encoding_is_cached_and_crop_equivalent(setup):
    _, _, im2c = setup
    depth, ee, flow, ref, ref_uv = frames(1)
    im2c.clear_cache()
    a = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    assert len(im2c._cache) == 1
    b = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref.copy(), obj_ref_ee_uv=ref_uv)
    assert len(im2c._cache) == 1  # same content -> cache hit
    np.testing.assert_array_equal(a, b)
    crop = ref[15:45, 20:60]  # the 30 x 40 window centred on (u, v) = (40, 30)
    c = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=crop)
    np.testing.assert_array_equal(a, c)
    assert len(im2c._cache) == 2  # keyed by the input as given: the crop is another entry
    other = ref * 0.5
    d = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=other, obj_ref_ee_uv=ref_uv)
    assert len(im2c._cache) == 3 and not np.array_equal(a, d)
    moved = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv + 3)
    assert len(im2c._cache) == 4 and not np.array_equal(a, moved)  # the pixel is in the key
    ref *= 0.5  # changed in place: the same array object must not hit the old entry
    e = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    np.testing.assert_array_equal(d, e)


def test_a_repeated_reference_is_compared_not_rehashed(setup, monkeypatch):
    import perception.predictor as predictor

    _, _, im2c = setup
    depth, ee, flow, ref, ref_uv = frames(1)
    im2c.clear_cache()
    hashed = []
    real = predictor._ref_key
    monkeypatch.setattr(predictor, "_ref_key", lambda r, uv: hashed.append(1) or real(r, uv))
    a = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    b = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref.copy(), obj_ref_ee_uv=ref_uv)
    assert len(hashed) == 1 and len(im2c._cache) == 1
    np.testing.assert_array_equal(a, b)
    im2c.predict(
        depth[0], ee[0], flow=flow[0], obj_ref=ref.astype(np.float64), obj_ref_ee_uv=ref_uv
    )
    assert len(hashed) == 2 and len(im2c._cache) == 2  # another dtype: hashed, its own entry
    ref[0, 0] += 0.25  # in place: the kept copy no longer matches
    c = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    assert len(hashed) == 3 and len(im2c._cache) == 3
    im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv + 1)
    assert len(hashed) == 4  # the same reference at another pixel
    im2c.clear_cache()
    d = im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    assert len(hashed) == 5
    np.testing.assert_array_equal(c, d)


def test_a_cached_reference_is_still_checked_once_changed(setup):
    _, _, im2c = setup
    depth, ee, flow, ref, ref_uv = frames(1)
    im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    ref[3, 4] = np.nan
    with pytest.raises(ValueError, match="obj_ref contains NaN"):
        im2c.predict(depth[0], ee[0], flow=flow[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)


def test_flow_from_prev_depth(setup):
    _, _, im2c = setup
    depth, ee, _, ref, ref_uv = frames(1)
    zero = np.zeros((H, W, 2), np.float32)
    p0 = im2c.predict(depth[0], ee[0], flow=zero, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    p1 = im2c.predict(depth[0], ee[0], prev_depth=depth[0], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    np.testing.assert_allclose(p0, p1, atol=1e-6)  # identical frames -> zero flow
    shifted = np.roll(depth[0], 2, axis=1)
    p2 = im2c.predict(depth[0], ee[0], prev_depth=shifted, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    assert p2.shape == (H, W)


def test_invalid_inputs_raise_value_error(setup):
    _, _, im2c = setup
    depth, ee, flow, ref, ref_uv = frames(1)
    d, e, f = depth[0], ee[0], flow[0]
    kw = dict(flow=f, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    with pytest.raises(ValueError, match=r"image size \(59, 80\).*image_size \(60, 80\)"):
        im2c.predict(d[:-1], e, **kw)
    with pytest.raises(ValueError, match="floating-point.*uint16.*metres"):
        im2c.predict((d * 1000).astype(np.uint16), e, **kw)
    bad = d.copy()
    bad[5, 5] = np.nan
    with pytest.raises(ValueError, match="depth contains NaN"):
        im2c.predict(bad, e, **kw)
    with pytest.raises(ValueError, match="negative"):
        im2c.predict(-d, e, **kw)
    with pytest.raises(ValueError, match="ee_uv.*required"):
        im2c.predict(d, None, **kw)
    with pytest.raises(ValueError, match=r"ee_uv must have shape \(2,\)"):
        im2c.predict(d, np.zeros(3, np.float32), **kw)
    with pytest.raises(ValueError, match="needs optical flow"):
        im2c.predict(d, e, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    with pytest.raises(ValueError, match="flow must be"):
        im2c.predict(d, e, flow=f[:, :, :1], obj_ref=ref, obj_ref_ee_uv=ref_uv)
    fnan = f.copy()
    fnan[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="flow contains NaN"):
        im2c.predict(d, e, flow=fnan, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    with pytest.raises(ValueError, match="object reference"):
        im2c.predict(d, e, flow=f)
    with pytest.raises(ValueError, match="obj_ref_ee_uv is required"):
        im2c.predict(d, e, flow=f, obj_ref=ref)
    with pytest.raises(ValueError, match=r"flow must be \(H, W, 2\).*got shape \(1, 60, 80, 2\)"):
        im2c.predict(d, e, flow=flow, obj_ref=ref, obj_ref_ee_uv=ref_uv)  # batched flow
    with pytest.raises(ValueError, match="prev_depth is a single frame but depth is batched"):
        im2c.predict(depth, ee, prev_depth=d, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    with pytest.raises(ValueError, match="T_cam_world was given without K"):
        im2c.contacts(d, e, **kw, T_cam_world=np.eye(4))


def test_contacts_back_projection_of_a_known_peak(setup, monkeypatch):
    _, _, im2c = setup
    K = np.array([[100.0, 0.0, 40.0], [0.0, 110.0, 30.0], [0.0, 0.0, 1.0]])
    # Camera 1.5 m above the world origin looking down (rotation about x by 180 deg), shifted.
    R = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R
    cam_pos = np.array([0.4, -0.1, 1.5])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ cam_pos
    u0, v0, z0 = 52, 17, 1.25
    p_cam = np.array([(u0 - 40.0) / 100.0 * z0, (v0 - 30.0) / 110.0 * z0, z0])
    p_world = R.T @ (p_cam - T[:3, 3])

    depth = np.full((H, W), 1.4, np.float32)
    depth[v0, u0] = z0
    depth[5, 5] = 0.0  # a second peak on a no-return pixel
    prob = np.zeros((H, W), np.float32)
    prob[v0, u0] = 0.9
    prob[v0, u0 + 1] = 0.5  # suppressed by NMS (within 5 px)
    prob[5, 5] = 0.3
    monkeypatch.setattr(im2c, "predict", lambda *a, **k: prob)

    res = im2c.contacts(depth, (u0, v0), K=K, T_cam_world=T)
    assert isinstance(res, Contacts) and len(res) == 2
    np.testing.assert_array_equal(res.uv, [[u0, v0], [5, 5]])
    np.testing.assert_allclose(res.scores, [0.9, 0.3], rtol=1e-6)
    np.testing.assert_allclose(res.points_cam[0], p_cam, atol=1e-6)
    np.testing.assert_allclose(res.points_world[0], p_world, atol=1e-6)
    assert np.all(np.isnan(res.points_world[1]))
    from contact_gym.camera import backproject

    np.testing.assert_allclose(res.points_world[:1], backproject(res.uv[:1], [z0], K, T), atol=1e-9)
    cam_only = contacts_from_prob(prob, depth, K)
    assert cam_only.points_world is None
    np.testing.assert_allclose(cam_only.points_cam[0], p_cam, atol=1e-6)
    bare = contacts_from_prob(prob)
    assert bare.points_cam is None and bare.depth is None and len(bare) == 2


def test_from_pretrained_without_shipped_weights(monkeypatch, tmp_path):
    monkeypatch.setattr(predictor_mod, "default_weights_path", lambda name: tmp_path / "none.pt")
    with pytest.raises(FileNotFoundError, match=r"python -m perception\.pretrain"):
        Im2Contact.from_pretrained()


def test_from_pretrained_names_the_shipped_models_for_an_unknown_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match="im2contact_smal'.*shipped: im2contact_small, "):
        Im2Contact.from_pretrained("im2contact_smal")
    with pytest.raises(FileNotFoundError, match="no checkpoint file at"):
        Im2Contact.from_pretrained(tmp_path / "missing.pt")


def test_models_without_flow_or_obj_ref_need_fewer_inputs(tmp_path):
    cfg = small_cfg("U-Net Depth")
    path = save_checkpoint(tmp_path / "u.pt", random_model(cfg), normalization=NORM)
    im2c = Im2Contact.from_pretrained(path)
    depth, *_ = frames(2)
    assert im2c.required_inputs == []
    p = im2c.predict(depth)
    assert p.shape == (2, H, W) and np.all(p > 0)


def test_bf16_close_to_float32(setup):
    _, path, im2c = setup
    depth, ee, flow, ref, ref_uv = frames(2)
    kw = dict(flow=flow, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    p32 = im2c.predict(depth, ee, **kw)
    p16 = Im2Contact.from_pretrained(path, bf16=True).predict(depth, ee, **kw)
    assert p16.dtype == np.float32
    assert np.max(np.abs(p16 - p32)) < 0.05


def test_flow_from_prev_computed_around_the_crop_only(setup):
    """Flow from prev_depth is computed on the crop window plus a margin only: inside the crop
    it matches full-frame flow of a moving pattern."""
    model, path, _ = setup
    rng = np.random.default_rng(3)
    base = (1.0 + 0.2 * rng.random((H + 8, W + 8))).astype(np.float32)
    import cv2

    base = cv2.GaussianBlur(base, (0, 0), 2.0)
    prev, curr = base[4 : 4 + H, 4 : 4 + W], base[4 : 4 + H, 2 : 2 + W]  # 2 px shift in u
    top, left = 15, 20  # crop window of (30, 40) around (u, v) = (40, 30)
    windows = np.array([[top, left]])
    windowed = Im2Contact.from_pretrained(path, flow_margin=4)
    full = Im2Contact.from_pretrained(path, flow_margin=None)
    ff = full._flow_from_prev(prev[None], curr[None])
    assert ff.shape == (1, 2, H, W)
    inner = (slice(None), slice(None), slice(top, top + 30), slice(left, left + 40))
    cut = full._flow_from_prev(prev[None], curr[None], windows)  # full-frame flow, cut
    np.testing.assert_allclose(cut, ff[inner], atol=1e-4)  # DIS differs by ~1e-6 run to run
    fw = windowed._flow_from_prev(prev[None], curr[None], windows)
    assert fw.shape == (1, 2, 30, 40)
    assert np.abs(fw - ff[inner]).mean() < 0.25
    assert np.abs(fw[:, 0].mean() - ff[inner][:, 0].mean()) < 0.25
    seen = []
    flow = windowed._flow
    windowed._flow = lambda p, c: seen.append(p.shape) or flow(p, c)
    windowed._flow_from_prev(prev[None], curr[None], windows)
    assert seen == [(30 + 2 * 4, 40 + 2 * 4)]  # the window grown by the margin, not the frame
    with pytest.raises(ValueError, match="flow_margin"):
        Im2Contact.from_pretrained(path, flow_margin=-1)
