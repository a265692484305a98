"""What tells the side of the gap at a book's first touch: the contacts, or proprioception?

On the BookInsertion tasks a book set down beside the gap rests on a neighbour's edge, and
the side of the gap is what the scripted policy reads from where the book is supported
(``BookInsertionPolicy.gap_from_touch``). An agent without contact observations sees only
``obs["proprio"]`` (joint angles, joint velocities, EE pose) and the noisy estimate
``obs["task"]`` (and, with ``--observe-target`` in ``train_ppo.py``, the impedance
target's lead ``obs["target_offset"]``). This script runs the scripted policy (with the
simulator's contacts) and, at the first touching frame of each episode that lands on an
edge, records the true side of the gap (+y or -y of the book's bottom centre), the side the
contacts show, and those observations; it then fits a logistic regression on each group of
features (5-fold cross-validation, folds by episode) and prints how often each tells the
side, next to the contacts and to always guessing the commoner side.

    python examples/gap_side_probe.py --task BookInsertionNoSlide-v0 --episodes 300

Measured there (seeds 0-299, 217 first touches on an edge): the contacts 98.2%, the joint
velocities alone 96.8%, the EE pose 66.8%, the EE position 55.8% (74.7% with the target's
lead), the joint angles 59.4%, the estimate 64.5%, the rest of the proprioception with the
target's lead 75.6%: the arm's motion as the book tips
on the edge tells the side nearly as well as the contacts do, so an agent without contact
observations is not blind to it.

``--velocity-noise 0.01 0.02 0.05`` probes again with white Gaussian noise of those stds
(rad/s) on the joint velocities, what ``EnvConfig(joint_velocity_noise_std=...)`` does to
one frame: the side is in velocities of a few hundredths of a rad/s (median |qvel| at the
touch 0.003-0.06 rad/s per joint), so noise of that size hides it (measured in
``docs/rl_results.md``).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from scipy.optimize import minimize
from scipy.special import expit
from tqdm import tqdm

import contact_gym  # noqa: F401  (registers the envs)
from contact_gym.envs.contact_panda import PROPRIO_SLICES
from perception.atomic import atomic_open
from policies.scripted import BookInsertionPolicy, ground_truth_contacts

#: Feature groups of the probe: name -> columns of :attr:`FirstTouches.features`.
FEATURE_GROUPS = {
    "proprio (all 21) and estimate": slice(0, 25),
    "proprio (all 21)": slice(0, 21),
    "joint velocities (7)": PROPRIO_SLICES["qvel"],
    "joint angles (7)": PROPRIO_SLICES["qpos"],
    "EE pose (7)": slice(PROPRIO_SLICES["ee_pos"].start, PROPRIO_SLICES["ee_quat"].stop),
    "EE position (3)": PROPRIO_SLICES["ee_pos"],
    # What an EE-position-only observation (common in RL benchmarks) leaves, with the lead.
    "EE position and the lead (6)": np.r_[PROPRIO_SLICES["ee_pos"], 25:28],
    "estimate relative to the EE (4)": slice(21, 25),
    "impedance target's lead (3)": slice(25, 28),
    "proprio without joint velocities, and the lead": np.r_[0:7, 14:21, 25:28],
}
#: The groups probed again with noisy joint velocities (``--velocity-noise``).
NOISY_GROUPS = ("joint velocities (7)", "proprio (all 21)")
#: Noise draws averaged per level.
NOISE_DRAWS = 5


@dataclass
class FirstTouches:
    """One row per episode whose first touching frame lands on an edge."""

    # (N, 28): obs["proprio"], obs["task"] minus the EE (x, y, -, z), obs["target_offset"]
    features: np.ndarray
    gap_plus_y: np.ndarray  # (N,) bool: the gap lies on the +y side of the book's bottom
    contacts_plus_y: np.ndarray  # (N,) bool: the side the contacts show
    seeds: np.ndarray  # (N,) the episode's seed


def first_edge_touches(
    task: str, seeds: list[int], image_size=(120, 160), progress: bool = True
) -> FirstTouches:
    """Run the scripted policy on ``seeds``; keep each episode's first touching frame if the
    book rests there on an edge (the contacts show a side) and is not yet in the gap."""
    keys = ("proprio", "ee_pixel", "target_offset")
    env = gym.make(task, height=image_size[0], width=image_size[1], obs_keys=keys)
    policy = BookInsertionPolicy.for_env(env.unwrapped)
    rows, truth, read, kept = [], [], [], []
    for seed in tqdm(seeds, desc="episodes", disable=not progress):
        obs, info = env.reset(seed=seed)
        policy.reset()
        book = env.unwrapped
        done = False
        while not done:
            contacts = ground_truth_contacts(obs, info)
            if len(contacts):
                ee = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_pos"]], float)
                quat = np.asarray(obs["proprio"][PROPRIO_SLICES["ee_quat"]], float)
                bottom_y = float(policy.bottom_centre(ee, quat)[1])
                _, gap_y, gap_w, top = (float(v) for v in obs["task"])
                aim = policy.gap_from_touch(contacts, bottom_y, top, gap_y, gap_w)
                in_gap = book.insertion_depth(book.book_bottom()[0]) > 0
                if aim is not None and not in_gap:
                    estimate = np.asarray(obs["task"], float) - [ee[0], ee[1], 0.0, ee[2]]
                    rows.append(np.concatenate([obs["proprio"], estimate, obs["target_offset"]]))
                    truth.append(book.params.gap_y > bottom_y)
                    read.append(aim > bottom_y)
                    kept.append(seed)
                break  # the first touch only: later ones follow the policy's own reads
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            done = terminated or truncated
    env.close()
    return FirstTouches(
        np.asarray(rows, float).reshape(-1, 28),
        np.asarray(truth, bool),
        np.asarray(read, bool),
        np.asarray(kept, int),
    )


def fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = 1e-2) -> np.ndarray:
    """Weights (last: the bias) of an L2-regularized logistic regression of ``y`` (0/1) on
    ``x`` (standardized), by L-BFGS."""
    design = np.hstack([x, np.ones((len(x), 1))])

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = design @ w
        # log(1 + e^z) - y z, written to stay finite for large |z|.
        value = np.mean(np.logaddexp(0.0, z) - y * z) + l2 * float(w[:-1] @ w[:-1])
        grad = design.T @ (expit(z) - y) / len(y)
        grad[:-1] += 2.0 * l2 * w[:-1]
        return value, grad

    return minimize(loss, np.zeros(design.shape[1]), jac=True, method="L-BFGS-B").x


def probe_accuracy(
    features: np.ndarray, labels: np.ndarray, groups: np.ndarray, folds: int = 5, l2: float = 1e-2
) -> float:
    """Cross-validated accuracy of :func:`fit_logistic` predicting ``labels`` from
    ``features``; the folds split by ``groups`` (episodes), features standardized on each
    training split."""
    labels = np.asarray(labels, float)
    if len(labels) < folds or len(np.unique(labels)) < 2:
        raise ValueError(
            f"probe_accuracy needs at least {folds} rows with both labels, got {len(labels)}"
        )
    order = np.random.default_rng(0).permutation(np.unique(groups))
    fold_of = {g: i % folds for i, g in enumerate(order)}
    assignment = np.array([fold_of[g] for g in groups])
    right = 0
    for k in range(folds):
        train, test = assignment != k, assignment == k
        if not test.any():
            continue
        mean, std = features[train].mean(0), features[train].std(0) + 1e-9
        w = fit_logistic((features[train] - mean) / std, labels[train], l2)
        z = (features[test] - mean) / std @ w[:-1] + w[-1]
        right += int(((z > 0) == labels[test].astype(bool)).sum())
    return right / len(labels)


def with_velocity_noise(features: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    """A copy of :attr:`FirstTouches.features` with white Gaussian noise of ``std`` (rad/s)
    on the joint velocities, as ``EnvConfig(joint_velocity_noise_std=std)`` gives a frame."""
    if not np.isfinite(std) or std < 0:
        raise ValueError(f"velocity noise std must be finite and >= 0 rad/s, got {std}")
    noisy = features.copy()
    columns = PROPRIO_SLICES["qvel"]
    noisy[:, columns] += std * rng.standard_normal(noisy[:, columns].shape)
    return noisy


def probe_with_velocity_noise(
    touches: FirstTouches, std: float, rng: np.random.Generator
) -> dict[str, float]:
    """:func:`probe_accuracy` of each of ``NOISY_GROUPS`` with noise of ``std`` (rad/s) on
    the joint velocities (:func:`with_velocity_noise`), the mean over ``NOISE_DRAWS`` draws."""
    draws = [with_velocity_noise(touches.features, std, rng) for _ in range(NOISE_DRAWS)]
    return {
        name: float(
            np.mean(
                [
                    probe_accuracy(x[:, FEATURE_GROUPS[name]], touches.gap_plus_y, touches.seeds)
                    for x in draws
                ]
            )
        )
        for name in NOISY_GROUPS
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="BookInsertionNoSlide-v0")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write the figures as JSON")
    parser.add_argument(
        "--velocity-noise",
        type=float,
        nargs="+",
        default=[],
        metavar="STD",
        help="also probe with white Gaussian noise of these stds (rad/s) on the joint "
        f"velocities (mean of {NOISE_DRAWS} draws; EnvConfig.joint_velocity_noise_std)",
    )
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.first_seed < 0:
        parser.error("--episodes must be at least 1 and --first-seed at least 0")
    bad = [std for std in args.velocity_noise if not np.isfinite(std) or std < 0]
    if bad:
        parser.error(f"--velocity-noise {bad[0]}: a std must be finite and >= 0 rad/s")
    if not args.task.startswith("BookInsertion"):
        parser.error(f"--task {args.task}: a BookInsertion task (the probe reads its gap)")
    touches = first_edge_touches(
        args.task, list(range(args.first_seed, args.first_seed + args.episodes))
    )
    n = len(touches.seeds)
    if n < 5 or touches.gap_plus_y.all() or not touches.gap_plus_y.any():
        parser.error(
            f"{n} first touches on an edge in {args.episodes} episodes: too few for the "
            "probe (it needs 5, with the gap on both sides); run more --episodes"
        )
    plus = float(touches.gap_plus_y.mean())
    result = {
        "task": args.task,
        "episodes": args.episodes,
        "first_edge_touches": n,
        "contacts": float(np.mean(touches.contacts_plus_y == touches.gap_plus_y)),
        "commoner_side": max(plus, 1.0 - plus),
        "probes": {},
    }
    for name, columns in FEATURE_GROUPS.items():
        result["probes"][name] = probe_accuracy(
            touches.features[:, columns], touches.gap_plus_y, touches.seeds
        )
    rng = np.random.default_rng(0)
    result["velocity_noise"] = {
        f"{std:g}": probe_with_velocity_noise(touches, std, rng) for std in args.velocity_noise
    }
    print(f"{args.task}: {n} first touches on an edge in {args.episodes} episodes")
    print(f"  {'the contacts (the scripted read)':<58} {result['contacts']:.1%}")
    print(f"  {'always the commoner side':<58} {result['commoner_side']:.1%}")
    for name, accuracy in result["probes"].items():
        print(f"  {'logistic probe, ' + name:<58} {accuracy:.1%}")
    for std, probes in result["velocity_noise"].items():
        for name, accuracy in probes.items():
            print(f"  {f'logistic probe, {name}, velocity noise {std} rad/s':<58} {accuracy:.1%}")
    if args.out is not None:
        with atomic_open(args.out, "w") as fh:
            json.dump(result, fh, indent=2)
    return result


if __name__ == "__main__":
    main()
