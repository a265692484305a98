"""Inference API: :class:`Im2Contact` turns depth frames into contact maps and contact points.

Typical use in an environment loop::

    from perception.predictor import Im2Contact

    im2c = Im2Contact.from_pretrained()          # the shipped small model
    prob = im2c.predict(depth, ee_uv, prev_depth=prev_depth,
                        obj_ref=ref_depth, obj_ref_ee_uv=ref_ee_uv)   # (H, W) float32
    c = im2c.contacts(depth, ee_uv, prev_depth=prev_depth, obj_ref=ref_depth,
                      obj_ref_ee_uv=ref_ee_uv, K=info["K"], T_cam_world=info["T_cam_world"])
    c.uv, c.scores, c.points_world                   # (N, 2), (N,), (N, 3)

Inputs follow ``design.md``: depth float metres with 0 = no return, pixels ``(u, v)``, flow
``(du, dv)`` pixels from the previous to the current frame. The checkpoint's input
normalization (:class:`perception.checkpoint.Normalization`) is applied here; callers pass raw
values. The object reference (the full-frame depth of only the robot and the held object at the
start of the episode, plus the end-effector pixel at that time) is cropped like in training and
its encoding is cached across calls, keyed by its content.

CPU performance: on a machine shared with other jobs, spinning OpenMP threads can make inference
several times slower; set ``OMP_WAIT_POLICY=PASSIVE`` in the environment (before torch is
imported) or use ``threads=1``. ``bf16=True`` is ~1.5x faster on CPUs with AVX512-BF16/AMX
(:func:`cpu_has_bf16_units` tells) and several times slower on those without (AVX2: 89 against
19 ms); probabilities then differ from float32 by up to ~1e-2 (max over a 120-frame val set of
a trained model; mean 5e-6), which changes NMS peaks only near the 0.01 threshold.
"""

from __future__ import annotations

import hashlib
import importlib.resources
import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from perception.checkpoint import (
    Checkpoint,
    Normalization,
    crop_obj_ref,
    full_frame_probs,
    load_checkpoint,
    model_inputs,
)
from perception.flow import FlowSource, make_flow
from perception.metrics import MetricsConfig, nms
from perception.model import Im2ContactNet, crop_window

__all__ = ["Im2Contact", "Contacts", "contacts_from_prob", "default_weights_path"]

#: Shipped checkpoints by name (files in ``perception/weights``): ``im2contact_small`` trained
#: on clean simulated depth (the default), ``im2contact_small_tof`` on depth with the
#: time-of-flight noise of ``contact_gym.noise`` on half the frames (for noisy or real depth),
#: ``im2contact_small_poke`` the default fine-tuned on ToolPoke-v0's frames (its stick).
PRETRAINED = {
    "im2contact_small": "im2contact_small.pt",
    "im2contact_small_tof": "im2contact_small_tof.pt",
    "im2contact_small_poke": "im2contact_small_poke.pt",
}


#: The checkpoint ``Im2Contact.from_pretrained()`` loads.
DEFAULT_PRETRAINED = "im2contact_small"


def default_weights_path(name: str = DEFAULT_PRETRAINED) -> Path:
    """Path of a shipped checkpoint (:data:`PRETRAINED`; may not exist)."""
    if name not in PRETRAINED:
        raise ValueError(f"unknown shipped weights {name!r}; choose from {list(PRETRAINED)}")
    return Path(str(importlib.resources.files("perception").joinpath("weights", PRETRAINED[name])))


@dataclass
class Contacts:
    """Discrete contacts of one frame (NMS peaks of the probability map).

    Attributes
    ----------
    uv : (N, 2) float64
        Peak pixels ``(u, v)``, by descending score.
    scores : (N,) float64
        Contact probability at each peak.
    depth : (N,) float64 or None
        Depth image value at each peak, metres (0 = no return); None without a depth image.
    points_cam : (N, 3) float64 or None
        Back-projected peaks in the camera frame (OpenCV), metres; given ``K``. Rows are NaN
        where the depth at the peak is 0 (no return).
    points_world : (N, 3) float64 or None
        The same in the world frame; given ``K`` and ``T_cam_world``.
    """

    uv: np.ndarray
    scores: np.ndarray
    depth: np.ndarray | None = None
    points_cam: np.ndarray | None = None
    points_world: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.uv.shape[0])


def _check_K_T(K: Any, T_cam_world: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
    if T_cam_world is not None and K is None:
        raise ValueError("T_cam_world was given without K; back-projection needs the intrinsics K")
    Km = Tm = None
    if K is not None:
        Km = np.asarray(K, dtype=np.float64)
        if Km.shape != (3, 3) or not np.all(np.isfinite(Km)) or Km[0, 0] == 0 or Km[1, 1] == 0:
            raise ValueError(f"K must be a finite 3x3 intrinsics matrix, got {np.asarray(K)!r}")
    if T_cam_world is not None:
        Tm = np.asarray(T_cam_world, dtype=np.float64)
        if Tm.shape != (4, 4) or not np.all(np.isfinite(Tm)):
            raise ValueError(f"T_cam_world must be a finite 4x4 matrix, got shape {Tm.shape}")
    return Km, Tm


def contacts_from_prob(
    prob: np.ndarray,
    depth: np.ndarray | None = None,
    K: np.ndarray | None = None,
    T_cam_world: np.ndarray | None = None,
    metrics_config: MetricsConfig | None = None,
) -> Contacts:
    """NMS peaks of one ``(H, W)`` probability map, back-projected with ``depth`` when given.

    The peak ``(u, v)`` (integer pixel) is back-projected with the depth image value at
    ``depth[v, u]``: ``p_cam = z * K^-1 [u, v, 1]^T``, ``p_world = R^T (p_cam - t)`` for
    ``T_cam_world = [R | t]``. A peak on a no-return pixel (depth 0) gets NaN coordinates.
    """
    c = metrics_config or MetricsConfig()
    uv, scores = nms(np.asarray(prob), c.nms_threshold, c.nms_radius_px, c.max_peaks)
    Km, Tm = _check_K_T(K, T_cam_world)
    out = Contacts(uv=uv, scores=scores)
    if depth is None:
        if Km is not None:
            raise ValueError("back-projection with K needs the depth image")
        return out
    d = np.asarray(depth)
    if d.shape != np.asarray(prob).shape:
        raise ValueError(f"depth shape {d.shape} differs from the probability map's {prob.shape}")
    vi = uv[:, 1].astype(np.int64)
    ui = uv[:, 0].astype(np.int64)
    z = d[vi, ui].astype(np.float64)
    out.depth = z
    if Km is None:
        return out
    homog = np.column_stack([uv, np.ones(len(uv))])
    rays = homog @ np.linalg.inv(Km).T
    zz = np.where(z > 0, z, np.nan)
    pc = rays * zz[:, None]
    out.points_cam = pc
    if Tm is not None:
        R, t = Tm[:3, :3], Tm[:3, 3]
        out.points_world = (pc - t) @ np.linalg.inv(R).T
    return out


def _cut(x: np.ndarray, windows: np.ndarray, crop_size: Sequence[int]) -> np.ndarray:
    """``(B, C, h, w)`` windows ``(B, 2)`` (top, left) of a ``(B, C, H, W)`` array."""
    h, w = crop_size
    return np.stack([x[i, :, t : t + h, c : c + w] for i, (t, c) in enumerate(windows.tolist())])


def _ref_key(ref: np.ndarray, uv: np.ndarray | None) -> bytes:
    """Content key of one object reference (and the pixel it is cropped at)."""
    h = hashlib.sha1(usedforsecurity=False)
    h.update(f"{ref.dtype.str}{ref.shape}".encode())
    h.update(b"" if uv is None else uv.tobytes())
    h.update(np.ascontiguousarray(ref).data)
    return h.digest()


def cpu_has_bf16_units() -> bool:
    """Whether this CPU computes bfloat16 natively (AMX tiles or AVX512-BF16), so that
    ``bf16=True`` pays off; without them oneDNN emulates it, several times slower than
    float32. False where torch cannot tell."""
    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in checks)


class Im2Contact:
    """A trained im2contact model with its input preprocessing.

    Parameters
    ----------
    model : Im2ContactNet
        Trained network. With ``fuse`` (default) the predictor runs an eval-mode copy with
        BatchNorm folded into the convolutions (:meth:`Im2ContactNet.fused_for_inference`;
        same outputs, ~20-30 % faster at batch 1 on a CPU); otherwise the network itself,
        moved to ``device`` and set to eval mode; channels-last unless ``channels_last`` is
        False.
    normalization : Normalization
        The input normalization it was trained with.
    device : str or torch.device
        Where to run (default CPU).
    threads : int, optional
        ``torch.set_num_threads(threads)`` (process-wide!) when given.
    bf16 : bool
        Run under ``torch.autocast(dtype=torch.bfloat16)`` (channels-last whatever
        ``channels_last`` says). Off by default: predictions differ from float32 by up to a
        few 1e-3 in probability.
    channels_last : bool
        Run the network in channels-last memory format, as training does: in float32 the
        same outputs (to within 1e-6) about 14 % faster at batch 1 on one thread of an AVX2
        CPU (interleaved calls of the two). With ``fuse=False`` the given network itself is
        converted.
    flow_source : str or FlowSource, optional
        Used to compute flow from ``prev_depth`` when a flow model gets no ``flow``; a name for
        :func:`perception.flow.make_flow`. Defaults to the one recorded in the checkpoint
        (``"dis_depth"``).
    metrics_config : MetricsConfig, optional
        NMS parameters of :meth:`contacts`; defaults to the paper's.
    train_info : dict, optional
        The checkpoint's training information (kept as ``self.train_info``).
    fuse : bool
        Fold BatchNorm into the convolutions (see ``model``).
    flow_margin : int or None
        Crop models read flow only inside the crop window, so flow from ``prev_depth`` is
        computed on the window grown by this many pixels on each side (DIS on 138 x 158
        instead of 240 x 320: ~2 ms less per frame here); and only the crop is kept. The
        margin gives DIS the context it has on full frames (training data): on 900 held-out
        frames the F1 of the shipped model is the same (see the README). None: full frames.
    """

    def __init__(
        self,
        model: Im2ContactNet,
        normalization: Normalization,
        *,
        device: str | torch.device = "cpu",
        threads: int | None = None,
        bf16: bool = False,
        flow_source: str | FlowSource | None = None,
        metrics_config: MetricsConfig | None = None,
        train_info: dict[str, Any] | None = None,
        obj_ref_cache_size: int = 16,
        fuse: bool = True,
        flow_margin: int | None = 24,
        channels_last: bool = True,
    ) -> None:
        if threads:
            torch.set_num_threads(int(threads))
        self.device = torch.device(device)
        self.bf16 = bool(bf16)
        model = model.to(self.device).eval()
        self.model = model.fused_for_inference() if fuse else model
        if self.bf16 or channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.normalization = normalization
        self.train_info = dict(train_info or {})
        self.metrics_config = metrics_config or MetricsConfig()
        if flow_source is None:
            flow_source = self.train_info.get("flow_source", "dis_depth")
        self._flow_spec = flow_source
        self._flow: FlowSource | None = None if isinstance(flow_source, str) else flow_source
        self._cache: OrderedDict[bytes, torch.Tensor] = OrderedDict()
        self._cache_size = int(obj_ref_cache_size)
        # Batch slot -> (a copy of the reference last seen there, its pixel, its key).
        self._recent_refs: dict[int, tuple[np.ndarray, np.ndarray | None, bytes]] = {}
        if flow_margin is not None and int(flow_margin) < 0:
            raise ValueError(f"flow_margin must be None or >= 0, got {flow_margin}")
        self.flow_margin = None if flow_margin is None else int(flow_margin)

    # ----------------------------------------------------------------------- construction

    @classmethod
    def from_pretrained(
        cls,
        path: str | os.PathLike | Checkpoint | None = None,
        *,
        device: str | torch.device = "cpu",
        threads: int | None = None,
        bf16: bool = False,
        flow_source: str | FlowSource | None = None,
        metrics_config: MetricsConfig | None = None,
        **kwargs: Any,
    ) -> Im2Contact:
        """Load a checkpoint (:func:`perception.checkpoint.load_checkpoint`).

        ``path=None`` loads the shipped ``perception/weights/im2contact_small.pt``; a name of
        :data:`PRETRAINED` (``"im2contact_small_tof"``) another shipped checkpoint. Other
        keyword arguments (``fuse``, ``flow_margin``, ``obj_ref_cache_size``) go to the
        constructor.

        Raises
        ------
        FileNotFoundError
            No such file (for the shipped weights: with how to create them).
        perception.checkpoint.CheckpointError
            The file is not a compatible checkpoint.
        """
        if isinstance(path, Checkpoint):
            ckpt = path
        else:
            if path is None or (isinstance(path, str) and path in PRETRAINED):
                p = default_weights_path(path or DEFAULT_PRETRAINED)
                if not p.is_file():
                    raise FileNotFoundError(
                        f"the shipped im2contact weights are missing ({p}); create them with "
                        "`python -m perception.pretrain` (generates a small dataset and trains "
                        "the model, ~45 min on a 2-core CPU), or pass the path of a checkpoint"
                    )
            else:
                p = Path(path)
                if not p.is_file() and p.suffix == "" and len(p.parts) == 1:
                    raise FileNotFoundError(
                        f"{str(path)!r} is neither a checkpoint file nor a shipped model; "
                        f"shipped: {', '.join(PRETRAINED)}"
                    )
            ckpt = load_checkpoint(p)
        return cls(
            ckpt.build_model(),
            ckpt.normalization,
            device=device,
            threads=threads,
            bf16=bf16,
            flow_source=flow_source,
            metrics_config=metrics_config,
            train_info=ckpt.train_info,
            **kwargs,
        )

    # -------------------------------------------------------------------------- properties

    @property
    def config(self):
        """The model's :class:`~perception.model.ModelConfig`."""
        return self.model.config

    @property
    def image_size(self) -> tuple[int, int]:
        """``(H, W)`` the model expects."""
        return tuple(self.model.config.image_size)

    @property
    def required_inputs(self) -> list[str]:
        """Inputs :meth:`predict` needs for this model besides ``depth``."""
        cfg = self.model.config
        req = []
        if cfg.crop:
            req.append("ee_uv")
        if cfg.flow:
            req.append("flow (or prev_depth)")
        if cfg.obj_ref:
            req.append("obj_ref + obj_ref_ee_uv")
        return req

    def __repr__(self) -> str:
        return (
            f"Im2Contact(model={self.config.name!r}, image_size={self.image_size}, "
            f"device={str(self.device)!r}, bf16={self.bf16})"
        )

    # ---------------------------------------------------------------------- validation

    def _image(
        self, name: str, x: Any, batched: bool | None, *, depth_like: bool
    ) -> tuple[np.ndarray, bool]:
        """(B, H, W) float32 array of a depth-like input, and whether the input was batched."""
        arr = self._array(name, x)
        H, W = self.image_size
        if arr.ndim not in (2, 3):
            raise ValueError(
                f"{name} must be (H, W) or (B, H, W) with (H, W) = {(H, W)}, got shape {arr.shape}"
            )
        if tuple(arr.shape[-2:]) != (H, W):
            raise ValueError(
                f"{name} has image size {tuple(arr.shape[-2:])} but the model expects "
                f"image_size {(H, W)} (rows, cols)"
            )
        self._finite(name, arr)
        if depth_like and np.any(arr < 0):
            raise ValueError(f"{name} has negative values; depth is metres >= 0 (0 = no return)")
        is_batch = arr.ndim == 3
        if batched is not None and is_batch != batched:
            raise ValueError(
                f"{name} is {'batched' if is_batch else 'a single frame'} but depth is "
                f"{'batched' if batched else 'a single frame'}"
            )
        return (arr if is_batch else arr[None]).astype(np.float32, copy=False), is_batch

    @staticmethod
    def _array(name: str, x: Any) -> np.ndarray:
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
        if not isinstance(x, np.ndarray):
            raise ValueError(f"{name} must be a numpy array, got {type(x).__name__}")
        if not np.issubdtype(x.dtype, np.floating):
            hint = (
                " (depth must be float metres; e.g. depth_mm.astype(np.float32) / 1000)"
                if "depth" in name or "obj_ref" == name
                else ""
            )
            raise ValueError(f"{name} must be a floating-point array, got dtype {x.dtype}{hint}")
        return x

    @staticmethod
    def _finite(name: str, arr: np.ndarray) -> None:
        if not np.all(np.isfinite(arr)):
            bad = "NaN" if np.isnan(arr).any() else "inf"
            raise ValueError(f"{name} contains {bad} values; use 0.0 for pixels without a return")

    @staticmethod
    def _uv(name: str, x: Any, B: int, batched: bool) -> np.ndarray:
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
        arr = np.asarray(x)
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"{name} must be numeric pixels (u, v), got dtype {arr.dtype}")
        arr = arr.astype(np.float32)
        want = (B, 2) if batched else (2,)
        if batched and arr.shape == (2,):
            arr = np.broadcast_to(arr, (B, 2))
        if arr.shape != want:
            raise ValueError(f"{name} must have shape {want} (u, v pixels), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite, got {arr.tolist()}")
        return arr.reshape(B, 2)

    def _flow_array(self, x: Any, B: int, batched: bool) -> np.ndarray:
        arr = self._array("flow", x)
        H, W = self.image_size
        a = arr if batched else arr[None]
        if a.ndim == 4 and a.shape[1:] == (2, H, W):
            out = a
        elif a.ndim == 4 and a.shape[1:] == (H, W, 2):
            out = np.moveaxis(a, 3, 1)
        else:
            want = "(B, H, W, 2) or (B, 2, H, W)" if batched else "(H, W, 2) or (2, H, W)"
            raise ValueError(f"flow must be {want} with (H, W) = {(H, W)}, got shape {arr.shape}")
        if out.shape[0] != B:
            raise ValueError(f"flow has batch size {out.shape[0]}, depth has {B}")
        self._finite("flow", out)
        return out.astype(np.float32, copy=False)

    def _flow_from_prev(
        self, prev: np.ndarray, curr: np.ndarray, windows: np.ndarray | None = None
    ) -> np.ndarray:
        """Flow ``(B, 2, H, W)`` from ``prev`` to ``curr``; with crop ``windows`` ``(B, 2)``,
        only inside them: ``(B, 2, *crop_size)``."""
        if self._flow is None:
            kw = {}
            preset = self.train_info.get("flow_preset")
            if preset and str(self._flow_spec).startswith("dis"):
                kw["preset"] = preset
            self._flow = make_flow(self._flow_spec, **kw)
        if getattr(self._flow, "input_kind", "depth") != "depth":
            raise ValueError(
                f"the flow source {self._flow!r} works on {self._flow.input_kind} images; pass "
                "flow= computed from them instead of prev_depth="
            )
        if windows is None or self.flow_margin is None:
            flows = [self._flow(p, c) for p, c in zip(prev, curr, strict=True)]  # (H, W, 2)
            out = np.stack([np.moveaxis(f, 2, 0) for f in flows]).astype(np.float32)
            return out if windows is None else _cut(out, windows, self.model.config.crop_size)
        H, W = prev.shape[1:]
        h, w = self.model.config.crop_size
        m = self.flow_margin
        out = np.empty((prev.shape[0], 2, h, w), np.float32)
        for i, ((top, left), p, c) in enumerate(zip(windows.tolist(), prev, curr, strict=True)):
            r0, r1 = max(top - m, 0), min(top + h + m, H)
            c0, c1 = max(left - m, 0), min(left + w + m, W)
            f = self._flow(
                np.ascontiguousarray(p[r0:r1, c0:c1]), np.ascontiguousarray(c[r0:r1, c0:c1])
            )
            f = f[top - r0 : top - r0 + h, left - c0 : left - c0 + w]
            out[i] = np.moveaxis(f, 2, 0)
        return out

    # -------------------------------------------------------------------------- obj_ref

    def _obj_ref_features(
        self, obj_ref: Any, obj_ref_ee_uv: Any, B: int, batched: bool
    ) -> torch.Tensor:
        cfg = self.model.config
        arr = self._array("obj_ref", obj_ref)
        full = tuple(cfg.image_size)
        crop = tuple(cfg.obj_ref_size)
        size = tuple(arr.shape[-2:])
        if arr.ndim not in (2, 3) or size not in (full, crop):
            raise ValueError(
                f"obj_ref must be the full-frame {full} reference depth (with obj_ref_ee_uv) or a "
                f"cut {crop} crop, as (H, W) or (B, H, W); got shape {arr.shape}"
            )
        ref_batched = arr.ndim == 3
        a = arr if ref_batched else arr[None]
        if a.shape[0] not in (1, B):
            raise ValueError(f"obj_ref has batch size {a.shape[0]}, depth has {B}")
        uv = None
        if size == full and not (size == crop and obj_ref_ee_uv is None):
            if obj_ref_ee_uv is None:
                raise ValueError(
                    "obj_ref_ee_uv is required with a full-frame obj_ref: the end-effector pixel "
                    "(u, v) when the reference was taken, to crop it like in training"
                )
            uv = self._uv("obj_ref_ee_uv", obj_ref_ee_uv, a.shape[0], ref_batched)
        # Keyed by the raw input: the same reference on every frame of an episode then skips
        # its checks, crop and normalization (~0.7 ms a frame) as well as the encoder.
        keys = [self._ref_key_of(i, a[i], None if uv is None else uv[i]) for i in range(a.shape[0])]
        missing: dict[bytes, int] = {}  # key -> first sample with it
        for i, key in enumerate(keys):
            if key in self._cache:
                self._cache.move_to_end(key)
            else:
                missing.setdefault(key, i)
        todo = list(missing.values())
        if todo:
            new = a[todo]
            self._finite("obj_ref", new)
            if np.any(new < 0):
                raise ValueError(
                    "obj_ref has negative values; depth is metres >= 0 (0 = no return)"
                )
            t = torch.from_numpy(np.ascontiguousarray(new, dtype=np.float32))[:, None]
            if uv is not None:
                t = crop_obj_ref(t, torch.from_numpy(uv[todo]), cfg)
            t = self.normalization.depth(t).contiguous().to(self.device)
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
                enc = self.model.encode_obj_ref(t)
            for j, i in enumerate(todo):
                self._cache[keys[i]] = enc[j : j + 1]
        out = torch.cat([self._cache[key] for key in keys], dim=0)
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return out.expand(B, -1, -1, -1) if out.shape[0] == 1 and B > 1 else out

    def _ref_key_of(self, slot: int, ref: np.ndarray, uv: np.ndarray | None) -> bytes:
        """:func:`_ref_key`, skipped when batch slot ``slot`` saw this very content last.

        Comparing with the copy kept of the last reference costs ~0.01-0.02 ms where hashing
        a 240x320 one costs ~0.35 ms, and an episode passes the same reference on every frame.
        A NaN never compares equal, so a reference holding one is hashed (and rejected).
        """
        seen = self._recent_refs.get(slot)
        if (
            seen is not None
            and seen[0].dtype == ref.dtype
            and seen[0].shape == ref.shape
            and (seen[1] is None) == (uv is None)
            and (uv is None or np.array_equal(seen[1], uv))
            and np.array_equal(seen[0], ref)
        ):
            return seen[2]
        key = _ref_key(ref, uv)
        self._recent_refs[slot] = (ref.copy(), None if uv is None else uv.copy(), key)
        return key

    def clear_cache(self) -> None:
        """Forget cached object-reference encodings."""
        self._cache.clear()
        self._recent_refs.clear()

    # ---------------------------------------------------------------------------- predict

    @torch.inference_mode()
    def predict(
        self,
        depth: np.ndarray,
        ee_uv: Sequence[float] | np.ndarray | None = None,
        flow: np.ndarray | None = None,
        obj_ref: np.ndarray | None = None,
        obj_ref_ee_uv: Sequence[float] | np.ndarray | None = None,
        prev_depth: np.ndarray | None = None,
    ) -> np.ndarray:
        """Full-frame contact probability map(s).

        Parameters
        ----------
        depth : (H, W) or (B, H, W) float array
            Depth in metres, 0 = no return; ``(H, W) = self.image_size``.
        ee_uv : (2,) or (B, 2)
            End-effector pixel ``(u, v)``; required by crop models.
        flow : (H, W, 2) / (2, H, W), or batched with a leading B
            Optical flow ``(du, dv)`` in pixels from the previous frame; for flow models,
            computed from ``prev_depth`` with the configured flow source when omitted.
        obj_ref : (H, W) or (B, H, W) float array
            Object reference: the full-frame depth of only the robot and the held object (0
            elsewhere) at the start of the episode; a single one is shared by a batch. An
            already cut ``obj_ref_size`` crop is accepted too. Required by obj-ref models.
        obj_ref_ee_uv : (2,) or (B, 2)
            End-effector pixel at the time of the reference (to crop a full-frame obj_ref).
        prev_depth : like ``depth``
            Previous frame, to compute ``flow`` when it is not given.

        Returns
        -------
        numpy.ndarray
            ``(H, W)`` float32 probabilities in [0, 1] for a single frame, ``(B, H, W)`` for a
            batch; exactly 0 outside the crop of crop models.

        Raises
        ------
        ValueError
            A required input is missing, or an input has the wrong size, dtype or shape, or
            contains NaN/inf.
        """
        cfg = self.model.config
        if depth is None:
            raise ValueError("depth is required")
        d, batched = self._image("depth", depth, None, depth_like=True)
        B = d.shape[0]
        windows = None
        if cfg.crop:
            if ee_uv is None:
                raise ValueError(
                    f"the {cfg.name!r} model crops around the end effector: ee_uv (u, v) is required"
                )
            uv = self._uv("ee_uv", ee_uv, B, batched)
            # Cut here, in numpy, rather than in the network: normalizing and indexing the
            # crop instead of the frame costs a fifth as much at batch 1.
            windows = np.array(
                [crop_window(p, self.image_size, cfg.crop_size) for p in uv], np.int64
            ).reshape(B, 2)
        fl = None
        if cfg.flow:
            if flow is not None:
                fl = self._flow_array(flow, B, batched)
                if windows is not None:
                    fl = _cut(fl, windows, cfg.crop_size)
            elif prev_depth is not None:
                prev, _ = self._image("prev_depth", prev_depth, batched, depth_like=True)
                fl = self._flow_from_prev(prev, d, windows)
            else:
                raise ValueError(
                    f"the {cfg.name!r} model needs optical flow: pass flow= or prev_depth= "
                    "(for the first frame of an episode pass prev_depth=depth, i.e. zero motion)"
                )
            fl = torch.from_numpy(fl)
        feats = None
        if cfg.obj_ref:
            if obj_ref is None:
                raise ValueError(
                    f"the {cfg.name!r} model needs the object reference: pass obj_ref= (full-frame "
                    "reference depth) and obj_ref_ee_uv="
                )
            feats = self._obj_ref_features(obj_ref, obj_ref_ee_uv, B, batched)
        d = d[:, None] if windows is None else _cut(d[:, None], windows, cfg.crop_size)
        inputs = model_inputs(
            cfg,
            self.normalization,
            torch.from_numpy(d).to(self.device),
            flow=fl.to(self.device) if fl is not None else None,
            windows=None if windows is None else torch.from_numpy(windows).to(self.device),
        )
        prob = full_frame_probs(
            self.model,
            inputs,
            obj_ref_features=feats,
            autocast_dtype=torch.bfloat16 if self.bf16 else None,
        )
        out = prob.cpu().numpy().astype(np.float32, copy=False)
        return out if batched else out[0]

    __call__ = predict

    def contacts(
        self,
        depth: np.ndarray,
        ee_uv: Sequence[float] | np.ndarray | None = None,
        flow: np.ndarray | None = None,
        obj_ref: np.ndarray | None = None,
        obj_ref_ee_uv: Sequence[float] | np.ndarray | None = None,
        prev_depth: np.ndarray | None = None,
        *,
        K: np.ndarray | None = None,
        T_cam_world: np.ndarray | None = None,
    ) -> Contacts | list[Contacts]:
        """Discrete contacts: NMS peaks of :meth:`predict`'s map, optionally back-projected.

        Same inputs as :meth:`predict`, plus the camera intrinsics ``K`` (3x3) and extrinsics
        ``T_cam_world`` (4x4, world -> camera). With ``K``, peaks are back-projected with the
        depth at the peak pixel into ``points_cam``; with ``T_cam_world`` too, into
        ``points_world`` (see :func:`contacts_from_prob`). NMS uses ``self.metrics_config``
        (the paper's threshold 0.01, radius 5 px, at most 15 peaks).

        Returns
        -------
        Contacts, or a list of them for a batch.
        """
        _check_K_T(K, T_cam_world)  # fail before running the network
        prob = self.predict(depth, ee_uv, flow, obj_ref, obj_ref_ee_uv, prev_depth)
        d = np.asarray(depth.detach().cpu().numpy() if isinstance(depth, torch.Tensor) else depth)
        if prob.ndim == 2:
            return contacts_from_prob(prob, d, K, T_cam_world, self.metrics_config)
        return [
            contacts_from_prob(p, di, K, T_cam_world, self.metrics_config)
            for p, di in zip(prob, d, strict=True)
        ]
