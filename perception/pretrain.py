"""Create the shipped small im2contact model: generate data if needed, train, write weights.

Usage::

    python -m perception.pretrain                      # defaults: ~1.5 h on a 2-core CPU
    python -m perception.pretrain --data data/im2contact_small --episodes 80 --epochs 6 \\
        --calibration-episodes 10 --out runs/small.pt     # a quicker, weaker model

Steps:

1. if ``--data`` has no complete ``manifest.json``, run :func:`perception.generate.main`
   for ``--episodes`` + ``--calibration-episodes`` episodes (``--frames-per-episode``,
   ``--width``, ``--height``, ``--gen-workers``); an interrupted generation resumes when
   rerun. An existing complete dataset is used as is.
2. :func:`perception.train.train` on the first ``--episodes`` of it (a seeded share held
   out for early stopping and the choice of the best epoch by calibrated F1).
3. the best checkpoint is written to ``--out`` (default: the package's
   ``perception/weights/im2contact_small.pt``, which :meth:`Im2Contact.from_pretrained` loads by
   default) and the training metrics next to it (same name, ``.json``); TensorBoard logs go to
   ``--log-dir`` (default ``runs/pretrain/tb``).
4. with ``--calibration-episodes`` (default 30) the output offset is fitted on the last
   episodes, which neither trained nor validated the model (:mod:`perception.calibrate`), and
   folded into the written checkpoint.

The defaults are the settings of the shipped weights: 900 + 30 episodes x 150 frames at
320 x 240, im2contact with ``base_channels=8``, a 1.25 px target blur, 16 epochs of 8,000
frames drawn anew each epoch, validation on 1,500 held-out frames, selection and early
stopping (patience 6) by calibrated validation F1. The shipped file was made with
``perception.train`` and ``perception.calibrate`` and an explicit split (README); on the
2-core CPU here: ~25 min of generation for 600 episodes (70 frames/s with 2 workers), ~12
min to read the crops into memory once, then ~2 min per epoch with bfloat16 autocast (on by
default where the CPU supports it natively), next to another training run with one thread
each. Other thread counts give slightly different weights. ``--episodes`` / ``--epochs`` /
``--train-frames-per-epoch`` trade time for accuracy.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __name__ == "__main__":
    # Must precede the first `import torch`: OpenMP threads that spin while waiting make
    # training several times slower on a CPU shared with other jobs (measured 6-10x on 2 busy
    # cores); passive waiting costs next to nothing on an idle machine.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402

from perception.model import ABLATIONS  # noqa: E402
from perception.train import (  # noqa: E402
    TrainConfig,
    _json_safe,
    add_train_arguments,
    config_from_args,
    train,
    write_json,
)

__all__ = ["main", "ensure_data", "default_out", "bf16_supported"]

log = logging.getLogger(__name__)

DEFAULTS = TrainConfig(
    epochs=16,
    batch_size=16,
    patience=6,
    select_by="calibrated_f1",
    val_fraction=0.1,
    heatmap_sigma=1.25,
    train_frames_per_epoch=8000,
    max_val_frames=1500,
    model_overrides={"base_channels": 8},
)


# Episodes generated beyond --episodes to fit the output offset on (perception.calibrate).
DEFAULT_CALIBRATION_EPISODES = 30


def default_out() -> Path:
    """``perception/weights/im2contact_small.pt`` inside the installed package."""
    return Path(__file__).resolve().parent / "weights" / "im2contact_small.pt"


def bf16_supported() -> bool:
    """Whether this CPU runs bfloat16 convolutions natively (AVX512-BF16 / AMX)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except Exception:
        return False


def _manifest_complete(root: Path) -> bool:
    path = root / "manifest.json"
    if not path.is_file():
        return False
    try:
        return bool(json.loads(path.read_text()).get("complete", False))
    except (OSError, ValueError):
        return False


def ensure_data(
    root: str | os.PathLike,
    *,
    episodes: int,
    frames_per_episode: int | None,
    width: int,
    height: int,
    workers: int,
    seed: int = 0,
    progress: bool = True,
) -> Path:
    """Generate the dataset at ``root`` with :mod:`perception.generate` unless it is complete.

    Raises
    ------
    RuntimeError
        The generator failed (e.g. an existing incomplete dataset with another config).
    """
    root = Path(root)
    if _manifest_complete(root):
        log.info("using the existing dataset at %s", root)
        return root
    from perception import generate

    argv = [
        "--episodes",
        str(episodes),
        "--workers",
        str(workers),
        "--out",
        str(root),
        "--width",
        str(width),
        "--height",
        str(height),
        "--seed",
        str(seed),
    ]
    if frames_per_episode:
        argv += ["--frames-per-episode", str(frames_per_episode)]
    if not progress:
        argv.append("--no-progress")
    log.info("generating data: python -m perception.generate %s", " ".join(argv))
    rc = generate.main(argv)
    if rc:
        raise RuntimeError(
            f"data generation failed (exit status {rc}); see the message above. To start "
            f"over, remove {root} or pass another --data folder"
        )
    return root


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m perception.pretrain",
        description="Generate data (if missing) and train the shipped small im2contact model.",
    )
    p.add_argument("--data", default="data/im2contact_small", help="dataset folder")
    p.add_argument(
        "--episodes",
        type=int,
        default=900,
        help="episodes to generate for training and validation",
    )
    p.add_argument(
        "--frames-per-episode", type=int, default=None, help="default: whole episodes (150)"
    )
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument(
        "--gen-workers",
        type=int,
        default=max(1, min(os.cpu_count() or 1, 8)),
        help="generation worker processes",
    )
    p.add_argument("--data-seed", type=int, default=0, help="base seed of the generated data")
    p.add_argument(
        "--calibration-episodes",
        type=int,
        default=DEFAULT_CALIBRATION_EPISODES,
        help="generate this many episodes more, train without them, and fit the output offset "
        "of the best checkpoint on them (perception.calibrate); 0: no calibration",
    )
    p.add_argument("--model", default="im2contact", help=f"one of {list(ABLATIONS)}")
    p.add_argument("--out", default=None, help=f"checkpoint path (default {default_out()})")
    p.add_argument("--log-dir", default="runs/pretrain/tb", help="TensorBoard folder")
    p.add_argument("--seed", type=int, default=0)
    add_train_arguments(p, DEFAULTS)
    # None = auto: all cores; bf16 where the CPU has native bfloat16 (AVX512-BF16 / AMX).
    p.set_defaults(bf16=None, threads=None)
    return p


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.threads is None:
        args.threads = os.cpu_count() or 1
    if args.bf16 is None:
        args.bf16 = bf16_supported()
    out = Path(args.out) if args.out else default_out()
    if args.calibration_episodes < 0 or args.episodes < 1:
        print("error: --episodes must be >= 1 and --calibration-episodes >= 0", file=sys.stderr)
        raise SystemExit(2)
    try:
        ensure_data(
            args.data,
            episodes=args.episodes + args.calibration_episodes,
            frames_per_episode=args.frames_per_episode,
            width=args.width,
            height=args.height,
            workers=args.gen_workers,
            seed=args.data_seed,
            progress=not args.no_progress,
        )
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    cfg = config_from_args(
        args,
        data=str(args.data),
        model=args.model,
        out_dir=str(out.parent),
        checkpoint_name=out.name,
        metrics_name=out.with_suffix(".json").name,
        # The latest epoch's weights go next to the checkpoint, but not into the package.
        last_checkpoint_name=None
        if out.resolve() == default_out()
        else f"{out.stem}_last{out.suffix}",
        log_dir=args.log_dir,
        seed=args.seed,
        # The calibration episodes (the last ones) neither train nor validate the model.
        episodes=list(range(args.episodes)) if args.calibration_episodes else None,
    )
    log.info("training %s (bf16=%s, threads=%s) -> %s", args.model, cfg.bf16, cfg.threads, out)
    result = train(cfg)
    calibration = None
    if args.calibration_episodes:
        from perception.calibrate import calibrate_checkpoint

        episodes = range(args.episodes, args.episodes + args.calibration_episodes)
        log.info("calibrating %s on episodes %d-%d", out, episodes[0], episodes[-1])
        _, cal = calibrate_checkpoint(
            out, str(args.data), list(episodes), out, bf16=cfg.bf16, progress=not args.no_progress
        )
        best_cal = cal.table[cal.offset]
        calibration = {"offset": cal.offset, "frames": cal.frames, "f1": best_cal["f1"]}
        result["calibration"] = {**cal.to_dict(), "episodes": list(episodes)}
        write_json(result["metrics_file"], result)
    best = result["best"] or {}
    summary = {
        "checkpoint": str(out),
        "last_checkpoint": result["last_checkpoint"],
        "metrics": result["metrics_file"],
        "best_epoch": result["best_epoch"],
        "epochs_run": result["epochs_run"],
        "val": {k: best.get(k) for k in ("precision", "recall", "f1", "avg_tp_distance_px")},
        "minutes": round(result["elapsed_s"] / 60.0, 1),
        "calibration": calibration,
    }
    print(json.dumps(_json_safe(summary), indent=2))
    return result


if __name__ == "__main__":
    main()
