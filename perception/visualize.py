"""A picture of what im2contact sees and predicts, frame by frame, from a generated dataset.

Usage::

    python -m perception.visualize --data data/contacts --out docs/images/im2contact.png
    python -m perception.visualize --data data/contacts --checkpoint runs/x/best.pt --frames 6

One row per frame, one column per input or output, all but the first at the model's crop
around the projected end-effector (the crop model's input window, scaled up):

1. the full-frame depth with the crop window (white) and the ground-truth contacts;
2. the depth crop;
3. the optical flow (hue = direction, brightness = speed, full at ``flow_full_px``);
4. the object reference, cut around the end-effector pixel it was taken at;
5. the training target (the blurred ground-truth contact map);
6. with a checkpoint (the shipped weights by default): the model's probability map over the
   depth (red to yellow, full at ``prob_full``) with its NMS peaks (cyan rings) and the ground truth
   (green: visible, red: occluded), and the frame's true/false positives under the paper's
   matching (15 px, against every contact in the image, as the metrics score).

Frames are drawn at random (seeded) from frames with contacts in the image, plus
``free_frames`` frames without any contact, so false positives show too.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from contact_gym.config_checks import check_values
from perception.atomic import atomic_open
from perception.metrics import match
from perception.model import crop_window

__all__ = ["FigureConfig", "select_frames", "contact_figure", "write_png", "main"]

GREEN, RED, CYAN, WHITE = (40, 220, 40), (235, 50, 50), (0, 230, 255), (255, 255, 255)
COLUMNS = ("depth (full frame)", "depth crop", "flow", "object ref.", "target", "im2contact")


@dataclass
class FigureConfig:
    """What the figure shows.

    Attributes
    ----------
    contact_frames : int
        Rows of frames with at least one contact in the image (visible or occluded).
    free_frames : int
        Rows of frames without contacts (what the model does when nothing touches).
    crop_size : (rows, cols)
        Window around the end-effector pixel, px; the default is the crop models' input.
    scale : int
        Upscaling of each crop panel (nearest neighbour, so pixels stay pixels).
    flow_full_px : float
        Flow speed, px per frame, shown at full brightness.
    prob_full : float
        Contact probability shown at full colour; lower ones fade in linearly. The shipped
        model is calibrated for the paper's NMS threshold 0.01, so its maps are faint: peaks
        rarely exceed 0.2.
    seed : int
        Seed of the frame draw.
    """

    contact_frames: int = 3
    free_frames: int = 1
    crop_size: tuple[int, int] = (90, 110)
    scale: int = 2
    flow_full_px: float = 3.0
    prob_full: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=("crop_size", "scale", "flow_full_px", "prob_full"),
            at_least_zero=("contact_frames", "free_frames", "seed"),
        )
        if self.contact_frames + self.free_frames < 1:
            raise ValueError(
                "need at least one frame: contact_frames and free_frames are counts >= 0, got "
                f"{self.contact_frames} and {self.free_frames}"
            )


def select_frames(dataset: Any, contact_frames: int, free_frames: int, seed: int) -> list[int]:
    """Indices of ``contact_frames`` frames with contacts in the image, then ``free_frames``
    without any, drawn at random (``seed``) with at most one frame per episode while
    episodes last.

    Raises
    ------
    ValueError
        When the dataset has fewer such frames than asked for.
    """
    order = np.random.default_rng(seed).permutation(len(dataset))
    picked: dict[bool, list[int]] = {True: [], False: []}
    wanted = {True: contact_frames, False: free_frames}
    seen_episodes: dict[bool, set[int]] = {True: set(), False: set()}
    spare: dict[bool, list[int]] = {True: [], False: []}
    for i in order:
        if all(len(picked[k]) >= wanted[k] for k in picked):
            break
        item = dataset[int(i)]
        has = int(item["gt_count"]) > 0
        if len(picked[has]) >= wanted[has]:
            continue
        ep = int(item["episode"])
        if ep in seen_episodes[has]:
            spare[has].append(int(i))
            continue
        seen_episodes[has].add(ep)
        picked[has].append(int(i))
    for has in (True, False):
        picked[has] += spare[has][: wanted[has] - len(picked[has])]
        if len(picked[has]) < wanted[has]:
            kind = "with contacts in the image" if has else "without contacts"
            raise ValueError(
                f"the dataset has {len(picked[has])} frames {kind}, {wanted[has]} were asked for"
            )
    return picked[True] + picked[False]


def _colourize(x: np.ndarray, lo: float, hi: float, cmap: int) -> np.ndarray:
    """(H, W) values -> RGB uint8 through an OpenCV colour map, black where x is 0."""
    scaled = np.clip((x - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    rgb = cv2.applyColorMap((scaled * 255).astype(np.uint8), cmap)[..., ::-1].copy()
    rgb[x <= 0] = 0
    return rgb


def _depth_range(depth: np.ndarray) -> tuple[float, float]:
    valid = depth[depth > 0]
    if valid.size == 0:
        return 0.0, 1.0
    return float(np.percentile(valid, 1)), float(np.percentile(valid, 99))


def _flow_rgb(flow: np.ndarray, full_px: float) -> np.ndarray:
    """(2, H, W) flow -> RGB: hue = direction, value = speed (full at ``full_px``)."""
    du, dv = flow[0].astype(np.float32), flow[1].astype(np.float32)
    mag, ang = cv2.cartToPolar(du, dv, angleInDegrees=True)
    hsv = np.zeros((*du.shape, 3), np.uint8)
    hsv[..., 0] = (ang / 2).astype(np.uint8)
    hsv[..., 1] = 255
    hsv[..., 2] = (np.clip(mag / full_px, 0, 1) * 255).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def _cut(img: np.ndarray, top: int, left: int, size: tuple[int, int], scale: int) -> np.ndarray:
    h, w = size
    out = np.ascontiguousarray(img[top : top + h, left : left + w])
    return cv2.resize(out, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)


def _mark(img: np.ndarray, uv: np.ndarray, offset: tuple[int, int], scale: float, colour,
          ring: bool = False) -> None:  # fmt: skip
    top, left = offset
    for u, v in np.asarray(uv).reshape(-1, 2):
        p = (int(round((u - left + 0.5) * scale - 0.5)), int(round((v - top + 0.5) * scale - 0.5)))
        if ring:
            cv2.circle(img, p, max(4, int(3 * scale)), colour, 1, cv2.LINE_AA)
        else:
            cv2.drawMarker(img, p, colour, cv2.MARKER_CROSS, max(5, int(4 * scale)), 1)


def _label(img: np.ndarray, text: str, colour=WHITE) -> None:
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    cv2.rectangle(img, (0, 0), (w + 8, h + base + 6), (0, 0, 0), -1)
    cv2.putText(img, text, (4, h + 3), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)


def _row(
    item: dict[str, Any], prob: np.ndarray | None, cfg: FigureConfig, metrics_config
) -> np.ndarray:
    depth = item["depth"].numpy()[0]
    H, W = depth.shape
    ch, cw = cfg.crop_size
    ee = item["ee_uv"].numpy()
    top, left = crop_window(ee, (H, W), cfg.crop_size)
    n = int(item["gt_count"])
    gt_uv = item["gt_uv"].numpy()[:n]
    gt_vis = item["gt_visible"].numpy()[:n].astype(bool)
    lo, hi = _depth_range(depth)
    depth_rgb = _colourize(depth, lo, hi, cv2.COLORMAP_TURBO)
    panel_h, panel_w = ch * cfg.scale, cw * cfg.scale

    full_scale = panel_h / H
    full = cv2.resize(depth_rgb, (round(W * full_scale), panel_h), interpolation=cv2.INTER_AREA)
    p0 = (round(left * full_scale), round(top * full_scale))
    p1 = (round((left + cw) * full_scale), round((top + ch) * full_scale))
    cv2.rectangle(full, p0, p1, WHITE, 1)
    _mark(full, gt_uv[gt_vis], (0, 0), full_scale, GREEN)
    _mark(full, gt_uv[~gt_vis], (0, 0), full_scale, RED)
    _label(full, f"episode {int(item['episode'])}, frame {int(item['frame'])}")

    crop_lo, crop_hi = _depth_range(depth[top : top + ch, left : left + cw])
    crop = _cut(
        _colourize(depth, crop_lo, crop_hi, cv2.COLORMAP_TURBO), top, left, cfg.crop_size, cfg.scale
    )
    _label(crop, f"{crop_lo:.2f}-{crop_hi:.2f} m")

    panels = [full, crop]
    if "flow" in item:
        flow = item["flow"].numpy()
        flow_img = _cut(_flow_rgb(flow, cfg.flow_full_px), top, left, cfg.crop_size, cfg.scale)
        speed = np.hypot(flow[0], flow[1])[top : top + ch, left : left + cw]
        _label(flow_img, f"max {float(speed.max()):.1f} px")
        panels.append(flow_img)
    else:
        panels.append(np.zeros((panel_h, panel_w, 3), np.uint8))
    if "obj_ref" in item:
        ref = item["obj_ref"].numpy()[0]
        rt, rl = crop_window(item["obj_ref_ee_uv"].numpy(), (H, W), cfg.crop_size)
        r_lo, r_hi = _depth_range(ref[rt : rt + ch, rl : rl + cw])
        panels.append(
            _cut(_colourize(ref, r_lo, r_hi, cv2.COLORMAP_TURBO), rt, rl, cfg.crop_size, cfg.scale)
        )
    else:
        panels.append(np.zeros((panel_h, panel_w, 3), np.uint8))

    target = _cut(
        _colourize(item["target"].numpy()[0], 0.0, 1.0, cv2.COLORMAP_INFERNO),
        top,
        left,
        cfg.crop_size,
        cfg.scale,
    )
    _label(target, f"{n} contact px ({int(gt_vis.sum())} visible)")
    panels.append(target)

    if prob is not None:
        from perception.predictor import contacts_from_prob

        grey = cv2.cvtColor(
            _colourize(depth, crop_lo, crop_hi, cv2.COLORMAP_BONE), cv2.COLOR_RGB2GRAY
        )
        base = np.repeat(grey[..., None], 3, axis=2).astype(np.float32) * 0.6
        shown = np.clip(prob / cfg.prob_full, 0.0, 1.0)
        colour = cv2.applyColorMap((shown * 255).astype(np.uint8), cv2.COLORMAP_AUTUMN)[..., ::-1]
        # sqrt: faint probabilities (most of a calibrated map) stay visible over the depth.
        alpha = np.sqrt(shown)[..., None]
        blended = (base * (1 - alpha) + colour.astype(np.float32) * alpha).astype(np.uint8)
        pred = _cut(blended, top, left, cfg.crop_size, cfg.scale)
        peaks = contacts_from_prob(prob, None, None, None, metrics_config)
        _mark(pred, gt_uv[gt_vis], (top, left), cfg.scale, GREEN)
        _mark(pred, gt_uv[~gt_vis], (top, left), cfg.scale, RED)
        _mark(pred, peaks.uv, (top, left), cfg.scale, CYAN, ring=True)
        # Scored like the metrics: every contact in the image, occluded ones too.
        m = match(gt_uv, peaks.uv, metrics_config.match_threshold_px)
        _label(pred, f"max p {float(prob.max()):.2f}; TP {m.tp} FP {m.fp} FN {m.fn}")
        panels.append(pred)
    for p in panels:
        cv2.rectangle(p, (0, 0), (p.shape[1] - 1, p.shape[0] - 1), (60, 60, 60), 1)
    return np.concatenate(panels, axis=1)


def _header(widths: Sequence[int], names: Sequence[str]) -> np.ndarray:
    head = np.full((22, sum(widths), 3), 255, np.uint8)
    x = 0
    for w, name in zip(widths, names, strict=True):
        cv2.putText(
            head, name, (x + 6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
        x += w
    return head


def contact_figure(
    data: str | os.PathLike,
    checkpoint: str | os.PathLike | None = "shipped",
    episodes: Sequence[int] | None = None,
    config: FigureConfig | None = None,
) -> np.ndarray:
    """The figure as an RGB uint8 image (see the module docstring).

    Parameters
    ----------
    data : path
        A dataset written by ``python -m perception.generate``.
    checkpoint : path, "shipped" or None
        The model whose predictions fill the last column: a checkpoint file, ``"shipped"``
        for the package's pretrained weights, or None for no model column.
    episodes : sequence of int, optional
        Draw frames from these episodes only (e.g. held-out ones); default all.
    """
    from perception.data import ContactFrameDataset

    cfg = config or FigureConfig()
    predictor = None
    if checkpoint is not None:
        from perception.predictor import Im2Contact

        predictor = (
            Im2Contact.from_pretrained()
            if checkpoint == "shipped"
            else Im2Contact.from_pretrained(checkpoint)
        )
    ds = ContactFrameDataset(data, episodes=episodes, load_flow=True, load_obj_ref=True)
    if predictor is not None and (ds.height, ds.width) != tuple(predictor.image_size):
        raise ValueError(
            f"the dataset's images are {ds.height}x{ds.width}, the model takes "
            f"{predictor.image_size[0]}x{predictor.image_size[1]}"
        )
    rows = []
    for i in select_frames(ds, cfg.contact_frames, cfg.free_frames, cfg.seed):
        item = ds[i]
        prob = None
        if predictor is not None:
            prob = predictor.predict(
                item["depth"].numpy()[0],
                item["ee_uv"].numpy(),
                flow=item["flow"].numpy(),
                obj_ref=item["obj_ref"].numpy()[0],
                obj_ref_ee_uv=item["obj_ref_ee_uv"].numpy(),
            )
        rows.append(_row(item, prob, cfg, predictor.metrics_config if predictor else None))
    full_w = (
        rows[0].shape[1] - (len(COLUMNS) - 1 - (predictor is None)) * cfg.crop_size[1] * cfg.scale
    )
    widths = [full_w] + [cfg.crop_size[1] * cfg.scale] * (len(COLUMNS) - 1 - (predictor is None))
    names = [*COLUMNS[:-1], f"{COLUMNS[-1]} (full colour at p {cfg.prob_full:g})"]
    if predictor is None:
        names = names[:-1]
    return np.concatenate([_header(widths, names), *rows], axis=0)


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an RGB image as PNG atomically (a temporary file renamed when complete)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise RuntimeError(f"PNG encoding failed for {path}")
    with atomic_open(path, "wb") as fh:
        fh.write(buf.tobytes())
    return path


def _validation_episodes(checkpoint: str | None) -> list[int]:
    """The validation episodes a checkpoint recorded at training time."""
    from perception.checkpoint import load_checkpoint
    from perception.predictor import default_weights_path

    if checkpoint is None:
        raise ValueError("--episodes val needs a checkpoint")
    path = default_weights_path() if checkpoint == "shipped" else checkpoint
    episodes = load_checkpoint(path).train_info.get("val_episodes")
    if not episodes:
        raise ValueError(f"{path} records no validation episodes; pass --episodes explicitly")
    return [int(e) for e in episodes]


def main(argv: Sequence[str] | None = None) -> int:
    from perception.train import parse_episodes

    p = argparse.ArgumentParser(
        prog="python -m perception.visualize",
        description="Draw frames of a dataset: inputs, ground truth and the model's contacts.",
    )
    p.add_argument("--data", required=True, help="dataset written by perception.generate")
    p.add_argument(
        "--checkpoint",
        default="shipped",
        help="checkpoint for the prediction column; 'shipped' (default) or 'none'",
    )
    p.add_argument(
        "--episodes",
        default=None,
        help="e.g. 0-9,20, or 'val': the checkpoint's validation episodes (default: all)",
    )
    d = FigureConfig()
    p.add_argument("--frames", type=int, default=d.contact_frames, help="frames with contacts")
    p.add_argument("--free-frames", type=int, default=d.free_frames, help="frames without contacts")
    p.add_argument("--scale", type=int, default=d.scale)
    p.add_argument("--prob-full", type=float, default=d.prob_full)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", default="outputs/im2contact_frames.png")
    args = p.parse_args(argv)
    cfg = FigureConfig(
        contact_frames=args.frames,
        free_frames=args.free_frames,
        scale=args.scale,
        prob_full=args.prob_full,
        seed=args.seed,
    )
    ckpt = None if args.checkpoint.lower() == "none" else args.checkpoint
    episodes = None
    if args.episodes == "val":
        episodes = _validation_episodes(ckpt)
    elif args.episodes:
        episodes = parse_episodes(args.episodes)
    from perception.cli import input_errors_exit

    with input_errors_exit("perception.visualize", ValueError):
        out = write_png(args.out, contact_figure(args.data, ckpt, episodes, cfg))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
