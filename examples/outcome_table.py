"""What set a trained agent's failed held-out episodes apart from its successes.

Reads the per-episode ``outcomes`` of an evaluation record (``eval.json`` and the
``eval_*.json`` of ``--eval-only``, written by ``examples/train_ppo.py``) and prints, for
every numeric field that is not the same in all episodes, its median over the successes
and over the failures, and how many failures had the field set (a flag true, a frame
recorded):

    python examples/outcome_table.py outputs/ppo_BookInsertion-v0_ground_truth_seed0
    python examples/outcome_table.py DIR/eval_model_peaks.json --mean-action
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

#: Fields every record has or that say nothing about an episode's outcome.
SKIPPED = ("is_success", "frame", "time")


def outcome_table(outcomes: list[dict]) -> list[tuple[str, float | None, float | None, int]]:
    """Rows ``(field, median over successes, median over failures, failures with it set)``,
    for the numeric fields that differ between episodes; a median of no value is ``None``.
    A field is *set* in an episode when it is true or non-zero (and not ``null``)."""
    if not outcomes:
        raise ValueError("the record holds no episode outcomes")
    success = np.array([bool(o.get("is_success")) for o in outcomes])
    fields = sorted({k for o in outcomes for k in o} - set(SKIPPED))
    rows = []
    for field in fields:
        values = [o.get(field) for o in outcomes]
        if len(set(values)) <= 1:
            continue  # the same in every episode: nothing to tell apart
        numbers = np.array([np.nan if v is None else float(v) for v in values])
        set_in_failures = int(np.sum(~success & np.isfinite(numbers) & (numbers != 0)))
        rows.append((field, _median(numbers[success]), _median(numbers[~success]), set_in_failures))
    return rows


def _median(numbers: np.ndarray) -> float | None:
    """The median of the finite ``numbers``; ``None`` if there are none."""
    finite = numbers[np.isfinite(numbers)]
    return float(np.median(finite)) if len(finite) else None


def load_outcomes(path: Path, mean_action: bool) -> tuple[list[dict], dict]:
    """The outcomes of ``path`` (a record, or a run folder holding ``eval.json``)."""
    if path.is_dir():
        path = path / "eval.json"
    if not path.is_file():
        raise FileNotFoundError(f"no evaluation record at {path}")
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not a JSON evaluation record ({err})") from None
    key = "outcomes_mean_action" if mean_action else "outcomes"
    if key not in record:
        raise ValueError(
            f"{path} has no {key!r}: it was written before the outcomes were recorded; "
            f"evaluate the agent again with examples/train_ppo.py --eval-only --out {path.parent}"
        )
    return record[key], record


def main(argv: list[str] | None = None) -> list[tuple[str, float | None, float | None, int]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("record", type=Path, help="an evaluation record or its run folder")
    parser.add_argument(
        "--mean-action", action="store_true", help="the mean action's episodes, not the policy's"
    )
    args = parser.parse_args(argv)
    try:
        outcomes, record = load_outcomes(args.record, args.mean_action)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    rows = outcome_table(outcomes)
    failures = sum(not o.get("is_success") for o in outcomes)
    policy = "mean action" if args.mean_action else "stochastic policy"
    print(
        f"{record.get('task', '?')}, {record.get('contact', '?')} contacts, {policy}: "
        f"{len(outcomes) - failures} successes, {failures} failures"
    )
    if failures == 0:
        print("every episode succeeded: there are no failures to set apart")
        return rows
    width = max([len("field"), *(len(r[0]) for r in rows)])
    print(f"{'field':<{width}}  {'successes':>10}  {'failures':>10}  set in failures")

    def shown(value: float | None) -> str:
        return "-" if value is None else f"{value:.4g}"

    for field, ok, failed, n_set in rows:
        print(f"{field:<{width}}  {shown(ok):>10}  {shown(failed):>10}  {n_set}/{failures}")
    return rows


if __name__ == "__main__":
    main()
