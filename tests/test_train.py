"""Tests for perception.train and perception.checkpoint, on a tiny in-memory fake dataset."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

import contact_gym
from perception.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    Normalization,
    load_checkpoint,
    model_inputs,
    save_checkpoint,
)
from perception.model import Im2ContactNet, ModelConfig
from perception.train import TrainConfig, evaluate, resolve_model_config, split_ids, train

H, W = 60, 80
SMALL = dict(base_channels=4, depth=2, crop_size=(30, 40), obj_ref_size=(30, 40))
MAX_GT = 32


def _blur(binary: np.ndarray, sigma: float) -> np.ndarray:
    """Peak-normalized Gaussian blur (like contact_gym.contacts.heatmap), without mujoco."""
    import cv2

    if sigma <= 0:
        return binary.astype(np.float32)
    delta = np.zeros((4 * int(sigma * 4) + 1,) * 2, np.float32)
    delta[delta.shape[0] // 2, delta.shape[1] // 2] = 1.0
    peak = cv2.GaussianBlur(delta, (0, 0), sigma).max()
    out = cv2.GaussianBlur(binary.astype(np.float32), (0, 0), sigma) / peak
    return np.minimum(out, 1.0).astype(np.float32)


class FakeContactDataset(Dataset):
    """Items in the format of perception.data.ContactFrameDataset, from a seeded generator.

    A table plane at ~1.2 m, a held box (0.8 m) hanging below the end-effector pixel, and, in
    half of the frames, the box is longer and touches the table: the contact pixels are the two
    bottom corners of the box. Flow moves the box pixels; obj_ref is the box alone at the
    episode's first frame.
    """

    def __init__(self, n_frames: int, frames_per_episode: int = 8, seed: int = 0, sigma=2.0):
        self.items = []
        rng = np.random.default_rng(seed)
        vv, uu = np.mgrid[0:H, 0:W].astype(np.float32)
        ref = None
        for i in range(n_frames):
            ep, fr = divmod(i, frames_per_episode)
            u0 = float(rng.uniform(20, 60))
            v0 = float(rng.uniform(10, 25))
            touching = bool(rng.random() < 0.5)
            half_w = int(rng.integers(4, 8))
            length = 18 if touching else 10
            depth = (1.2 + 0.002 * vv).astype(np.float32)
            depth[rng.random((H, W)) < 0.01] = 0.0  # a few no-return pixels
            top, left = int(round(v0)), int(round(u0)) - half_w
            bottom, right = min(top + length, H - 1), left + 2 * half_w
            depth[top:bottom, left:right] = 0.8
            binary = np.zeros((H, W), np.uint8)
            gt = []
            if touching:
                for u in (left, right - 1):
                    binary[bottom, u] = 1
                    gt.append((u, bottom))
            flow = np.zeros((2, H, W), np.float32)
            flow[0, top:bottom, left:right] = rng.normal(0, 2)
            flow[1, top:bottom, left:right] = rng.normal(0, 2)
            if fr == 0:
                ref = np.zeros((H, W), np.float32)
                ref[top:bottom, left:right] = 0.8
                ref_uv = (u0, v0)
            gt_uv = np.zeros((MAX_GT, 2), np.float32)
            if gt:
                gt_uv[: len(gt)] = gt
            self.items.append(
                {
                    "depth": torch.from_numpy(depth)[None],
                    "flow": torch.from_numpy(flow),
                    "obj_ref": torch.from_numpy(ref)[None],
                    "obj_ref_ee_uv": torch.tensor(ref_uv, dtype=torch.float32),
                    "ee_uv": torch.tensor([u0, v0], dtype=torch.float32),
                    "target": torch.from_numpy(_blur(binary, sigma))[None],
                    "gt_uv": torch.from_numpy(gt_uv),
                    "gt_count": torch.tensor(len(gt), dtype=torch.int64),
                    "episode": ep,
                    "frame": fr,
                }
            )
        del uu

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict:
        return self.items[i]


def small_cfg(name: str = "im2contact", **kw) -> ModelConfig:
    return ModelConfig.from_name(name, image_size=(H, W), **{**SMALL, **kw})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = TrainConfig(
        model="im2contact",
        model_overrides=SMALL,
        epochs=2,
        batch_size=8,
        lr=3e-3,
        patience=0,
        out_dir=str(out),
        progress=False,
        norm_frames=16,
        threads=1,  # tiny model: one thread is fastest, and robust on a busy machine
    )
    train_set = FakeContactDataset(48, seed=1)
    val_set = FakeContactDataset(16, seed=2)
    threads = torch.get_num_threads()
    result = train(cfg, train_set=train_set, val_set=val_set)
    assert torch.get_num_threads() == threads  # restored after the run
    return result, out, val_set


def test_train_writes_checkpoint_metrics_and_tensorboard(trained):
    result, out, _ = trained
    hist = result["history"]
    assert [h["epoch"] for h in hist] == [1, 2]
    assert hist[1]["train_loss"] < hist[0]["train_loss"]
    assert (out / "best.pt").is_file()
    assert list((out / "tb").glob("events.out.tfevents.*"))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["epochs_run"] == 2
    assert metrics["best_epoch"] in (1, 2)
    assert metrics["train_frames"] == 48 and metrics["val_frames"] == 16
    for key in ("precision", "recall", "f1"):
        assert 0.0 <= metrics["best"][key] <= 1.0
    assert metrics["model_config"]["image_size"] == [H, W]


def test_checkpoint_holds_training_info_and_reproduces_val_metrics(trained):
    result, out, val_set = trained
    ckpt = load_checkpoint(out / "best.pt")
    assert ckpt.model_config == small_cfg()
    assert ckpt.package_version == contact_gym.__version__
    assert ckpt.format_version == FORMAT_VERSION
    assert ckpt.train_info["best_epoch"] == result["best_epoch"]
    assert ckpt.train_info["train_frames"] == 48
    # The stored normalization is the training data's: table + box depths, no-return excluded.
    norm = ckpt.normalization
    assert 0.8 < norm.depth_mean < 1.3 and 0.0 < norm.depth_std < 0.3
    assert norm.flow_scale >= 1.0
    # The checkpoint is the best epoch's model: its val metrics are the recorded ones.
    val = evaluate(ckpt.build_model(), norm, val_set, batch_size=16)
    assert val["loss"] == pytest.approx(result["best"]["loss"], rel=1e-4)
    assert val["tp"] + val["fn"] == result["best"]["tp"] + result["best"]["fn"]


def test_last_checkpoint_holds_the_last_epoch(trained):
    result, out, val_set = trained
    assert result["last_checkpoint"] == str(out / "last.pt")
    last = load_checkpoint(out / "last.pt")
    assert last.train_info["weights_epoch"] == 2
    assert last.train_info["best_epoch"] == result["best_epoch"]
    assert load_checkpoint(out / "best.pt").train_info["weights_epoch"] == result["best_epoch"]
    val = evaluate(last.build_model(), last.normalization, val_set, batch_size=16)
    assert val["loss"] == pytest.approx(result["history"][-1]["val"]["loss"], rel=1e-4)


def test_last_checkpoint_name_may_not_overwrite_the_best():
    with pytest.raises(ValueError, match="last_checkpoint_name"):
        TrainConfig(last_checkpoint_name="best.pt")
    assert TrainConfig(last_checkpoint_name=None).last_checkpoint_name is None


def test_normalization_encodes_no_return_and_scales_flow():
    norm = Normalization(depth_mean=1.0, depth_std=0.5, flow_scale=2.0, invalid_value=0.0)
    d = torch.tensor([0.0, 1.0, 1.5, 0.5])
    assert norm.depth(d).tolist() == [0.0, 0.0, 1.0, -1.0]
    assert norm.flow(torch.tensor([4.0, -2.0])).tolist() == [2.0, -1.0]
    fit = Normalization.fit(
        [np.array([[0.0, 1.0], [3.0, 0.0]])], [np.zeros((2, 2, 2)) + [[[3.0]], [[4.0]]]]
    )
    assert fit.depth_mean == pytest.approx(2.0) and fit.depth_std == pytest.approx(1.0)
    assert fit.flow_scale == pytest.approx(5.0)  # RMS magnitude of the moving pixels
    with pytest.raises(ValueError, match="no valid"):
        Normalization.fit([np.zeros((3, 3))])
    assert Normalization.from_dict(norm.to_dict()) == norm


def test_model_inputs_crop_obj_ref_like_full_frame():
    cfg = small_cfg()
    norm = Normalization(1.0, 0.2, 1.0)
    ref = torch.rand(1, 1, H, W) + 0.5
    uv = torch.tensor([[70.0, 5.0]])  # near the border: the window is clamped
    inp = model_inputs(cfg, norm, torch.rand(1, 1, H, W), uv, None, ref, uv)
    top, left = 0, W - 40
    expected = norm.depth(ref[:, :, top : top + 30, left : left + 40])
    assert torch.equal(inp["obj_ref"], expected)
    with pytest.raises(ValueError, match="obj_ref_ee_uv"):
        model_inputs(cfg, norm, torch.rand(1, 1, H, W), uv, None, ref, None)


# ------------------------------------------------------------------------------ checkpoints


def _save(tmp_path, cfg=None, name="c.pt"):
    cfg = cfg or small_cfg()
    model = Im2ContactNet(cfg)
    return save_checkpoint(tmp_path / name, model, normalization=Normalization()), model


def _rewrite(path, **changes):
    raw = torch.load(path, weights_only=True)
    raw.update(changes)
    torch.save(raw, path)


def test_checkpoint_round_trip_is_weights_only_and_atomic(tmp_path):
    path, model = _save(tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]  # no temporary file left
    raw = torch.load(path, weights_only=True)
    assert raw["format_version"] == FORMAT_VERSION
    ckpt = load_checkpoint(path)
    rebuilt = ckpt.build_model()
    for k, v in model.state_dict().items():
        assert torch.equal(v, rebuilt.state_dict()[k])


def test_checkpoint_format_version_mismatch(tmp_path):
    path, _ = _save(tmp_path)
    _rewrite(path, format_version=FORMAT_VERSION + 1)
    with pytest.raises(CheckpointError, match=r"format_version 2 is not supported"):
        load_checkpoint(path)


def test_checkpoint_package_version_mismatch(tmp_path):
    path, _ = _save(tmp_path)
    major, minor, *_ = contact_gym.__version__.split(".")
    _rewrite(path, package_version=f"{major}.{minor}.999")  # patch differences are fine
    load_checkpoint(path)
    _rewrite(path, package_version=f"{major}.{int(minor) + 1}.0")
    with pytest.raises(CheckpointError, match=r"written by contact-gym \d+\.\d+\.0.*major\.minor"):
        load_checkpoint(path)
    assert load_checkpoint(path, check_version=False).package_version.endswith(".0")


def test_checkpoint_state_dict_of_another_config(tmp_path):
    path, _ = _save(tmp_path)
    _rewrite(path, model_config=small_cfg(base_channels=8).to_dict())
    with pytest.raises(CheckpointError, match=r"does not fit model config.*shape mismatches"):
        load_checkpoint(path)
    path2, _ = _save(tmp_path, name="d.pt")
    _rewrite(path2, model_config=small_cfg("w/o obj-ref").to_dict())
    with pytest.raises(CheckpointError, match=r"42 unexpected keys.*fuse"):
        load_checkpoint(path2)
    other = Im2ContactNet(small_cfg("U-Net Depth")).state_dict()
    with pytest.raises(CheckpointError, match="does not fit"):
        save_checkpoint(tmp_path / "e.pt", other, small_cfg(), Normalization())


def test_loading_a_non_checkpoint_fails_clearly(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint" * 10)
    with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointError, match="not an im2contact checkpoint"):
        load_checkpoint(other)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


# ------------------------------------------------------------------------------ config bits


def test_resolve_model_config_and_split_ids():
    cfg = resolve_model_config("w/o flow", (H, W), SMALL)
    assert cfg.image_size == (H, W) and not cfg.flow and cfg.crop_size == (30, 40)
    with pytest.raises(ValueError, match="does not match the data"):
        resolve_model_config(ModelConfig(), (H, W))
    rest, held = split_ids(range(20), 0.2, seed=3)
    assert len(held) == 4 and sorted(rest + held) == list(range(20))
    assert split_ids(range(20), 0.2, seed=3) == (rest, held)
    with pytest.raises(ValueError):
        TrainConfig(val_fraction=1.5)
    assert math.isclose(TrainConfig().lr, 1e-3)


# ------------------------------------------------------------------------ real data (slow)


@pytest.mark.slow
def test_train_on_generated_data_end_to_end(tmp_path):
    """generate -> ContactFrameDataset -> train -> checkpoint -> Im2Contact, on 80 x 60 images."""
    pytest.importorskip("mujoco")
    from perception import generate
    from perception.predictor import Im2Contact

    data = tmp_path / "data"
    argv = ["--episodes", "3", "--workers", "1", "--out", str(data), "--width", str(W)]
    argv += ["--height", str(H), "--frames-per-episode", "6", "--no-progress"]
    assert generate.main(argv) == 0
    cfg = TrainConfig(
        data=str(data),
        model="im2contact",
        model_overrides=SMALL,
        epochs=1,
        batch_size=6,
        val_fraction=0.34,
        out_dir=str(tmp_path / "run"),
        progress=False,
        norm_frames=8,
        threads=1,
    )
    result = train(cfg)
    assert result["train_frames"] == 12 and result["val_frames"] == 6
    assert len(result["val_episodes"]) == 1
    ckpt = load_checkpoint(result["checkpoint"])
    assert ckpt.train_info["flow_source"] == "dis_depth"
    from perception.data import ContactFrameDataset

    val_set = ContactFrameDataset(str(data), episodes=result["val_episodes"])
    prev, item = val_set[1], val_set[2]
    im2c = Im2Contact.from_pretrained(result["checkpoint"])
    kw = dict(obj_ref=item["obj_ref"][0].numpy(), obj_ref_ee_uv=item["obj_ref_ee_uv"].numpy())
    depth, ee = item["depth"][0].numpy(), item["ee_uv"].numpy()
    p_stored = im2c.predict(depth, ee, flow=item["flow"].numpy(), **kw)
    p_prev = im2c.predict(depth, ee, prev_depth=prev["depth"][0].numpy(), **kw)
    assert p_stored.shape == p_prev.shape == (H, W)
    # The predictor computes flow from prev_depth like the generator did.
    flow = im2c._flow_from_prev(prev["depth"][0].numpy()[None], depth[None])[0]
    assert np.abs(flow - item["flow"].numpy()).mean() < 0.25
    val = evaluate(ckpt.build_model(), ckpt.normalization, val_set)
    assert val["frames"] == 6
    assert val["loss"] == pytest.approx(result["best"]["loss"], rel=1e-3)


# ------------------------------------------------------------------------------ crop cache


def test_crop_cache_matches_full_frame_path() -> None:
    """Cached crops give the same network input, logits, target and windows as cropping
    full frames inside the model."""
    from perception.cache import CropCache
    from perception.model import gather_crops
    from perception.train import _batch_inputs, _forward_loss

    cfg = small_cfg()
    ds = FakeContactDataset(12, seed=5)
    # Depth in whole millimetres, flow in float16: what the shards store, so the cache is exact.
    for it in ds.items:
        it["depth"] = torch.round(it["depth"] * 1000) / 1000
        it["obj_ref"] = torch.round(it["obj_ref"] * 1000) / 1000
        it["flow"] = it["flow"].half().float()
        it["target"] = it["target"].half().float()
    cache = CropCache(ds, cfg, batch_size=5, progress=False)
    assert len(cache) == 12 and cache.nbytes > 0
    torch.manual_seed(0)
    net = Im2ContactNet(cfg).eval()
    norm = Normalization(depth_mean=1.0, depth_std=0.3, flow_scale=2.0)
    collate = torch.utils.data.default_collate
    full = collate([ds[i] for i in range(12)])
    cached = collate([cache[i] for i in range(12)])
    assert cached["depth"].shape == (12, 1, *cfg.crop_size)
    assert torch.equal(cached["gt_uv"], full["gt_uv"])
    pw = torch.tensor(1.0)
    with torch.no_grad():
        loss_f, logits_f, win_f = _forward_loss(
            net, _batch_inputs(full, cfg, norm, torch.device("cpu")), full["target"], pw, False
        )
        loss_c, logits_c, win_c = _forward_loss(
            net, _batch_inputs(cached, cfg, norm, torch.device("cpu")), cached["target"], pw, False
        )
    assert torch.equal(win_f, win_c)
    assert torch.equal(cached["target"], gather_crops(full["target"], win_f, cfg.crop_size))
    torch.testing.assert_close(logits_c, logits_f, rtol=1e-5, atol=1e-5)
    assert abs(float(loss_c) - float(loss_f)) < 1e-6


def test_crop_cache_refuses_full_frame_models() -> None:
    from perception.cache import CropCache

    with pytest.raises(ValueError, match="crop model"):
        CropCache(FakeContactDataset(2), small_cfg("U-Net Depth"), progress=False)


def test_windows_input_validated() -> None:
    cfg = small_cfg()
    net = Im2ContactNet(cfg).eval()
    depth = torch.zeros(2, 1, *cfg.crop_size)
    flow = torch.zeros(2, 2, *cfg.crop_size)
    ref = torch.zeros(2, 1, *cfg.obj_ref_size)
    ok = torch.tensor([[0, 0], [H - 30, W - 40]])
    logits, win = net.forward_crop(depth, flow=flow, obj_ref=ref, windows=ok)
    assert logits.shape == (2, 1, *cfg.crop_size) and torch.equal(win, ok)
    with pytest.raises(ValueError, match="inside the image"):
        net.forward_crop(depth, flow=flow, obj_ref=ref, windows=torch.tensor([[0, 0], [H, 0]]))
    with pytest.raises(ValueError, match="depth must have shape"):
        net.forward_crop(torch.zeros(2, 1, H, W), flow=flow, obj_ref=ref, windows=ok)
    full = Im2ContactNet(small_cfg("U-Net Depth"))
    with pytest.raises(ValueError, match="does not crop"):
        full.forward_crop(torch.zeros(2, 1, H, W), windows=ok)


def test_contact_gate_product_and_training(tmp_path) -> None:
    from perception.model import gated_logits

    pix = torch.tensor([-30.0, -3.0, 0.0, 5.0, 40.0])
    gate = torch.tensor([2.0, -1.0, 0.0, 30.0, 40.0])
    p = torch.sigmoid(gated_logits(pix, gate))
    expected = torch.sigmoid(pix.double()) * torch.sigmoid(gate.double())
    torch.testing.assert_close(p.double(), expected, rtol=1e-5, atol=1e-7)
    assert torch.isfinite(gated_logits(pix, gate)).all()

    cfg = small_cfg(contact_gate=True)
    net = Im2ContactNet(cfg)
    assert net.gate is not None
    # Initial output: the plain model's prior of 0.01.
    it = torch.utils.data.default_collate([FakeContactDataset(2)[i] for i in range(2)])
    norm = Normalization(depth_mean=1.0, depth_std=0.3, flow_scale=2.0)
    inputs = model_inputs(cfg, norm, it["depth"], it["ee_uv"], it["flow"], it["obj_ref"],
                          it["obj_ref_ee_uv"])  # fmt: skip
    with torch.no_grad():
        logits, _ = net.eval().forward_crop(
            inputs["depth"], inputs["ee_uv"], inputs["flow"], inputs["obj_ref"]
        )
    assert logits.shape == (2, 1, *cfg.crop_size)
    result = train(
        TrainConfig(
            model=cfg,
            epochs=2,
            batch_size=8,
            lr=3e-3,
            patience=0,
            out_dir=str(tmp_path),
            progress=False,
            norm_frames=8,
            threads=1,
        ),  # fmt: skip
        train_set=FakeContactDataset(32, seed=1),
        val_set=FakeContactDataset(8, seed=2),
    )
    assert result["history"][1]["train_loss"] < result["history"][0]["train_loss"]
    ckpt = load_checkpoint(result["checkpoint"])
    assert ckpt.model_config.contact_gate
    assert ckpt.build_model().gate is not None


def test_frames_per_epoch_redraws(tmp_path) -> None:
    cfg = TrainConfig(
        model="im2contact", model_overrides=SMALL, epochs=2, batch_size=4, patience=0,
        out_dir=str(tmp_path), progress=False, norm_frames=8, threads=1,
        train_frames_per_epoch=8, cache_crops=False,
    )  # fmt: skip
    seen: list[int] = []

    class Recording(FakeContactDataset):
        def __getitem__(self, i):
            seen.append(int(i))
            return super().__getitem__(i)

    train(cfg, train_set=Recording(40, seed=1), val_set=None)
    drawn = seen[-16:]  # the two epochs (normalization reads come first)
    assert len(set(drawn[:8])) == 8 and len(set(drawn[8:])) == 8
    assert set(drawn[:8]) != set(drawn[8:])


def test_default_target_survives_the_papers_nms() -> None:
    """A network that reproduced the default training target exactly must score F1 ~1 under
    the paper's NMS and matching; a sigma-2 target would not (its tail past the 5 px NMS
    radius becomes extra peaks)."""
    from contact_gym.contacts import heatmap
    from perception.metrics import ContactMetrics

    rng = np.random.default_rng(0)
    frames = []
    for _ in range(150):
        pts: list[tuple[int, int]] = []
        while len(pts) < int(rng.integers(0, 4)):
            u, v = int(rng.integers(5, W - 5)), int(rng.integers(5, H - 5))
            if all((u - a) ** 2 + (v - b) ** 2 >= 100 for a, b in pts):
                pts.append((u, v))
        binary = np.zeros((H, W), np.uint8)
        for u, v in pts:
            binary[v, u] = 1
        frames.append((binary, np.asarray(pts, float).reshape(-1, 2)))

    def f1(sigma: float) -> float:
        m = ContactMetrics()
        for binary, gt in frames:
            m.update(heatmap(binary, sigma), gt)
        return m.compute()["f1"]

    assert f1(TrainConfig().heatmap_sigma) > 0.99
    assert f1(2.0) < 0.5


def test_crop_cache_skipped_when_it_would_not_fit(monkeypatch) -> None:
    import os

    from perception import distributed as pdist
    from perception.cache import bytes_per_frame
    from perception.train import _cache_fits

    cfg = small_cfg()
    ds = FakeContactDataset(10)
    ctx = pdist.DistContext(device=torch.device("cpu"))
    assert _cache_fits(ds, ds, cfg, ctx)  # 20 tiny frames
    need = 20 * bytes_per_frame(cfg)
    monkeypatch.setattr(os, "sysconf", lambda name: 1 if name == "SC_PAGE_SIZE" else need)
    assert not _cache_fits(ds, ds, cfg, ctx)  # would take all of the "RAM"


def test_parse_episodes() -> None:
    import argparse

    from perception.train import parse_episodes

    assert parse_episodes("0-3") == [0, 1, 2, 3]
    assert parse_episodes("5, 0-1,3") == [0, 1, 3, 5]
    for bad in ("", "a-b", "3-1", "-2"):
        with pytest.raises(argparse.ArgumentTypeError, match="bad episode list"):
            parse_episodes(bad)


def test_split_ids_matches_the_dataset_split() -> None:
    from perception.data import split_episodes

    assert split_ids(range(40), 0.2, seed=0) == split_episodes(list(range(40)), 0.2, seed=0)
    rest, held = split_ids(range(2), 0.9, seed=0)
    assert len(rest) == 1 and len(held) == 1


def test_depth_noise_training_option(tmp_path):
    """prob 0 trains exactly like clean depth; prob 1 trains on other inputs; bad names fail."""

    def run(name, **kw):
        cfg = TrainConfig(
            model="w/o obj-ref+flow", model_overrides=SMALL, epochs=1, batch_size=8,
            patience=0, out_dir=str(tmp_path / name), progress=False, norm_frames=16,
            threads=1, bf16=False, **kw,
        )  # fmt: skip
        train(cfg, train_set=FakeContactDataset(24, seed=1), val_set=FakeContactDataset(8, seed=2))
        return load_checkpoint(tmp_path / name / "best.pt")

    clean = run("clean")
    never = run("never", depth_noise="tof", depth_noise_prob=0.0)
    always = run("always", depth_noise="tof", depth_noise_prob=1.0)
    for k, v in clean.state_dict.items():
        assert torch.equal(v, never.state_dict[k]), k
    assert any(not torch.equal(v, always.state_dict[k]) for k, v in clean.state_dict.items())
    assert always.train_info["train_config"]["depth_noise"] == "tof"
    with pytest.raises(ValueError, match="unknown depth-noise preset"):
        TrainConfig(depth_noise="kinect")
    with pytest.raises(ValueError, match="depth_noise_prob"):
        TrainConfig(depth_noise="tof", depth_noise_prob=2.0)


def test_explicit_val_episodes_split() -> None:
    """val_episodes are held out exactly, whatever the dataset size; bad lists fail clearly."""
    from types import SimpleNamespace

    from perception.train import _explicit_split

    small = SimpleNamespace(episode_ids=list(range(10)))
    grown = SimpleNamespace(episode_ids=list(range(20)))
    assert _explicit_split(small, None, [7, 2], "d") == ([0, 1, 3, 4, 5, 6, 8, 9], [2, 7])
    train_ids, val = _explicit_split(grown, None, [2, 7], "d")
    assert val == [2, 7] and len(train_ids) == 18 and not set(train_ids) & {2, 7}
    assert _explicit_split(grown, [0, 1, 2, 3], [2], "d") == ([0, 1, 3], [2])
    with pytest.raises(ValueError, match=r"val_episodes not in d: \[12\]"):
        _explicit_split(small, None, [12], "d")
    with pytest.raises(ValueError, match="no training episodes left"):
        _explicit_split(small, [2], [2], "d")
    assert TrainConfig(val_episodes=[1]).val_episodes == [1]


def test_selection_by_calibrated_f1(tmp_path):
    """select_by="calibrated_f1": every epoch records the best offset's F1, which the best
    checkpoint follows, and that F1 is what calibrate's sweep gives on the same frames."""
    from perception.calibrate import collect_outputs, fit_output_offset

    offsets = (-3.0, -1.5, 0.0, 1.0)
    cfg = TrainConfig(
        model="im2contact",
        model_overrides=SMALL,
        epochs=3,
        batch_size=8,
        lr=3e-3,
        patience=0,
        select_by="calibrated_f1",
        calibration_offsets=offsets,
        out_dir=str(tmp_path),
        progress=False,
        norm_frames=16,
        threads=1,
    )
    val_set = FakeContactDataset(16, seed=2)
    result = train(cfg, train_set=FakeContactDataset(48, seed=1), val_set=val_set)
    vals = [h["val"] for h in result["history"]]
    for v in vals:
        assert v["calibrated_offset"] in offsets
        assert v["calibrated_f1"] >= v["f1"] - 1e-12 or 0.0 not in offsets
    # The selection rule of train(), on the calibrated F1: better, or as good at a lower loss.
    best_epoch, best_f1, best_loss = None, -1.0, float("inf")
    for epoch, v in enumerate(vals, start=1):
        f1 = v["calibrated_f1"]
        if f1 > best_f1 or (f1 >= best_f1 and v["loss"] < best_loss):
            best_epoch, best_f1, best_loss = epoch, f1, v["loss"]
    assert result["best_epoch"] == best_epoch
    assert result["best"]["calibrated_f1"] == best_f1
    ckpt = load_checkpoint(tmp_path / "best.pt")
    outputs = collect_outputs(ckpt.build_model(), ckpt.normalization, val_set)
    cal = fit_output_offset(outputs, offsets)
    assert cal.table[cal.offset]["f1"] == pytest.approx(result["best"]["calibrated_f1"], abs=1e-9)


def test_select_by_is_validated():
    with pytest.raises(ValueError, match="select_by"):
        TrainConfig(select_by="loss")
    with pytest.raises(ValueError, match="calibration_offsets"):
        TrainConfig(select_by="calibrated_f1", calibration_offsets=())


def test_train_cli_names_a_folder_that_is_not_a_dataset(tmp_path, capsys):
    from perception.train import main

    with pytest.raises(SystemExit) as stop:
        main(["--data", str(tmp_path / "missing"), "--out-dir", str(tmp_path / "run")])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert (
        "perception.train: " in err and "manifest.json not found (not a generated dataset?)" in err
    )
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("grad_clip", float("nan"), "must be finite"),
        ("grad_clip", 0.0, "must be positive"),  # would zero every gradient
        ("heatmap_sigma", float("nan"), "must be finite"),
        ("min_delta", -0.01, "must be at least 0"),
        ("lr", float("inf"), "must be finite"),
    ],
)
def test_train_config_names_a_number_training_could_not_use(field, value, message):
    with pytest.raises(ValueError, match=rf"TrainConfig\.{field} {message}"):
        TrainConfig(data="d", **{field: value})
    assert TrainConfig(data="d", grad_clip=None).grad_clip is None  # None: no clipping
