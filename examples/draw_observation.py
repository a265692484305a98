"""Draw what an agent is shown: the contact observations of ground truth and of the model.

Two copies of a task env, one wrapped with ``Im2ContactObservation(source="ground_truth")``
and one with ``source="model"`` (the shipped weights, or ``--model-weights``), run the same
episode in lockstep (the same seed and the task's scripted baseline's actions, which read
the ground truth). At the first frame with the most in-image ground-truth contacts, one row
per source shows the camera image with the source's full-frame map blended on it (jet
colours, values >= 1/5 at full colour), the heatmap window (white box) and the top-K points
of ``obs["contact_points"]`` (yellow rings), then ``obs["contact_heatmap"]`` itself (the
window downsampled, scaled to its own maximum, which the label gives). The image is
written whole or not at all.

    python examples/draw_observation.py             # docs/images/observation.png, the README's
    python examples/draw_observation.py --task ToolPoke-v0 --model-weights im2contact_small_poke
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
from rollout import contact_sheet, write_png
from tqdm import tqdm

import contact_gym  # noqa: F401  (registers the environments)
from contact_gym.wrappers import Im2ContactObservation
from perception.crop import crop_window
from policies.evaluation import overlay
from policies.scripted import SCRIPTED_POLICIES, ground_truth_contacts

RING = (250, 220, 30)
WINDOW = (255, 255, 255)


def observation_panels(
    obs: dict,
    ee_uv: np.ndarray,
    rgb: np.ndarray,
    full_map: np.ndarray,
    wrapper: Im2ContactObservation,
    scale: int,
) -> tuple[np.ndarray, np.ndarray, float]:
    """(camera with the map, window and points; the heatmap observation, both the size of
    the camera image times ``scale``; the heatmap observation's maximum)."""
    h, w = wrapper.image_hw
    camera = np.ascontiguousarray(overlay(rgb, full_map, scale=scale))
    top, left = crop_window(ee_uv, (h, w), wrapper.crop_size)
    ch, cw = wrapper.crop_size
    cv2.rectangle(
        camera,
        (left * scale, top * scale),
        ((left + cw) * scale - 1, (top + ch) * scale - 1),
        WINDOW,
        max(1, scale // 2),
    )
    for u, v, score in obs["contact_points"][:, :3]:
        if score > 0:
            centre = (int(round(u * w * scale)), int(round(v * h * scale)))
            cv2.circle(camera, centre, 5 * scale, RING, max(1, scale // 2), cv2.LINE_AA)
    heat = obs["contact_heatmap"]
    peak = float(heat.max())
    shown = (heat / peak if peak > 0 else heat) * 255
    colour = cv2.applyColorMap(shown.astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
    # The window's own aspect, centred on a black panel of the camera's size.
    fit = min(w * scale / heat.shape[1], h * scale / heat.shape[0])
    size = (int(heat.shape[1] * fit), int(heat.shape[0] * fit))
    big = cv2.resize(colour, size, interpolation=cv2.INTER_NEAREST)
    panel = np.zeros_like(camera)
    y0, x0 = (panel.shape[0] - size[1]) // 2, (panel.shape[1] - size[0]) // 2
    panel[y0 : y0 + size[1], x0 : x0 + size[0]] = big
    return camera, panel, peak


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="BookInsertion-v0", choices=tuple(SCRIPTED_POLICIES))
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--frames", type=int, default=60, help="frames of the episode at most")
    parser.add_argument(
        "--image-size",
        type=int,
        nargs=2,
        default=(240, 320),
        metavar=("H", "W"),
        help="camera image, px (the shipped model's is 240 320)",
    )
    parser.add_argument(
        "--heatmap-crop",
        type=int,
        nargs=2,
        default=(180, 220),
        metavar=("ROWS", "COLS"),
        help="the heatmap window around the EE, px (180 220: the 90x110 window at 240x320)",
    )
    parser.add_argument("--model-weights", default=None, help="checkpoint (default: shipped)")
    parser.add_argument("--scale", type=int, default=2, help="upscaling of the camera image")
    parser.add_argument("--out", type=Path, default=Path("docs/images/observation.png"))
    args = parser.parse_args(argv)
    if args.frames < 1 or args.scale < 1:
        parser.error("--frames and --scale must be at least 1")
    if args.seed < 0:
        parser.error(f"--seed {args.seed}: must be at least 0")

    from perception.predictor import Im2Contact

    try:
        predictor = Im2Contact.from_pretrained(args.model_weights)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    h, w = args.image_size
    crop = tuple(args.heatmap_crop)
    envs = {
        source: Im2ContactObservation(
            gym.make(args.task, height=h, width=w),
            source=source,
            crop_size=crop,
            **({"predictor": predictor} if source == "model" else {}),
        )
        for source in ("ground_truth", "model")
    }
    policy = SCRIPTED_POLICIES[args.task].for_env(
        envs["ground_truth"], contact_fn=ground_truth_contacts
    )
    policy.reset()
    resets = {s: env.reset(seed=args.seed) for s, env in envs.items()}
    obs = {s: reset[0] for s, reset in resets.items()}
    info = resets["ground_truth"][1]
    best, best_count, best_frame = None, -1, 0
    for frame in tqdm(range(1, args.frames + 1), desc="episode", unit="frame"):
        action = policy(obs["ground_truth"], info)
        steps = {s: env.step(action) for s, env in envs.items()}
        obs = {s: step[0] for s, step in steps.items()}
        info = steps["ground_truth"][4]
        if not np.array_equal(obs["ground_truth"]["proprio"], obs["model"]["proprio"]):
            raise RuntimeError("the two copies of the env diverged; they must step alike")
        count = int(info["contacts"].in_image.sum())
        if count > best_count:
            rgb = envs["ground_truth"].unwrapped.render_depth_rgb(True)[0]
            best = {
                s: observation_panels(
                    obs[s], info["ee_pixel"], rgb, env.last_probability, env, args.scale
                )
                for s, env in envs.items()
            }
            best_count, best_frame = count, frame
        if steps["ground_truth"][2] or steps["ground_truth"][3]:
            break
    for env in envs.values():
        env.close()

    panels, labels = [], []
    for source, (camera, heat, peak) in best.items():
        panels += [camera, heat]
        labels += [
            f"{source}, t={best_frame / 10:.1f} s ({best_count} true contacts)",
            f"{source}: obs['contact_heatmap'] (max {peak:.3f})",
        ]
    sheet = contact_sheet(panels, labels, cols=2)
    write_png(args.out, sheet)
    print(f"wrote {args.out} ({sheet.shape[1]}x{sheet.shape[0]}), frame {best_frame}")
    return args.out


if __name__ == "__main__":
    main()
