"""Score trained checkpoints on held-out, noisy and shifted test sets (the paper's metrics).

Usage::

    python -m perception.evaluate runs/unet/best.pt perception/weights/im2contact_small.pt \\
        --data data/sim300 --shifted-data data/shifted --max-frames 1500 --out eval.json

Every checkpoint is scored on the same frames: ``sim`` (held-out episodes of ``--data``),
``sim+<noise>`` (the same frames through ``contact_gym.noise.DepthNoise(<noise>)``) and, with
``--shifted-data``, ``shifted`` and ``shifted+<noise>`` (see :mod:`perception.ablate`). The
held-out episodes are ``--episodes`` or else the validation episodes the checkpoints recorded
(they must agree). A checkpoint that recorded its training episodes is refused test episodes
it was trained on.

Prints one table per test set (rows: checkpoints) and writes them with every count to
``--out`` (JSON) if given. ``--breakdown`` adds where the false peaks are
(:func:`perception.metrics.false_positive_breakdown`).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __name__ == "__main__":
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # see perception.ablate

import numpy as np  # noqa: E402
import torch  # noqa: E402

from perception.ablate import (  # noqa: E402
    METRIC_COLUMNS,
    aggregate,
    build_test_sets,
    markdown_table,
)
from perception.checkpoint import Checkpoint, load_checkpoint  # noqa: E402
from perception.cli import INPUT_ERRORS  # noqa: E402
from perception.data import Manifest, shared_episodes  # noqa: E402
from perception.metrics import (  # noqa: E402
    FALSE_POSITIVE_KINDS,
    MetricsConfig,
    false_positive_breakdown,
)
from perception.train import evaluate, parse_episodes, write_json  # noqa: E402

__all__ = ["held_out_episodes", "evaluate_checkpoints", "main"]

log = logging.getLogger(__name__)

METRIC_KEYS = tuple(key for key, _ in METRIC_COLUMNS)


def _label(ckpt: Checkpoint, path: Path) -> str:
    name = ckpt.train_info.get("model_name") or ckpt.model_config.name
    return f"{name} ({path.parent.name}/{path.name})"


def _use(what: str, record: dict[str, Any], ids_key: str) -> tuple:
    ids = list(record.get(ids_key) or ())
    return (what, ids, record.get("data_seed"), record.get("data_task"))


def episode_uses(info: dict[str, Any]) -> list[tuple[str, list[int], int | None, str | None]]:
    """Every ``(what, episode ids, base seed, task)`` a checkpoint's weights have seen.

    ``what`` is ``"trained"`` or ``"calibrated"``; the records are the checkpoint's own
    training data (with its mixed datasets, ``train_info["mix"]``), each calibration of its
    chain (``calibration["previous"]``) and, for a fine-tuned checkpoint, the same of the
    checkpoint it started from (``init``).
    """
    uses = []
    while info:
        uses.append(_use("trained", info, "train_episodes"))
        uses.extend(_use("trained", mixed, "train_episodes") for mixed in info.get("mix") or ())
        cal = info.get("calibration")
        while cal:
            uses.append(_use("calibrated", cal, "episodes"))
            cal = cal.get("previous")
        info = info.get("init") or {}
    return uses


def held_out_episodes(
    ckpts: Sequence[Checkpoint],
    episodes: Sequence[int] | None,
    data_seed: int | None = None,
    data_task: str | None = None,
) -> list[int]:
    """The test episodes: ``episodes``, else the validation episodes all ``ckpts`` recorded.

    ``data_seed`` is the base seed of the test data (its manifest's ``config["seed"]``):
    episodes are compared by env seed with those a checkpoint trained or was calibrated on
    where both seeds are known (``train_info["data_seed"]``, ``calibration["data_seed"]``),
    else by id; ``data_task`` is its env (``config["task"]``, None for ContactPanda-v0), and
    episodes of another env are never shared (:func:`episode_uses`).

    Raises
    ------
    ValueError
        No episodes given and the checkpoints recorded none or different ones, or a test
        episode is one a checkpoint was trained or calibrated on (``perception.calibrate``).
    """
    if episodes is None:
        recorded = {tuple(c.train_info.get("val_episodes") or ()) for c in ckpts}
        if len(recorded) != 1 or not next(iter(recorded)):
            raise ValueError(
                "the checkpoints record no common validation episodes: pass --episodes "
                "(e.g. the val_episodes of the training run's metrics.json)"
            )
        episodes = list(next(iter(recorded)))
    test = {int(e) for e in episodes}
    for c in ckpts:
        for what, used, used_seed, used_task in episode_uses(c.train_info):
            leak = shared_episodes(test, data_seed, used, used_seed, data_task, used_task)
            if leak:
                how = (
                    ""
                    if data_seed is not None and used_seed is not None
                    else " (compared by episode id: the base seed of "
                    + ("the test data" if data_seed is None else "the checkpoint's data")
                    + " is not recorded)"
                )
                raise ValueError(
                    f"{c.path}: {what} on test episodes {sorted(leak)[:10]}"
                    f"{' ...' if len(leak) > 10 else ''}{how}"
                )
    return sorted(test)


def label_mismatches(
    ckpts: Sequence[Any], paths: Sequence[Path], roots: Sequence[str]
) -> list[str]:
    """Warnings for checkpoints trained on contact labels of another tolerance than a test set.

    A checkpoint records the tolerance of its training labels (``train_info
    ["contact_tolerance"]``); older ones are looked up in their training data's manifest when
    it is on this machine, and are skipped otherwise.
    """
    from perception.data import Manifest, contact_tolerance_of

    tested = {root: contact_tolerance_of(Manifest.load(root).config) for root in roots if root}
    out = []
    for path, ckpt in zip(paths, ckpts, strict=True):
        trained = ckpt.train_info.get("contact_tolerance")
        if trained is None:
            data = ckpt.train_info.get("data")
            if not data or not os.path.isfile(os.path.join(str(data), "manifest.json")):
                continue
            trained = contact_tolerance_of(Manifest.load(data).config)
        for root, tol in tested.items():
            if abs(float(trained) - tol) > 1e-9:
                out.append(
                    f"{path}: trained on contact labels with tolerance {float(trained) * 1e3:g} mm, "
                    f"{root} is labelled with {tol * 1e3:g} mm: its metrics score another label "
                    "definition (EnvConfig.contact_tolerance)"
                )
    return out


def evaluate_checkpoints(
    paths: Sequence[str | os.PathLike],
    data: str,
    *,
    episodes: Sequence[int] | None = None,
    shifted_data: str | None = None,
    noise_preset: str = "tof",
    max_frames: int | None = None,
    batch_size: int = 32,
    bf16: bool = False,
    seed: int = 0,
    progress: bool = True,
    breakdown: bool = False,
) -> dict[str, Any]:
    """Metrics of every checkpoint on every test set: ``{"results": {set: {label: m}}, ...}``.

    With ``breakdown``, each result also holds ``false_positives``: the counts of
    :func:`perception.metrics.false_positive_breakdown`.
    """
    paths = [Path(p) for p in paths]
    ckpts = [load_checkpoint(p) for p in paths]
    gen = Manifest.load(data).config
    test_ids = held_out_episodes(ckpts, episodes, gen.get("seed"), gen.get("task"))
    warnings = label_mismatches(ckpts, paths, [data, shifted_data])
    for w in warnings:
        log.warning("warning: %s", w)
    results: dict[str, dict[str, dict[str, Any]]] = {}
    for path, ckpt in zip(paths, ckpts, strict=True):
        label = _label(ckpt, path)
        mc = ckpt.model_config
        sets = build_test_sets(
            data,
            test_ids,
            shifted_data,
            noise_preset,
            max_frames,
            seed=seed,
            load_flow=mc.flow,
            load_obj_ref=mc.obj_ref,
            # The target blur only enters the reported loss: each model's own.
            heatmap_sigma=float(ckpt.train_info.get("train_config", {}).get("heatmap_sigma", 1.25)),
        )
        net = ckpt.build_model()
        for name, ds in sets.items():
            frames: list[tuple[int, int, np.ndarray, np.ndarray]] = []

            def keep(peaks, gt, episode, frame, frames=frames) -> None:
                frames.append((episode, frame, gt, peaks))

            m = evaluate(
                net,
                ckpt.normalization,
                ds,
                batch_size=batch_size,
                bf16=bf16,
                progress=progress,
                desc=f"{label}: {name}",
                on_frame=keep if breakdown else None,
            )
            if breakdown:
                m["false_positives"] = false_positive_breakdown(
                    frames,
                    MetricsConfig().match_threshold_px,  # what train.evaluate matched with
                )
            results.setdefault(name, {})[label] = m
            log.info(
                "%s on %s: P %.3f R %.3f F1 %.3f d %.2f (%d frames)",
                label,
                name,
                m["precision"],
                m["recall"],
                m["f1"],
                m["avg_tp_distance_px"],
                m["frames"],
            )
    return {
        "data": str(data),
        "shifted_data": shifted_data,
        "test_episodes": test_ids,
        "max_frames": max_frames,
        "noise": noise_preset,
        "checkpoints": [str(p) for p in paths],
        "warnings": warnings,
        "results": results,
    }


def report_markdown(report: dict[str, Any]) -> str:
    """One table per test set; each cell is a single run (no standard error)."""
    out = []
    for name, rows in report["results"].items():
        summary = {label: {k: aggregate([m[k]]) for k in METRIC_KEYS} for label, m in rows.items()}
        frames = next(iter(rows.values()))["frames"]
        out.append(markdown_table(summary, f"{name} ({frames} frames)", with_se=False))
        fps = {label: m["false_positives"] for label, m in rows.items() if "false_positives" in m}
        if fps:
            out.append(f"False peaks on {name}, by kind (share of all false peaks):\n")
            out.append("| method | " + " | ".join(FALSE_POSITIVE_KINDS) + " |")
            out.append("|---|" + "---|" * len(FALSE_POSITIVE_KINDS))
            for label, c in fps.items():
                cells = [f"{c[k]} ({c[k] / max(c['fp'], 1):.0%})" for k in FALSE_POSITIVE_KINDS]
                out.append(f"| {label} | " + " | ".join(cells) + " |")
            out.append("")
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m perception.evaluate", description=__doc__.split("\n")[0]
    )
    p.add_argument("checkpoints", nargs="+", help="checkpoint files (best.pt of a training run)")
    p.add_argument("--data", required=True, help="dataset holding the held-out episodes")
    p.add_argument(
        "--episodes",
        type=parse_episodes,
        default=None,
        help="held-out episode ids, e.g. '270-299' (default: the checkpoints' validation ones)",
    )
    p.add_argument("--shifted-data", default=None, help="separately generated shifted test set")
    p.add_argument("--noise", default="tof", help="DepthNoise preset of the noisy test sets")
    p.add_argument("--max-frames", type=int, default=None, help="frames per test set (seeded)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=False)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument(
        "--breakdown",
        action="store_true",
        help="also sort the false peaks by kind (duplicate, near in time, empty frame, elsewhere)",
    )
    p.add_argument("--out", default=None, help="write the report here (JSON)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        report = evaluate_checkpoints(
            args.checkpoints,
            args.data,
            episodes=args.episodes,
            shifted_data=args.shifted_data,
            noise_preset=args.noise,
            max_frames=args.max_frames,
            batch_size=args.batch_size,
            bf16=args.bf16,
            progress=not args.no_progress,
            breakdown=args.breakdown,
        )
    except (ValueError, *INPUT_ERRORS) as e:  # returned, not raised: main's status
        print(f"perception.evaluate: {e}", file=sys.stderr)
        return 2
    if args.out:
        write_json(Path(args.out), report)
    print(report_markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
