"""Output calibration: the fitted logit offset, folding it into the network, the CLI path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from perception.calibrate import (
    NetworkOutputs,
    apply_output_offset,
    calibrate_checkpoint,
    fit_output_offset,
    main,
    metrics_at_offset,
)
from perception.checkpoint import load_checkpoint
from perception.model import Im2ContactNet, ModelConfig

H, W = 60, 80
SMALL = dict(base_channels=4, depth=2, crop_size=(30, 40), obj_ref_size=(30, 40))


def _logit(p: np.ndarray) -> np.ndarray:
    return np.log(p) - np.log1p(-p)


def _wide_blob_outputs(n: int = 4) -> NetworkOutputs:
    """Faint wide blobs on the contacts: at the paper's 0.01 their tails make extra peaks."""
    rows, cols = np.mgrid[0:30, 0:40]
    logits, gts = [], []
    for i in range(n):
        c = np.array([12.0 + i, 15.0 + 2 * i])  # (u, v) inside the 40 x 30 region
        d2 = (cols - c[0]) ** 2 + (rows - c[1]) ** 2
        prob = 0.04 * np.exp(-d2 / (2 * 4.0**2)) + 1e-4
        logits.append(_logit(prob).astype(np.float32))
        gts.append(c[None] + np.array([10.0, 5.0]))  # the region's window is (top 5, left 10)
    return NetworkOutputs(np.stack(logits), np.tile([5, 10], (n, 1)), gts)


def test_fitted_offset_removes_the_tail_peaks() -> None:
    outputs = _wide_blob_outputs()
    raw = metrics_at_offset(outputs, 0.0)
    assert raw["tp"] == 4 and raw["fp"] > 0  # duplicates in the tails above 0.01
    cal = fit_output_offset(outputs)
    assert cal.offset < 0 and cal.frames == 4
    best = cal.table[cal.offset]
    assert best["f1"] == pytest.approx(1.0) and best["f1"] > raw["f1"]
    # An offset that silences everything scores no true positive.
    assert metrics_at_offset(outputs, -3.0)["tp"] == 0
    with pytest.raises(ValueError, match="no offsets"):
        fit_output_offset(outputs, [])
    with pytest.raises(ValueError, match="finite"):
        fit_output_offset(outputs, [0.0, float("nan")])


def test_ties_keep_the_smallest_change() -> None:
    outputs = _wide_blob_outputs()
    cal = fit_output_offset(outputs, [-1.2, -1.0, 0.8])
    # -1.2 and -1.0 both leave exactly one peak per blob: the smaller change wins.
    assert cal.table[-1.2]["f1"] == cal.table[-1.0]["f1"] and cal.offset == -1.0


def test_apply_output_offset_shifts_every_logit() -> None:
    torch.manual_seed(0)
    net = Im2ContactNet(ModelConfig.from_name("im2contact", image_size=(H, W), **SMALL)).eval()
    depth = torch.rand(2, 1, H, W) + 1.0
    ee = torch.tensor([[40.0, 30.0], [30.0, 25.0]])
    flow = torch.zeros(2, 2, H, W)
    ref = torch.rand(2, 1, 30, 40)
    with torch.no_grad():
        before, _ = net.forward_crop(depth, ee, flow=flow, obj_ref=ref)
        apply_output_offset(net, -0.7)
        after, _ = net.forward_crop(depth, ee, flow=flow, obj_ref=ref)
    torch.testing.assert_close(after, before - 0.7, rtol=0, atol=1e-5)
    gated = Im2ContactNet(
        ModelConfig.from_name("im2contact", image_size=(H, W), contact_gate=True, **SMALL)
    )
    with pytest.raises(ValueError, match="contact_gate"):
        apply_output_offset(gated, -0.5)


@pytest.mark.slow
def test_calibrate_checkpoint_end_to_end(tmp_path) -> None:
    """generate -> train on episodes 0-1 -> calibrate on episode 2: the saved checkpoint scores
    what the table said, records the calibration, and episodes it learnt from are refused."""
    pytest.importorskip("mujoco")
    from perception.data import ContactFrameDataset
    from perception.generate import main as generate
    from perception.train import TrainConfig, evaluate, train

    data = tmp_path / "data"
    tiny = ["--width", "80", "--height", "60", "--frames-per-episode", "8", "--no-progress"]
    assert generate(["--episodes", "3", "--workers", "1", "--out", str(data), *tiny]) == 0
    cfg = TrainConfig(
        data=str(data), model="im2contact", model_overrides=SMALL, epochs=1, batch_size=4,
        episodes=[0, 1], val_fraction=0.5, out_dir=str(tmp_path / "run"), progress=False,
        norm_frames=8, threads=1, patience=0,
    )  # fmt: skip
    result = train(cfg)
    ckpt_path = result["checkpoint"]
    for used in (result["train_episodes"], result["val_episodes"]):
        with pytest.raises(ValueError, match="neither trained nor scored"):
            calibrate_checkpoint(ckpt_path, str(data), used, tmp_path / "x.pt", progress=False)
    out = tmp_path / "cal.pt"
    offsets = [-0.5, 0.0, 0.5]
    argv = [str(ckpt_path), "--data", str(data), "--episodes", "2", "--out", str(out)]
    assert main([*argv, "--offsets", *map(str, offsets), "--no-progress"]) == 0
    cal = load_checkpoint(out)
    info = cal.train_info["calibration"]
    assert info["episodes"] == [2] and info["offset"] in offsets
    assert info["total_offset"] == info["offset"] and info["previous"] is None
    assert set(info["table"]) == {"-0.50", "+0.00", "+0.50"} and info["depth_noise"] is None
    # The calibrated network scores on episode 2 exactly what the table recorded.
    ds = ContactFrameDataset(str(data), episodes=[2], heatmap_sigma=cfg.heatmap_sigma)
    got = evaluate(cal.build_model(), cal.normalization, ds)
    want = info["table"][f"{info['offset']:+.2f}"]
    assert (got["tp"], got["fp"], got["fn"]) == (want["tp"], want["fp"], want["fn"])
    # The head bias moved by the offset and nothing else changed.
    orig = load_checkpoint(ckpt_path)
    for k, v in orig.state_dict.items():
        if k == "head.bias":
            torch.testing.assert_close(cal.state_dict[k], v + info["offset"])
        else:
            assert torch.equal(cal.state_dict[k], v), k
    # Calibrating on noisy depth is recorded, and offsets of a second calibration add up.
    noisy, cal2 = calibrate_checkpoint(
        out, str(data), [2], tmp_path / "cal2.pt", offsets=offsets, depth_noise="tof",
        progress=False,
    )  # fmt: skip
    info2 = load_checkpoint(noisy).train_info["calibration"]
    assert info2["depth_noise"] == "tof" and info2["previous"]["offset"] == info["offset"]
    assert info2["total_offset"] == pytest.approx(info["offset"] + cal2.offset)
    # Episode ids name episodes together with the data's base seed: episode 0 of data made
    # from seed 5 is not the training episode 0 of seed 0, for calibration and evaluation.
    assert result["data_seed"] == 0 and info["data_seed"] == 0
    other = tmp_path / "seed5"
    assert generate(["--episodes", "1", "--seed", "5", "--out", str(other), *tiny]) == 0
    assert 0 in result["train_episodes"] + result["val_episodes"]
    moved, _ = calibrate_checkpoint(
        out, str(other), [0], tmp_path / "cal5.pt", offsets=offsets, progress=False
    )
    assert load_checkpoint(moved).train_info["calibration"]["data_seed"] == 5
    from perception.evaluate import evaluate_checkpoints

    scored = evaluate_checkpoints([out], str(other), episodes=[0], progress=False)
    assert scored["results"]["sim"]
    with pytest.raises(ValueError, match=r"calibrated on test episodes \[2\]"):
        evaluate_checkpoints([out], str(data), episodes=[2], progress=False)
