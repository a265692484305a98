"""Run the OU exploration policy for one episode and draw the ground-truth contacts.

Writes ``rollout.mp4`` (the camera view, 10 fps) and ``contact_sheet.png`` (a grid of frames)
to ``--out``. Visible contacts are filled green dots; occluded ones (hidden from the camera
by something nearer) are hollow red circles; the EE pixel is a small cyan cross. With
``--predict`` the shipped im2contact model runs on every frame too: its NMS peaks are yellow
rings (the robot is then drawn with its collision meshes, the geometry the model was trained
on).

    python examples/rollout.py --seed 0 --out outputs/rollout
    python examples/rollout.py --predict
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np
from tqdm import tqdm

from contact_gym.camera import CameraConfig
from contact_gym.envs import ContactPandaEnv, EnvConfig
from perception.atomic import atomic_open, atomic_path
from policies.exploration import OUExplorationPolicy

VISIBLE = (40, 220, 40)
OCCLUDED = (230, 40, 40)
PREDICTED = (250, 220, 30)


def draw_predictions(img: np.ndarray, uv: np.ndarray, scale: int) -> np.ndarray:
    """Draw predicted contact peaks ``uv`` (N, 2) as rings on an upscaled image, in place."""
    for u, v in np.asarray(uv).reshape(-1, 2):
        centre = (int(round((u + 0.5) * scale)), int(round((v + 0.5) * scale)))
        cv2.circle(img, centre, 4 * scale, PREDICTED, max(1, scale // 2), cv2.LINE_AA)
    return img


def draw_contacts(rgb: np.ndarray, info: dict, scale: int) -> np.ndarray:
    """Upscaled copy of ``rgb`` with the frame's contacts and EE pixel drawn on it."""
    img = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    img = np.ascontiguousarray(img)
    contacts = info["contacts"]
    for uv, inside, visible in zip(
        contacts.pixel, contacts.in_image, contacts.visible, strict=True
    ):
        if not inside:
            continue
        centre = tuple(int(round(c)) for c in (uv + 0.5) * scale)
        if visible:
            cv2.circle(img, centre, 2 * scale, VISIBLE, -1, cv2.LINE_AA)
        else:
            cv2.circle(img, centre, 3 * scale, OCCLUDED, max(1, scale // 2), cv2.LINE_AA)
    eu, ev = ((np.asarray(info["ee_pixel"]) + 0.5) * scale).round().astype(int)
    cv2.drawMarker(img, (int(eu), int(ev)), (0, 220, 220), cv2.MARKER_CROSS, 4 * scale, 1)
    return img


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an RGB image as a PNG, whole or not at all (no partial file if interrupted)."""
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"could not encode {path}")
    with atomic_open(path, "wb") as fh:
        fh.write(png.tobytes())


def contact_sheet(frames: list[np.ndarray], labels: list[str], cols: int = 4) -> np.ndarray:
    rows = int(np.ceil(len(frames) / cols))
    h, w = frames[0].shape[:2]
    sheet = np.full((rows * h, cols * w, 3), 255, np.uint8)
    for i, (frame, label) in enumerate(zip(frames, labels, strict=True)):
        r, c = divmod(i, cols)
        tile = frame.copy()
        cv2.putText(
            tile, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA
        )
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return sheet


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--frames", type=int, default=150, help="frames to run (10 per second)")
    parser.add_argument("--out", type=Path, default=Path("outputs/rollout"))
    parser.add_argument("--scale", type=int, default=2, help="upscaling of the 320x240 view")
    parser.add_argument("--tiles", type=int, default=12, help="frames in the contact sheet")
    parser.add_argument(
        "--predict", action="store_true", help="also draw the shipped im2contact model's peaks"
    )
    args = parser.parse_args(argv)
    if min(args.frames, args.scale, args.tiles) < 1:
        parser.error("--frames, --scale and --tiles must be at least 1")
    if args.seed < 0:
        parser.error(f"--seed {args.seed}: must be at least 0")

    env = ContactPandaEnv(
        obs_keys=("depth", "rgb", "proprio", "ee_pixel"),
        camera_config=CameraConfig(geometry="collision" if args.predict else "visual"),
        env_config=EnvConfig(action_mode="tick"),
    )
    policy = OUExplorationPolicy(seed=args.seed)
    obs, info = env.reset(seed=args.seed)
    policy.reset(obs["proprio"][14:17])
    model = None
    if args.predict:
        from perception.predictor import Im2Contact

        model = Im2Contact.from_pretrained()
        ref, ref_uv = env.render_object_reference(), info["ee_pixel"]
        prev = obs["depth"]

    args.out.mkdir(parents=True, exist_ok=True)
    drawn, n_contacts = [], []
    for _ in tqdm(range(args.frames), desc="rollout", unit="frame"):
        obs, _, _, truncated, info = env.step(policy.act(env))
        drawn.append(draw_contacts(obs["rgb"], info, args.scale))
        if model is not None:
            found = model.contacts(
                obs["depth"], obs["ee_pixel"], prev_depth=prev, obj_ref=ref, obj_ref_ee_uv=ref_uv
            )
            draw_predictions(drawn[-1], found.uv, args.scale)
            prev = obs["depth"]
        n_contacts.append(int(info["contacts"].in_image.sum()))
        if truncated:
            break
    env.close()

    video = args.out / "rollout.mp4"
    with atomic_path(video) as tmp:
        imageio.mimsave(tmp, drawn, fps=10, macro_block_size=1)

    # Frames with contacts, spread over the episode; all frames if there are too few.
    with_contact = np.flatnonzero(np.asarray(n_contacts) > 0)
    pool = with_contact if len(with_contact) >= args.tiles else np.arange(len(drawn))
    spread = np.linspace(0, len(pool) - 1, args.tiles).round().astype(int)
    picks = sorted({int(pool[i]) for i in spread})
    labels = [f"t={i / 10:.1f}s  contacts={n_contacts[i]}" for i in picks]
    sheet = contact_sheet([drawn[i] for i in picks], labels)
    sheet_path = args.out / "contact_sheet.png"
    write_png(sheet_path, sheet)
    share = np.mean(np.asarray(n_contacts) > 0)
    print(f"wrote {video} and {sheet_path}; {len(drawn)} frames, contact in {share:.0%} of them")


if __name__ == "__main__":
    main()
