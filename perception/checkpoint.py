"""im2contact checkpoints: weights + model config + input normalization + versions.

A checkpoint is a ``torch.save`` file holding one plain dict (loadable with
``torch.load(weights_only=True)``: only dicts, lists, tensors, strings and numbers)::

    {
        "kind": "contact-gym/im2contact",      # marks the file as ours
        "format_version": 1,                    # FORMAT_VERSION of the writer
        "package_version": "0.1.0",             # contact_gym.__version__ of the writer
        "model_config": {...},                  # ModelConfig.to_dict()
        "normalization": {...},                 # Normalization.to_dict()
        "state_dict": {name: tensor},           # Im2ContactNet.state_dict()
        "train_info": {...},                    # data size, epochs, metrics, ... (plain data)
    }

:func:`save_checkpoint` writes it atomically (temporary file in the same folder, then
``os.replace``). :func:`load_checkpoint` refuses, with a :class:`CheckpointError` that names the
problem, a file that is not such a checkpoint, a different ``format_version``, a package version
whose major or minor number differs from the running ``contact_gym.__version__``, and a
``state_dict`` that does not fit the stored ``model_config``.

Input normalization (:class:`Normalization`)
--------------------------------------------
The network never normalizes (``perception.model``); the same fixed transform is applied in
training and by :class:`perception.predictor.Im2Contact`, and stored in the checkpoint:

* depth (and the object-reference depth), metres: a pixel with a return (``d > 0``) becomes
  ``(d - depth_mean) / depth_std``; a pixel without a return (``d == 0``, the no-return value
  of ``design.md``) becomes ``invalid_value`` (default ``0.0``, i.e. it reads like the mean
  depth, the same "no information" value as the U-Net's zero padding). ``depth_mean`` and
  ``depth_std`` are the mean and standard deviation over the valid pixels of a sample of
  training frames (:meth:`Normalization.fit`). There is no separate validity channel (the
  architecture has one depth channel); holes are only marked by that value.
* optical flow ``(du, dv)``, pixels: divided by ``flow_scale`` (pixels), the RMS flow over the
  *moving* pixels (``|flow| > 0.5`` px) of the sample, clamped to ``[1, 50]`` px, so that typical
  motion is O(1) and static pixels stay exactly 0.
* the object reference is cropped to ``model_config.obj_ref_size`` around the end-effector
  pixel at the time it was taken (:func:`crop_obj_ref`, the same window rule as the
  end-effector crop) and normalized like depth.

:func:`model_inputs` does all of this for a batch; :func:`full_frame_probs` runs a model on
such inputs and returns full-frame probabilities that are exactly 0 outside the crop.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

import contact_gym
from perception.atomic import atomic_open
from perception.model import Im2ContactNet, ModelConfig, crop_windows, gather_crops, paste

__all__ = [
    "FORMAT_VERSION",
    "CHECKPOINT_KIND",
    "CheckpointError",
    "Normalization",
    "Checkpoint",
    "save_checkpoint",
    "load_checkpoint",
    "crop_obj_ref",
    "model_inputs",
    "full_frame_probs",
]

FORMAT_VERSION: int = 1
"""Layout version of the checkpoint dict; bump it when the layout or the meaning changes."""

CHECKPOINT_KIND: str = "contact-gym/im2contact"
"""Value of the ``"kind"`` key that marks a file as an im2contact checkpoint."""

_REQUIRED_KEYS = (
    "kind",
    "format_version",
    "package_version",
    "model_config",
    "normalization",
    "state_dict",
    "train_info",
)

MOVING_FLOW_PX: float = 0.5
"""Flow magnitude (pixels) above which a pixel counts as moving in :meth:`Normalization.fit`."""


class CheckpointError(ValueError):
    """A file is not an im2contact checkpoint, or it does not match this code."""


# --------------------------------------------------------------------------------------------
# Normalization
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Normalization:
    """Fixed input normalization of a trained model (see the module docstring).

    Attributes
    ----------
    depth_mean : float
        Mean of the valid (``> 0``) training depth pixels, metres.
    depth_std : float
        Standard deviation of the valid training depth pixels, metres (> 0).
    flow_scale : float
        Optical flow is divided by this, pixels (> 0).
    invalid_value : float
        Normalized value of a no-return depth pixel (raw ``0.0``); default ``0.0``.
    """

    depth_mean: float = 1.0
    depth_std: float = 0.25
    flow_scale: float = 1.0
    invalid_value: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"Normalization.{f.name} must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"Normalization.{f.name} must be finite, got {v!r}")
            object.__setattr__(self, f.name, v)
        if self.depth_std <= 0 or self.flow_scale <= 0:
            raise ValueError(
                f"Normalization.depth_std and flow_scale must be > 0, got {self.depth_std}, "
                f"{self.flow_scale}"
            )

    # ------------------------------------------------------------------------- transforms

    def depth(self, d: torch.Tensor) -> torch.Tensor:
        """Normalize a depth tensor in metres (any shape); ``0`` (no return) -> ``invalid_value``."""
        d = d.to(torch.float32)
        z = (d - self.depth_mean) * (1.0 / self.depth_std)
        return torch.where(d > 0, z, torch.full_like(z, self.invalid_value))

    def flow(self, f: torch.Tensor) -> torch.Tensor:
        """Normalize a flow tensor in pixels (any shape)."""
        return f.to(torch.float32) * (1.0 / self.flow_scale)

    # ------------------------------------------------------------------------------ fit

    @classmethod
    def fit(
        cls,
        depths: Iterable[np.ndarray | torch.Tensor],
        flows: Iterable[np.ndarray | torch.Tensor] | None = None,
        invalid_value: float = 0.0,
    ) -> Normalization:
        """Statistics of a sample of training frames.

        Parameters
        ----------
        depths : iterable of arrays
            Depth images in metres (any shape), 0 = no return.
        flows : iterable of arrays, optional
            Flow images in pixels, ``(2, H, W)``, ``(B, 2, H, W)`` or ``(..., H, W, 2)``.
            Without flows, ``flow_scale = 1``.
        invalid_value : float
            Stored as is.

        Raises
        ------
        ValueError
            No valid depth pixel at all.
        """
        n = 0
        s = 0.0
        s2 = 0.0
        for d in depths:
            a = _np(d).astype(np.float64).ravel()
            a = a[np.isfinite(a) & (a > 0)]
            n += a.size
            s += float(a.sum())
            s2 += float(np.square(a).sum())
        if n == 0:
            raise ValueError("Normalization.fit: no valid (> 0) depth pixel in the sample")
        mean = s / n
        std = math.sqrt(max(s2 / n - mean * mean, 0.0))
        std = max(std, 1e-3)  # a flat sample (one plane) must not blow the scale up
        scale = 1.0
        if flows is not None:
            m = 0
            q = 0.0
            for f in flows:
                a = _np(f).astype(np.float64)
                if a.ndim == 3 and a.shape[0] == 2:
                    comp_axis = 0  # (2, H, W)
                elif a.ndim == 4 and a.shape[1] == 2:
                    comp_axis = 1  # (B, 2, H, W)
                elif a.shape[-1] == 2:
                    comp_axis = a.ndim - 1  # (..., H, W, 2)
                else:
                    raise ValueError(f"Normalization.fit: flow of shape {a.shape} has no axis of 2")
                mag2 = np.square(a).sum(axis=comp_axis)
                moving = mag2 > MOVING_FLOW_PX**2
                m += int(moving.sum())
                q += float(mag2[moving].sum())
            if m:
                scale = min(max(math.sqrt(q / m), 1.0), 50.0)
        return cls(depth_mean=mean, depth_std=std, flow_scale=scale, invalid_value=invalid_value)

    # ------------------------------------------------------------------------ serialization

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Normalization:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown Normalization keys {unknown}; known: {sorted(known)}")
        return cls(**dict(d))


def _np(x: np.ndarray | torch.Tensor) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().numpy()
    return np.asarray(x)


# --------------------------------------------------------------------------------------------
# Shared preprocessing (training and the predictor use the same code)
# --------------------------------------------------------------------------------------------


def crop_obj_ref(
    obj_ref: torch.Tensor, obj_ref_ee_uv: torch.Tensor, config: ModelConfig
) -> torch.Tensor:
    """Cut the object-reference crop out of full-frame reference depths.

    Parameters
    ----------
    obj_ref : (B, 1, H, W) tensor
        Full-frame depth of only the robot and the held object at the reference time, metres.
    obj_ref_ee_uv : (B, 2) tensor
        End-effector pixel ``(u, v)`` at the reference time.
    config : ModelConfig
        ``obj_ref_size`` is the crop size; the window follows :func:`perception.model.crop_window`
        (EE at the crop centre, clamped to the image).

    Returns
    -------
    torch.Tensor
        ``(B, 1, *config.obj_ref_size)`` raw (not normalized) depth.
    """
    windows = crop_windows(obj_ref_ee_uv, obj_ref.shape[-2:], config.obj_ref_size)
    return gather_crops(obj_ref, windows, config.obj_ref_size)


def model_inputs(
    config: ModelConfig,
    norm: Normalization,
    depth: torch.Tensor,
    ee_uv: torch.Tensor | None = None,
    flow: torch.Tensor | None = None,
    obj_ref: torch.Tensor | None = None,
    obj_ref_ee_uv: torch.Tensor | None = None,
    windows: torch.Tensor | None = None,
) -> dict[str, torch.Tensor | None]:
    """Raw batch tensors -> normalized keyword arguments for :class:`Im2ContactNet`.

    ``depth`` (B, 1, H, W) metres, ``ee_uv`` (B, 2), ``flow`` (B, 2, H, W) px, ``obj_ref``
    either full-frame (B, 1, H, W) with ``obj_ref_ee_uv`` (B, 2) or an already cut
    (B, 1, *obj_ref_size) crop (then ``obj_ref_ee_uv`` may be None). Inputs the config does
    not use are dropped (None). Returns ``dict(depth=, ee_uv=, flow=, obj_ref=)``, plus
    ``windows=`` when given: then ``depth`` and ``flow`` are already cut to ``crop_size`` at
    those ``(top, left)`` windows (:class:`perception.cache.CropCache`).
    """
    out: dict[str, torch.Tensor | None] = {
        "depth": norm.depth(depth),
        "ee_uv": ee_uv.to(torch.float32) if (config.crop and ee_uv is not None) else None,
        "flow": norm.flow(flow) if (config.flow and flow is not None) else None,
        "obj_ref": None,
    }
    if config.obj_ref and obj_ref is not None:
        size = tuple(obj_ref.shape[-2:])
        if size == tuple(config.image_size) and obj_ref_ee_uv is not None:
            obj_ref = crop_obj_ref(obj_ref, obj_ref_ee_uv, config)
        elif size != tuple(config.obj_ref_size):
            raise ValueError(
                f"obj_ref must be a full-frame {tuple(config.image_size)} reference depth with "
                f"obj_ref_ee_uv (the end-effector pixel when it was taken), or an already cut "
                f"{tuple(config.obj_ref_size)} crop; got size {size}"
                + ("" if obj_ref_ee_uv is not None else " and no obj_ref_ee_uv")
            )
        out["obj_ref"] = norm.depth(obj_ref)
    if windows is not None:
        out["windows"] = windows
    return out


def full_frame_probs(
    model: Im2ContactNet,
    inputs: Mapping[str, torch.Tensor | None],
    *,
    obj_ref_features: torch.Tensor | None = None,
    autocast_dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Full-frame contact probabilities ``(B, H, W)`` float32, exactly 0 outside the crop.

    ``inputs`` is a :func:`model_inputs` dict (with ``windows``: depth and flow already cut
    to ``crop_size`` there). ``autocast_dtype`` (e.g. ``torch.bfloat16``) runs the network
    under ``torch.autocast`` on the inputs' device.
    """
    dev = inputs["depth"].device.type
    with torch.autocast(
        dev, dtype=autocast_dtype or torch.bfloat16, enabled=autocast_dtype is not None
    ):
        logits, windows = model.forward_crop(
            inputs["depth"],
            ee_uv=inputs.get("ee_uv"),
            flow=inputs.get("flow"),
            obj_ref=None if obj_ref_features is not None else inputs.get("obj_ref"),
            obj_ref_features=obj_ref_features,
            windows=inputs.get("windows"),
        )
    prob = torch.sigmoid(logits.float())
    if model.config.crop:
        prob = paste(prob, windows, model.config.image_size, fill=0.0)
    return prob[:, 0]


# --------------------------------------------------------------------------------------------
# Checkpoint files
# --------------------------------------------------------------------------------------------


@dataclass
class Checkpoint:
    """A loaded checkpoint (see the module docstring for the file layout)."""

    state_dict: dict[str, torch.Tensor]
    model_config: ModelConfig
    normalization: Normalization
    package_version: str
    format_version: int = FORMAT_VERSION
    train_info: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def build_model(self, device: torch.device | str = "cpu") -> Im2ContactNet:
        """A new :class:`Im2ContactNet` with these weights, in eval mode, on ``device``."""
        model = Im2ContactNet(self.model_config)
        model.load_state_dict(self.state_dict)
        return model.to(device).eval()


def _plain(x: Any, where: str = "train_info") -> Any:
    """Convert to weights_only-safe plain data (dict/list/str/int/float/bool/None/tensor)."""
    if x is None or isinstance(x, (bool, int, float, str)):
        return x
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().clone()
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, Mapping):
        return {str(k): _plain(v, f"{where}[{k!r}]") for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(x)]
    if hasattr(x, "to_dict"):
        return _plain(x.to_dict(), where)
    raise TypeError(f"{where}: cannot store a {type(x).__name__} in a checkpoint")


def _major_minor(version: str) -> tuple[str, ...]:
    return tuple(str(version).split("+")[0].split(".")[:2])


def save_checkpoint(
    path: str | os.PathLike,
    model: Im2ContactNet | Mapping[str, torch.Tensor],
    model_config: ModelConfig | None = None,
    normalization: Normalization | None = None,
    train_info: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically and return its path.

    Parameters
    ----------
    path : path-like
        Destination; parent folders are created. Written to a temporary file in the same
        folder first, then moved into place with ``os.replace``.
    model : Im2ContactNet or state dict
        Weights to store (moved to CPU).
    model_config : ModelConfig, optional
        Required when ``model`` is a state dict; defaults to ``model.config``.
    normalization : Normalization
        The input normalization the model was trained with (required).
    train_info : mapping, optional
        Plain data about the training run (data size, epochs, metrics, ...).

    Raises
    ------
    CheckpointError
        The state dict does not fit the config, or a required argument is missing.
    """
    if isinstance(model, Im2ContactNet):
        config = model_config or model.config
        state = model.state_dict()
    else:
        if model_config is None:
            raise CheckpointError("save_checkpoint: model_config is required with a state dict")
        config, state = model_config, dict(model)
    if normalization is None:
        raise CheckpointError("save_checkpoint: the input normalization is required")
    state = {k: v.detach().cpu().contiguous().clone() for k, v in state.items()}
    _check_state_dict(state, config)
    payload = {
        "kind": CHECKPOINT_KIND,
        "format_version": FORMAT_VERSION,
        "package_version": contact_gym.__version__,
        "model_config": config.to_dict(),
        "normalization": normalization.to_dict(),
        "state_dict": state,
        "train_info": _plain(dict(train_info or {})),
    }
    with atomic_open(path, "wb", fsync=True) as fh:
        torch.save(payload, fh)
    return Path(path)


def _check_state_dict(state: Mapping[str, torch.Tensor], config: ModelConfig) -> None:
    """Raise CheckpointError unless ``state`` has exactly the keys and shapes of ``config``."""
    ref = Im2ContactNet(config).state_dict()
    missing = sorted(set(ref) - set(state))
    unexpected = sorted(set(state) - set(ref))
    bad_shape = [
        f"{k}: checkpoint {tuple(state[k].shape)} vs config {tuple(ref[k].shape)}"
        for k in ref
        if k in state
        and (not isinstance(state[k], torch.Tensor) or tuple(state[k].shape) != tuple(ref[k].shape))
    ]
    if missing or unexpected or bad_shape:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys (e.g. {unexpected[:3]})")
        if bad_shape:
            parts.append(f"{len(bad_shape)} shape mismatches (e.g. {bad_shape[:3]})")
        raise CheckpointError(
            f"state_dict does not fit model config {config.name!r} ({config}): " + "; ".join(parts)
        )


def load_checkpoint(
    path: str | os.PathLike,
    *,
    check_version: bool = True,
) -> Checkpoint:
    """Load and validate a checkpoint (tensors on CPU).

    Parameters
    ----------
    path : path-like
        A file written by :func:`save_checkpoint`.
    check_version : bool
        Refuse a package version whose major or minor number differs from
        ``contact_gym.__version__`` (default). Set False only to inspect an old file.

    Raises
    ------
    FileNotFoundError
        No such file.
    CheckpointError
        Not a torch file / not an im2contact checkpoint, a key is missing, the format or
        package version does not match, the config or normalization is invalid, or the
        state dict does not fit the config.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint file at {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # pickle / zip errors of a file that is not a torch checkpoint
        raise CheckpointError(
            f"{path} is not a readable torch checkpoint ({type(exc).__name__}: {exc})"
        ) from exc
    if not isinstance(raw, dict) or raw.get("kind") != CHECKPOINT_KIND:
        got = (
            f"a dict with keys {sorted(map(str, raw))[:8]}"
            if isinstance(raw, dict)
            else type(raw).__name__
        )
        raise CheckpointError(
            f"{path} is not an im2contact checkpoint (expected a dict with kind="
            f"{CHECKPOINT_KIND!r}, got {got})"
        )
    missing = [k for k in _REQUIRED_KEYS if k not in raw]
    if missing:
        raise CheckpointError(f"{path}: checkpoint is missing keys {missing}")
    fmt = raw["format_version"]
    if fmt != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format_version {fmt!r} is not supported (this code reads "
            f"format_version {FORMAT_VERSION}); retrain or convert the checkpoint"
        )
    pkg = str(raw["package_version"])
    if check_version and _major_minor(pkg) != _major_minor(contact_gym.__version__):
        raise CheckpointError(
            f"{path}: checkpoint was written by contact-gym {pkg}, this is contact-gym "
            f"{contact_gym.__version__} (major.minor must match); retrain it with "
            "`python -m perception.pretrain` or pass check_version=False to inspect it"
        )
    try:
        config = ModelConfig.from_dict(raw["model_config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid model_config: {exc}") from exc
    try:
        norm = Normalization.from_dict(raw["normalization"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid normalization: {exc}") from exc
    state = raw["state_dict"]
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: state_dict is a {type(state).__name__}, not a dict")
    try:
        _check_state_dict(state, config)
    except CheckpointError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    info = raw["train_info"]
    return Checkpoint(
        state_dict=state,
        model_config=config,
        normalization=norm,
        package_version=pkg,
        format_version=int(fmt),
        train_info=dict(info) if isinstance(info, dict) else {},
        path=path,
    )
