"""Draw the headline PPO results: success with and without contact observations, per task.

Reads ``docs/rl_results_summary.csv`` (one line per task, setting and contact source, with
the success of every training seed over its held-out seeds, stochastic policy and mean
action) and draws, for each setting, a bar per contact source at the mean over training
seeds with its standard error, a dot per seed, a diamond at the mean action's mean, the
issue's 80% target as a dashed line and ground truth's lead over ``none`` beside the bars.

    python examples/plot_rl_results.py                      # writes docs/images/rl_results.png
    python examples/plot_rl_results.py --print              # the mean ± s.e. of every line

The figures are the README's "Results" table's (a test checks that every summary this script
prints is written there); the commands that measured them are under that table.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CSV = ROOT / "docs" / "rl_results_summary.csv"
DEFAULT_OUT = ROOT / "docs" / "images" / "rl_results.png"
#: The contact sources, in the order their bars are drawn, and their colours.
SOURCES = {"ground_truth": "#1f77b4", "none": "#8c8c8c", "model": "#ff7f0e"}
COLUMNS = ("task", "setting", "source", "stochastic", "mean_action", "steps", "held_out")
#: The issue's target for ground truth, % success.
TARGET = 80.0


@dataclass(frozen=True)
class ResultLine:
    """One task, setting and contact source: success (%) per training seed."""

    task: str
    setting: str
    source: str
    stochastic: tuple[float, ...]
    mean_action: tuple[float, ...]
    steps: int
    held_out: int

    def summary(self) -> str:
        """``"mean ± s.e. (mean ± s.e.)"`` over the training seeds, as the README writes it;
        one seed: its figures alone."""
        return f"{format_mean(self.stochastic)} ({format_mean(self.mean_action)})"

    def per_seed(self) -> str:
        """``"28% (26%), 0% (0%)"``: each training seed's figures, as the README writes rows
        too unlike to summarize."""
        return ", ".join(
            f"{s:g}% ({m:g}%)" for s, m in zip(self.stochastic, self.mean_action, strict=True)
        )


def mean_and_error(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean over training seeds (0 for one seed)."""
    x = np.asarray(values, float)
    if len(x) < 2:
        return float(x.mean()), 0.0
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(len(x)))


def paired_lead(ground_truth: Sequence[float], none: Sequence[float]) -> float:
    """Ground truth's mean lead over ``none``, points, on the training seeds both ran: a
    line lists its seeds from seed 0, so the first ``min`` of each (a source with more
    seeds would otherwise compare other seeds' draws)."""
    n = min(len(ground_truth), len(none))
    return float(np.mean(np.subtract(ground_truth[:n], none[:n])))


def _half_up(x: float, step: str) -> Decimal:
    return Decimal(repr(float(x))).quantize(Decimal(step), rounding=ROUND_HALF_UP)


def one_decimal(x: float) -> str:
    """``x`` to one decimal, halves rounded up as tables do (``format`` rounds 67.25, a
    mean of four whole percentages, to even: 67.2)."""
    return str(_half_up(x, "0.1"))


def format_mean(values: Sequence[float]) -> str:
    """``"83.0% ± 2.1"`` (one decimal); one seed: ``"83%"``."""
    if len(values) == 1:
        return f"{values[0]:g}%"
    mean, error = mean_and_error(values)
    return f"{one_decimal(mean)}% ± {one_decimal(error)}"


def _seeds(text: str, where: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise ValueError(
            f"{where}: expected success rates separated by spaces, got {text!r}"
        ) from None
    if not values:
        raise ValueError(f"{where}: no success rates")
    if any(not 0.0 <= v <= 100.0 for v in values):
        raise ValueError(f"{where}: success rates are % between 0 and 100, got {text!r}")
    return values


def load_results(path: str | Path = DEFAULT_CSV) -> list[ResultLine]:
    """Parse the results file (``#`` lines are comments); bad lines raise ``ValueError``
    naming the file, the line and the problem."""
    path = Path(path)
    text = "".join(line for line in path.read_text().splitlines(True) if not line.startswith("#"))
    reader = csv.DictReader(io.StringIO(text))
    if tuple(reader.fieldnames or ()) != COLUMNS:
        raise ValueError(
            f"{path}: expected the columns {','.join(COLUMNS)}, got {reader.fieldnames}"
        )
    lines, seen = [], set()
    for number, row in enumerate(reader, start=1):
        where = f"{path}, data line {number}"
        if None in row or any(row[c] is None for c in COLUMNS):
            raise ValueError(f"{where}: expected {len(COLUMNS)} fields")
        if row["source"] not in SOURCES:
            raise ValueError(
                f"{where}: unknown source {row['source']!r}; one of {', '.join(SOURCES)}"
            )
        stochastic = _seeds(row["stochastic"], f"{where} (stochastic)")
        mean_action = _seeds(row["mean_action"], f"{where} (mean_action)")
        if len(stochastic) != len(mean_action):
            raise ValueError(
                f"{where}: {len(stochastic)} stochastic figures but {len(mean_action)} mean-action ones"
            )
        key = (row["task"], row["setting"], row["source"])
        if key in seen:
            raise ValueError(f"{where}: {key} appears twice")
        seen.add(key)
        try:
            steps, held_out = int(row["steps"]), int(row["held_out"])
        except ValueError:
            raise ValueError(f"{where}: steps and held_out must be integers") from None
        lines.append(ResultLine(*key, stochastic, mean_action, steps, held_out))
    if not lines:
        raise ValueError(f"{path}: no results")
    return lines


def _groups(lines: list[ResultLine]) -> list[tuple[str, str, dict[str, ResultLine]]]:
    """(task, setting, {source: line}) in the file's order."""
    groups: dict[tuple[str, str], dict[str, ResultLine]] = {}
    for line in lines:
        groups.setdefault((line.task, line.setting), {})[line.source] = line
    return [(task, setting, by_source) for (task, setting), by_source in groups.items()]


def plot_results(lines: list[ResultLine], out: str | Path = DEFAULT_OUT, dpi: int = 110) -> Path:
    """Draw the figure (see the module docstring) to ``out`` (PNG), written whole or not at all."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError(
            "plotting needs matplotlib: pip install 'contact-gym[plot]' (or matplotlib)"
        ) from None
    from perception.atomic import atomic_open

    groups = _groups(lines)
    bar_h = 0.26
    fig, ax = plt.subplots(figsize=(10.5, 0.62 * len(groups) + 2.0))
    labels, y, last_task = [], 0.0, None
    positions = []
    for task, setting, by_source in groups:
        if task != last_task:
            y += 0.5 if last_task is not None else 0.0
            last_task = task
            ax.text(-1.0, y - 0.45, task, ha="right", va="center", fontweight="bold", fontsize=9)
        present = [s for s in SOURCES if s in by_source]
        offsets = (np.arange(len(present)) - (len(present) - 1) / 2.0) * bar_h
        for source, dy in zip(present, offsets, strict=True):
            line = by_source[source]
            mean, error = mean_and_error(line.stochastic)
            ax.barh(
                y + dy,
                mean,
                height=bar_h * 0.92,
                color=SOURCES[source],
                xerr=error,
                error_kw={"elinewidth": 1, "capsize": 2},
            )
            ax.scatter(
                line.stochastic, np.full(len(line.stochastic), y + dy), s=9, color="black", zorder=3
            )
            ax.scatter(
                [mean_and_error(line.mean_action)[0]],
                [y + dy],
                marker="D",
                s=22,
                facecolor="white",
                edgecolor="black",
                zorder=4,
            )
        if "ground_truth" in by_source and "none" in by_source:
            lead = paired_lead(by_source["ground_truth"].stochastic, by_source["none"].stochastic)
            ax.text(
                101.5,
                y,
                f"{_half_up(lead, '1'):+}",
                va="center",
                fontsize=8,
                color="#2ca02c" if lead >= 20.0 else "black",
            )
        steps = next(iter(by_source.values())).steps
        labels.append(f"{setting}  [{steps // 1000}k steps]")
        positions.append(y)
        y += 1.0
    ax.axvline(TARGET, color="#d62728", linestyle="--", linewidth=1)
    ax.set_yticks(positions, labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel(
        "success over held-out seeds, %\nbar: mean over training seeds ± s.e. (stochastic "
        "policy); dot: a training seed; diamond: the mean action's mean\nlead: ground "
        "truth minus none on the seeds both ran, points (green: at least 20)",
        fontsize=8,
    )
    ax.text(101.5, -0.9, "lead", fontsize=8, va="center")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in SOURCES.values()]
    handles.append(plt.Line2D([0], [0], color="#d62728", linestyle="--"))
    ax.legend(
        handles,
        [*SOURCES, f"target {TARGET:.0f}%"],
        loc="lower left",
        bbox_to_anchor=(0.0, 1.0),
        ncol=4,
        fontsize=8,
        frameon=False,
    )
    ax.set_title(
        'PPO with and without contact observations (README "Results")', fontsize=10, pad=22
    )
    fig.tight_layout()
    out = Path(out)
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--csv", type=Path, default=DEFAULT_CSV, help="the results file")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the PNG to write")
    parser.add_argument("--print", action="store_true", help="print each line's summary instead")
    args = parser.parse_args(argv)
    if not args.csv.is_file():
        parser.error(f"--csv {args.csv}: no such file")
    lines = load_results(args.csv)
    if args.print:
        for line in lines:
            print(f"{line.task} | {line.setting} | {line.source}: {line.summary()}")
        return
    print(f"wrote {plot_results(lines, args.out)}")


if __name__ == "__main__":
    main()
