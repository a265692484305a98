"""Training of im2contact and its ablations (paper §3.3 "Implementation Details", §4).

:func:`train` fits an :class:`~perception.model.Im2ContactNet` with pixel-wise binary cross
entropy (``BCEWithLogits``) against the Gaussian-blurred contact maps of a
:class:`perception.data.ContactFrameDataset`:

* crop models compute the loss on the crop region only (``forward_crop`` + ``gather_crops`` of
  the target); outside the crop the prediction is 0 by construction, so this is both exact in
  what it trains and several times cheaper than the full-frame loss;
* held-out episodes are evaluated after every epoch with the paper's metrics
  (:class:`~perception.metrics.ContactMetrics`: NMS, Hungarian matching, pooled P/R/F1, average
  true-positive distance) on the full-frame probability map;
* training stops early when the validation F1 has not improved for ``patience`` epochs; the
  best checkpoint (:mod:`perception.checkpoint`), the latest epoch's (``last.pt``) and
  ``metrics.json`` are written to ``out_dir``; TensorBoard scalars go to ``log_dir``.

The input :class:`~perception.checkpoint.Normalization` is computed from a seeded sample of
training frames and stored in the checkpoint.

Data-parallel training: launched by ``torchrun``, :func:`train` joins the process group
(:mod:`perception.distributed`; nccl on CUDA, gloo on CPU), wraps the model in
``DistributedDataParallel`` and gives every rank its part of the training frames through a
``DistributedSampler`` (``set_epoch`` every epoch); ``batch_size`` is per process, so the
global batch is ``batch_size * world_size``. The reported train loss is averaged over all
ranks; validation runs on rank 0 only, on the full validation set (so its metrics are exactly
those a single process would compute for the same weights), and its result -- and with it
the early-stopping decision -- is broadcast to every rank. Only rank 0 writes the checkpoint,
``metrics.json`` and TensorBoard logs, and only rank 0 verifies the data's checksums.

Command line (a thin wrapper; :mod:`perception.pretrain` is the usual entry point)::

    python -m perception.train --data DIR --model im2contact --epochs 10 --out-dir runs/x
    torchrun --nproc_per_node 4 -m perception.train --data DIR --device cuda --out-dir runs/x
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

if __name__ == "__main__":
    # Must precede the first `import torch`: OpenMP threads that spin while waiting make
    # training several times slower on a CPU shared with other jobs (measured 6-10x on 2 busy
    # cores); passive waiting costs next to nothing on an idle machine.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from torch.utils.data import (  # noqa: E402
    ConcatDataset,
    DataLoader,
    Dataset,
    RandomSampler,
    Sampler,
    Subset,
)
from tqdm.auto import tqdm  # noqa: E402

import contact_gym  # noqa: E402
from contact_gym.config_checks import check_values  # noqa: E402
from perception import distributed as pdist  # noqa: E402
from perception.atomic import atomic_open  # noqa: E402
from perception.calibrate import DEFAULT_OFFSETS, NetworkOutputs, fit_output_offset  # noqa: E402
from perception.checkpoint import (  # noqa: E402
    Checkpoint,
    Normalization,
    load_checkpoint,
    model_inputs,
    save_checkpoint,
)
from perception.metrics import ContactMetrics, MetricsConfig, nms  # noqa: E402
from perception.model import (  # noqa: E402
    ABLATIONS,
    Im2ContactNet,
    ModelConfig,
    count_parameters,
    gather_crops,
    paste,
)

__all__ = [
    "TrainConfig",
    "train",
    "evaluate",
    "train_one_epoch",
    "make_loader",
    "resolve_model_config",
    "fit_normalization",
    "split_ids",
    "main",
]

log = logging.getLogger(__name__)


SELECT_BY = ("f1", "calibrated_f1")


@dataclass
class TrainConfig:
    """Settings of :func:`train`.

    Attributes
    ----------
    data : str or None
        Root folder of a generated dataset (``manifest.json`` + HDF5 shards). May be None only
        when ``train()`` is given datasets directly.
    model : str, ModelConfig or dict
        A Table-1 name from :data:`perception.model.ABLATIONS` (or any name
        :meth:`ModelConfig.from_name` accepts), a :class:`ModelConfig`, or a
        ``ModelConfig.to_dict()`` dict. For a name, ``image_size`` is taken from the data.
    model_overrides : dict
        Extra :class:`ModelConfig` fields for a name, e.g. ``{"base_channels": 8}``.
    epochs : int
        Maximum number of epochs.
    batch_size : int
        Training batch size (frames).
    eval_batch_size : int or None
        Validation batch size; defaults to ``2 * batch_size``.
    lr : float
        AdamW learning rate.
    weight_decay : float
        AdamW weight decay.
    lr_schedule : str
        ``"cosine"`` (per-step cosine decay to 5 % of ``lr`` over ``epochs``, after a short
        linear warm-up) or ``"constant"``.
    grad_clip : float or None
        Clip the global gradient norm to this (None: no clipping).
    heatmap_sigma : float
        Gaussian blur (pixels) of the binary contact map that gives the training target
        (passed to the dataset). Keep it below ~1.6 px with the paper's NMS (threshold 0.01,
        radius 5 px): a peak-1 Gaussian stays above 0.01 out to ``3.03 * sigma``, and beyond
        the 5 px radius its tail becomes extra peaks, so even a network that reproduced a
        sigma = 2 target exactly would score precision 0.17, F1 0.29 on held-out frames
        (1.25 px: F1 1.0; measured in ``tests/test_train.py``).
    pos_weight : float
        ``pos_weight`` of ``BCEWithLogits``: weight of the positive (contact) part of each
        pixel's loss; 1.0 is plain BCE as in the paper, > 1 counters the sparsity of contacts.
    patience : int
        Early stopping: stop after this many epochs without an improvement of the validation
        F1 named by ``select_by`` of more than ``min_delta`` (an equal F1 with a lower
        validation loss also counts as an improvement); 0 disables early stopping. The best
        epoch by the same rule is saved.
    min_delta : float
        Minimum F1 improvement that counts.
    select_by : str
        Which validation F1 early stopping and the best checkpoint follow: ``"f1"`` (the
        paper's metric at the fixed NMS threshold 0.01) or ``"calibrated_f1"`` (the best F1
        over the logit offsets ``calibration_offsets``, i.e. with the threshold moved to the
        epoch's best operating point; :mod:`perception.calibrate`). Where the fixed threshold
        falls swings from epoch to epoch, so the fixed-threshold F1 can prefer an early epoch
        whose best operating point is far worse (measured: epoch 1 of the shipped recipe on
        1 mm contact labels, calibrated F1 0.29, over epoch 5, 0.42). The saved weights are
        not shifted: calibrate them on episodes of their own before scoring.
    calibration_offsets : tuple of float
        Logit offsets tried for ``"calibrated_f1"``.
    val_fraction : float
        Fraction of the episodes held out for validation (whole episodes).
    split_seed : int
        Seed of the train/val episode split (kept fixed across training seeds so that every run
        of an ablation sees the same held-out episodes).
    episodes : list of int or None
        Restrict training + validation to these episodes (e.g. to keep a test set apart);
        None: all episodes of the dataset.
    val_episodes : list of int or None
        Hold out exactly these episodes for validation (``val_fraction`` is then unused) and
        train on the others (of ``episodes``, or of the whole dataset). Keeps the held-out
        episodes fixed when a dataset grows or a smaller subset is trained, so models trained
        on different amounts of data are scored on the same frames. None: the seeded split.
    seed : int
        Seed of the weights' init, the shuffling and the frame sub-sampling.
    num_workers : int
        DataLoader worker processes (0: load in the main process).
    threads : int or None
        ``torch.set_num_threads`` during the run, restored afterwards (None: leave as is). On a
        machine shared with other jobs, fewer threads than cores can be much faster (OpenMP
        threads waiting on each other).
    bf16 : bool
        Run forward passes under ``torch.autocast(dtype=torch.bfloat16)`` (faster on CPUs
        with AVX512-BF16/AMX; the loss is computed in float32).
    channels_last : bool
        Use the channels-last memory format for the model (faster convolutions on CPU).
    max_train_frames, max_val_frames : int or None
        Use at most this many (seeded random) frames, the same ones every epoch, for quick
        runs.
    train_frames_per_epoch : int or None
        Draw this many training frames anew each epoch (seeded, without replacement within an
        epoch), so that short epochs (frequent validation) still see all the data over the
        run; None: every epoch is a pass over the whole training set. Not under torchrun.
    cache_crops : bool
        Crop models: read every frame once and keep only the end-effector crops in memory
        (:class:`perception.cache.CropCache`, ~80 kB a frame for 90 x 110), instead of
        decompressing full frames from the shards every epoch. Full-frame models ignore it.
    depth_noise : str or None
        Train on noisy depth: a :class:`contact_gym.noise.DepthNoise` preset (``"tof"``,
        ``"mild"``) applied with fresh draws to the depth and object-reference inputs of a
        ``depth_noise_prob`` share of the training frames (:mod:`perception.augment`); None
        (default): clean depth, as in the paper. Validation stays clean.
    depth_noise_prob : float
        Share of training frames that get depth noise, in [0, 1].
    norm_frames : int
        Number of training frames sampled to compute the input normalization.
    out_dir : str
        Folder for the best checkpoint and ``metrics.json``.
    checkpoint_name, metrics_name : str
        File names inside ``out_dir``.
    last_checkpoint_name : str or None
        Also write the latest epoch's weights to this file in ``out_dir`` after every epoch
        (None: do not). Early stopping keeps the best validation F1 at the fixed NMS
        threshold, a noisy signal; the last weights let a run be calibrated
        (:mod:`perception.calibrate`) or compared after the fact.
    log_dir : str or None
        TensorBoard folder; defaults to ``out_dir/tb``.
    flow_source : str
        Name of the flow source (:func:`perception.flow.make_flow`) the data's flow was computed
        with, recorded in the checkpoint so that the predictor computes flow the same way; used
        only when the data's manifest does not say (its ``config["flow"]`` wins).
    progress : bool
        Show tqdm progress bars.
    init_checkpoint : str or None
        Fine-tune: start from this checkpoint's weights, with its architecture and input
        normalization (``model`` and ``model_overrides`` must then be left at their
        defaults), e.g. the shipped model on a task env's frames (``perception.generate
        --task``). The checkpoint's record of what it trained and was calibrated on is kept
        as ``train_info["init"]``, so evaluations still refuse its episodes. None: train
        from scratch.
    mix : list of (str, list of int or None)
        More training data: ``(dataset root, episode ids or None for all)`` pairs whose
        frames join the training set of ``data`` (validation stays on ``data``), e.g. the
        ContactPanda-v0 frames a model was trained on while it is fine-tuned on a task's,
        so that it keeps what it learnt there. They must be recorded with the same flow
        kind and image size as ``data`` and labelled with the same contact tolerance;
        recorded as ``train_info["mix"]``, so evaluations refuse these episodes too.
    """

    data: str | None = None
    model: Any = "im2contact"
    model_overrides: dict[str, Any] = field(default_factory=dict)
    epochs: int = 20
    batch_size: int = 16
    eval_batch_size: int | None = None
    lr: float = 1e-3
    weight_decay: float = 1e-4
    lr_schedule: str = "cosine"
    grad_clip: float | None = 5.0
    heatmap_sigma: float = 1.25
    pos_weight: float = 1.0
    patience: int = 5
    min_delta: float = 0.0
    select_by: str = "f1"
    calibration_offsets: tuple[float, ...] = DEFAULT_OFFSETS
    val_fraction: float = 0.1
    split_seed: int = 0
    episodes: list[int] | None = None
    val_episodes: list[int] | None = None
    seed: int = 0
    num_workers: int = 0
    threads: int | None = None
    bf16: bool = False
    init_checkpoint: str | None = None
    mix: list[tuple[str, list[int] | None]] = field(default_factory=list)
    channels_last: bool = True
    max_train_frames: int | None = None
    max_val_frames: int | None = None
    train_frames_per_epoch: int | None = None
    cache_crops: bool = True
    depth_noise: str | None = None
    depth_noise_prob: float = 0.5
    norm_frames: int = 64
    out_dir: str = "runs/im2contact"
    checkpoint_name: str = "best.pt"
    metrics_name: str = "metrics.json"
    last_checkpoint_name: str | None = "last.pt"
    log_dir: str | None = None
    flow_source: str = "dis_depth"
    progress: bool = True

    def __post_init__(self) -> None:
        check_values(self, positive=("grad_clip",), at_least_zero=("min_delta",))
        for key in ("epochs", "batch_size", "norm_frames"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TrainConfig.{key} must be a positive int, got {v!r}")
        if self.eval_batch_size is not None and self.eval_batch_size < 1:
            raise ValueError(
                f"TrainConfig.eval_batch_size must be >= 1, got {self.eval_batch_size}"
            )
        if not (self.lr > 0 and self.weight_decay >= 0 and self.pos_weight > 0):
            raise ValueError("TrainConfig: lr and pos_weight must be > 0, weight_decay >= 0")
        if self.heatmap_sigma < 0:
            raise ValueError(f"TrainConfig.heatmap_sigma must be >= 0, got {self.heatmap_sigma}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"TrainConfig.val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.lr_schedule not in ("cosine", "constant"):
            raise ValueError(
                f"TrainConfig.lr_schedule must be 'cosine' or 'constant', got {self.lr_schedule!r}"
            )
        if self.last_checkpoint_name is not None and self.last_checkpoint_name in (
            self.checkpoint_name,
            self.metrics_name,
        ):
            raise ValueError(
                f"TrainConfig.last_checkpoint_name {self.last_checkpoint_name!r} would overwrite "
                "the best checkpoint or the metrics file"
            )
        if self.select_by not in SELECT_BY:
            raise ValueError(
                f"TrainConfig.select_by must be one of {SELECT_BY}, got {self.select_by!r}"
            )
        if self.select_by == "calibrated_f1" and (
            not self.calibration_offsets
            or not all(math.isfinite(float(b)) for b in self.calibration_offsets)
        ):
            raise ValueError(
                "TrainConfig.calibration_offsets must be finite logit offsets, got "
                f"{self.calibration_offsets!r}"
            )
        if self.patience < 0 or self.num_workers < 0:
            raise ValueError("TrainConfig.patience and num_workers must be >= 0")
        for key in ("max_train_frames", "max_val_frames", "train_frames_per_epoch"):
            v = getattr(self, key)
            if v is not None and v < 1:
                raise ValueError(f"TrainConfig.{key} must be None or >= 1, got {v}")
        if not 0.0 <= self.depth_noise_prob <= 1.0:
            raise ValueError(
                f"TrainConfig.depth_noise_prob must be in [0, 1], got {self.depth_noise_prob}"
            )
        if self.depth_noise is not None:
            from contact_gym.noise import DepthNoiseConfig

            DepthNoiseConfig.preset(self.depth_noise)  # an unknown name fails here, not later

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable dict."""
        d = asdict(self)
        if isinstance(self.model, ModelConfig):
            d["model"] = self.model.to_dict()
        return d


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def resolve_model_config(
    model: Any, image_size: Sequence[int], overrides: Mapping[str, Any] | None = None
) -> ModelConfig:
    """The :class:`ModelConfig` of ``TrainConfig.model`` for images of ``image_size`` (H, W).

    Names get ``image_size`` from the data; an explicit config must already match it.

    Raises
    ------
    ValueError
        Unknown name, or an explicit config whose ``image_size`` differs from the data's.
    """
    overrides = dict(overrides or {})
    hw = (int(image_size[0]), int(image_size[1]))
    if isinstance(model, str):
        return ModelConfig.from_name(model, **{"image_size": hw, **overrides})
    if isinstance(model, Mapping):
        model = ModelConfig.from_dict(model)
    if not isinstance(model, ModelConfig):
        raise ValueError(
            f"TrainConfig.model must be a name ({list(ABLATIONS)}), a ModelConfig or a dict, "
            f"got {type(model).__name__}"
        )
    if overrides:
        model = replace(model, **overrides)
    if tuple(model.image_size) != hw:
        raise ValueError(
            f"model image_size {model.image_size} does not match the data's image size {hw}"
        )
    return model


def split_ids(ids: Sequence[int], fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Deterministic split of episode ids into ``(rest, held_out)`` with ``round(fraction * n)``
    held out (at least 1 when ``fraction > 0`` and ``n > 1``, at most ``n - 1``).

    The same per-episode hash ranking as :func:`perception.data.split_episodes`, so that a
    dataset of exactly these episodes is split the same way with or without ``episodes=``.
    """
    from perception.data import split_episodes

    ids = sorted(int(i) for i in ids)
    rest, out = split_episodes(ids, fraction, seed)
    if not rest and len(out) > 1:  # keep one episode to train on
        rest, out = out[-1:], out[:-1]
    return rest, out


def _subsample(ds: Dataset, max_frames: int | None, seed: int) -> Dataset:
    n = len(ds)
    if max_frames is None or max_frames >= n:
        return ds
    idx = np.sort(np.random.default_rng(seed).choice(n, size=max_frames, replace=False))
    return Subset(ds, idx.tolist())


def _seed_worker(worker_id: int) -> None:
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)


def make_loader(
    dataset: Dataset,
    batch_size: int,
    *,
    shuffle: bool,
    seed: int = 0,
    num_workers: int = 0,
    sampler: Sampler | None = None,
) -> DataLoader:
    """A seeded DataLoader. Pass ``sampler`` (e.g. ``DistributedSampler``) to replace shuffling."""
    g = torch.Generator()
    g.manual_seed(seed)
    return DataLoader(
        dataset,
        batch_size=batch_size,
        shuffle=shuffle if sampler is None else False,
        sampler=sampler,
        num_workers=num_workers,
        generator=g,
        worker_init_fn=_seed_worker if num_workers else None,
        persistent_workers=num_workers > 0,
        drop_last=False,
    )


def fit_normalization(
    dataset: Dataset, frames: int, seed: int, use_flow: bool = True
) -> Normalization:
    """:meth:`Normalization.fit` on ``frames`` seeded random items of ``dataset``."""
    n = len(dataset)
    if n == 0:
        raise ValueError("cannot compute the input normalization from an empty training set")
    idx = np.sort(np.random.default_rng(seed).choice(n, size=min(frames, n), replace=False))
    items = [dataset[int(i)] for i in idx]
    flows = [it["flow"] for it in items if "flow" in it] if use_flow else []
    return Normalization.fit([it["depth"] for it in items], flows or None)


def _batch_inputs(
    batch: Mapping[str, Any], config: ModelConfig, norm: Normalization, device: torch.device
) -> dict[str, torch.Tensor | None]:
    def get(key: str) -> torch.Tensor | None:
        v = batch.get(key)
        return v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else None

    return model_inputs(
        config,
        norm,
        get("depth"),
        ee_uv=get("ee_uv"),
        flow=get("flow") if config.flow else None,
        obj_ref=get("obj_ref") if config.obj_ref else None,
        obj_ref_ee_uv=get("obj_ref_ee_uv") if config.obj_ref else None,
        windows=get("window"),
    )


def crop_logits(
    model: Im2ContactNet, inputs: Mapping[str, torch.Tensor | None], bf16: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """The network's float32 logits on its region (crop or full frame) and the windows."""
    dev = inputs["depth"].device.type
    with torch.autocast(dev, dtype=torch.bfloat16, enabled=bf16):
        logits, windows = model.forward_crop(
            inputs["depth"],
            ee_uv=inputs["ee_uv"],
            flow=inputs["flow"],
            obj_ref=inputs["obj_ref"],
            windows=inputs.get("windows"),
        )
    return logits.float(), windows


def _forward_loss(
    model: Im2ContactNet,
    inputs: Mapping[str, torch.Tensor | None],
    target: torch.Tensor,
    pos_weight: torch.Tensor,
    bf16: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """BCE on the network's region (crop or full frame); returns (loss, crop logits, windows)."""
    logits, windows = crop_logits(model, inputs, bf16)
    if model.config.crop and inputs.get("windows") is None:
        target = gather_crops(target, windows, model.config.crop_size)
    loss = F.binary_cross_entropy_with_logits(logits, target.float(), pos_weight=pos_weight)
    return loss, logits, windows


def _gt_list(batch: Mapping[str, Any]) -> list[np.ndarray]:
    gt = batch["gt_uv"].cpu().numpy()
    cnt = batch["gt_count"].cpu().numpy().reshape(-1)
    return [gt[i, : int(cnt[i])] for i in range(gt.shape[0])]


def _lr_factor(step: int, total: int, warmup: int, schedule: str) -> float:
    if schedule == "constant":
        return 1.0
    if step < warmup:
        return (step + 1) / warmup
    t = (step - warmup) / max(total - warmup, 1)
    return 0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * min(t, 1.0)))


def _json_safe(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, np.generic):
        return _json_safe(x.item())
    if isinstance(x, Mapping):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write ``obj`` as JSON atomically (non-finite floats become null)."""
    with atomic_open(path, "w") as fh:
        json.dump(_json_safe(obj), fh, indent=2, allow_nan=False)
        fh.write("\n")
    return Path(path)


# --------------------------------------------------------------------------------------------
# Epochs
# --------------------------------------------------------------------------------------------


def train_one_epoch(
    model: Im2ContactNet,
    loader: DataLoader,
    optimizer: torch.optim.Optimizer,
    norm: Normalization,
    *,
    pos_weight: float = 1.0,
    bf16: bool = False,
    grad_clip: float | None = None,
    lr_at: Any = None,
    step: int = 0,
    writer: Any = None,
    device: torch.device | str = "cpu",
    progress: bool = False,
    desc: str = "train",
) -> tuple[float, int]:
    """One pass over ``loader``; returns (mean loss over frames, global step after the epoch).

    ``lr_at(step) -> lr`` sets the learning rate before each step when given.
    """
    device = torch.device(device)
    model.train()
    pw = torch.tensor(float(pos_weight), device=device)
    total, frames = 0.0, 0
    bar = tqdm(loader, desc=desc, leave=False, disable=not progress, dynamic_ncols=True)
    for batch in bar:
        if lr_at is not None:
            for group in optimizer.param_groups:
                group["lr"] = lr_at(step)
        inputs = _batch_inputs(batch, model.config, norm, device)
        loss, _, _ = _forward_loss(model, inputs, batch["target"].to(device), pw, bf16)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        optimizer.step()
        b = int(batch["depth"].shape[0])
        value = float(loss.detach())
        if not math.isfinite(value):
            raise FloatingPointError(f"training loss became {value} at step {step}")
        total += value * b
        frames += b
        if writer is not None:
            writer.add_scalar("train/loss_step", value, step)
        step += 1
        bar.set_postfix(loss=f"{value:.4f}")
    bar.close()
    return (total / frames if frames else float("nan")), step


@torch.no_grad()
def evaluate(
    model: Im2ContactNet,
    norm: Normalization,
    data: Dataset | DataLoader,
    *,
    batch_size: int = 32,
    bf16: bool = False,
    pos_weight: float = 1.0,
    metrics_config: MetricsConfig | None = None,
    num_workers: int = 0,
    device: torch.device | str = "cpu",
    progress: bool = False,
    desc: str = "val",
    on_frame: Callable[[np.ndarray, np.ndarray, int, int], None] | None = None,
    calibration_offsets: Sequence[float] | None = None,
) -> dict[str, float | int]:
    """Paper metrics of ``model`` on a dataset (or loader), on full-frame probability maps.

    Returns :meth:`ContactMetrics.compute`'s dict plus ``loss`` (the training BCE on the
    network's region, mean over frames). ``on_frame(peaks_uv, gt_uv, episode, frame)``, if
    given, sees every frame's NMS peaks (those the metrics scored) and ground-truth pixels.
    With ``calibration_offsets`` it also scores ``sigmoid(logit + b)`` for each offset ``b``
    and adds the best one's ``calibrated_f1``, ``calibrated_precision``,
    ``calibrated_recall`` and ``calibrated_offset`` (fitted on these frames: a model
    selection signal, not a test score).
    """
    kept_logits: list[np.ndarray] = []
    kept_windows: list[np.ndarray] = []
    kept_gt: list[np.ndarray] = []
    device = torch.device(device)
    loader = (
        data
        if isinstance(data, DataLoader)
        else make_loader(data, batch_size, shuffle=False, num_workers=num_workers)
    )
    was_training = model.training
    model.eval()
    metrics = ContactMetrics(metrics_config)
    pw = torch.tensor(float(pos_weight), device=device)
    total, frames = 0.0, 0
    try:
        for batch in tqdm(loader, desc=desc, leave=False, disable=not progress, dynamic_ncols=True):
            inputs = _batch_inputs(batch, model.config, norm, device)
            loss, logits, windows = _forward_loss(
                model, inputs, batch["target"].to(device), pw, bf16
            )
            prob = torch.sigmoid(logits)
            gts = _gt_list(batch)
            if calibration_offsets is not None:
                kept_logits.append(logits[:, 0].float().cpu().numpy())
                kept_windows.append(
                    windows.cpu().numpy()
                    if model.config.crop
                    else np.zeros((logits.shape[0], 2), dtype=int)
                )
                kept_gt.extend(gts)
            if model.config.crop:
                prob = paste(prob, windows, model.config.image_size, fill=0.0)
            prob_np = prob[:, 0].cpu().numpy()
            c = metrics.config
            for i, (p, gt) in enumerate(zip(prob_np, gts, strict=True)):
                peaks, _ = nms(p, c.nms_threshold, c.nms_radius_px, c.max_peaks)
                metrics.update_peaks(peaks, gt)
                if on_frame is not None:
                    on_frame(peaks, gt, int(batch["episode"][i]), int(batch["frame"][i]))
            b = prob_np.shape[0]
            total += float(loss) * b
            frames += b
    finally:
        model.train(was_training)
    out = metrics.compute()
    out["loss"] = total / frames if frames else float("nan")
    if calibration_offsets is not None and kept_logits:
        outputs = NetworkOutputs(np.concatenate(kept_logits), np.concatenate(kept_windows), kept_gt)
        cal = fit_output_offset(outputs, calibration_offsets, metrics.config)
        best = cal.table[cal.offset]
        out["calibrated_f1"] = best["f1"]
        out["calibrated_precision"] = best["precision"]
        out["calibrated_recall"] = best["recall"]
        out["calibrated_offset"] = cal.offset
    return out


# --------------------------------------------------------------------------------------------
# train()
# --------------------------------------------------------------------------------------------


def _explicit_split(
    manifest: Any, episodes: Sequence[int] | None, val_episodes: Sequence[int], data: Any
) -> tuple[list[int], list[int]]:
    """``(train, val)``: ``val_episodes`` held out, the rest of ``episodes`` (or all) trained."""
    available = {int(e) for e in manifest.episode_ids}
    missing = sorted({int(e) for e in val_episodes} - available)
    if missing:
        raise ValueError(f"TrainConfig.val_episodes not in {data}: {missing[:10]}")
    pool = sorted(available) if episodes is None else [int(e) for e in episodes]
    val = sorted({int(e) for e in val_episodes})
    held = set(val)
    train_ids = [e for e in pool if e not in held]
    if not train_ids:
        raise ValueError("TrainConfig: no training episodes left after val_episodes")
    return train_ids, val


def _load_datasets(
    cfg: TrainConfig, model_hint: Any, checksums: bool = True
) -> tuple[Dataset, Dataset, dict[str, Any]]:
    """Build the train/val datasets of ``cfg.data`` (perception.data)."""
    from perception import data as pdata

    if cfg.data is None:
        raise ValueError("TrainConfig.data is required unless train() is given datasets")
    manifest = pdata.verify_dataset(cfg.data, checksums=checksums)
    if cfg.val_episodes is not None:
        train_ids, val_ids = _explicit_split(manifest, cfg.episodes, cfg.val_episodes, cfg.data)
    elif cfg.episodes is None:
        train_ids, val_ids = pdata.split_episodes(
            manifest, val_fraction=cfg.val_fraction, seed=cfg.split_seed
        )
    else:
        train_ids, val_ids = split_ids(cfg.episodes, cfg.val_fraction, cfg.split_seed)
    flags = _component_flags(model_hint, cfg.model_overrides)
    kw = dict(
        heatmap_sigma=cfg.heatmap_sigma,
        load_flow=flags["flow"],
        load_obj_ref=flags["obj_ref"],
        verify=False,  # verified above
    )
    train_set = pdata.ContactFrameDataset(cfg.data, episodes=list(train_ids), **kw)
    val_set = (
        pdata.ContactFrameDataset(cfg.data, episodes=list(val_ids), **kw) if len(val_ids) else None
    )
    gen = dict(getattr(manifest, "config", {}) or {})
    info = {
        "data": str(cfg.data),
        # Episode ids name episodes only with the data's base seed (perception.evaluate).
        "data_seed": gen.get("seed"),
        # ... and with its env: ToolPoke-v0's episode 3 is not ContactPanda-v0's.
        "data_task": gen.get("task"),
        "train_episodes": [int(i) for i in train_ids],
        "val_episodes": [int(i) for i in val_ids],
        # How the data's flow was computed: the predictor must compute it the same way.
        "flow_source": gen.get("flow", cfg.flow_source),
        "flow_preset": gen.get("flow_preset"),
        # What a contact label means (m): an evaluation warns on test data labelled otherwise.
        "contact_tolerance": pdata.contact_tolerance_of(gen),
    }
    if cfg.mix:
        parts, info["mix"] = [SourceTagged(train_set, 0)], []
        for k, (root, episodes) in enumerate(cfg.mix, start=1):
            part, record = _mixed_dataset(cfg, root, episodes, manifest, info, kw, checksums)
            parts.append(SourceTagged(part, k))
            info["mix"].append(record)
        train_set = ConcatDataset(parts)
    return train_set, val_set, info


class SourceTagged(Dataset):
    """Items of ``dataset`` with ``item["source"] = source``: episode ids of mixed datasets
    overlap, and :class:`perception.cache.CropCache` keys its object references by both."""

    def __init__(self, dataset: Dataset, source: int) -> None:
        self.dataset, self.source = dataset, int(source)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, Any]:
        item = self.dataset[index]
        item["source"] = torch.tensor(self.source)
        return item


def _mixed_dataset(
    cfg: TrainConfig,
    root: str,
    episodes: Sequence[int] | None,
    main_manifest: Any,
    main_info: Mapping[str, Any],
    kw: Mapping[str, Any],
    checksums: bool,
) -> tuple[Dataset, dict[str, Any]]:
    """One ``TrainConfig.mix`` entry as a dataset, checked against ``cfg.data``."""
    from perception import data as pdata

    if Path(root).resolve() == Path(str(cfg.data)).resolve():
        raise ValueError(
            f"TrainConfig.mix: {root} is TrainConfig.data itself; choose its episodes with "
            "TrainConfig.episodes"
        )
    manifest = pdata.verify_dataset(root, checksums=checksums)
    gen = dict(getattr(manifest, "config", {}) or {})
    main_gen = dict(getattr(main_manifest, "config", {}) or {})
    available = {int(e) for e in manifest.episode_ids}
    ids = sorted(available) if episodes is None else sorted({int(e) for e in episodes})
    missing = sorted(set(ids) - available)
    if missing:
        raise ValueError(f"TrainConfig.mix: episodes {missing[:10]} are not in {root}")
    checks = (
        ("flow", gen.get("flow", cfg.flow_source), main_info["flow_source"]),
        (
            "image size",
            (gen.get("height"), gen.get("width")),
            (main_gen.get("height"), main_gen.get("width")),
        ),
        ("contact tolerance (m)", pdata.contact_tolerance_of(gen), main_info["contact_tolerance"]),
    )
    for what, theirs, ours in checks:
        if theirs != ours:
            raise ValueError(
                f"TrainConfig.mix: {root} has {what} {theirs}, {cfg.data} has {ours}; a model "
                "trained on both would learn two meanings of its inputs or labels"
            )
    record = {
        "data": str(root),
        "data_seed": gen.get("seed"),
        "data_task": gen.get("task"),
        "train_episodes": ids,
    }
    return pdata.ContactFrameDataset(root, episodes=ids, **kw), record


def _load_init(cfg: TrainConfig) -> Checkpoint | None:
    """The checkpoint ``cfg.init_checkpoint`` names (None: train from scratch)."""
    if cfg.init_checkpoint is None:
        return None
    if cfg.model_overrides or cfg.model != TrainConfig.model:
        raise ValueError(
            "TrainConfig.init_checkpoint takes the architecture from the checkpoint: leave "
            f"model and model_overrides at their defaults (got model={cfg.model!r}, "
            f"model_overrides={cfg.model_overrides})"
        )
    return load_checkpoint(cfg.init_checkpoint)


def _init_record(init: Checkpoint) -> dict[str, Any]:
    """What a fine-tuned checkpoint keeps of the one it started from (``train_info["init"]``)."""
    keys = (
        "data",
        "data_seed",
        "data_task",
        "train_episodes",
        "val_episodes",
        "mix",
        "calibration",
    )
    record = {k: init.train_info[k] for k in keys if k in init.train_info}
    record["path"] = str(init.path)
    if init.train_info.get("init"):
        record["init"] = init.train_info["init"]
    return record


def _cache_fits(train_set: Dataset, val_set: Dataset | None, mcfg: ModelConfig, ctx) -> bool:
    """Whether a CropCache of both sets fits in half the RAM shared by this node's ranks."""
    from perception.cache import bytes_per_frame

    frames = len(train_set) + (len(val_set) if val_set is not None else 0)
    try:
        ram = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return True
    local_ranks = int(os.environ.get("LOCAL_WORLD_SIZE", "1")) if ctx.enabled else 1
    return frames * bytes_per_frame(mcfg) * local_ranks <= 0.5 * ram


def _component_flags(model: Any, overrides: Mapping[str, Any]) -> dict[str, bool]:
    if isinstance(model, str):
        cfg = ModelConfig.from_name(model)
    elif isinstance(model, Mapping):
        cfg = ModelConfig.from_dict(model)
    else:
        cfg = model
    return {"flow": bool(cfg.flow), "obj_ref": bool(cfg.obj_ref), "crop": bool(cfg.crop)}


def train(
    cfg: TrainConfig,
    *,
    train_set: Dataset | None = None,
    val_set: Dataset | None = None,
    device: torch.device | str = "cpu",
    dump_weights: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Train a model; write the best checkpoint, ``metrics.json`` and TensorBoard logs.

    Under ``torchrun`` this is data-parallel training (see the module docstring); ``device``
    ``"cuda"`` then means this process's GPU, ``cuda:LOCAL_RANK``.

    Parameters
    ----------
    cfg : TrainConfig
    train_set, val_set : Dataset, optional
        Use these instead of loading ``cfg.data`` (items as from
        :class:`perception.data.ContactFrameDataset`). ``val_set`` may be None or empty: then
        there is no early stopping and the last epoch's weights are saved.
    device : torch device
        Where to train (CPU by default).
    dump_weights : path, optional
        Testing aid: every rank saves its final (last-epoch) state dict as
        ``dump_weights/rank{r}.pt``.

    Returns
    -------
    dict
        The content of ``metrics.json``: ``checkpoint`` and ``metrics_file`` paths,
        ``best_epoch``, ``best`` (validation metrics of the best epoch), ``history`` (per-epoch
        train loss, val metrics, lr, seconds), ``epochs_run``, ``stopped_early``,
        ``train_frames``, ``val_frames``, ``model_config``, ``normalization``,
        ``train_config``, ``elapsed_s``.
    """
    threads_before = torch.get_num_threads()
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    ctx = pdist.init_distributed(device)
    try:
        return _train(cfg, train_set, val_set, ctx.device, ctx, dump_weights)
    finally:
        torch.set_num_threads(threads_before)
        pdist.cleanup(ctx)


class _NoWriter:
    """SummaryWriter stand-in of the ranks other than 0."""

    def add_scalar(self, *args: Any, **kwargs: Any) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _train(
    cfg: TrainConfig,
    train_set: Dataset | None,
    val_set: Dataset | None,
    device: torch.device,
    ctx: pdist.DistContext | None = None,
    dump_weights: str | os.PathLike | None = None,
) -> dict[str, Any]:
    ctx = ctx or pdist.DistContext(device=device)
    main_rank = ctx.is_main
    show = cfg.progress and main_rank
    t_start = time.perf_counter()
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed % 2**32)

    init = _load_init(cfg)
    model_spec = cfg.model if init is None else init.model_config
    data_info: dict[str, Any] = {}
    if train_set is None:
        train_set, loaded_val, data_info = _load_datasets(cfg, model_spec, checksums=main_rank)
        if val_set is None:
            val_set = loaded_val
    if len(train_set) == 0:
        raise ValueError("the training set is empty")
    train_set = _subsample(train_set, cfg.max_train_frames, cfg.seed)
    if val_set is not None and len(val_set) == 0:
        val_set = None
    if val_set is not None:
        val_set = _subsample(val_set, cfg.max_val_frames, cfg.seed + 1)

    first = train_set[0]
    image_size = tuple(int(s) for s in first["depth"].shape[-2:])
    mcfg = resolve_model_config(model_spec, image_size, cfg.model_overrides)
    if init is None:
        norm = fit_normalization(train_set, cfg.norm_frames, cfg.seed, use_flow=mcfg.flow)
    else:
        norm = init.normalization  # the weights expect the inputs scaled as before
        flows = (init.train_info.get("flow_source"), data_info.get("flow_source"))
        if mcfg.flow and None not in flows and flows[0] != flows[1]:
            raise ValueError(
                f"{init.path} was trained on {flows[0]} flow, {cfg.data} holds {flows[1]} "
                "flow: fine-tune on data generated with the same --flow"
            )
        data_info["init"] = _init_record(init)
    num_workers = cfg.num_workers
    if cfg.cache_crops and mcfg.crop and not _cache_fits(train_set, val_set, mcfg, ctx):
        if main_rank:
            log.warning(
                "not caching crops: %d frames would take more than half of this machine's "
                "memory per process (pass --no-cache-crops to silence this)",
                len(train_set) + (len(val_set) if val_set is not None else 0),
            )
    elif cfg.cache_crops and mcfg.crop:
        from perception.cache import CropCache

        t0 = time.perf_counter()
        kw = dict(num_workers=cfg.num_workers, progress=show)
        train_set = CropCache(train_set, mcfg, **kw)
        nbytes = train_set.nbytes
        if val_set is not None:
            val_set = CropCache(val_set, mcfg, **kw)
            nbytes += val_set.nbytes
        num_workers = 0  # in memory: indexing is cheaper than inter-process transfer
        if main_rank:
            log.info(
                "cached %d frames of crops (%.2f GB) in %.1f s",
                len(train_set) + (len(val_set) if val_set is not None else 0),
                nbytes / 1e9,
                time.perf_counter() - t0,
            )

    if cfg.depth_noise is not None:
        from contact_gym.noise import DepthNoise
        from perception.augment import NoisyDepthDataset

        # After the cache: crops are noised as they are served, anew every epoch.
        train_set = NoisyDepthDataset(
            train_set, DepthNoise(cfg.depth_noise), cfg.seed, cfg.depth_noise_prob, fresh=True
        )

    net = Im2ContactNet(mcfg)
    if init is not None:
        net.load_state_dict(init.state_dict)
    net = net.to(device)
    if cfg.channels_last:
        net = net.to(memory_format=torch.channels_last)
    optimizer = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    model = pdist.wrap_model(net, ctx)  # DDP under torchrun, else net itself

    train_sampler: Sampler | None = None
    if cfg.train_frames_per_epoch is not None and ctx.enabled:
        raise ValueError(
            "TrainConfig.train_frames_per_epoch is not supported under torchrun; use "
            "max_train_frames (a fixed subset) or whole epochs"
        )
    if cfg.train_frames_per_epoch is not None and cfg.train_frames_per_epoch < len(train_set):
        g = torch.Generator()
        g.manual_seed(cfg.seed)
        train_sampler = RandomSampler(
            train_set, replacement=False, num_samples=cfg.train_frames_per_epoch, generator=g
        )
    if ctx.enabled:
        from torch.utils.data.distributed import DistributedSampler

        train_sampler = DistributedSampler(
            train_set, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=cfg.seed
        )
    train_loader = make_loader(
        train_set,
        cfg.batch_size,
        shuffle=True,
        seed=cfg.seed,
        num_workers=num_workers,
        sampler=train_sampler,
    )
    val_loader = (
        make_loader(
            val_set,
            cfg.eval_batch_size or 2 * cfg.batch_size,
            shuffle=False,
            num_workers=num_workers,
        )
        if val_set is not None
        else None
    )
    steps_per_epoch = len(train_loader)
    total_steps = steps_per_epoch * cfg.epochs
    warmup = min(max(steps_per_epoch // 2, 1), 200)

    def lr_at(step: int) -> float:
        return cfg.lr * _lr_factor(step, total_steps, warmup, cfg.lr_schedule)

    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / cfg.checkpoint_name
    last_path = out_dir / cfg.last_checkpoint_name if cfg.last_checkpoint_name else None
    metrics_path = out_dir / cfg.metrics_name
    log_dir = Path(cfg.log_dir) if cfg.log_dir else out_dir / "tb"
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(log_dir=str(log_dir)) if main_rank else _NoWriter()

    result: dict[str, Any] = {
        "checkpoint": str(ckpt_path),
        "last_checkpoint": str(last_path) if last_path else None,
        "metrics_file": str(metrics_path),
        "log_dir": str(log_dir),
        "model_name": mcfg.name,
        "model_config": mcfg.to_dict(),
        "parameters": count_parameters(net),
        "normalization": norm.to_dict(),
        "train_config": cfg.to_dict(),
        "package_version": contact_gym.__version__,
        "train_frames": len(train_set),
        "val_frames": len(val_set) if val_set is not None else 0,
        **data_info,
        "history": [],
        "best_epoch": None,
        "best": None,
        "epochs_run": 0,
        "stopped_early": False,
    }
    if ctx.enabled:
        result["world_size"] = ctx.world_size
        result["global_batch_size"] = cfg.batch_size * ctx.world_size

    def train_info(weights_epoch: int | None = None) -> dict[str, Any]:
        keep = (
            "model_name",
            "train_frames",
            "val_frames",
            "epochs_run",
            "best_epoch",
            "best",
            "stopped_early",
            "train_config",
            "parameters",
            "data",
            # So an evaluation can refuse test frames the model was trained on.
            "train_episodes",
            "val_episodes",
            "data_seed",
            "data_task",
            "mix",
            "contact_tolerance",
            "init",
        )
        info = {k: result[k] for k in keep if k in result}
        # Which epoch's weights the checkpoint holds (the best one unless said otherwise).
        info["weights_epoch"] = weights_epoch if weights_epoch else result["best_epoch"]
        info["flow_source"] = result.get("flow_source") or cfg.flow_source
        if result.get("flow_preset"):
            info["flow_preset"] = result["flow_preset"]
        info["history"] = [
            {k: v for k, v in h.items() if k in ("epoch", "train_loss", "val")}
            for h in result["history"]
        ]
        return _json_safe(info)

    best_f1 = -math.inf
    best_loss = math.inf
    best_state: dict[str, torch.Tensor] | None = None
    bad_epochs = 0
    step = 0
    try:
        for epoch in range(1, cfg.epochs + 1):
            t0 = time.perf_counter()
            if hasattr(train_sampler, "set_epoch"):
                train_sampler.set_epoch(epoch)
            train_loss, step = train_one_epoch(
                model,
                train_loader,
                optimizer,
                norm,
                pos_weight=cfg.pos_weight,
                bf16=cfg.bf16,
                grad_clip=cfg.grad_clip,
                lr_at=lr_at,
                step=step,
                writer=writer,
                device=device,
                progress=show,
                desc=f"epoch {epoch}/{cfg.epochs}",
            )
            if ctx.enabled:  # mean over the frames of all ranks
                n_local = len(train_sampler)
                loss_sum, n_all = pdist.all_reduce_sum([train_loss * n_local, n_local], device)
                train_loss = loss_sum / n_all
                pdist.broadcast_buffers(net)  # BatchNorm statistics of rank 0 everywhere
            t_train = time.perf_counter() - t0
            val = None
            if val_loader is not None and main_rank:
                val = evaluate(
                    net,  # not the DDP wrapper: only rank 0 runs this
                    norm,
                    val_loader,
                    bf16=cfg.bf16,
                    pos_weight=cfg.pos_weight,
                    device=device,
                    progress=show,
                    desc=f"val {epoch}",
                    calibration_offsets=(
                        cfg.calibration_offsets if cfg.select_by == "calibrated_f1" else None
                    ),
                )
            if ctx.enabled and val_loader is not None:
                val = pdist.broadcast_object(val)
            entry = {
                "epoch": epoch,
                "train_loss": train_loss,
                "val": val,
                "lr": optimizer.param_groups[0]["lr"],
                "train_s": t_train,
                "epoch_s": time.perf_counter() - t0,
            }
            result["history"].append(entry)
            result["epochs_run"] = epoch
            writer.add_scalar("train/loss", train_loss, epoch)
            writer.add_scalar("train/lr", entry["lr"], epoch)
            if val is not None:
                for key in (
                    "loss",
                    "precision",
                    "recall",
                    "f1",
                    "avg_tp_distance_px",
                    "calibrated_f1",
                    "calibrated_offset",
                ):
                    if key in val and math.isfinite(val[key]):
                        writer.add_scalar(f"val/{key}", val[key], epoch)
            writer.flush()

            score = None if val is None else val[cfg.select_by]
            improved = (
                val is None
                or best_state is None
                or score > best_f1 + cfg.min_delta
                # An F1 tie (e.g. 0 while the model still predicts only background) is broken
                # by the validation loss, so that early stopping does not fire on a plateau.
                or (score >= best_f1 and val["loss"] < best_loss)
            )
            if improved:
                if val is not None:
                    best_f1, best_loss = score, val["loss"]
                bad_epochs = 0
                result["best_epoch"] = epoch
                result["best"] = val
                best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
                if main_rank:
                    save_checkpoint(ckpt_path, net, mcfg, norm, train_info())
            else:
                bad_epochs += 1
            if main_rank and last_path is not None:
                save_checkpoint(last_path, net, mcfg, norm, train_info(weights_epoch=epoch))
            stop = bool(cfg.patience and val is not None and bad_epochs >= cfg.patience)
            if ctx.enabled:  # every rank takes rank 0's decision
                stop = pdist.broadcast_object(stop)
            msg = f"epoch {epoch}: train loss {train_loss:.5f}"
            if val is not None:
                msg += (
                    f", val loss {val['loss']:.5f} P {val['precision']:.3f} "
                    f"R {val['recall']:.3f} F1 {val['f1']:.3f}"
                )
                if "calibrated_f1" in val:
                    msg += (
                        f", calibrated F1 {val['calibrated_f1']:.3f} "
                        f"(offset {val['calibrated_offset']:+.2f})"
                    )
                msg += f"{' *' if improved else ''}"
            msg += f" ({entry['epoch_s']:.1f} s)"
            result["elapsed_s"] = time.perf_counter() - t_start
            if main_rank:
                log.info(msg)
                if cfg.progress:
                    tqdm.write(msg)
                write_json(metrics_path, result)
            if stop:
                result["stopped_early"] = True
                break
    finally:
        writer.close()

    # Re-write the best checkpoint with the final training info.
    assert best_state is not None
    result["elapsed_s"] = time.perf_counter() - t_start
    if main_rank:
        save_checkpoint(ckpt_path, best_state, mcfg, norm, train_info())
        if last_path is not None:
            save_checkpoint(last_path, net, mcfg, norm, train_info(result["epochs_run"]))
        write_json(metrics_path, result)
    if dump_weights is not None:
        final = {k: v.detach().cpu() for k, v in net.state_dict().items()}
        with atomic_open(Path(dump_weights) / f"rank{ctx.rank}.pt", "wb") as fh:
            torch.save(final, fh)
    pdist.barrier(ctx)  # no rank leaves (and tears down the group) before the others are done
    return result


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def add_train_arguments(p: argparse.ArgumentParser, defaults: TrainConfig | None = None) -> None:
    """Add the common TrainConfig options to a parser (shared with pretrain/ablate)."""
    d = defaults or TrainConfig()
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--lr-schedule", choices=("cosine", "constant"), default=d.lr_schedule)
    p.add_argument("--heatmap-sigma", type=float, default=d.heatmap_sigma)
    p.add_argument("--pos-weight", type=float, default=d.pos_weight)
    p.add_argument("--patience", type=int, default=d.patience)
    p.add_argument(
        "--select-by",
        choices=SELECT_BY,
        default=d.select_by,
        help="validation F1 that early stopping and the best checkpoint follow: at the "
        "paper's fixed NMS threshold, or at the epoch's best logit offset",
    )
    p.add_argument("--val-fraction", type=float, default=d.val_fraction)
    p.add_argument("--num-workers", type=int, default=d.num_workers)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=d.bf16)
    p.add_argument("--max-train-frames", type=int, default=d.max_train_frames)
    p.add_argument("--max-val-frames", type=int, default=d.max_val_frames)
    p.add_argument(
        "--train-frames-per-epoch",
        type=int,
        default=d.train_frames_per_epoch,
        help="draw this many training frames anew each epoch (default: whole epochs)",
    )
    p.add_argument(
        "--cache-crops",
        action=argparse.BooleanOptionalAction,
        default=d.cache_crops,
        help="crop models: keep the end-effector crops of all frames in memory",
    )
    p.add_argument(
        "--contact-gate",
        action=argparse.BooleanOptionalAction,
        default=d.model_overrides.get("contact_gate"),
        help="override ModelConfig.contact_gate (frame-level contact head, not in the paper)",
    )
    p.add_argument(
        "--base-channels",
        type=int,
        default=d.model_overrides.get("base_channels"),
        help="override ModelConfig.base_channels",
    )
    p.add_argument(
        "--depth-noise",
        default=d.depth_noise,
        help="train on noisy depth: a contact_gym.noise.DepthNoise preset (tof, mild)",
    )
    p.add_argument(
        "--depth-noise-prob",
        type=float,
        default=d.depth_noise_prob,
        help="share of training frames that get depth noise",
    )
    p.add_argument("--flow-source", default=d.flow_source)
    p.add_argument("--no-progress", action="store_true", help="disable tqdm progress bars")


def config_from_args(args: argparse.Namespace, **extra: Any) -> TrainConfig:
    """TrainConfig from :func:`add_train_arguments` options (plus ``extra`` fields)."""
    overrides = {}
    if getattr(args, "base_channels", None):
        overrides["base_channels"] = int(args.base_channels)
    if getattr(args, "contact_gate", None) is not None:
        overrides["contact_gate"] = bool(args.contact_gate)
    return TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        weight_decay=args.weight_decay,
        lr_schedule=args.lr_schedule,
        heatmap_sigma=args.heatmap_sigma,
        pos_weight=args.pos_weight,
        patience=args.patience,
        select_by=args.select_by,
        val_fraction=args.val_fraction,
        num_workers=args.num_workers,
        threads=args.threads,
        bf16=args.bf16,
        max_train_frames=args.max_train_frames,
        max_val_frames=args.max_val_frames,
        train_frames_per_epoch=args.train_frames_per_epoch,
        cache_crops=args.cache_crops,
        depth_noise=args.depth_noise,
        depth_noise_prob=args.depth_noise_prob,
        model_overrides=overrides,
        flow_source=args.flow_source,
        progress=not args.no_progress,
        **extra,
    )


def parse_episodes(spec: str) -> list[int]:
    """``"0-39"`` / ``"0-9,20-29,45"`` -> sorted episode ids (ranges include both ends)."""
    ids: set[int] = set()
    try:
        for part in spec.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi) if hi else int(lo)
            if a < 0 or b < a:
                raise ValueError
            ids.update(range(a, b + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"bad episode list {spec!r}: use ids and ranges like '0-39' or '0-9,20-29'"
        ) from None
    return sorted(ids)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(
        prog="python -m perception.train", description=__doc__.split("\n")[0]
    )
    p.add_argument("--data", required=True, help="dataset root (manifest.json + shards)")
    p.add_argument("--model", default="im2contact", help=f"one of {list(ABLATIONS)}")
    p.add_argument("--out-dir", default="runs/im2contact")
    p.add_argument("--log-dir", default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--device",
        default="auto",
        help="cpu, cuda or auto (default: cuda if available); under torchrun cuda means "
        "cuda:LOCAL_RANK and the nccl backend, cpu the gloo backend",
    )
    p.add_argument(
        "--episodes",
        type=parse_episodes,
        default=None,
        metavar="SPEC",
        help="use only these episodes (train + validation), e.g. '0-39' or '0-9,20-29' "
        "(default: all)",
    )
    p.add_argument(
        "--val-episodes",
        type=parse_episodes,
        default=None,
        metavar="SPEC",
        help="hold out exactly these episodes for validation and train on the others "
        "(default: the seeded --val-fraction split)",
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="fine-tune: start from this checkpoint's weights, architecture and input "
        "normalization (e.g. perception/weights/im2contact_small.pt on a task's frames)",
    )
    p.add_argument(
        "--mix",
        nargs=2,
        action="append",
        default=[],
        metavar=("DATA", "EPISODES"),
        help="also train on these episodes ('all', or e.g. '0-99') of another dataset, e.g. "
        "ContactPanda-v0 frames while fine-tuning on a task's (repeatable; validation stays "
        "on --data)",
    )
    p.add_argument("--dump-weights", default=None, help=argparse.SUPPRESS)  # tests: rank{r}.pt
    add_train_arguments(p)
    args = p.parse_args(argv)
    try:
        mix = [(root, None if spec == "all" else parse_episodes(spec)) for root, spec in args.mix]
    except argparse.ArgumentTypeError as e:
        p.error(f"--mix: {e}")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = config_from_args(
        args,
        data=args.data,
        model=args.model,
        out_dir=args.out_dir,
        log_dir=args.log_dir,
        seed=args.seed,
        episodes=args.episodes,
        val_episodes=args.val_episodes,
        init_checkpoint=args.init,
        mix=mix,
    )
    from perception.cli import input_errors_exit

    with input_errors_exit("perception.train"):  # a bad --data or --init
        result = train(cfg, device=args.device, dump_weights=args.dump_weights)
    if int(os.environ.get("RANK", "0")) == 0:
        print(json.dumps(_json_safe({"checkpoint": result["checkpoint"], "best": result["best"]})))
    return result


if __name__ == "__main__":
    main()
