"""Benchmark: env + Im2ContactObservation steps/s on one core (issue 4 target: >= 30 with the model).

Runs BookInsertion-v0 at 320x240 with the contact observation from the shipped im2contact
model (1 thread; fp32 and bf16) and from ground truth, random actions.

    OMP_WAIT_POLICY=PASSIVE LP_NUM_THREADS=1 taskset -c 0 python benchmarks/wrapper_speed.py
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import contact_gym  # noqa: E402, F401
from contact_gym.wrappers import Im2ContactObservation  # noqa: E402
from perception.predictor import Im2Contact  # noqa: E402


def steps_per_second(env: gym.Env, steps: int, seed: int) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(3):
        env.step(env.action_space.sample())
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="BookInsertion-v0")
    parser.add_argument(
        "--steps",
        type=int,
        default=300,
        help="timed steps per source (default 300: 100 are too few to tell +-15%% apart on a noisy host)",
    )
    args = parser.parse_args()
    runs = {
        "ground_truth": lambda: Im2ContactObservation(gym.make(args.task), source="ground_truth"),
        "model fp32": lambda: Im2ContactObservation(
            gym.make(args.task), "model", Im2Contact.from_pretrained(threads=1)
        ),
        "model bf16": lambda: Im2ContactObservation(
            gym.make(args.task), "model", Im2Contact.from_pretrained(threads=1, bf16=True)
        ),
    }
    for name, make in runs.items():
        env = make()
        sps = steps_per_second(env, args.steps, seed=0)
        env.close()
        print(f"{args.task} + contact={name}: {sps:5.1f} steps/s (target 30: ratio {sps / 30:.2f})")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
