"""Ablation study of im2contact (paper Table 1 / Fig. 4): six models x seeds, two test sets.

Usage::

    python -m perception.ablate --seeds 5 --data data/contacts --epochs 10 --out runs/ablation
    python -m perception.ablate --seeds 5 --data data/contacts --shifted-data data/shifted
    # seeds split over two machines, then one table of all runs:
    python -m perception.ablate --seeds 3 --data data/contacts --out runs/abl_a
    python -m perception.ablate --seeds 2 --first-seed 3 --data data/contacts --out runs/abl_b
    python -m perception.ablate --merge runs/abl_a runs/abl_b --out runs/ablation

For each of the six :data:`perception.model.ABLATIONS` and each seed, a model is trained with
:func:`perception.train.train` and its best checkpoint is evaluated with the paper's metrics on

* ``sim``: held-out simulation episodes (a fixed test split of ``--data``, ``--test-fraction``
  of the episodes, never used for training or early stopping);
* ``sim+tof``: the same frames with time-of-flight depth noise
  (``contact_gym.noise.DepthNoise("tof")``: axial noise, edge dropout, holes, range limits)
  applied at test time to ``depth`` and to the object reference ``obj_ref``. Flow is left as
  stored (it was computed on clean depth), so this under-states the shift for flow models;
* ``shifted`` (with ``--shifted-data DIR``): every episode of a separately generated test
  set. Post-hoc noise cannot reproduce the other shifts of a real camera: a camera pose change
  (``contact_gym.noise.jitter_extrinsics``) changes the rendered images themselves, and
  unseen object sizes / scenes need new rollouts; generate such a set with
  ``python -m perception.generate`` under the shifted environment settings and pass it here.

With ``--calibrate`` (needs ``--select-by calibrated_f1``) each run's best checkpoint gets the
logit offset that its validation frames chose at that epoch folded into its output bias
(:func:`perception.calibrate.save_with_offset`), saved as ``calibrated.pt`` next to it, and
the test sets score that checkpoint: the shipped model's recipe, with the offset fitted on the
validation episodes rather than on separate ones.

Outputs in ``--out``: ``runs/<model>/seed<k>/`` (checkpoint, metrics, TensorBoard),
``ablation.json`` (every run's metrics and the aggregates) and ``ablation.md`` (one Table-1
style table per test set: mean ± standard error over seeds of Recall, Precision, F1 and average
true-positive distance in pixels).

``--merge DIR ...`` (:func:`merge_ablations`) writes one report of the runs of several
ablation outputs, e.g. models or seeds run on different machines. It refuses outputs whose
data, test split, test-set sizes, calibration or training settings differ, and duplicate
(model, seed) runs, so a merged table compares like with like.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

if __name__ == "__main__":
    # Must precede the first `import torch`: OpenMP threads that spin while waiting make
    # training several times slower on a CPU shared with other jobs (measured 6-10x on 2 busy
    # cores); passive waiting costs next to nothing on an idle machine.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from torch.utils.data import Dataset, Subset  # noqa: E402

from perception.atomic import atomic_open  # noqa: E402
from perception.augment import NoisyDepthDataset  # noqa: E402
from perception.calibrate import save_with_offset  # noqa: E402
from perception.checkpoint import load_checkpoint  # noqa: E402
from perception.model import ABLATIONS, ModelConfig  # noqa: E402
from perception.train import (  # noqa: E402
    TrainConfig,
    _json_safe,
    add_train_arguments,
    config_from_args,
    evaluate,
    train,
    write_json,
)

__all__ = [
    "NoisyDepthDataset",
    "aggregate",
    "markdown_table",
    "run_ablation",
    "merge_ablations",
    "build_test_sets",
    "main",
]

log = logging.getLogger(__name__)

METRIC_COLUMNS = (
    ("recall", "Recall ↑"),
    ("precision", "Precision ↑"),
    ("f1", "F1 ↑"),
    ("avg_tp_distance_px", "Avg. TP distance [px] ↓"),
)


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def aggregate(values: Sequence[float]) -> dict[str, float | int]:
    """Mean and standard error (``std(ddof=1) / sqrt(n)``, 0 for one value) of finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "se": float("nan"), "n": 0}
    se = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0
    return {"mean": float(v.mean()), "se": se, "n": int(v.size)}


def markdown_table(
    summary: Mapping[str, Mapping[str, Mapping[str, Any]]], title: str, with_se: bool = True
) -> str:
    """One Table-1 style markdown table: rows = models, columns = mean ± SE of the metrics
    (``with_se=False``: the means alone; a metric of a single run is printed without SE)."""
    header = "| method | " + " | ".join(label for _, label in METRIC_COLUMNS) + " |"
    lines = [f"### {title}", "", header, "|" + "---|" * (len(METRIC_COLUMNS) + 1)]
    for model, metrics in summary.items():
        cells = []
        for key, _ in METRIC_COLUMNS:
            a = metrics.get(key, {})
            mean, se = a.get("mean", float("nan")), a.get("se", float("nan"))
            digits = 2 if key == "avg_tp_distance_px" else 3
            cell = "n/a" if not math.isfinite(mean) else f"{mean:.{digits}f}"
            # One run has no standard error: print its value alone, not "± 0".
            if with_se and math.isfinite(mean) and a.get("n", 0) > 1:
                cell += f" ± {se:.{digits}f}"
            cells.append(cell)
        n = max((m.get("n", 0) for m in metrics.values()), default=0)
        label = f"{model} (n={n})" if with_se else model
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def build_test_sets(
    data: str,
    test_ids: Sequence[int],
    shifted: str | None,
    noise_preset: str,
    max_test_frames: int | None,
    seed: int,
    load_flow: bool,
    load_obj_ref: bool,
    heatmap_sigma: float,
) -> dict[str, Dataset]:
    """The test sets by name: ``sim`` (episodes ``test_ids`` of ``data``), ``sim+<noise>``,
    and with ``shifted`` also ``shifted`` and ``shifted+<noise>``.

    ``max_test_frames`` caps each set at a seeded random subset of frames (the same for every
    model). ``load_flow`` / ``load_obj_ref`` read only what the model uses.
    """
    from contact_gym.noise import DepthNoise
    from perception.data import ContactFrameDataset

    kw = dict(
        heatmap_sigma=heatmap_sigma, load_flow=load_flow, load_obj_ref=load_obj_ref, verify=False
    )

    def subset(ds: Dataset) -> Dataset:
        if max_test_frames is None or max_test_frames >= len(ds):
            return ds
        idx = np.random.default_rng(seed).choice(len(ds), max_test_frames, replace=False)
        return Subset(ds, np.sort(idx).tolist())

    sim = subset(ContactFrameDataset(data, episodes=list(test_ids), **kw))
    sets = {
        "sim": sim,
        f"sim+{noise_preset}": NoisyDepthDataset(sim, DepthNoise(noise_preset), seed),
    }
    if shifted:
        # The stand-in for real data combines all three shifts: the set's own rollouts bring
        # the camera pose and object sizes, the noise model brings the sensor.
        shifted_set = subset(ContactFrameDataset(shifted, **{**kw, "verify": True}))
        sets["shifted"] = shifted_set
        sets[f"shifted+{noise_preset}"] = NoisyDepthDataset(
            shifted_set, DepthNoise(noise_preset), seed
        )
    return sets


def run_ablation(
    base: TrainConfig,
    *,
    data: str,
    out: str | Path,
    seeds: int = 5,
    models: Sequence[str] | None = None,
    shifted_data: str | None = None,
    test_fraction: float = 0.1,
    noise_preset: str = "tof",
    max_test_frames: int | None = None,
    calibrate: bool = False,
    first_seed: int = 0,
) -> dict[str, Any]:
    """Train and evaluate ``models`` x ``seeds``; write ``ablation.json`` and ``ablation.md``.

    The seeds are ``first_seed, ..., first_seed + seeds - 1``.

    ``base`` provides every training setting except ``data``, ``model``, ``seed``,
    ``episodes`` and ``out_dir``. Existing runs in ``out/runs`` are overwritten (no resume).
    ``calibrate`` scores each run with its best epoch's validation offset folded in (see the
    module docstring).
    """
    from perception.data import split_episodes, verify_dataset

    if calibrate and base.select_by != "calibrated_f1":
        raise ValueError(
            "calibrate uses the logit offset the validation frames chose during training: "
            f"set select_by='calibrated_f1' (--select-by calibrated_f1), not {base.select_by!r}"
        )
    if seeds < 1 or first_seed < 0:
        raise ValueError(f"need seeds >= 1 and first_seed >= 0, got {seeds} and {first_seed}")
    out = Path(out)
    models = list(models or ABLATIONS)
    unknown = [m for m in models if m not in ABLATIONS]
    if unknown:
        raise ValueError(f"unknown models {unknown}; choose from {list(ABLATIONS)}")
    manifest = verify_dataset(data)
    pool, test_ids = split_episodes(
        manifest, val_fraction=test_fraction, seed=10_000 + base.split_seed
    )
    if not test_ids:
        raise ValueError("the dataset has too few episodes for a test split")
    runs: list[dict[str, Any]] = []
    for model in models:
        mc: ModelConfig = ModelConfig.from_name(model)
        sets = build_test_sets(
            data,
            test_ids,
            shifted_data,
            noise_preset,
            max_test_frames,
            seed=base.split_seed,
            load_flow=mc.flow,
            load_obj_ref=mc.obj_ref,
            heatmap_sigma=base.heatmap_sigma,
        )
        for s in range(first_seed, first_seed + seeds):
            run_dir = out / "runs" / _slug(model) / f"seed{s}"
            cfg = TrainConfig(
                **{
                    **base.to_dict(),
                    "data": data,
                    "model": model,
                    "seed": s,
                    "episodes": list(pool),
                    "out_dir": str(run_dir),
                    "log_dir": None,
                }
            )
            log.info("== %s, seed %d -> %s", model, s, run_dir)
            result = train(cfg)
            ckpt = load_checkpoint(result["checkpoint"])
            net = ckpt.build_model()
            entry: dict[str, Any] = {
                "model": model,
                "seed": s,
                "checkpoint": result["checkpoint"],
                "best_epoch": result["best_epoch"],
                "epochs_run": result["epochs_run"],
                "val": result["best"],
                "test": {},
            }
            if calibrate:
                offset = float(result["best"]["calibrated_offset"])
                saved = save_with_offset(
                    ckpt,
                    net,
                    offset,
                    run_dir / "calibrated.pt",
                    {
                        "fitted_on": "validation frames of the best epoch",
                        "episodes": ckpt.train_info.get("val_episodes"),
                        "source_checkpoint": str(result["checkpoint"]),
                    },
                )
                entry["checkpoint"] = str(saved)
                entry["calibration_offset"] = offset
                grid = [float(b) for b in base.calibration_offsets]
                # At the end of the swept range, the best offset may lie beyond it.
                entry["calibration_at_grid_edge"] = offset in (min(grid), max(grid))
                log.info("   calibrated: offset %+.2f -> %s", offset, saved)
            for name, ds in sets.items():
                entry["test"][name] = evaluate(
                    net,
                    ckpt.normalization,
                    ds,
                    batch_size=base.eval_batch_size or 2 * base.batch_size,
                    bf16=base.bf16,
                    num_workers=base.num_workers,
                    progress=base.progress,
                    desc=f"test {name}",
                )
                m = entry["test"][name]
                log.info(
                    "   %s: P %.3f R %.3f F1 %.3f d %.2f",
                    name,
                    m["precision"],
                    m["recall"],
                    m["f1"],
                    m["avg_tp_distance_px"],
                )
            runs.append(entry)
            _write_outputs(out, runs, models, test_ids, data, shifted_data, calibrate)
    return _write_outputs(out, runs, models, test_ids, data, shifted_data, calibrate)


def _write_outputs(
    out: Path,
    runs: list[dict[str, Any]],
    models: Sequence[str],
    test_ids: Sequence[int],
    data: str,
    shifted: str | None,
    calibrated: bool = False,
) -> dict[str, Any]:
    test_names = list(dict.fromkeys(n for r in runs for n in r["test"]))
    summary: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for name in test_names:
        summary[name] = {}
        for model in models:
            rs = [r["test"][name] for r in runs if r["model"] == model and name in r["test"]]
            if rs:
                summary[name][model] = {
                    key: aggregate([r[key] for r in rs]) for key, _ in METRIC_COLUMNS
                }
    report = {
        "data": data,
        "shifted_data": shifted,
        "calibrated": calibrated,
        "test_episodes": [int(i) for i in test_ids],
        "summary": summary,
        "runs": runs,
    }
    write_json(out / "ablation.json", report)
    titles = {
        "sim": "Held-out simulation",
        "shifted": f"Shifted test set ({shifted})",
    }
    md = [
        "# im2contact ablations\n",
        "Mean ± standard error over seeds; pooled over all frames of each test set "
        "(NMS 0.01 / 5 px / 15 peaks, Hungarian matching, 15 px)"
        + (
            "; each run with the logit offset its validation frames chose folded in.\n"
            if calibrated
            else ".\n"
        ),
    ]
    for name in test_names:
        base_name, _, noise = name.partition("+")
        title = titles.get(name) or f"{titles[base_name]} + {noise} depth noise"
        md.append(markdown_table(summary[name], title))
    md.append(_per_run_table(runs, calibrated, "shifted" in test_names))
    with atomic_open(out / "ablation.md", "w") as fh:
        fh.write("\n".join(md))
    return _json_safe(report)


# Settings that do not change what a run learns, or that differ between runs by design.
_RUN_SPECIFIC = ("model", "seed", "out_dir", "log_dir", "progress", "num_workers", "threads")


def _run_settings(run: Mapping[str, Any], source: Path) -> dict[str, Any]:
    """The training settings a run shares with every other run of its table."""
    metrics = Path(run["checkpoint"]).parent / "metrics.json"
    if not metrics.is_file():
        raise FileNotFoundError(
            f"{source}: run {run['model']!r} seed {run['seed']} has no {metrics}; the merge "
            "compares every run's training settings and needs the run directories"
        )
    cfg = json.loads(metrics.read_text())["train_config"]
    return {k: v for k, v in cfg.items() if k not in _RUN_SPECIFIC}


def _per_run_table(runs: Sequence[Mapping[str, Any]], calibrated: bool, shifted: bool) -> str:
    """Markdown table of every run: best epoch, calibration offset, sim (and shifted) F1."""

    def f1(r: Mapping[str, Any], name: str) -> str:
        v = r["test"].get(name, {}).get("f1")
        return "n/a" if v is None or not math.isfinite(v) else f"{v:.3f}"

    cols = ["model", "seed", "best epoch / run"]
    cols += ["calibration offset"] if calibrated else []
    cols += ["sim F1"] + (["shifted F1"] if shifted else [])
    lines = ["### Per run", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    edge = False
    for r in runs:
        cells = [r["model"], str(r["seed"]), f"{r['best_epoch']} / {r['epochs_run']}"]
        if calibrated:
            mark = " (edge)" if r.get("calibration_at_grid_edge") else ""
            edge |= bool(mark)
            cells.append(f"{r['calibration_offset']:+.2f}{mark}")
        cells.append(f1(r, "sim"))
        if shifted:
            cells.append(f1(r, "shifted"))
        lines.append("| " + " | ".join(cells) + " |")
    if edge:
        lines += [
            "",
            "(edge): the best offset is the end of the swept range, so a better one may lie "
            "beyond it (`TrainConfig.calibration_offsets`).",
        ]
    return "\n".join(lines) + "\n"


def merge_ablations(sources: Sequence[str | Path], out: str | Path) -> dict[str, Any]:
    """One ablation report of the runs of several :func:`run_ablation` outputs.

    Each source is an ``--out`` folder (its ``ablation.json`` and run directories). They must
    share the dataset, the shifted set, the test episodes, calibration, each test set's frame
    count and every training setting but model and seed; a (model, seed) pair may appear only
    once. Writes ``ablation.json`` and ``ablation.md`` to ``out`` (the runs stay where they are).
    """
    if len(sources) < 2:
        raise ValueError(f"merge needs at least two ablation outputs, got {len(sources)}")
    reports = []
    for src in map(Path, sources):
        path = src / "ablation.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: not an ablation output")
        reports.append((src, json.loads(path.read_text())))
    first_src, first = reports[0]
    for key in ("data", "shifted_data", "calibrated", "test_episodes"):
        for src, rep in reports[1:]:
            if rep.get(key) != first.get(key):
                raise ValueError(
                    f"cannot merge {src} with {first_src}: {key} differs "
                    f"({rep.get(key)!r} vs {first.get(key)!r})"
                )
    runs: list[dict[str, Any]] = []
    seen: dict[tuple[str, int], Path] = {}
    ref_settings: dict[str, Any] | None = None
    ref_frames: dict[str, int] | None = None
    for src, rep in reports:
        for run in rep["runs"]:
            key = (run["model"], int(run["seed"]))
            if key in seen:
                raise ValueError(f"{key[0]!r} seed {key[1]} is in both {seen[key]} and {src}")
            seen[key] = src
            settings = _run_settings(run, src)
            if rep.get("calibrated") and "calibration_at_grid_edge" not in run:
                grid = [float(b) for b in settings["calibration_offsets"]]
                run = {
                    **run,
                    "calibration_at_grid_edge": run["calibration_offset"] in (min(grid), max(grid)),
                }
            frames = {name: m["frames"] for name, m in run["test"].items()}
            if ref_settings is None:
                ref_settings, ref_frames = settings, frames
            if settings != ref_settings:
                diff = sorted(
                    k
                    for k in settings.keys() | ref_settings.keys()
                    if settings.get(k) != ref_settings.get(k)
                )
                raise ValueError(
                    f"{src}: run {key[0]!r} seed {key[1]} was trained with other settings "
                    f"than {first_src}'s first run: {diff}"
                )
            if frames != ref_frames:
                raise ValueError(
                    f"{src}: run {key[0]!r} seed {key[1]} was scored on other test sets "
                    f"({frames} frames vs {ref_frames})"
                )
            runs.append(run)
    present = {r["model"] for r in runs}
    models = [m for m in ABLATIONS if m in present]
    runs.sort(key=lambda r: (models.index(r["model"]), r["seed"]))
    return _write_outputs(
        Path(out),
        runs,
        models,
        first["test_episodes"],
        first["data"],
        first["shifted_data"],
        bool(first["calibrated"]),
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m perception.ablate",
        description="Train the six Table-1 ablations x seeds and report sim / noisy / shifted metrics.",
    )
    p.add_argument("--data", help="training dataset (a test split is held out)")
    p.add_argument("--seeds", type=int, default=5, help="number of seeds per model")
    p.add_argument(
        "--first-seed", type=int, default=0, help="seeds are first-seed, first-seed+1, ..."
    )
    p.add_argument(
        "--merge",
        nargs="+",
        metavar="DIR",
        default=None,
        help="instead of training: one report in --out of the runs of these ablation outputs",
    )
    p.add_argument("--out", default="runs/ablation")
    p.add_argument("--models", nargs="+", default=None, help=f"subset of {list(ABLATIONS)}")
    p.add_argument("--shifted-data", default=None, help="separately generated shifted test set")
    p.add_argument("--test-fraction", type=float, default=0.1)
    p.add_argument("--noise", default="tof", help="DepthNoise preset for the noisy test set")
    p.add_argument(
        "--max-test-frames",
        type=int,
        default=None,
        help="score at most this many frames of each test set (a seeded random subset)",
    )
    p.add_argument(
        "--calibrate",
        action="store_true",
        help="score each run with its best epoch's validation logit offset folded in "
        "(needs --select-by calibrated_f1)",
    )
    add_train_arguments(p, TrainConfig(epochs=10))
    return p


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.merge:
        report = merge_ablations(args.merge, args.out)
        print((Path(args.out) / "ablation.md").read_text())
        return report
    if not args.data:
        parser.error("--data is required (unless --merge)")
    if args.seeds < 1 or args.first_seed < 0:
        parser.error(
            f"--seeds must be at least 1 and --first-seed at least 0, got {args.seeds} and "
            f"{args.first_seed}"
        )
    base = config_from_args(args)
    from perception.cli import input_errors_exit

    with input_errors_exit("perception.ablate"):  # a bad --data or --shifted-data
        report = run_ablation(
            base,
            data=args.data,
            out=args.out,
            seeds=args.seeds,
            models=args.models,
            shifted_data=args.shifted_data,
            test_fraction=args.test_fraction,
            noise_preset=args.noise,
            max_test_frames=args.max_test_frames,
            calibrate=args.calibrate,
            first_seed=args.first_seed,
        )
    print((Path(args.out) / "ablation.md").read_text())
    return report


if __name__ == "__main__":
    main()
