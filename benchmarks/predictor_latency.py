"""Benchmark: batch-1 latency of Im2Contact.predict on one CPU thread (fp32 and bf16).

Uses the shipped weights (``--weights`` to choose another checkpoint; ``--random`` builds an
untrained im2contact of the default size instead). Inputs are a real ContactPanda frame: the
depth image, the previous depth (flow is computed inside, as in the env wrapper), the object
reference and the EE pixel. Target (issue 3): at most 10 ms per frame for the crop model.

    OMP_WAIT_POLICY=PASSIVE python benchmarks/predictor_latency.py
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from contact_gym.envs import ContactPandaEnv  # noqa: E402
from perception.checkpoint import Normalization  # noqa: E402
from perception.model import Im2ContactNet, ModelConfig  # noqa: E402
from perception.predictor import Im2Contact  # noqa: E402


def _time(fn, repeats: int) -> tuple[float, float]:
    for _ in range(3):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), float(np.percentile(times, 90))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default=None)
    parser.add_argument("--random", action="store_true", help="untrained default-size model")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)

    env = ContactPandaEnv()
    obs, info = env.reset(seed=0)
    ref, ref_uv = env.render_object_reference(), info["ee_pixel"]
    prev = obs["depth"]
    obs, _, _, _, info = env.step(np.array([0.0, 0.0, -0.02]))
    depth, ee_uv = obs["depth"], obs["ee_pixel"]
    env.close()

    inputs = dict(prev_depth=prev, obj_ref=ref, obj_ref_ee_uv=ref_uv)
    for bf16 in (False, True):
        if args.random:
            net = Im2ContactNet(ModelConfig()).eval()
            model = Im2Contact(net, Normalization(1.2, 0.4, 1.0), threads=1, bf16=bf16)
        else:
            model = Im2Contact.from_pretrained(args.weights, threads=1, bf16=bf16)
        med, p90 = _time(lambda m=model: m.predict(depth, ee_uv, **inputs), args.repeats)
        print(
            f"{model.model.config.name} bf16={bf16}: median {med * 1e3:.1f} ms, "
            f"p90 {p90 * 1e3:.1f} ms per frame (batch 1, 1 thread, flow and obj-ref cache "
            f"included); ratio to the 10 ms target {med / 0.010:.2f}"
        )


if __name__ == "__main__":
    main()
