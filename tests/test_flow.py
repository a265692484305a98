"""Tests of perception.flow: DIS flow on depth and RGB, the registry, validation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from perception.flow import (
    DISFlow,
    DISFlowConfig,
    FlowSource,
    NoFlow,
    available_flows,
    depth_to_uint8,
    make_flow,
    register_flow,
    zero_flow,
)

H, W = 240, 320
SHIFT = (3, -2)  # (du, dv) in pixels
MARGIN = 20


def _texture(seed: int = 0) -> np.ndarray:
    """Smooth random texture in [0, 1], float32, (H, W)."""
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.random((H, W)).astype(np.float32), (0, 0), 2.0)
    tex -= tex.min()
    tex /= tex.max()
    return tex


def _shift(img: np.ndarray, du: int, dv: int) -> np.ndarray:
    """Content moves by (du, dv): out[v + dv, u + du] = img[v, u]."""
    return np.roll(img, (dv, du), axis=(0, 1))


def _median_endpoint_error(flow: np.ndarray, du: float, dv: float) -> float:
    inner = flow[MARGIN:-MARGIN, MARGIN:-MARGIN]
    err = np.hypot(inner[..., 0] - du, inner[..., 1] - dv)
    return float(np.median(err))


def _depth_pair() -> tuple[np.ndarray, np.ndarray]:
    prev = (0.5 + 1.5 * _texture()).astype(np.float32)
    return prev, _shift(prev, *SHIFT)


def _rgb_pair() -> tuple[np.ndarray, np.ndarray]:
    tex = [_texture(s) for s in (1, 2, 3)]
    prev = (np.stack(tex, axis=-1) * 255).round().astype(np.uint8)
    return prev, _shift(prev, *SHIFT)


@pytest.mark.parametrize("preset", ["ultrafast", "fast", "medium"])
def test_dis_depth_recovers_shift(preset: str) -> None:
    prev, curr = _depth_pair()
    flow = make_flow("dis_depth", preset=preset)(prev, curr)
    assert flow.shape == (H, W, 2)
    assert flow.dtype == np.float32
    assert _median_endpoint_error(flow, *SHIFT) < 0.5


def test_dis_depth_recovers_shift_with_holes() -> None:
    prev, _ = _depth_pair()
    prev[100:110, 150:170] = 0.0  # a no-return patch moving with the scene
    curr = _shift(prev, *SHIFT)
    flow = make_flow("dis_depth")(prev, curr)
    assert _median_endpoint_error(flow, *SHIFT) < 0.5


def test_dis_rgb_recovers_shift() -> None:
    prev, curr = _rgb_pair()
    flow = make_flow("dis_rgb")(prev, curr)
    assert flow.shape == (H, W, 2)
    assert flow.dtype == np.float32
    assert _median_endpoint_error(flow, *SHIFT) < 0.5


def test_flow_direction_convention() -> None:
    """prev[v, u] corresponds to curr[v + dv, u + du]: the sign of each component."""
    prev, _ = _depth_pair()
    flow = make_flow("dis_depth")(prev, _shift(prev, -4, 0))
    inner = flow[MARGIN:-MARGIN, MARGIN:-MARGIN]
    assert np.median(inner[..., 0]) == pytest.approx(-4.0, abs=0.5)
    assert np.median(inner[..., 1]) == pytest.approx(0.0, abs=0.5)


@pytest.mark.parametrize("kind", ["dis_depth", "dis_rgb"])
def test_identical_frames_give_zero_flow(kind: str) -> None:
    prev, _ = _depth_pair() if kind == "dis_depth" else _rgb_pair()
    flow = make_flow(kind)(prev, prev.copy())
    assert np.abs(flow).max() < 0.05


def test_dis_object_is_created_once() -> None:
    flow = DISFlow()
    dis = flow._dis
    prev, curr = _depth_pair()
    flow(prev, curr)
    flow(curr, prev)
    assert flow._dis is dis


def test_stream_reuses_grey_only_of_an_equal_frame(monkeypatch) -> None:
    a = (0.5 + 1.5 * _texture(0)).astype(np.float32)
    frames = [a, _shift(a, *SHIFT), _shift(a, 2 * SHIFT[0], 2 * SHIFT[1]), a]
    expected = [DISFlow()(p, c) for p, c in zip(frames[:-1], frames[1:], strict=True)]

    streaming = DISFlow()
    converted = []
    to_gray = streaming.to_gray
    monkeypatch.setattr(streaming, "to_gray", lambda img: converted.append(1) or to_gray(img))
    buf = frames[0].copy()
    got = []
    for nxt in frames[1:]:
        prev = buf.copy()
        buf[...] = nxt  # a caller refilling one buffer in place: compared by value
        got.append(streaming(prev, buf))
    for g, e in zip(got, expected, strict=True):
        np.testing.assert_array_equal(g, e)
    assert len(converted) == 1 + len(got)  # each frame converted once
    # A pair that does not continue the stream is converted in full.
    np.testing.assert_array_equal(streaming(frames[1], frames[0]), DISFlow()(frames[1], frames[0]))
    assert len(converted) == 3 + len(got)


def test_none_returns_zeros() -> None:
    prev, curr = _depth_pair()
    flow = make_flow("none")
    out = flow(prev, curr)
    assert out.shape == (H, W, 2)
    assert out.dtype == np.float32
    assert not out.any()
    rgb_prev, rgb_curr = _rgb_pair()
    out = make_flow("none", input_kind="rgb")(rgb_prev, rgb_curr)
    assert out.shape == (H, W, 2) and not out.any()


def test_zero_flow() -> None:
    z = zero_flow(7, 11)
    assert z.shape == (7, 11, 2)
    assert z.dtype == np.float32
    assert not z.any()
    with pytest.raises(ValueError):
        zero_flow(0, 5)


def test_input_kinds_and_protocol() -> None:
    assert make_flow().input_kind == "depth"
    assert make_flow("dis_depth").input_kind == "depth"
    assert make_flow("dis_rgb").input_kind == "rgb"
    assert make_flow("none").input_kind == "depth"
    for kind in ("dis_depth", "dis_rgb", "none"):
        assert isinstance(make_flow(kind), FlowSource)
    assert {"dis_depth", "dis_rgb", "none"} <= set(available_flows())


def test_depth_validation_errors() -> None:
    flow = make_flow("dis_depth")
    prev, curr = _depth_pair()
    with pytest.raises(ValueError, match="different shapes"):
        flow(prev, curr[:-1])
    with pytest.raises(ValueError, match="2-D"):
        flow(prev[..., None], curr[..., None])
    with pytest.raises(ValueError, match="float"):
        flow((prev * 1000).astype(np.uint16), (curr * 1000).astype(np.uint16))
    with pytest.raises(ValueError, match="different dtypes"):
        flow(prev, curr.astype(np.float64))
    with pytest.raises(ValueError, match="numpy array"):
        flow(prev.tolist(), curr)
    with pytest.raises(ValueError, match="2-D"):
        make_flow("none")(prev[0], curr[0])


def test_rgb_validation_errors() -> None:
    flow = make_flow("dis_rgb")
    prev, curr = _rgb_pair()
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        flow(prev[..., 0], curr[..., 0])
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        flow(prev[..., :2], curr[..., :2])
    with pytest.raises(ValueError, match="uint8"):
        flow(prev.astype(np.float32), curr.astype(np.float32))
    with pytest.raises(ValueError, match="different shapes"):
        flow(prev, curr[:, :-1])


def test_registry_errors_and_config_validation() -> None:
    with pytest.raises(ValueError, match="unknown flow kind"):
        make_flow("raft")
    with pytest.raises(ValueError, match="input_kind"):
        make_flow("dis_depth", input_kind="rgb")
    with pytest.raises(ValueError, match="preset"):
        DISFlowConfig(preset="slow")
    with pytest.raises(ValueError, match="input_kind"):
        DISFlowConfig(input_kind="ir")
    with pytest.raises(ValueError, match="depth_range"):
        DISFlowConfig(depth_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="input_kind"):
        NoFlow(input_kind="gray")


def test_register_custom_flow() -> None:
    class ConstantFlow:
        input_kind = "rgb"

        def __call__(self, prev: np.ndarray, curr: np.ndarray) -> np.ndarray:
            out = zero_flow(*prev.shape[:2])
            out[..., 0] = 1.0
            return out

    register_flow("test_constant", ConstantFlow, overwrite=True)
    flow = make_flow("test_constant")
    assert isinstance(flow, FlowSource)
    prev, curr = _rgb_pair()
    assert np.all(flow(prev, curr)[..., 0] == 1.0)
    with pytest.raises(ValueError, match="already registered"):
        register_flow("test_constant", ConstantFlow)


def test_depth_to_uint8() -> None:
    depth = np.array([[0.0, 0.2, 2.5, 5.0], [0.1, np.nan, 1.35, -1.0]], dtype=np.float32)
    g = depth_to_uint8(depth, (0.2, 2.5))
    assert g.dtype == np.uint8
    assert g[0, 0] == 0  # no return stays 0
    assert g[0, 1] == 1  # near end of the range maps just above the no-return value
    assert g[0, 2] == 255
    assert g[0, 3] == 255  # clipped at far
    assert g[1, 0] == 1  # clipped at near, still valid
    assert g[1, 1] == 0 and g[1, 3] == 0  # NaN and negative are no return
    assert g[1, 2] == 128  # midpoint of the range


def test_non_contiguous_inputs() -> None:
    prev, curr = _depth_pair()
    ref = make_flow("dis_depth")(prev, curr)
    out = make_flow("dis_depth")(np.asfortranarray(prev), curr[:, ::-1][:, ::-1])
    np.testing.assert_allclose(out, ref, atol=1e-5)
    rgb_prev, rgb_curr = _rgb_pair()
    ref = make_flow("dis_rgb")(rgb_prev, rgb_curr)
    out = make_flow("dis_rgb")(np.asfortranarray(rgb_prev), rgb_curr[::-1][::-1])
    np.testing.assert_allclose(out, ref, atol=1e-5)
