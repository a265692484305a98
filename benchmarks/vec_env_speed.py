"""Benchmark: env steps/s of an async Gymnasium vector env with N = 1 and N = 2 sub-envs.

Each sub-env is its own process (``gym.make_vec(..., vectorization_mode="async")``, forked:
the envs create their GL context lazily, in the worker). Reported: total env steps/s over all
sub-envs for each N and the scaling ratio steps/s(N=2) / steps/s(N=1); 2.0 is perfect
scaling. The ratio is only meaningful on an otherwise idle machine with at least N free
cores: other load takes the cores the second env would use.

    LP_NUM_THREADS=1 python benchmarks/vec_env_speed.py              # ContactPanda-v0, 320x240
    python benchmarks/vec_env_speed.py --env ToolPush-v0 --ns 1 2 4
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym

import contact_gym  # noqa: F401  (registers the envs)


def measure(env_id: str, n: int, steps: int, warmup: int, width: int, height: int, seed: int):
    """(steps/s over all sub-envs, seconds) of ``steps`` vector steps after ``warmup``."""
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="async", width=width, height=height)
    try:
        space = venv.action_space
        space.seed(seed)
        actions = [space.sample() for _ in range(warmup + steps)]
        venv.reset(seed=seed)
        for a in actions[:warmup]:  # GL context, caches
            venv.step(a)
        t0 = time.perf_counter()
        for a in actions[warmup:]:
            venv.step(a)
        dt = time.perf_counter() - t0
    finally:
        venv.close()
    return n * steps / dt, dt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="ContactPanda-v0")
    p.add_argument("--ns", type=int, nargs="+", default=[1, 2], help="numbers of sub-envs")
    p.add_argument(
        "--steps",
        type=int,
        default=120,
        help="timed vector steps (with --warmup below the 150-frame episode: no auto-reset)",
    )
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    os.environ.setdefault("LP_NUM_THREADS", "1")  # one rasterizer thread per env (CPU EGL)

    print(
        f"{args.env} at {args.width}x{args.height}, async vector env, {args.steps} timed steps "
        f"per sub-env; {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}"
    )
    rates = {}
    for n in args.ns:
        rate, dt = measure(args.env, n, args.steps, args.warmup, args.width, args.height, args.seed)
        rates[n] = rate
        print(f"N={n}: {rate:7.1f} env steps/s ({rate / n:6.1f} per env, {dt:.1f} s)")
    base = args.ns[0]
    for n in args.ns[1:]:
        ratio = rates[n] / rates[base]
        print(
            f"scaling ratio steps/s(N={n}) / steps/s(N={base}) = {ratio:.2f} "
            f"(ideal {n / base:.1f}, efficiency {100 * ratio * base / n:.0f}%)"
        )
    print(
        "note: the ratio is only meaningful on an otherwise idle machine with at least "
        f"{max(args.ns)} free cores (load average now {os.getloadavg()[0]:.2f})"
    )


if __name__ == "__main__":
    main()
