"""The im2contact network and its ablations (paper §3.2-3.3, Fig. 3, Table 1).

The network is a U-Net that maps a depth image (plus, optionally, optical flow) to per-pixel
contact logits over the full camera frame. Three switches in :class:`ModelConfig` turn the
baseline "U-Net Depth" into ``im2contact``:

``crop``
    The depth (and flow) are cropped to a ``crop_size`` = 90 x 110 (rows x cols) window
    around the end-effector pixel, three CoordConv channels (Liu et al., with the radial
    channel) give every crop pixel its absolute image position, the U-Net runs on the crop
    only, and its logits are pasted back into a full-frame map whose value outside the crop
    is :data:`OUTSIDE_LOGIT` (probability ~0).
``obj_ref``
    A separate convolutional encoder (same widths as the U-Net encoder) reads a reference
    depth crop of the grasped object; its output is resized to the U-Net bottleneck, concatenated
    there and mixed back to the bottleneck width by a 1x1 convolution.
``flow``
    Two optical-flow channels ``(du, dv)`` in pixels (see :mod:`perception.flow`) are
    concatenated to the depth input.

Conventions (``design.md``): pixels are ``(u, v)`` = (column, row), origin at the centre of
the top-left pixel; images are indexed ``[v, u]``. Inputs are already normalized by the caller
(the checkpoint stores the normalization); the model never normalizes.

The output is always a full-frame ``(B, 1, H, W)`` map of *logits*; apply ``torch.sigmoid`` for
probabilities. For training, :meth:`Im2ContactNet.forward_crop` returns the crop logits and the
crop windows so that the loss can be computed on the crop only (use :func:`gather_crops` on
the target with the same windows); :func:`paste` builds the full-frame map from them.
The object reference does not change within an episode: :meth:`Im2ContactNet.encode_obj_ref`
computes its features once, to pass as ``obj_ref_features=`` on every frame.

The model works under ``torch.autocast("cpu", dtype=torch.bfloat16)`` and with
``model.to(memory_format=torch.channels_last)``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from perception.crop import crop_window, positive_pair

__all__ = [
    "OUTSIDE_LOGIT",
    "ModelConfig",
    "ABLATIONS",
    "crop_window",
    "crop_windows",
    "coordconv_channels",
    "window_coords",
    "gather_crops",
    "paste",
    "Im2ContactNet",
    "gated_logits",
    "count_parameters",
]

OUTSIDE_LOGIT: float = -20.0
"""Logit written outside the crop window of crop models.

``sigmoid(-20) ~ 2e-9``, i.e. probability 0 for every practical purpose (far below the NMS
threshold 0.01), while staying finite, so that ``BCEWithLogits`` on the full frame is finite
(``-inf`` would give ``nan`` there) and the value is exact in bfloat16 and float16.
"""

HEAD_PRIOR: float = 0.001
"""Initial output probability of every pixel.

Contact maps are sparse; starting at a low prior (as in RetinaNet) avoids a large initial loss
dominated by the background pixels. It is about the mean training target per pixel, and a
decade below the paper's NMS threshold of 0.01: a prior at the threshold makes the noise of a
barely trained map a storm of false peaks.
"""

HEAD_BIAS_INIT: float = math.log(HEAD_PRIOR / (1.0 - HEAD_PRIOR))
"""Initial bias of the output 1x1 convolution (the logit of :data:`HEAD_PRIOR`)."""

_COMPONENTS = ("crop", "obj-ref", "flow")
_BASELINE_NAME = "U-Net Depth"
_FULL_NAME = "im2contact"


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of an :class:`Im2ContactNet`.

    Attributes
    ----------
    crop : bool
        Crop depth (and flow) to ``crop_size`` around the end-effector pixel, add 3 CoordConv
        channels, and paste the prediction back into the full frame ("+ crop", §3.3).
    obj_ref : bool
        Encode the object-reference depth crop (``obj_ref_size``) with a separate encoder and
        fuse it at the bottleneck ("+ obj-ref").
    flow : bool
        Concatenate 2 optical-flow channels ``(du, dv)`` in pixels to the depth ("+ flow").
    base_channels : int
        Width of the first U-Net stage; stage ``i`` has ``base_channels * 2**i`` channels.
    depth : int
        Number of down-sampling (2x max-pool) stages; the bottleneck is ``2**depth`` times
        smaller than the network input (e.g. 240 x 320 -> 15 x 20 for ``depth=4``, as in §3.2).
    image_size : tuple[int, int]
        ``(H, W)`` of the full camera frame; the output always has this size.
    crop_size : tuple[int, int]
        ``(rows, cols)`` of the end-effector crop (used when ``crop`` is True).
    obj_ref_size : tuple[int, int]
        ``(rows, cols)`` of the object-reference depth crop (used when ``obj_ref`` is True).
    contact_gate : bool
        Not in the paper: a frame-level "is there contact" head (global average and max
        pooling of the bottleneck, a 2-layer MLP) whose probability multiplies the per-pixel
        probabilities, ``p(u, v) = p(contact) * p(u, v | contact)``. The output is still one
        logit map trained with the same pixel-wise BCE; the gate only lets the network say
        "no contact in this frame" with one number instead of at every pixel. Off by
        default, so the Table-1 configurations are the paper's.
    """

    crop: bool = True
    obj_ref: bool = True
    flow: bool = True
    base_channels: int = 16
    depth: int = 4
    image_size: tuple[int, int] = (240, 320)
    crop_size: tuple[int, int] = (90, 110)
    obj_ref_size: tuple[int, int] = (90, 110)
    contact_gate: bool = False

    def __post_init__(self) -> None:
        for key in ("crop", "obj_ref", "flow", "contact_gate"):
            if not isinstance(getattr(self, key), bool):
                raise ValueError(f"ModelConfig.{key} must be a bool, got {getattr(self, key)!r}")
        for key in ("base_channels", "depth"):
            val = getattr(self, key)
            if isinstance(val, bool) or not isinstance(val, int) or val < 1:
                raise ValueError(f"ModelConfig.{key} must be a positive int, got {val!r}")
        for key in ("image_size", "crop_size", "obj_ref_size"):
            object.__setattr__(self, key, positive_pair(getattr(self, key), f"ModelConfig.{key}"))
        if self.crop and (
            self.crop_size[0] > self.image_size[0] or self.crop_size[1] > self.image_size[1]
        ):
            raise ValueError(
                f"crop_size {self.crop_size} does not fit in image_size {self.image_size}"
            )
        sizes = {"input": self.input_size}
        if self.obj_ref:
            sizes["obj_ref_size"] = self.obj_ref_size
        for what, (h, w) in sizes.items():
            if min(h, w) < 2**self.depth:
                raise ValueError(
                    f"{what} {(h, w)} is too small for depth={self.depth}: both sides must be "
                    f">= 2**depth = {2**self.depth}"
                )

    @property
    def input_size(self) -> tuple[int, int]:
        """``(rows, cols)`` the U-Net runs on: ``crop_size`` if ``crop`` else ``image_size``."""
        return self.crop_size if self.crop else self.image_size

    @property
    def in_channels(self) -> int:
        """Input channels of the U-Net: depth (1) + flow (2) + CoordConv (3)."""
        return 1 + 2 * int(self.flow) + 3 * int(self.crop)

    @property
    def name(self) -> str:
        """Row name in the paper's Table 1 for this combination of components.

        ``"U-Net Depth"`` (none), ``"w/o obj-ref+flow"`` (crop), ``"w/o obj-ref"``
        (crop+flow), ``"w/o flow"`` (crop+obj-ref), ``"w/o crop"`` (obj-ref+flow) and
        ``"im2contact"`` (all). The two combinations that are not in the table are named the
        same way: ``"w/o crop+flow"`` (obj-ref only) and ``"w/o crop+obj-ref"`` (flow only).
        """
        present = dict(zip(_COMPONENTS, (self.crop, self.obj_ref, self.flow), strict=True))
        missing = [c for c in _COMPONENTS if not present[c]]
        if not missing:
            return _FULL_NAME
        if len(missing) == len(_COMPONENTS):
            return _BASELINE_NAME
        return "w/o " + "+".join(missing)

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serializable dict (tuples become lists)."""
        d = asdict(self)
        for key in ("image_size", "crop_size", "obj_ref_size"):
            d[key] = list(d[key])
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``, missing keys default."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown ModelConfig keys {unknown}; known: {sorted(known)}")
        return cls(**dict(d))

    @classmethod
    def from_name(cls, name: str, **overrides: Any) -> ModelConfig:
        """Config for a Table-1 row name (case-insensitive), e.g. ``"w/o flow"``.

        ``overrides`` replace other fields (``base_channels``, sizes, ...); overriding one of
        the component switches is an error.

        Raises
        ------
        ValueError
            Unknown name, or an override of ``crop``/``obj_ref``/``flow``.
        """
        by_key = {n.lower(): c for n, c in _ALL_COMBINATIONS.items()}
        cfg = by_key.get(name.strip().lower())
        if cfg is None:
            raise ValueError(f"unknown model name {name!r}; known: {list(_ALL_COMBINATIONS)}")
        bad = sorted({"crop", "obj_ref", "flow"} & set(overrides))
        if bad:
            raise ValueError(f"from_name({name!r}) fixes {bad}; do not override them")
        return replace(cfg, **overrides)


def _all_combinations() -> dict[str, ModelConfig]:
    out = {}
    for crop in (False, True):
        for obj_ref in (False, True):
            for flow in (False, True):
                cfg = ModelConfig(crop=crop, obj_ref=obj_ref, flow=flow)
                out[cfg.name] = cfg
    return out


_ALL_COMBINATIONS = _all_combinations()

ABLATIONS: dict[str, ModelConfig] = {
    name: _ALL_COMBINATIONS[name]
    for name in (
        "U-Net Depth",
        "w/o obj-ref+flow",
        "w/o obj-ref",
        "w/o flow",
        "w/o crop",
        "im2contact",
    )
}
"""The six rows of the paper's Table 1, in its order, with default sizes."""


# --------------------------------------------------------------------------------------------
# Crop windows, CoordConv, gather / paste
# --------------------------------------------------------------------------------------------


def crop_windows(
    ee_uv: torch.Tensor, image_size: Sequence[int], crop_size: Sequence[int]
) -> torch.Tensor:
    """Batched :func:`crop_window`: ``(B, 2)`` pixels ``(u, v)`` -> ``(B, 2)`` int64 (top, left).

    Same rounding and clamping as :func:`crop_window`; the result is on ``ee_uv``'s device.

    Raises
    ------
    ValueError
        Wrong shape, non-finite values, or a crop larger than the image.
    """
    H, W = positive_pair(image_size, "image_size")
    h, w = positive_pair(crop_size, "crop_size")
    if h > H or w > W:
        raise ValueError(f"crop_size {(h, w)} does not fit in image_size {(H, W)}")
    if not isinstance(ee_uv, torch.Tensor) or ee_uv.ndim != 2 or ee_uv.shape[1] != 2:
        shape = tuple(ee_uv.shape) if isinstance(ee_uv, torch.Tensor) else type(ee_uv)
        raise ValueError(f"ee_uv must be a (B, 2) tensor of (u, v) pixels, got {shape}")
    if ee_uv.is_complex() or ee_uv.dtype == torch.bool:
        raise ValueError(f"ee_uv must be real-valued, got dtype {ee_uv.dtype}")
    uv = ee_uv.detach().to(torch.float64)
    if not bool(torch.isfinite(uv).all()):
        raise ValueError("ee_uv must be finite")
    top = torch.floor(uv[:, 1] + 0.5).long() - h // 2
    left = torch.floor(uv[:, 0] + 0.5).long() - w // 2
    return torch.stack([top.clamp(0, H - h), left.clamp(0, W - w)], dim=1)


def coordconv_channels(
    top: int | torch.Tensor,
    left: int | torch.Tensor,
    crop_size: Sequence[int],
    image_size: Sequence[int],
    *,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """CoordConv channels (Liu et al. 2018, with the radial channel) for crop windows.

    For crop pixel ``(i, j)`` at absolute image position ``(row, col) = (top + i, left + j)``:

    * channel 0: ``y = 2 * row / (H - 1) - 1`` in ``[-1, 1]`` (top row -1, bottom row +1);
    * channel 1: ``x = 2 * col / (W - 1) - 1`` in ``[-1, 1]`` (left col -1, right col +1);
    * channel 2: ``r = sqrt(x**2 + y**2) / sqrt(2)`` in ``[0, 1]``: distance from the image
      centre, 1 at the image corners.

    With ``top = left = 0`` and ``crop_size = image_size`` this covers the full frame.

    Parameters
    ----------
    top, left : int or (B,) integer tensor
        Top-left corner(s) of the window(s) in the image.
    crop_size, image_size : pair of ints
        ``(rows, cols)`` of the crop and ``(H, W)`` of the image.
    dtype, device
        Of the result; ``device`` defaults to that of ``top`` when it is a tensor.

    Returns
    -------
    torch.Tensor
        ``(3, rows, cols)`` for int ``top``/``left``, ``(B, 3, rows, cols)`` for tensors.
    """
    h, w = positive_pair(crop_size, "crop_size")
    H, W = positive_pair(image_size, "image_size")
    batched = isinstance(top, torch.Tensor) or isinstance(left, torch.Tensor)
    if device is None:
        device = (
            top.device
            if isinstance(top, torch.Tensor)
            else (left.device if isinstance(left, torch.Tensor) else None)
        )
    t = torch.as_tensor(top, device=device).reshape(-1).to(torch.float32)
    lf = torch.as_tensor(left, device=device).reshape(-1).to(torch.float32)
    if t.shape != lf.shape:
        raise ValueError(f"top and left must have the same length, got {t.shape}, {lf.shape}")
    rows = t[:, None] + torch.arange(h, device=device, dtype=torch.float32)  # (B, h)
    cols = lf[:, None] + torch.arange(w, device=device, dtype=torch.float32)  # (B, w)
    y = (2.0 * rows / max(H - 1, 1) - 1.0)[:, :, None].expand(-1, h, w)
    x = (2.0 * cols / max(W - 1, 1) - 1.0)[:, None, :].expand(-1, h, w)
    r = torch.sqrt(x * x + y * y) * (1.0 / math.sqrt(2.0))
    out = torch.stack([y, x, r], dim=1).to(dtype)
    return out if batched else out[0]


_GRID_CACHE: dict[tuple, torch.Tensor] = {}


def _coord_grid(
    image_size: tuple[int, int], dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """Full-frame ``(3, H, W)`` CoordConv channels, made once per size, dtype and device.

    Windows are sliced out of it (:func:`window_coords`): the same values, bitwise, as
    :func:`coordconv_channels` computes for each window (rows and columns are exact integers in
    float32 either way), without its dozen small tensor ops per call. Made outside inference
    mode so that training may use it too; never written to.
    """
    key = (tuple(image_size), dtype, str(device))
    grid = _GRID_CACHE.get(key)
    if grid is None:
        with torch.inference_mode(False), torch.no_grad():
            grid = coordconv_channels(0, 0, image_size, image_size, dtype=dtype, device=device)
        _GRID_CACHE[key] = grid
    return grid


def window_coords(
    windows: torch.Tensor,
    crop_size: Sequence[int],
    image_size: Sequence[int],
    *,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """``(B, 3, rows, cols)`` CoordConv channels of ``(top, left)`` windows, on their device.

    Equal to ``coordconv_channels(windows[:, 0], windows[:, 1], crop_size, image_size)``.
    """
    h, w = positive_pair(crop_size, "crop_size")
    grid = _coord_grid(positive_pair(image_size, "image_size"), dtype, windows.device)
    crops = [grid[:, t : t + h, c : c + w] for t, c in windows.tolist()]
    return crops[0][None] if len(crops) == 1 else torch.stack(crops)


def _window_index(
    windows: torch.Tensor, crop_size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Broadcastable (batch, row, col) index tensors of shape (B,1,1), (B,h,1), (B,1,w)."""
    h, w = crop_size
    dev = windows.device
    b = torch.arange(windows.shape[0], device=dev)[:, None, None]
    rows = (windows[:, 0:1] + torch.arange(h, device=dev))[:, :, None]
    cols = (windows[:, 1:2] + torch.arange(w, device=dev))[:, None, :]
    return b, rows, cols


def _check_windows(
    windows: torch.Tensor, batch: int, crop_size: tuple[int, int], image_size: tuple[int, int]
) -> None:
    if windows.ndim != 2 or windows.shape != (batch, 2) or windows.dtype != torch.int64:
        raise ValueError(
            f"windows must be a ({batch}, 2) int64 tensor of (top, left), got "
            f"{tuple(windows.shape)} {windows.dtype}"
        )
    H, W = image_size
    h, w = crop_size
    if batch and (
        int(windows.min()) < 0
        or int(windows[:, 0].max()) > H - h
        or int(windows[:, 1].max()) > W - w
    ):
        raise ValueError(f"windows of size {(h, w)} do not lie inside the image {(H, W)}")


def gather_crops(x: torch.Tensor, windows: torch.Tensor, crop_size: Sequence[int]) -> torch.Tensor:
    """Cut one window per sample out of ``x``.

    Parameters
    ----------
    x : (B, C, H, W) tensor
        Any dtype (images, flow, targets, ...).
    windows : (B, 2) int64 tensor
        ``(top, left)`` per sample, e.g. from :func:`crop_windows`; must lie inside the image.
    crop_size : pair of ints
        ``(rows, cols)``.

    Returns
    -------
    torch.Tensor
        ``(B, C, rows, cols)`` (channels-last memory layout); differentiable w.r.t. ``x``.
    """
    if x.ndim != 4:
        raise ValueError(f"x must be (B, C, H, W), got shape {tuple(x.shape)}")
    hw = positive_pair(crop_size, "crop_size")
    _check_windows(windows, x.shape[0], hw, (x.shape[2], x.shape[3]))
    b, rows, cols = _window_index(windows.to(x.device), hw)
    return x.permute(0, 2, 3, 1)[b, rows, cols].permute(0, 3, 1, 2)  # (B,h,w,C) -> (B,C,h,w)


def paste(
    crop_logits: torch.Tensor,
    windows: torch.Tensor,
    image_size: Sequence[int],
    fill: float = OUTSIDE_LOGIT,
) -> torch.Tensor:
    """Paste per-sample crops into full frames filled with ``fill`` (default :data:`OUTSIDE_LOGIT`).

    Parameters
    ----------
    crop_logits : (B, C, rows, cols) tensor
    windows : (B, 2) int64 tensor
        ``(top, left)`` of each crop in the image.
    image_size : pair of ints
        ``(H, W)`` of the output.
    fill : float
        Value outside the crops.

    Returns
    -------
    torch.Tensor
        ``(B, C, H, W)``, dtype of ``crop_logits``; differentiable w.r.t. ``crop_logits``.
    """
    if crop_logits.ndim != 4:
        raise ValueError(f"crop_logits must be (B, C, h, w), got {tuple(crop_logits.shape)}")
    B, C, h, w = crop_logits.shape
    H, W = positive_pair(image_size, "image_size")
    _check_windows(windows, B, (h, w), (H, W))
    if B == 1:  # a slice: a tenth of the advanced-indexing cost at the predictor's batch of 1
        out = crop_logits.new_full((1, C, H, W), fill)
        top, left = windows[0].tolist()
        out[:, :, top : top + h, left : left + w] = crop_logits
        return out
    out = crop_logits.new_full((B, H, W, C), fill)
    b, rows, cols = _window_index(windows.to(crop_logits.device), (h, w))
    out[b, rows, cols] = crop_logits.permute(0, 2, 3, 1)
    return out.permute(0, 3, 1, 2)


# --------------------------------------------------------------------------------------------
# Network
# --------------------------------------------------------------------------------------------


class _DoubleConv(nn.Sequential):
    """(3x3 conv, BatchNorm, ReLU) x 2."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )


class _Encoder(nn.Module):
    """U-Net encoder: a stem block, then ``len(widths) - 1`` (2x max-pool, block) stages."""

    def __init__(self, cin: int, widths: Sequence[int]) -> None:
        super().__init__()
        self.stem = _DoubleConv(cin, widths[0])
        self.downs = nn.ModuleList(
            _DoubleConv(a, b) for a, b in zip(widths[:-1], widths[1:], strict=True)
        )

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        feats = [self.stem(x)]
        for block in self.downs:
            feats.append(block(F.max_pool2d(feats[-1], 2)))  # floor for odd sizes
        return feats


class _Up(nn.Module):
    """1x1 conv to the skip's width, bilinear upsample to its size, concat, block.

    The 1x1 conv (no bias) runs before the upsampling: both are linear and the bilinear weights
    of each output pixel sum to 1, so the order does not change the result (to float
    rounding), and the conv then sees a quarter of the pixels and the upsampling half the
    channels.
    """

    def __init__(self, cin: int, cskip: int) -> None:
        super().__init__()
        self.reduce = nn.Conv2d(cin, cskip, 1, bias=False)
        self.block = _DoubleConv(2 * cskip, cskip)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(
            self.reduce(x), size=skip.shape[-2:], mode="bilinear", align_corners=False
        )
        return self.block(torch.cat([x, skip], dim=1))


class Im2ContactNet(nn.Module):
    """U-Net contact-logit predictor with optional crop, object reference and flow inputs.

    The U-Net has ``config.depth`` down-sampling stages with widths ``base_channels * 2**i``
    (i = 0..depth); each stage is (3x3 conv, BN, ReLU) x 2; down-sampling is 2x max-pooling
    (floor for odd sizes), up-sampling is a 1x1 conv followed by bilinear interpolation to the
    exact size of the skip connection, so any input size (90 x 110, 240 x 320, ...) works.
    With the object reference, a second encoder with the same widths reads ``obj_ref``; its
    deepest feature map is bilinearly resized to the bottleneck's spatial size (a no-op when
    ``obj_ref_size == crop_size``), concatenated to the bottleneck and mixed back to the
    bottleneck width with a 1x1 conv + BN + ReLU.

    Parameters
    ----------
    config : ModelConfig, optional
        Defaults to ``ModelConfig()`` (im2contact).
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config if config is not None else ModelConfig()
        cfg = self.config
        widths = [cfg.base_channels * 2**i for i in range(cfg.depth + 1)]
        self.encoder = _Encoder(cfg.in_channels, widths)
        if cfg.obj_ref:
            self.obj_encoder = _Encoder(1, widths)
            self.fuse = nn.Sequential(
                nn.Conv2d(2 * widths[-1], widths[-1], 1, bias=False),
                nn.BatchNorm2d(widths[-1]),
                nn.ReLU(inplace=True),
            )
        else:
            self.obj_encoder = None
            self.fuse = None
        self.ups = nn.ModuleList(_Up(widths[i + 1], widths[i]) for i in reversed(range(cfg.depth)))
        self.head = nn.Conv2d(widths[0], 1, 1)
        nn.init.constant_(self.head.bias, HEAD_BIAS_INIT)
        if cfg.contact_gate:
            self.gate = nn.Sequential(
                nn.Linear(2 * widths[-1], 64), nn.ReLU(inplace=True), nn.Linear(64, 1)
            )
            # Start at p(contact) = 0.5 and p(pixel | contact) at twice the prior, so the
            # initial output equals the ungated model's.
            nn.init.zeros_(self.gate[2].bias)
            nn.init.constant_(self.head.bias, math.log(2 * HEAD_PRIOR / (1 - 2 * HEAD_PRIOR)))
        else:
            self.gate = None

    # ----------------------------------------------------------------------------- inputs

    def _check_image(
        self,
        name: str,
        x: torch.Tensor | None,
        channels: int,
        size: tuple[int, int],
        batch: int | None,
    ) -> torch.Tensor:
        if x is None:
            raise ValueError(f"{self.config.name!r} model requires {name!r}, got None")
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if not x.is_floating_point():
            raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
        expected = (batch if batch is not None else "B", channels, *size)
        if (
            x.ndim != 4
            or tuple(x.shape[1:]) != (channels, *size)
            or (batch is not None and x.shape[0] != batch)
        ):
            raise ValueError(
                f"{name} must have shape {expected} (B, C, H, W), got {tuple(x.shape)}"
            )
        return x

    def _prepare(
        self,
        depth: torch.Tensor,
        ee_uv: torch.Tensor | None,
        flow: torch.Tensor | None,
        obj_ref: torch.Tensor | None,
        obj_ref_features: torch.Tensor | None,
        windows: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Validate the inputs; build the U-Net input, the windows and the obj-ref features."""
        cfg = self.config
        if windows is not None and not cfg.crop:
            raise ValueError(f"{cfg.name!r} model does not crop: pass full frames, no windows")
        size = cfg.crop_size if windows is not None else cfg.image_size
        depth = self._check_image("depth", depth, 1, size, None)
        B = depth.shape[0]
        parts = [depth]
        if cfg.flow:
            parts.append(self._check_image("flow", flow, 2, size, B).to(depth.dtype))
        if windows is not None:
            if not isinstance(windows, torch.Tensor):
                raise ValueError(f"windows must be a torch.Tensor, got {type(windows).__name__}")
            _check_windows(windows, B, cfg.crop_size, cfg.image_size)
            windows = windows.to(depth.device)
            coords = window_coords(windows, cfg.crop_size, cfg.image_size, dtype=depth.dtype)
            x = torch.cat([*parts, coords], dim=1)
        elif cfg.crop:
            if ee_uv is None:
                raise ValueError(
                    f"{cfg.name!r} model crops around the end-effector and requires ee_uv "
                    "((B, 2) pixels (u, v)), got None"
                )
            if not isinstance(ee_uv, torch.Tensor):
                raise ValueError(f"ee_uv must be a torch.Tensor, got {type(ee_uv).__name__}")
            if ee_uv.shape != (B, 2):
                raise ValueError(f"ee_uv must have shape ({B}, 2), got {tuple(ee_uv.shape)}")
            windows = crop_windows(ee_uv.to(depth.device), cfg.image_size, cfg.crop_size)
            b, rows, cols = _window_index(windows, cfg.crop_size)
            parts = [p.permute(0, 2, 3, 1)[b, rows, cols] for p in parts]  # (B, h, w, C)
            coords = window_coords(windows, cfg.crop_size, cfg.image_size, dtype=depth.dtype)
            parts.append(coords.permute(0, 2, 3, 1))
            x = torch.cat(parts, dim=3).permute(0, 3, 1, 2)  # channels-last layout
        else:
            windows = torch.zeros(B, 2, dtype=torch.int64, device=depth.device)
            x = torch.cat(parts, dim=1) if len(parts) > 1 else depth
        ref = None
        if cfg.obj_ref and obj_ref_features is not None:
            ref = obj_ref_features
            width = cfg.base_channels * 2**cfg.depth
            if (
                not isinstance(ref, torch.Tensor)
                or not ref.is_floating_point()
                or ref.ndim != 4
                or ref.shape[:2] != (B, width)
            ):
                desc = (tuple(ref.shape), ref.dtype) if isinstance(ref, torch.Tensor) else ref
                raise ValueError(
                    f"obj_ref_features must be a float ({B}, {width}, h, w) tensor from "
                    f"encode_obj_ref, got {desc}"
                )
        elif cfg.obj_ref:
            if obj_ref is None:
                raise ValueError(
                    f"{cfg.name!r} model requires 'obj_ref' (or 'obj_ref_features'), got None"
                )
            ref = self.encode_obj_ref(self._check_image("obj_ref", obj_ref, 1, cfg.obj_ref_size, B))
        return x, windows, ref

    # ---------------------------------------------------------------------------- forward

    def _memory_format(self) -> torch.memory_format:
        w = self.encoder.stem[0].weight
        if w.is_contiguous(memory_format=torch.channels_last) and not w.is_contiguous():
            return torch.channels_last
        return torch.contiguous_format

    def encode_obj_ref(self, obj_ref: torch.Tensor) -> torch.Tensor:
        """Encode the object-reference crop once, e.g. per episode, to pass as ``obj_ref_features``.

        Parameters
        ----------
        obj_ref : (B, 1, h_ref, w_ref) float tensor
            As in :meth:`forward`.

        Returns
        -------
        torch.Tensor
            ``(B, C, h', w')`` deepest obj-ref encoder features, ``C = base_channels *
            2**depth``. They depend on the weights (and on train/eval mode through BN): recompute
            them after any weight update.

        Raises
        ------
        ValueError
            The config has ``obj_ref=False``, or ``obj_ref`` is malformed.
        """
        if self.obj_encoder is None:
            raise ValueError(f"{self.config.name!r} model has no object-reference encoder")
        obj_ref = self._check_image("obj_ref", obj_ref, 1, self.config.obj_ref_size, None)
        return self.obj_encoder(obj_ref.contiguous(memory_format=self._memory_format()))[-1]

    def _unet(self, x: torch.Tensor, ref: torch.Tensor | None) -> torch.Tensor:
        feats = self.encoder(x.contiguous(memory_format=self._memory_format()))
        y = feats[-1]
        if self.fuse is not None:
            assert ref is not None
            if ref.shape[-2:] != y.shape[-2:]:
                ref = F.interpolate(ref, size=y.shape[-2:], mode="bilinear", align_corners=False)
            y = self.fuse(torch.cat([y, ref.to(y.dtype)], dim=1))
        gate = None
        if self.gate is not None:
            pooled = torch.cat([y.mean(dim=(2, 3)), y.amax(dim=(2, 3))], dim=1)
            gate = self.gate(pooled)[:, :, None, None]
        for up, skip in zip(self.ups, reversed(feats[:-1]), strict=True):
            y = up(y, skip)
        logits = self.head(y)
        return logits if gate is None else gated_logits(logits, gate)

    def forward_crop(
        self,
        depth: torch.Tensor,
        ee_uv: torch.Tensor | None = None,
        flow: torch.Tensor | None = None,
        obj_ref: torch.Tensor | None = None,
        *,
        obj_ref_features: torch.Tensor | None = None,
        windows: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits on the network's input region only, and where that region is.

        Parameters
        ----------
        depth, ee_uv, flow, obj_ref, obj_ref_features
            As in :meth:`forward`.
        windows : (B, 2) int64 tensor, optional
            Crop models only: ``depth`` and ``flow`` are already cut to ``crop_size`` at these
            ``(top, left)`` windows (e.g. by :class:`perception.cache.CropCache`, which uses
            :func:`crop_windows` as the model does); ``ee_uv`` is then ignored.

        Returns
        -------
        logits : torch.Tensor
            ``(B, 1, rows, cols)`` with ``(rows, cols) = config.input_size`` (the crop for crop
            models, the full frame otherwise).
        windows : torch.Tensor
            ``(B, 2)`` int64 ``(top, left)`` of each region in the full frame (zeros for
            full-frame models). ``paste(logits, windows, config.image_size)`` gives
            :meth:`forward`'s output; ``gather_crops(target, windows, config.input_size)``
            cuts the matching target.
        """
        x, windows, ref = self._prepare(depth, ee_uv, flow, obj_ref, obj_ref_features, windows)
        return self._unet(x, ref), windows

    def forward(
        self,
        depth: torch.Tensor,
        ee_uv: torch.Tensor | None = None,
        flow: torch.Tensor | None = None,
        obj_ref: torch.Tensor | None = None,
        *,
        obj_ref_features: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Full-frame contact logits.

        Parameters
        ----------
        depth : (B, 1, H, W) float tensor
            Normalized full-frame depth, ``(H, W) = config.image_size``.
        ee_uv : (B, 2) tensor, optional
            End-effector pixel ``(u, v)`` (column, row) in the full frame; required when
            ``config.crop``. An EE outside the image gives a window clamped to the border.
        flow : (B, 2, H, W) float tensor, optional
            Optical flow ``(du, dv)`` in pixels; required when ``config.flow``.
        obj_ref : (B, 1, h_ref, w_ref) float tensor, optional
            Object-reference depth crop, ``(h_ref, w_ref) = config.obj_ref_size``; required
            when ``config.obj_ref`` unless ``obj_ref_features`` is given.
        obj_ref_features : tensor, optional
            ``encode_obj_ref(obj_ref)``, computed once (the reference does not change within an
            episode) to skip the obj-ref encoder; takes precedence over ``obj_ref``.

        Inputs the config does not use are ignored.

        Returns
        -------
        torch.Tensor
            ``(B, 1, H, W)`` logits; for crop models equal to :data:`OUTSIDE_LOGIT` outside the
            crop window.

        Raises
        ------
        ValueError
            A required input is missing, or an input has the wrong type, dtype, ndim or shape.
        """
        logits, windows = self.forward_crop(
            depth, ee_uv=ee_uv, flow=flow, obj_ref=obj_ref, obj_ref_features=obj_ref_features
        )
        if not self.config.crop:
            return logits
        return paste(logits, windows, self.config.image_size)

    def paste(
        self,
        crop_logits: torch.Tensor,
        windows: torch.Tensor,
        image_size: Sequence[int] | None = None,
    ) -> torch.Tensor:
        """:func:`paste` with ``image_size`` defaulting to ``config.image_size``."""
        return paste(crop_logits, windows, image_size or self.config.image_size)

    def fused_for_inference(self) -> Im2ContactNet:
        """An eval-mode copy with every BatchNorm folded into the convolution before it.

        Same outputs (to float rounding) with a third fewer layers to run, which matters for
        batch-1 latency on a CPU. The copy cannot be trained (its BatchNorms are gone).
        """
        from torch.nn.utils.fusion import fuse_conv_bn_eval

        net = copy.deepcopy(self).eval()
        for module in net.modules():
            if not isinstance(module, nn.Sequential):
                continue
            layers = list(module)
            for i in range(len(layers) - 1):
                conv, bn = layers[i], layers[i + 1]
                if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                    module[i] = fuse_conv_bn_eval(conv, bn)
                    module[i + 1] = nn.Identity()
        return net

    def extra_repr(self) -> str:
        return f"name={self.config.name!r}, config={self.config}"


def gated_logits(pixel_logits: torch.Tensor, gate_logits: torch.Tensor) -> torch.Tensor:
    """``logit(sigmoid(pixel_logits) * sigmoid(gate_logits))``, computed in log space.

    Float32 whatever the inputs' dtype (the product of two probabilities near 1 needs it).
    The result is at most ~16.6 (``p = 1 - 6e-8``) so that it stays finite.
    """
    log_p = F.logsigmoid(pixel_logits.float()) + F.logsigmoid(gate_logits.float())
    log_p = log_p.clamp(max=-6e-8)
    # log(1 - p) = log(-expm1(log p)), accurate for p near 1 as well as near 0.
    return log_p - torch.log(-torch.expm1(log_p))


def count_parameters(model: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable, by default) parameters of ``model``."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
