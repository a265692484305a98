"""Benchmark: ContactPanda-v0 env steps/s with depth observations vs. the physics+render floor.

The floor is measured in the same process on the same compiled scene: each env step is
replayed from the state it started in as the same number of raw ``mj_step`` calls plus one
depth render, nothing else. The ratio env/floor
(time per step) shows what the controller, contact labelling and observation assembly
cost on top. Target (issue 2): ratio <= 1.15 and >= 60 env steps/s on one core.

Run on one core with ``LP_NUM_THREADS=1 taskset -c 0 python benchmarks/env_speed.py``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import mujoco
import numpy as np

from contact_gym.envs import EnvConfig
from policies.exploration import OUExplorationPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    env = gym.make("ContactPanda-v0", env_config=EnvConfig(action_mode="tick"))
    base = env.unwrapped
    policy = OUExplorationPolicy(seed=args.seed)
    obs, _ = env.reset(seed=args.seed)
    policy.reset(obs["proprio"][14:17])
    actions = [policy.act(env) for _ in range(args.steps)]
    # Warm up the renderer and caches.
    for a in actions[:5]:
        env.step(a)

    m, d = base.model, base.data
    steps_per_frame = base.substeps * base.ticks_per_frame
    groups = base._groups
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(m, spec))
    # The floor replays each env step from the state it started in, on its own mjData so
    # the env's rollout is left as it is: same contacts, same cost. Pairing env and floor
    # step by step lets the host's load, which comes and goes within seconds on a shared
    # machine, hit both alike; the median of the per-step ratios ignores the bursts.
    replay = mujoco.MjData(m)
    env_times, floor_times, n_contact_frames = [], [], 0
    for a in actions[5:]:
        mujoco.mj_getState(m, d, state, spec)
        t0 = time.perf_counter()
        _, _, _, _, info = env.step(a)
        env_times.append(time.perf_counter() - t0)
        n_contact_frames += len(info["contacts"]) > 0
        mujoco.mj_setState(m, replay, state, spec)
        t0 = time.perf_counter()
        mujoco.mj_step(m, replay, nstep=steps_per_frame)
        base.renderer.render(replay, base.info_ids.camera, groups, rgb=False, depth=True)
        floor_times.append(time.perf_counter() - t0)
    env_t, floor_t = np.asarray(env_times), np.asarray(floor_times)
    env_time, floor_time = float(np.median(env_t)), float(np.median(floor_t))
    ratio = float(np.median(env_t / floor_t))
    args.steps = len(env_t)

    print(f"env:   {1.0 / env_time:7.1f} steps/s  ({env_time * 1e3:.2f} ms/step, median)")
    print(
        f"floor: {1.0 / floor_time:7.1f} steps/s  ({floor_time * 1e3:.2f} ms/step: "
        f"{steps_per_frame} mj_step + 1 depth render)"
    )
    print(
        f"ratio env/floor time: {ratio:.3f}  (median over paired steps; target <= 1.15; "
        f"ratio of the totals {env_t.sum() / floor_t.sum():.3f})"
    )
    print(f"frames with contact: {n_contact_frames / args.steps:.1%}")
    env.close()


if __name__ == "__main__":
    main()
