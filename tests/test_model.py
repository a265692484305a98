"""Tests for perception.model (the im2contact U-Net and its ablations)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from perception.model import (
    ABLATIONS,
    OUTSIDE_LOGIT,
    Im2ContactNet,
    ModelConfig,
    coordconv_channels,
    count_parameters,
    crop_window,
    crop_windows,
    gather_crops,
    paste,
    window_coords,
)

TABLE1 = ["U-Net Depth", "w/o obj-ref+flow", "w/o obj-ref", "w/o flow", "w/o crop", "im2contact"]

# A small geometry for fast tests: 48 x 64 image, 20 x 24 crop, 2 down-sampling stages.
SMALL = dict(
    base_channels=4, depth=2, image_size=(48, 64), crop_size=(20, 24), obj_ref_size=(20, 24)
)


def small(name: str = "im2contact", **kw) -> ModelConfig:
    return ModelConfig.from_name(name, **{**SMALL, **kw})


def inputs(cfg: ModelConfig, batch: int = 2, ee_uv=None, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    H, W = cfg.image_size
    if ee_uv is None:
        ee_uv = [[W / 2, H / 2]] * batch
    return dict(
        depth=torch.rand(batch, 1, H, W, generator=g),
        ee_uv=torch.as_tensor(ee_uv, dtype=torch.float32),
        flow=torch.randn(batch, 2, H, W, generator=g),
        obj_ref=torch.rand(batch, 1, *cfg.obj_ref_size, generator=g),
    )


# ------------------------------------------------------------------------------------ configs


def test_ablations_table_order_and_names():
    assert list(ABLATIONS) == TABLE1
    flags = [(c.crop, c.obj_ref, c.flow) for c in ABLATIONS.values()]
    assert flags == [
        (False, False, False),
        (True, False, False),
        (True, False, True),
        (True, True, False),
        (False, True, True),
        (True, True, True),
    ]
    for name, cfg in ABLATIONS.items():
        assert cfg.name == name
    assert ModelConfig(crop=False, obj_ref=True, flow=False).name == "w/o crop+flow"
    assert ModelConfig(crop=False, obj_ref=False, flow=True).name == "w/o crop+obj-ref"


@pytest.mark.parametrize("name", TABLE1)
def test_from_name(name):
    cfg = ModelConfig.from_name(name)
    assert cfg == ABLATIONS[name] and cfg.name == name
    assert ModelConfig.from_name(name.upper()) == cfg
    cfg8 = ModelConfig.from_name(name, base_channels=8)
    assert cfg8.base_channels == 8 and cfg8.name == name


def test_from_name_errors():
    with pytest.raises(ValueError, match="unknown model name"):
        ModelConfig.from_name("resnet")
    with pytest.raises(ValueError, match="override"):
        ModelConfig.from_name("im2contact", crop=False)


@pytest.mark.parametrize("cfg", [*ABLATIONS.values(), small("w/o flow")], ids=lambda c: c.name)
def test_config_round_trip(cfg):
    d = cfg.to_dict()
    d2 = json.loads(json.dumps(d))
    assert isinstance(d2["crop_size"], list)
    back = ModelConfig.from_dict(d2)
    assert back == cfg and isinstance(back.crop_size, tuple)


def test_config_validation():
    with pytest.raises(ValueError, match="unknown ModelConfig keys"):
        ModelConfig.from_dict({"crop": True, "width": 3})
    with pytest.raises(ValueError, match="does not fit"):
        ModelConfig(image_size=(80, 100))
    with pytest.raises(ValueError, match="too small"):
        ModelConfig(depth=7)
    with pytest.raises(ValueError, match="positive"):
        ModelConfig(base_channels=0)
    with pytest.raises(ValueError):
        ModelConfig(crop_size=(90, 0))


# ------------------------------------------------------------------------ windows / coordconv


def test_crop_window_centred():
    top, left = crop_window((160.0, 120.0), (240, 320), (90, 110))
    assert (top, left) == (120 - 45, 160 - 55)
    # the EE pixel sits at crop index (45, 55); u is the column, v the row
    top, left = crop_window((150.0, 100.0), (240, 320), (90, 110))
    assert (100 - top, 150 - left) == (45, 55)
    # half-up rounding
    assert crop_window((160.4, 120.6), (240, 320), (90, 110)) == (121 - 45, 160 - 55)
    assert crop_window((160.5, 119.5), (240, 320), (90, 110)) == (120 - 45, 161 - 55)


@pytest.mark.parametrize(
    "uv, expected",
    [
        ((0.0, 0.0), (0, 0)),
        ((319.0, 239.0), (240 - 90, 320 - 110)),
        ((-40.0, 500.0), (240 - 90, 0)),
        ((1e6, -1e6), (0, 320 - 110)),
    ],
)
def test_crop_window_clamped(uv, expected):
    assert crop_window(uv, (240, 320), (90, 110)) == expected
    got = crop_windows(torch.tensor([uv]), (240, 320), (90, 110))
    assert got.dtype == torch.int64 and got.tolist() == [list(expected)]


def test_crop_windows_matches_scalar():
    rng = np.random.default_rng(0)
    uv = rng.uniform([-60, -60], [380, 300], size=(64, 2))
    got = crop_windows(torch.as_tensor(uv), (240, 320), (90, 110))
    want = [crop_window(p, (240, 320), (90, 110)) for p in uv]
    assert got.tolist() == [list(w) for w in want]
    assert (got[:, 0] >= 0).all() and (got[:, 0] <= 150).all()
    assert (got[:, 1] >= 0).all() and (got[:, 1] <= 210).all()


def test_crop_window_errors():
    with pytest.raises(ValueError, match="finite"):
        crop_window((float("nan"), 3.0), (240, 320), (90, 110))
    with pytest.raises(ValueError, match="finite"):
        crop_windows(torch.tensor([[1.0, float("inf")]]), (240, 320), (90, 110))
    with pytest.raises(ValueError, match="does not fit"):
        crop_window((0.0, 0.0), (80, 320), (90, 110))
    with pytest.raises(ValueError, match=r"\(B, 2\)"):
        crop_windows(torch.zeros(3), (240, 320), (90, 110))


def test_coordconv_full_frame_corners():
    H, W = 5, 7
    c = coordconv_channels(0, 0, (H, W), (H, W))
    assert c.shape == (3, H, W) and c.dtype == torch.float32
    s2 = 1.0
    expect = {
        (0, 0): (-1.0, -1.0, s2),
        (0, W - 1): (-1.0, 1.0, s2),
        (H - 1, 0): (1.0, -1.0, s2),
        (H - 1, W - 1): (1.0, 1.0, s2),
        (2, 3): (0.0, 0.0, 0.0),  # image centre
        (0, 3): (-1.0, 0.0, 1 / math.sqrt(2)),
    }
    for (i, j), val in expect.items():
        torch.testing.assert_close(c[:, i, j], torch.tensor(val), atol=1e-6, rtol=0)


def test_coordconv_crop_absolute_positions():
    H, W, h, w = 240, 320, 90, 110
    top, left = 150, 210  # bottom-right window
    c = coordconv_channels(top, left, (h, w), (H, W))
    torch.testing.assert_close(c[:, -1, -1], torch.tensor([1.0, 1.0, 1.0]))
    torch.testing.assert_close(c[0, 0, 0], torch.tensor(2 * 150 / 239 - 1))
    torch.testing.assert_close(c[1, 0, 0], torch.tensor(2 * 210 / 319 - 1))
    # rows vary along dim 1 only, cols along dim 2 only
    assert torch.all(c[0] == c[0, :, :1]) and torch.all(c[1] == c[1, :1, :])
    batched = coordconv_channels(torch.tensor([0, top]), torch.tensor([0, left]), (h, w), (H, W))
    assert batched.shape == (2, 3, h, w)
    torch.testing.assert_close(batched[1], c)
    torch.testing.assert_close(batched[0], coordconv_channels(0, 0, (h, w), (H, W)))


def test_window_coords_equal_coordconv_channels_bitwise():
    H, W, h, w = 240, 320, 90, 110
    windows = torch.tensor([[150, 210], [0, 0], [37, 101]])
    for batch in (windows[:1], windows):
        for dtype in (torch.float32, torch.float64):
            expected = coordconv_channels(batch[:, 0], batch[:, 1], (h, w), (H, W), dtype=dtype)
            got = window_coords(batch, (h, w), (H, W), dtype=dtype)
            assert got.shape == expected.shape and got.dtype == dtype
            assert torch.equal(got, expected)
    with torch.inference_mode():  # the cached grid made here must serve training too
        window_coords(windows, (h, w), (H + 1, W), dtype=torch.float32)
    x = torch.ones(1, 1, h, w, requires_grad=True)
    coords = window_coords(windows[:1], (h, w), (H + 1, W))
    (x * coords).sum().backward()  # saves coords for backward: fails on an inference tensor
    assert torch.equal(x.grad, coords.sum(dim=1, keepdim=True))


def test_paste_of_one_crop_equals_the_batched_paste():
    crops = torch.randn(2, 3, 20, 24, requires_grad=True)
    windows = torch.tensor([[10, 16], [0, 5]])
    both = paste(crops, windows, (30, 40), fill=-7.0)
    for b in range(2):
        one = paste(crops[b : b + 1], windows[b : b + 1], (30, 40), fill=-7.0)
        assert one.shape == (1, 3, 30, 40) and torch.equal(one[0], both[b])
    one.sum().backward()  # differentiable like the batched path
    assert crops.grad[1].eq(1).all() and crops.grad[0].eq(0).all()


def test_up_block_reduces_before_upsampling_without_changing_the_result():
    """The 1x1 conv commutes with bilinear upsampling (weights summing to 1, no bias)."""
    import torch.nn.functional as F

    from perception.model import _Up

    torch.manual_seed(0)
    up = _Up(32, 16).eval()
    x, skip = torch.randn(2, 32, 11, 13), torch.randn(2, 16, 22, 27)  # odd sizes: the border
    upsampled = F.interpolate(x, size=(22, 27), mode="bilinear", align_corners=False)
    with torch.no_grad():
        expected = up.block(torch.cat([up.reduce(upsampled), skip], dim=1))
        torch.testing.assert_close(up(x, skip), expected, atol=1e-5, rtol=1e-5)


def test_gather_paste_round_trip():
    x = torch.randn(3, 2, 30, 40)
    windows = torch.tensor([[0, 0], [10, 16], [5, 3]])
    crops = gather_crops(x, windows, (20, 24))
    assert crops.shape == (3, 2, 20, 24)
    torch.testing.assert_close(crops[1], x[1, :, 10:30, 16:40])
    full = paste(crops, windows, (30, 40), fill=-7.0)
    for b, (t, lf) in enumerate(windows.tolist()):
        torch.testing.assert_close(
            full[b, :, t : t + 20, lf : lf + 24], x[b, :, t : t + 20, lf : lf + 24]
        )
        mask = torch.ones(30, 40, dtype=torch.bool)
        mask[t : t + 20, lf : lf + 24] = False
        assert torch.all(full[b][:, mask] == -7.0)
    with pytest.raises(ValueError, match="inside"):
        gather_crops(x, torch.tensor([[11, 0], [0, 0], [0, 0]]), (20, 24))
    with pytest.raises(ValueError, match="int64"):
        paste(crops, windows.float(), (30, 40))


# -------------------------------------------------------------------------------- the network


@pytest.mark.parametrize("name", TABLE1)
def test_ablation_forward_default_size(name):
    torch.manual_seed(0)
    cfg = ABLATIONS[name]
    model = Im2ContactNet(cfg).eval()
    inp = inputs(cfg, ee_uv=[[160.0, 120.0], [20.0, 230.0]])
    with torch.inference_mode():
        out = model(**inp)
    assert out.shape == (2, 1, 240, 320) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    if cfg.crop:
        # far from the EE: exactly the outside constant; near it: the network's logits
        assert out[0, 0, 0, 0] == OUTSIDE_LOGIT and out[1, 0, 0, 319] == OUTSIDE_LOGIT
        assert out[0, 0, 110:130, 150:170].ne(OUTSIDE_LOGIT).all()
        assert out[1, 0, 220:240, 10:30].ne(OUTSIDE_LOGIT).all()
    else:
        assert out.ne(OUTSIDE_LOGIT).all()


@pytest.mark.parametrize("name", TABLE1)
def test_forward_crop_and_paste_consistent(name):
    torch.manual_seed(0)
    cfg = small(name)
    model = Im2ContactNet(cfg).eval()
    inp = inputs(cfg, batch=3, ee_uv=[[32.0, 24.0], [0.0, 0.0], [70.0, 60.0]])
    with torch.no_grad():
        full = model(**inp)
        crop_logits, windows = model.forward_crop(**inp)
    assert crop_logits.shape == (3, 1, *cfg.input_size)
    assert windows.shape == (3, 2) and windows.dtype == torch.int64
    if cfg.crop:
        assert windows.tolist() == [[14, 20], [0, 0], [28, 40]]
        torch.testing.assert_close(model.paste(crop_logits, windows), full)
        torch.testing.assert_close(gather_crops(full, windows, cfg.crop_size), crop_logits)
        inside = torch.zeros_like(full, dtype=torch.bool)
        for b, (t, lf) in enumerate(windows.tolist()):
            inside[b, :, t : t + 20, lf : lf + 24] = True
        assert torch.all(full[~inside] == OUTSIDE_LOGIT)
        assert torch.all(full[inside] != OUTSIDE_LOGIT)
    else:
        assert windows.eq(0).all()
        torch.testing.assert_close(crop_logits, full)


def test_crop_output_follows_ee():
    torch.manual_seed(0)
    cfg = small("w/o obj-ref+flow")
    model = Im2ContactNet(cfg).eval()
    inp = inputs(cfg, batch=1, ee_uv=[[10.0, 10.0]])
    with torch.no_grad():
        a = model(**inp)
        inp["ee_uv"] = torch.tensor([[50.0, 35.0]])
        b = model(**inp)
    assert a[0, 0, 10, 10] != OUTSIDE_LOGIT and b[0, 0, 10, 10] == OUTSIDE_LOGIT
    assert b[0, 0, 35, 50] != OUTSIDE_LOGIT and a[0, 0, 35, 50] == OUTSIDE_LOGIT


def test_missing_and_malformed_inputs():
    cfg = small("im2contact")
    model = Im2ContactNet(cfg).eval()
    inp = inputs(cfg)
    with pytest.raises(ValueError, match="ee_uv"):
        model(**{**inp, "ee_uv": None})
    with pytest.raises(ValueError, match="flow"):
        model(**{**inp, "flow": None})
    with pytest.raises(ValueError, match="obj_ref"):
        model(**{**inp, "obj_ref": None})
    with pytest.raises(ValueError, match="shape"):
        model(**{**inp, "depth": inp["depth"][:, 0]})  # (B, H, W)
    with pytest.raises(ValueError, match="shape"):
        model(**{**inp, "depth": torch.rand(2, 1, 40, 64)})
    with pytest.raises(ValueError, match="shape"):
        model(**{**inp, "flow": inp["flow"][:1]})  # batch mismatch
    with pytest.raises(ValueError, match="shape"):
        model(**{**inp, "obj_ref": torch.rand(2, 1, 24, 20)})
    with pytest.raises(ValueError, match="floating"):
        model(**{**inp, "depth": (inp["depth"] * 1000).to(torch.int32)})
    with pytest.raises(ValueError, match="ee_uv"):
        model(**{**inp, "ee_uv": torch.zeros(2, 3)})
    with pytest.raises(ValueError, match="ee_uv"):
        model(**{**inp, "ee_uv": [[1.0, 2.0], [3.0, 4.0]]})


def test_unused_inputs_are_ignored():
    torch.manual_seed(0)
    cfg = small("U-Net Depth")
    model = Im2ContactNet(cfg).eval()
    inp = inputs(cfg)
    with torch.no_grad():
        torch.testing.assert_close(model(**inp), model(inp["depth"]))


def test_cached_obj_ref_features():
    torch.manual_seed(0)
    cfg = small("im2contact")
    model = Im2ContactNet(cfg).eval()
    inp = inputs(cfg)
    with torch.no_grad():
        feats = model.encode_obj_ref(inp["obj_ref"])
        a = model(**inp)
        b = model(inp["depth"], inp["ee_uv"], inp["flow"], obj_ref_features=feats)
    torch.testing.assert_close(a, b)
    with pytest.raises(ValueError, match="obj_ref_features"):
        model(inp["depth"], inp["ee_uv"], inp["flow"], obj_ref_features=feats[:, :3])
    with pytest.raises(ValueError, match="no object-reference encoder"):
        Im2ContactNet(small("w/o obj-ref")).encode_obj_ref(inp["obj_ref"])


def test_odd_full_frame_size():
    cfg = ModelConfig(
        crop=False,
        obj_ref=True,
        flow=True,
        base_channels=4,
        depth=3,
        image_size=(37, 53),
        obj_ref_size=(19, 23),
    )
    model = Im2ContactNet(cfg).eval()
    with torch.no_grad():
        out = model(**inputs(cfg))
    assert out.shape == (2, 1, 37, 53) and torch.isfinite(out).all()


def test_gradients_reach_all_parameters():
    torch.manual_seed(0)
    cfg = small("im2contact")
    model = Im2ContactNet(cfg).train()
    out = model(**inputs(cfg, batch=3))
    target = torch.zeros_like(out)
    target[:, :, 24, 32] = 1.0
    torch.nn.functional.binary_cross_entropy_with_logits(out, target).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_training_reduces_bce():
    """A few Adam steps on a blob-at-the-EE task (EE marked in the depth) reduce the loss."""
    torch.manual_seed(0)
    cfg = small("w/o flow")
    model = Im2ContactNet(cfg).train()
    B, (H, W) = 4, cfg.image_size
    g = torch.Generator().manual_seed(1)
    uv = torch.rand(B, 2, generator=g) * torch.tensor([W - 1.0, H - 1.0])
    vv, uu = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    d2 = (uu[None] - uv[:, 0, None, None]) ** 2 + (vv[None] - uv[:, 1, None, None]) ** 2
    blob = torch.exp(-d2 / (2 * 2.0**2))[:, None]  # (B, 1, H, W)
    depth = 0.1 * torch.rand(B, 1, H, W, generator=g) + blob
    obj_ref = torch.rand(B, 1, *cfg.obj_ref_size, generator=g)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    for _ in range(25):
        logits, windows = model.forward_crop(depth, uv, obj_ref=obj_ref)
        target = gather_crops(blob, windows, cfg.crop_size)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(math.isfinite(x) for x in losses)
    assert losses[-1] < 0.6 * losses[0], losses
    # better than the best constant prediction, i.e. it localizes the blob
    const = target.mean().expand_as(target)
    best_constant = torch.nn.functional.binary_cross_entropy(const, target).item()
    assert losses[-1] < 0.8 * best_constant, (losses[-1], best_constant)


def test_bf16_autocast_channels_last():
    torch.manual_seed(0)
    cfg = small("im2contact")
    model = Im2ContactNet(cfg).eval()
    inp = inputs(cfg)
    with torch.no_grad():
        ref = torch.sigmoid(model(**inp))
        model = model.to(memory_format=torch.channels_last)
        cl = {
            k: (v.contiguous(memory_format=torch.channels_last) if v.ndim == 4 else v)
            for k, v in inp.items()
        }
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = model(**cl)
    assert out.shape == (2, 1, 48, 64) and torch.isfinite(out).all()
    assert out.max() > OUTSIDE_LOGIT and (out == OUTSIDE_LOGIT).any()
    assert (torch.sigmoid(out.float()) - ref).abs().max() < 0.02


def test_count_parameters():
    model = Im2ContactNet(small("w/o crop"))
    n = count_parameters(model)
    assert n == sum(p.numel() for p in model.parameters()) > 0
    model.obj_encoder.requires_grad_(False)
    assert count_parameters(model) < n == count_parameters(model, trainable_only=False)
    base = count_parameters(Im2ContactNet(ABLATIONS["U-Net Depth"]))
    full = count_parameters(Im2ContactNet(ABLATIONS["im2contact"]))
    assert 1_000_000 < base < full < 5_000_000


def test_fused_for_inference_same_outputs() -> None:
    cfg = ModelConfig(base_channels=4, depth=2, crop_size=(30, 40), obj_ref_size=(30, 40),
                      image_size=(60, 80))  # fmt: skip
    torch.manual_seed(0)
    net = Im2ContactNet(cfg)
    net.train()
    for _ in range(3):  # non-trivial BatchNorm running statistics
        net(torch.randn(4, 1, 60, 80), torch.rand(4, 2) * 60, torch.randn(4, 2, 60, 80),
            torch.randn(4, 1, 30, 40))  # fmt: skip
    net.eval()
    fused = net.fused_for_inference()
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())  # original intact
    args = (torch.randn(2, 1, 60, 80), torch.rand(2, 2) * 60, torch.randn(2, 2, 60, 80),
            torch.randn(2, 1, 30, 40))  # fmt: skip
    with torch.no_grad():
        torch.testing.assert_close(fused(*args), net(*args), rtol=1e-4, atol=1e-4)
