"""Benchmark: ContactPanda-v0 env steps/s with depth observations vs. the physics+render floor.

The floor is measured in the same process on the same compiled scene: per env step, the same
number of raw ``mj_step`` calls plus one depth render, nothing else. The ratio env/floor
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
    parser.add_argument("--rounds", type=int, default=6, help="alternating env/floor blocks")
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

    # Alternate env and floor blocks so that load from other processes hits both alike.
    # The floor replays the very states the env went through (same contacts, same cost).
    env_times, floor_times, n_contact_frames = [], [], 0
    block = max(1, args.steps // args.rounds)
    for r in range(args.rounds):
        states = []
        t0 = time.perf_counter()
        for a in actions[r * block : (r + 1) * block]:
            mujoco.mj_getState(m, d, state, spec)
            states.append(state.copy())
            _, _, _, truncated, info = env.step(a)
            n_contact_frames += len(info["contacts"]) > 0
        env_times.append((time.perf_counter() - t0) / block)
        saved = states[-1].copy()
        mujoco.mj_getState(m, d, saved, spec)
        t0 = time.perf_counter()
        for s in states:
            mujoco.mj_setState(m, d, s, spec)
            mujoco.mj_step(m, d, nstep=steps_per_frame)
            base.renderer.render(d, base.info_ids.camera, groups, rgb=False, depth=True)
        floor_times.append((time.perf_counter() - t0) / block)
        mujoco.mj_setState(m, d, saved, spec)
    env_time, floor_time = float(np.median(env_times)), float(np.median(floor_times))
    args.steps = block * args.rounds

    print(f"env:   {1.0 / env_time:7.1f} steps/s  ({env_time * 1e3:.2f} ms/step)")
    print(
        f"floor: {1.0 / floor_time:7.1f} steps/s  ({floor_time * 1e3:.2f} ms/step: "
        f"{steps_per_frame} mj_step + 1 depth render)"
    )
    print(f"ratio env/floor time: {env_time / floor_time:.3f}  (target <= 1.15)")
    print(f"frames with contact: {n_contact_frames / args.steps:.1%}")
    env.close()


if __name__ == "__main__":
    main()
