"""Benchmark: training-data generation frames/s per worker, render, flow and labels included.

Runs ``perception.generate`` on a temporary folder (deleted afterwards) and prints the
frames/s per worker after start-up, the ratio to the target (issue 3: 80 frames/s per
core) and where a frame's time goes. One worker per core is the intended setup, so measure
one worker on one core::

    LP_NUM_THREADS=1 taskset -c 0 python benchmarks/generate_speed.py

and ``--workers 2`` (no taskset) for the scaling over two cores.
"""

from __future__ import annotations

import argparse
import tempfile

from perception.data import GenerationConfig
from perception.generate import run_generation

TARGET_FPS_PER_CORE = 80.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4, help="episodes per worker")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    episodes = args.episodes * args.workers
    cfg = GenerationConfig(episodes=episodes, seed=args.seed, episodes_per_shard=args.episodes)
    with tempfile.TemporaryDirectory(prefix="generate_speed_") as out:
        summary = run_generation(
            cfg, out, workers=args.workers, progress=False, log=lambda *_: None
        )
    print(summary.text().split(": ", 1)[1])
    per_worker = summary.steady_fps / args.workers
    print(
        f"per worker after start-up: {per_worker:.1f} frames/s "
        f"({1e3 / per_worker:.1f} ms/frame); ratio to the target of "
        f"{TARGET_FPS_PER_CORE:.0f}: {per_worker / TARGET_FPS_PER_CORE:.2f}"
    )


if __name__ == "__main__":
    main()
