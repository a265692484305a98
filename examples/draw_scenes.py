"""Draw one frame of each environment with its ground-truth contacts: a picture of the scenes.

Each environment runs one episode of its scripted policy (the exploration policy on
ContactPanda-v0, the task's baseline with ground-truth contacts on a task) and keeps the
frame with the most in-image contacts, drawn as ``examples/rollout.py`` draws them (visible
contacts filled green dots, occluded ones hollow red circles, the EE pixel a cyan cross).
The panels are tiled into one image, which is written whole or not at all.

    python examples/draw_scenes.py                 # docs/images/scenes.png, the README's
    python examples/draw_scenes.py --envs ToolPoke-v0 --seed 3 --out outputs/poke.png

The scenes' own marks are not contacts: ToolPoke's target mark is red, ToolPush's goal a
green disc on the table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
from rollout import contact_sheet, draw_contacts, write_png
from tqdm import tqdm

import contact_gym  # noqa: F401  (registers the environments)
from contact_gym.envs import EnvConfig
from policies.exploration import OUExplorationPolicy
from policies.scripted import SCRIPTED_POLICIES, ground_truth_contacts

DEFAULT_ENVS = ("ContactPanda-v0", "BookInsertion-v0", "ToolPoke-v0", "ToolPush-v0")


def best_contact_frame(env_id: str, seed: int, max_frames: int, scale: int) -> tuple:
    """``(drawn frame, its time in s, its in-image contact count)`` of one episode of
    ``env_id``'s scripted policy: the frame with the most in-image contacts (the first of
    equals; the first frame when none has any)."""
    if env_id == "ContactPanda-v0":
        env = gym.make(env_id, render_mode="rgb_array", env_config=EnvConfig(action_mode="tick"))
        explore = OUExplorationPolicy(seed=seed)
        obs, info = env.reset(seed=seed)
        explore.reset(obs["proprio"][14:17])

        def act(obs, info):
            return explore.act(env)
    elif env_id in SCRIPTED_POLICIES:
        env = gym.make(env_id, render_mode="rgb_array")
        act = SCRIPTED_POLICIES[env_id].for_env(env, contact_fn=ground_truth_contacts)
        act.reset()
        obs, info = env.reset(seed=seed)
    else:
        raise ValueError(
            f"unknown env {env_id!r}; envs: ContactPanda-v0, {', '.join(SCRIPTED_POLICIES)}"
        )
    best, best_count, best_frame = None, -1, 0
    for frame in range(1, max_frames + 1):
        obs, _, terminated, truncated, info = env.step(act(obs, info))
        count = int(info["contacts"].in_image.sum())
        if count > best_count:
            best = draw_contacts(env.render(), info, scale)
            best_count, best_frame = count, frame
        if terminated or truncated:
            break
    env.close()
    return best, best_frame / 10.0, best_count


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_ENVS), metavar="ENV_ID")
    parser.add_argument(
        "--seed", type=int, default=4, help="episode seed (4: the README's picture)"
    )
    parser.add_argument("--frames", type=int, default=300, help="frames per episode at most")
    parser.add_argument("--scale", type=int, default=2, help="upscaling of the 320x240 view")
    parser.add_argument("--cols", type=int, default=2, help="panels per row")
    parser.add_argument("--out", type=Path, default=Path("docs/images/scenes.png"))
    args = parser.parse_args(argv)
    if args.frames < 1 or args.scale < 1 or args.cols < 1:
        parser.error("--frames, --scale and --cols must be at least 1")

    panels, labels = [], []
    for env_id in tqdm(args.envs, desc="scenes", unit="env"):
        try:
            frame, t, count = best_contact_frame(env_id, args.seed, args.frames, args.scale)
        except ValueError as err:
            parser.error(str(err))
        panels.append(frame)
        labels.append(f"{env_id}  t={t:.1f}s  contacts={count}")
    sheet = contact_sheet(panels, labels, cols=min(args.cols, len(panels)))
    write_png(args.out, sheet)
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return args.out


if __name__ == "__main__":
    main()
