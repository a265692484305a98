"""Pluggable dense optical flow between consecutive camera frames.

im2contact feeds the network the optical flow between the previous and the current frame
next to the current image. The paper computed that flow with RAFT on RGB images. Here the
flow source can be swapped: any callable that fits :class:`FlowSource` works, i.e.
``flow(prev, curr) -> (H, W, 2) float32`` with a ``input_kind`` attribute (``"depth"`` or
``"rgb"``) that says which observation it wants. A RAFT wrapper (e.g. around
``torchvision.models.optical_flow.raft_small``) can be plugged in that way.

By default we use OpenCV's DIS optical flow on *normalized depth*, not on RGB: rendering
RGB costs about 25 ms per frame on a CPU, while depth comes with every step anyway, and
DIS at its ``"fast"`` preset runs in a millisecond or two at 240 x 320.

Conventions (see ``design.md``): depth images are float32 metres, 0.0 means no return;
RGB images are (H, W, 3) uint8 in RGB order; the flow is ``(du, dv)`` in pixels with
``du`` along columns and ``dv`` along rows, so that ``prev[v, u]`` corresponds to
``curr[v + dv, u + du]``.

Use :func:`make_flow` to build a flow source by name, and :func:`zero_flow` for the first
frame of an episode, where there is no previous frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import cv2
import numpy as np

__all__ = [
    "FlowSource",
    "DISFlowConfig",
    "DISFlow",
    "NoFlow",
    "zero_flow",
    "make_flow",
    "register_flow",
    "available_flows",
    "depth_to_uint8",
]

INPUT_KINDS = ("depth", "rgb")

_DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


@runtime_checkable
class FlowSource(Protocol):
    """Anything that computes dense flow from ``prev`` to ``curr``.

    ``input_kind`` is ``"depth"`` (inputs are (H, W) float depth in metres) or ``"rgb"``
    (inputs are (H, W, 3) uint8 RGB). The call returns an (H, W, 2) float32 array of
    ``(du, dv)`` in pixels.
    """

    input_kind: str

    def __call__(self, prev: np.ndarray, curr: np.ndarray) -> np.ndarray: ...


def zero_flow(h: int, w: int) -> np.ndarray:
    """Return an all-zero (h, w, 2) float32 flow, for the first frame of an episode."""
    if int(h) <= 0 or int(w) <= 0:
        raise ValueError(f"zero_flow needs positive h and w, got h={h}, w={w}")
    return np.zeros((int(h), int(w), 2), dtype=np.float32)


def _check_kind(input_kind: str) -> None:
    if input_kind not in INPUT_KINDS:
        raise ValueError(f"input_kind must be one of {INPUT_KINDS}, got {input_kind!r}")


def _validate_pair(prev: np.ndarray, curr: np.ndarray, input_kind: str) -> None:
    """Raise ValueError unless ``prev`` and ``curr`` are a valid frame pair for the kind."""
    for name, img in (("prev", prev), ("curr", curr)):
        if not isinstance(img, np.ndarray):
            raise ValueError(f"{name} must be a numpy array, got {type(img).__name__}")
        if input_kind == "depth":
            if img.ndim != 2:
                raise ValueError(
                    f"{name}: depth input must be 2-D (H, W), got ndim={img.ndim} shape={img.shape}"
                )
            if not np.issubdtype(img.dtype, np.floating):
                raise ValueError(
                    f"{name}: depth input must be a float array (metres), got dtype={img.dtype}"
                )
        else:
            if img.ndim != 3 or img.shape[2] != 3:
                raise ValueError(
                    f"{name}: rgb input must be (H, W, 3), got ndim={img.ndim} shape={img.shape}"
                )
            if img.dtype != np.uint8:
                raise ValueError(f"{name}: rgb input must be uint8, got dtype={img.dtype}")
        if img.shape[0] == 0 or img.shape[1] == 0:
            raise ValueError(f"{name}: empty image, shape={img.shape}")
    if prev.shape != curr.shape:
        raise ValueError(f"prev and curr have different shapes: {prev.shape} vs {curr.shape}")
    if prev.dtype != curr.dtype:
        raise ValueError(f"prev and curr have different dtypes: {prev.dtype} vs {curr.dtype}")


def depth_to_uint8(depth: np.ndarray, depth_range: tuple[float, float]) -> np.ndarray:
    """Map float depth in metres to 8-bit grey for flow estimation.

    Valid depth is clipped to ``depth_range = (near, far)`` and mapped linearly onto
    1..255 (near -> 1, far -> 255). No return (0.0, or any non-finite value, or a
    negative value) maps to 0, so holes stay distinct from the nearest valid depth.
    """
    near, far = float(depth_range[0]), float(depth_range[1])
    valid = np.isfinite(depth) & (depth > 0)
    scale = np.float32(254.0 / (far - near))
    z = np.clip(np.where(valid, depth, near).astype(np.float32, copy=False), near, far)
    out = (z - np.float32(near)) * scale + np.float32(1.0)
    out = np.rint(out, out=out)
    out[~valid] = 0.0
    return np.ascontiguousarray(out, dtype=np.uint8)


@dataclass
class DISFlowConfig:
    """Settings of :class:`DISFlow`.

    Attributes:
        preset: DIS speed/quality preset, one of ``"ultrafast"``, ``"fast"``, ``"medium"``
            (``cv2.DISOPTICAL_FLOW_PRESET_*``).
        input_kind: ``"depth"`` to compute flow on depth images (float metres) or ``"rgb"``
            on (H, W, 3) uint8 RGB images.
        depth_range: ``(near, far)`` in metres; for depth input, valid depth is clipped to
            this range and mapped linearly to 8-bit grey (no return stays 0). Ignored for rgb.
    """

    preset: str = "fast"
    input_kind: str = "depth"
    depth_range: tuple[float, float] = (0.2, 2.5)

    def __post_init__(self) -> None:
        if self.preset not in _DIS_PRESETS:
            raise ValueError(f"preset must be one of {tuple(_DIS_PRESETS)}, got {self.preset!r}")
        _check_kind(self.input_kind)
        if len(self.depth_range) != 2:
            raise ValueError(f"depth_range must be (near, far), got {self.depth_range!r}")
        near, far = float(self.depth_range[0]), float(self.depth_range[1])
        if not (np.isfinite(near) and np.isfinite(far) and 0.0 <= near < far):
            raise ValueError(f"depth_range must satisfy 0 <= near < far, got {self.depth_range}")
        self.depth_range = (near, far)


class DISFlow:
    """Dense optical flow with OpenCV's DIS algorithm on 8-bit grey images.

    Depth inputs are normalized with :func:`depth_to_uint8`; RGB inputs are converted with
    ``cv2.cvtColor(..., cv2.COLOR_RGB2GRAY)``. The cv2 object is created once and reused,
    so one instance must not be called from several threads at once. In a stream of calls
    ``(f0, f1), (f1, f2), ...`` the grey image of each frame is computed once: the last
    ``curr`` and its grey image are kept and reused when the next ``prev`` equals it.
    """

    def __init__(self, config: DISFlowConfig | None = None) -> None:
        self.config = config if config is not None else DISFlowConfig()
        self.input_kind: str = self.config.input_kind
        self._dis = cv2.DISOpticalFlow_create(_DIS_PRESETS[self.config.preset])
        self._last: tuple[np.ndarray, np.ndarray] | None = None  # (input copy, its grey)

    def __repr__(self) -> str:
        return f"DISFlow({self.config!r})"

    def to_gray(self, img: np.ndarray) -> np.ndarray:
        """Convert one input frame to the 8-bit grey image DIS runs on."""
        if self.input_kind == "depth":
            return depth_to_uint8(img, self.config.depth_range)
        return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)

    def __call__(self, prev: np.ndarray, curr: np.ndarray) -> np.ndarray:
        _validate_pair(prev, curr, self.input_kind)
        last = self._last
        # Compared by value, not identity: a caller may refill one buffer in place.
        if last is not None and last[0].shape == prev.shape and np.array_equal(last[0], prev):
            prev_gray = last[1]
        else:
            prev_gray = self.to_gray(prev)
        curr_gray = self.to_gray(curr)
        self._last = (np.array(curr, copy=True), curr_gray)
        flow = self._dis.calc(prev_gray, curr_gray, None)
        return np.ascontiguousarray(flow, dtype=np.float32)


class NoFlow:
    """A flow source that always returns zero flow (ablation: no motion input)."""

    def __init__(self, input_kind: str = "depth") -> None:
        _check_kind(input_kind)
        self.input_kind = input_kind

    def __repr__(self) -> str:
        return f"NoFlow(input_kind={self.input_kind!r})"

    def __call__(self, prev: np.ndarray, curr: np.ndarray) -> np.ndarray:
        _validate_pair(prev, curr, self.input_kind)
        return zero_flow(prev.shape[0], prev.shape[1])


def _make_dis(input_kind: str) -> Callable[..., FlowSource]:
    def factory(**kw: Any) -> FlowSource:
        if "input_kind" in kw and kw["input_kind"] != input_kind:
            raise ValueError(
                f"this flow kind uses input_kind={input_kind!r}, got {kw['input_kind']!r}"
            )
        kw["input_kind"] = input_kind
        return DISFlow(DISFlowConfig(**kw))

    return factory


_REGISTRY: dict[str, Callable[..., FlowSource]] = {
    "dis_depth": _make_dis("depth"),
    "dis_rgb": _make_dis("rgb"),
    "none": NoFlow,
}


def register_flow(name: str, factory: Callable[..., FlowSource], overwrite: bool = False) -> None:
    """Register a flow source factory (e.g. a RAFT wrapper) under ``name`` for make_flow."""
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"flow kind {name!r} is already registered")
    _REGISTRY[name] = factory


def available_flows() -> list[str]:
    """Names accepted by :func:`make_flow`."""
    return sorted(_REGISTRY)


def make_flow(kind: str = "dis_depth", **kw: Any) -> FlowSource:
    """Build a flow source by name.

    ``"dis_depth"`` and ``"dis_rgb"`` build a :class:`DISFlow` (``kw`` are
    :class:`DISFlowConfig` fields other than ``input_kind``, e.g. ``preset="medium"``);
    ``"none"`` builds a :class:`NoFlow` returning zeros (``kw``: ``input_kind``).
    """
    try:
        factory = _REGISTRY[kind]
    except KeyError:
        raise ValueError(f"unknown flow kind {kind!r}; available: {available_flows()}") from None
    return factory(**kw)
