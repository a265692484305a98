"""Output calibration: move the paper's fixed NMS threshold to the best operating point.

The paper's metric (Appendix B) turns a probability map into peaks with a fixed threshold
of 0.01. Where that threshold falls depends on how confident the network's maps are, and at
the data and training budgets of a CPU that changes a lot from one epoch to the next
(validation precision 0.03-0.15 and recall 0.3-0.85 between neighbouring epochs of the
shipped recipe). Calibration fits one number, a logit offset ``b`` added to the network's
output (``p = sigmoid(logit + b)``), that maximizes the pooled F1 of the paper's NMS and
matching on *calibration* episodes, and folds it into the bias of the output convolution,
so the calibrated checkpoint is an ordinary one: every user of the map, the metric
included, sees the calibrated probabilities.

Adding ``b`` is monotone, so it never reorders pixels: it only decides which of them clear
0.01. Calibration episodes must be apart from the test episodes (and, preferably, from
training): :func:`calibrate_checkpoint` refuses episodes the checkpoint trained or was
validated on.

    python -m perception.calibrate perception/weights/im2contact_small.pt \\
        --data data/sim600 --episodes 300-329 --out runs/calibrated.pt
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from perception.checkpoint import (
    Checkpoint,
    Normalization,
    load_checkpoint,
    save_checkpoint,
)
from perception.metrics import ContactMetrics, MetricsConfig, nms
from perception.model import Im2ContactNet

log = logging.getLogger(__name__)

#: Logit offsets tried by default (a probability of 0.01 moves to 0.0056-0.044).
# -4 to +1 in steps of 0.25: models trained on 1 mm contact labels chose -2.25 (-1.5, the end of
# an earlier -1.5..0.5 range, left 0.06 of F1 on the table).
DEFAULT_OFFSETS: tuple[float, ...] = tuple(round(-4.0 + 0.25 * i, 2) for i in range(21))


@dataclass
class NetworkOutputs:
    """Raw network logits on a set of frames, with what the metric needs.

    ``logits[i]`` covers the network's region of frame ``i`` (the crop of a crop model, the
    full frame otherwise), whose top-left pixel in the full frame is ``windows[i]`` =
    ``(top, left)``; ``gt_uv[i]`` are the frame's ground-truth contact pixels.
    """

    logits: np.ndarray  # (N, rows, cols) float32
    windows: np.ndarray  # (N, 2) int
    gt_uv: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.logits.shape[0])


@dataclass
class Calibration:
    """Result of :func:`fit_output_offset`.

    ``offset`` is the chosen logit offset; ``table`` maps every tried offset to the pooled
    metrics (:meth:`ContactMetrics.compute`) on the calibration frames.
    """

    offset: float
    table: dict[float, dict[str, float | int]]
    frames: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "offset": self.offset,
            "frames": self.frames,
            "table": {f"{b:+.2f}": m for b, m in sorted(self.table.items())},
        }


def collect_outputs(
    net: Im2ContactNet,
    norm: Normalization,
    data: Dataset,
    *,
    batch_size: int = 32,
    bf16: bool = False,
    progress: bool = False,
) -> NetworkOutputs:
    """Run ``net`` once over ``data`` (a :class:`perception.data.ContactFrameDataset`)."""
    from perception.train import _batch_inputs, _gt_list, crop_logits, make_loader

    loader = make_loader(data, batch_size, shuffle=False, num_workers=0)
    logits, windows, gts = [], [], []
    was_training = net.training
    net.eval()
    try:
        with torch.no_grad():
            for batch in tqdm(loader, desc="calibration frames", disable=not progress):
                inputs = _batch_inputs(batch, net.config, norm, torch.device("cpu"))
                # The logits only: no loss, no target crops (train._forward_loss makes both).
                out, win = crop_logits(net, inputs, bf16)
                logits.append(out[:, 0].numpy())
                windows.append(win.numpy())
                gts.extend(_gt_list(batch))
    finally:
        net.train(was_training)
    if not logits:
        raise ValueError("collect_outputs: the calibration dataset has no frames")
    return NetworkOutputs(np.concatenate(logits), np.concatenate(windows), gts)


def metrics_at_offset(
    outputs: NetworkOutputs, offset: float, config: MetricsConfig | None = None
) -> dict[str, float | int]:
    """The paper's pooled metrics of ``sigmoid(logits + offset)`` (NMS, matching)."""
    cfg = config or MetricsConfig()
    metrics = ContactMetrics(cfg)
    b = np.float32(offset)
    for logit, (top, left), gt in zip(outputs.logits, outputs.windows, outputs.gt_uv, strict=True):
        p = 1.0 / (1.0 + np.exp(-(logit + b)))  # per frame: full-frame models hold 300 kB each
        peaks, _ = nms(p, cfg.nms_threshold, cfg.nms_radius_px, cfg.max_peaks)
        metrics.update_peaks(peaks + np.array([left, top]), gt)
    return metrics.compute()


def fit_output_offset(
    outputs: NetworkOutputs,
    offsets: Sequence[float] = DEFAULT_OFFSETS,
    config: MetricsConfig | None = None,
) -> Calibration:
    """The offset with the best pooled F1 (ties: the one closest to 0, i.e. the least change)."""
    if not len(offsets):
        raise ValueError("fit_output_offset: no offsets to try")
    if not all(math.isfinite(float(b)) for b in offsets):
        raise ValueError(f"fit_output_offset: offsets must be finite, got {list(offsets)}")
    table = {float(b): metrics_at_offset(outputs, float(b), config) for b in offsets}
    best = max(table, key=lambda b: (table[b]["f1"], -abs(b)))
    return Calibration(best, table, len(outputs))


def apply_output_offset(net: Im2ContactNet, offset: float) -> None:
    """Add ``offset`` to every output logit of ``net`` by shifting its head's bias (in place)."""
    if net.gate is not None:
        # A gated map is p(contact) * p(pixel): a shift of the pixel logits is not an offset
        # of the output logit there.
        raise ValueError("apply_output_offset: models with contact_gate=True are not supported")
    with torch.no_grad():
        net.head.bias += float(offset)


def calibrate_checkpoint(
    path: str | Path,
    data: str,
    episodes: Sequence[int],
    out: str | Path,
    *,
    offsets: Sequence[float] = DEFAULT_OFFSETS,
    depth_noise: str | None = None,
    seed: int = 0,
    batch_size: int = 32,
    bf16: bool = False,
    progress: bool = True,
) -> tuple[Path, Calibration]:
    """Fit the offset of checkpoint ``path`` on ``episodes`` of ``data`` and save it to ``out``.

    The new checkpoint is the old one with the offset folded into the output bias, and
    ``train_info["calibration"]`` recording the data, episodes, the table of tried offsets
    and any earlier calibration (offsets add up). ``depth_noise`` (a
    :class:`contact_gym.noise.DepthNoise` preset) calibrates on noisy depth, fixed draws from
    ``seed``, for a model meant for a real sensor.

    Raises
    ------
    ValueError
        An episode the checkpoint trained or was validated on (by env seed where both
        datasets' base seeds are known, else by id), or no episodes.
    """
    from perception.data import ContactFrameDataset, Manifest, shared_episodes
    from perception.evaluate import _use, episode_uses

    ckpt: Checkpoint = load_checkpoint(path)
    episodes = sorted({int(e) for e in episodes})
    if not episodes:
        raise ValueError("calibrate_checkpoint: no calibration episodes")
    info = ckpt.train_info
    gen = Manifest.load(data).config
    data_seed, data_task = gen.get("seed"), gen.get("task")
    val_use = _use("validated", info, "val_episodes")
    # Trained on, by this checkpoint or the one it was fine-tuned from, or validated on;
    # calibrating again on an earlier calibration's episodes is allowed.
    trained = [use for use in episode_uses(info) if use[0] == "trained"]
    for what, used_ids, used_seed, used_task in [*trained, val_use]:
        used = sorted(
            shared_episodes(episodes, data_seed, used_ids, used_seed, data_task, used_task)
        )
        if used:
            raise ValueError(
                f"calibration episodes {used[:10]} are episodes the checkpoint {what} on: "
                "calibrate on episodes that neither trained nor scored the model"
            )
    mc = ckpt.model_config
    sigma = float(info.get("train_config", {}).get("heatmap_sigma", 1.25))
    ds = ContactFrameDataset(
        data, episodes=episodes, heatmap_sigma=sigma, load_flow=mc.flow,
        load_obj_ref=mc.obj_ref,
    )  # fmt: skip
    if depth_noise is not None:
        from contact_gym.noise import DepthNoise
        from perception.augment import NoisyDepthDataset

        ds = NoisyDepthDataset(ds, DepthNoise(depth_noise), seed)
    net = ckpt.build_model()
    outputs = collect_outputs(
        net, ckpt.normalization, ds, batch_size=batch_size, bf16=bf16, progress=progress
    )
    cal = fit_output_offset(outputs, offsets)
    record = {
        **cal.to_dict(),
        "data": str(data),
        "data_seed": data_seed,
        "data_task": data_task,
        "episodes": episodes,
        "bf16": bf16,
        "depth_noise": depth_noise,
        "noise_seed": seed if depth_noise is not None else None,
        "source_checkpoint": str(path),
    }
    return save_with_offset(ckpt, net, cal.offset, out, record), cal


def save_with_offset(
    ckpt: Checkpoint, net: Im2ContactNet, offset: float, out: str | Path, record: dict[str, Any]
) -> Path:
    """Fold ``offset`` into ``net`` (built from ``ckpt``) and save it to ``out``.

    ``train_info["calibration"]`` gets ``record`` plus the offset, the running total over
    earlier calibrations and the earlier record (``previous``).
    """
    apply_output_offset(net, offset)
    info = dict(ckpt.train_info)
    previous = info.get("calibration")
    total = offset + (float(previous["total_offset"]) if previous else 0.0)
    info["calibration"] = {
        **record,
        "offset": float(offset),
        "total_offset": total,
        "previous": previous,
    }
    return save_checkpoint(out, net, normalization=ckpt.normalization, train_info=info)


def main(argv: Sequence[str] | None = None) -> int:
    from perception.train import parse_episodes

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="checkpoint to calibrate")
    p.add_argument("--data", required=True, help="dataset with the calibration episodes")
    p.add_argument(
        "--episodes",
        required=True,
        type=parse_episodes,
        metavar="SPEC",
        help="calibration episodes, e.g. '300-329'; none the checkpoint trained or scored on",
    )
    p.add_argument("--out", required=True, help="where to write the calibrated checkpoint")
    p.add_argument(
        "--offsets",
        type=float,
        nargs="+",
        default=list(DEFAULT_OFFSETS),
        help="logit offsets to try (default -4 to 1 in steps of 0.25)",
    )
    p.add_argument(
        "--depth-noise",
        default=None,
        metavar="PRESET",
        help="calibrate on depth through this contact_gym.noise preset, e.g. tof",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the fixed noise draws")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--bf16", action="store_true", help="bf16 autocast for the forward pass")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from perception.cli import input_errors_exit

    with input_errors_exit("perception.calibrate", ValueError):
        out, cal = calibrate_checkpoint(
            args.checkpoint,
            args.data,
            args.episodes,
            args.out,
            offsets=args.offsets,
            depth_noise=args.depth_noise,
            seed=args.seed,
            batch_size=args.batch_size,
            bf16=args.bf16,
            progress=not args.no_progress,
        )
    zero = cal.table.get(0.0)
    best = cal.table[cal.offset]
    print(
        json.dumps(
            {
                "checkpoint": str(out),
                "offset": cal.offset,
                "frames": cal.frames,
                "calibration_f1": best["f1"],
                "calibration_f1_at_0": None if zero is None else zero["f1"],
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
