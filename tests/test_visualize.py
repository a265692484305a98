"""perception.visualize on a tiny generated dataset and a small random model."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from perception.checkpoint import Normalization, save_checkpoint
from perception.generate import main as generate
from perception.model import Im2ContactNet, ModelConfig
from perception.visualize import CYAN, FigureConfig, contact_figure, main, select_frames

TINY = ["--frames-per-episode", "25", "--width", "160", "--height", "120", "--no-progress"]
PANEL_H, PANEL_W = 90 * 2, 110 * 2  # default crop, scale 2


@pytest.fixture(scope="module")
def data_and_model(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("viz")
    assert generate(["--episodes", "3", "--out", str(root / "data"), *TINY]) == 0
    cfg = ModelConfig.from_name("im2contact", image_size=(120, 160), base_channels=4, depth=2)
    torch.manual_seed(0)
    net = Im2ContactNet(cfg).eval()
    with torch.no_grad():
        net.head.bias.fill_(-1.0)  # probabilities above the NMS threshold: peaks to draw
    norm = Normalization(depth_mean=1.1, depth_std=0.2, flow_scale=2.0)
    ckpt = save_checkpoint(root / "m.pt", net, normalization=norm,
                           train_info={"flow_source": "dis_depth"})  # fmt: skip
    return root / "data", ckpt


def test_figure_rows_columns_and_peaks(data_and_model) -> None:
    data, ckpt = data_and_model
    cfg = FigureConfig(contact_frames=2, free_frames=1)
    fig = contact_figure(data, ckpt, config=cfg)
    full_w = round(160 * PANEL_H / 120)
    assert fig.dtype == np.uint8 and fig.shape == (22 + 3 * PANEL_H, full_w + 5 * PANEL_W, 3)
    model_col = fig[22:, full_w + 4 * PANEL_W :]
    assert (model_col == CYAN).all(axis=-1).any()  # NMS peaks drawn
    # Same seed, same picture; no model, one column fewer.
    assert np.array_equal(fig, contact_figure(data, ckpt, config=cfg))
    bare = contact_figure(data, None, config=cfg)
    assert bare.shape == (fig.shape[0], fig.shape[1] - PANEL_W, 3)
    assert np.array_equal(bare[22:], fig[22:, : bare.shape[1]])


def test_frames_drawn_with_and_without_contacts(data_and_model) -> None:
    from perception.data import ContactFrameDataset

    data, _ = data_and_model
    ds = ContactFrameDataset(data)
    idx = select_frames(ds, 2, 1, seed=3)
    assert [int(ds[i]["gt_count"]) > 0 for i in idx] == [True, True, False]
    assert len({int(ds[i]["episode"]) for i in idx[:2]}) == 2  # one frame per episode
    with pytest.raises(ValueError, match="frames with contacts in the image, 1000 were asked"):
        select_frames(ds, 1000, 0, seed=0)
    with pytest.raises(ValueError, match="at least one frame"):
        FigureConfig(contact_frames=0, free_frames=0)
    for field, value, rule in (
        ("crop_size", (0, 110), "positive"),
        ("scale", 0, "positive"),
        ("prob_full", float("nan"), "finite"),
        ("free_frames", -1, "at least 0"),
        ("seed", -2, "at least 0"),
    ):
        with pytest.raises(ValueError, match=f"FigureConfig.{field} must be {rule}"):
            FigureConfig(**{field: value})


def test_cli_writes_the_png_and_rejects_a_model_of_another_image_size(data_and_model, tmp_path):
    data, ckpt = data_and_model
    out = tmp_path / "fig" / "frames.png"
    assert main(["--data", str(data), "--checkpoint", str(ckpt), "--frames", "1",
                 "--free-frames", "0", "--out", str(out)]) == 0  # fmt: skip
    written = cv2.imread(str(out))[..., ::-1]
    cfg = FigureConfig(contact_frames=1, free_frames=0)
    assert np.array_equal(written, contact_figure(data, ckpt, config=cfg))
    assert [p.name for p in out.parent.iterdir()] == ["frames.png"]  # no temporary left
    with pytest.raises(ValueError, match="images are 120x160, the model takes 240x320"):
        contact_figure(data, "shipped", config=cfg)
