"""Speed of the features extractor's heatmap CNN in float32 and under bfloat16 autocast.

One PPO / cloning minibatch (256 observations of a ground-truth agent: a 45 x 55 heatmap
and 60 vector entries) through :class:`policies.extractors.ContactFeaturesExtractor`,
forward and backward, on one thread. Prints the time per minibatch of each, the speed-up
of bfloat16 and its ratio to the target (1.5x), how far the bfloat16 features are from
the float32 ones (the largest difference over the features' scale), and the time of a
rollout step's inference (``--n-envs`` observations, no gradients).

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/extractor_speed.py

A CPU without bfloat16 units (AMX, AVX-512 BF16) shows a speed-up below 1: leave
``--bf16`` off there.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from policies.extractors import ContactFeaturesExtractor

TARGET_SPEEDUP = 1.5


def observation_space(height: int, width: int, vector: int) -> gym.spaces.Dict:
    """A ground-truth agent's observations: one heatmap and one vector of the given sizes."""
    return gym.spaces.Dict(
        {
            "contact_heatmap": gym.spaces.Box(0.0, 1.0, (height, width), np.float32),
            "proprio": gym.spaces.Box(-np.inf, np.inf, (vector,), np.float32),
        }
    )


def time_minibatch(extractor, batch: dict, repeats: int) -> float:
    """Median seconds of one forward and backward pass over ``batch``."""
    times = []
    for _ in range(repeats):
        extractor.zero_grad(set_to_none=True)
        start = time.perf_counter()
        extractor(batch).sum().backward()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def time_rollout_step(extractor, batch: dict, repeats: int) -> float:
    """Median seconds of one forward pass without gradients (a rollout step's inference)."""
    times = []
    with torch.no_grad():
        for _ in range(repeats):
            start = time.perf_counter()
            extractor(batch)
            times.append(time.perf_counter() - start)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--heatmap", type=int, nargs=2, default=(45, 55), metavar=("H", "W"))
    parser.add_argument("--vector", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--n-envs", type=int, default=2, help="observations of a rollout step")
    args = parser.parse_args(argv)
    if min(args.batch, args.repeats, args.vector) < 1 or not 1 <= args.n_envs <= args.batch:
        parser.error("--batch, --repeats, --vector must be >= 1, --n-envs in [1, --batch]")
    if min(args.heatmap) < 8:
        parser.error("--heatmap: both sides must be at least 8 px (the CNN's smallest map)")
    torch.set_num_threads(1)
    torch.manual_seed(0)
    space = observation_space(*args.heatmap, args.vector)
    extractor = ContactFeaturesExtractor(space, map_keys=("contact_heatmap",))
    rng = np.random.default_rng(0)
    batch = {
        key: torch.as_tensor(rng.random((args.batch, *s.shape), dtype=np.float32))
        for key, s in space.spaces.items()
    }
    step = {key: value[: args.n_envs] for key, value in batch.items()}
    figures, steps = {}, {}
    for bf16 in (False, True, False, True):  # interleaved: a busy machine hits both alike
        extractor.bf16 = bf16
        time_minibatch(extractor, batch, 3)  # warm-up (oneDNN picks its kernels)
        figures.setdefault(bf16, []).append(time_minibatch(extractor, batch, args.repeats))
        steps.setdefault(bf16, []).append(time_rollout_step(extractor, step, 10 * args.repeats))
    fp32, bf16 = min(figures[False]), min(figures[True])
    step_fp32, step_bf16 = min(steps[False]), min(steps[True])
    with torch.no_grad():
        extractor.bf16 = False
        exact = extractor(batch)
        extractor.bf16 = True
        approx = extractor(batch)
    error = float((approx - exact).abs().max() / exact.abs().max())
    speedup = fp32 / bf16
    print(
        f"extractor minibatch of {args.batch} ({args.heatmap[0]}x{args.heatmap[1]} heatmap), "
        f"forward + backward, 1 thread: float32 {fp32 * 1e3:.1f} ms, bfloat16 {bf16 * 1e3:.1f} "
        f"ms, speed-up {speedup:.2f}x, ratio to the {TARGET_SPEEDUP}x target "
        f"{speedup / TARGET_SPEEDUP:.2f}; largest feature difference {error:.2%} of their scale"
    )
    print(
        f"rollout step ({args.n_envs} observations, forward only): float32 "
        f"{step_fp32 * 1e3:.2f} ms, bfloat16 {step_bf16 * 1e3:.2f} ms"
    )
    return {
        "fp32_ms": fp32 * 1e3,
        "bf16_ms": bf16 * 1e3,
        "speedup": speedup,
        "error": error,
        "step_fp32_ms": step_fp32 * 1e3,
        "step_bf16_ms": step_bf16 * 1e3,
    }


if __name__ == "__main__":
    main()
