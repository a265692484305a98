"""policies.outcomes, what an evaluation episode ended with, and examples/outcome_table.py."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from contact_gym.envs.tool_poke import ToolPokeEnv
from policies.outcomes import EpisodeOutcome, scalar_fields

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import outcome_table  # noqa: E402


def test_scalar_fields_keeps_numbers_and_flags_only():
    info = {
        "is_success": np.bool_(True),
        "frame": np.int64(3),
        "depth": np.float32(0.25),
        "zero_d": np.array(1.5),
        "nan": float("nan"),
        "point": np.zeros(3),
        "nested": {"a": 1},
        "name": "book",
        "complex": np.complex64(1 + 2j),  # a number, but not one JSON can hold
    }
    fields = scalar_fields(info)
    assert fields == {"is_success": True, "frame": 3, "depth": 0.25, "zero_d": 1.5, "nan": None}
    assert type(fields["is_success"]) is bool and type(fields["frame"]) is int
    json.dumps(fields, allow_nan=False)  # strict JSON: the NaN became null


def test_episode_outcome_follows_a_descent_onto_the_table():
    """The stick driven straight down: no force while it is in the air, then the first
    frame with force is recorded, the peak is the largest summed force seen, and the last
    frame's task fields come along."""
    env = ToolPokeEnv(width=160, height=120)
    try:
        _, info = env.reset(seed=0)
        outcome = EpisodeOutcome()
        forces = []
        for _ in range(15):
            _, _, terminated, truncated, info = env.step(np.array([0, 0, -0.02], np.float32))
            outcome.step(info)
            contacts = info["contacts"]
            forces.append(float(contacts.force_normal.sum()))  # not the property under test
            if terminated or truncated:
                break
    finally:
        env.close()
    result = outcome.result()
    assert result["frames"] == len(forces)
    touching = [i + 1 for i, f in enumerate(forces) if f > 0]
    assert touching, "the stick never reached the table"
    assert touching[0] > 1  # it starts above the table
    assert result["first_force_frame"] == touching[0]
    assert result["peak_contact_force"] == max(forces) > 0
    assert result["tip_mark_distance"] == info["tip_mark_distance"]
    assert result["is_success"] == info["is_success"]
    assert "tool_tip" not in result and "contacts" not in result  # arrays and sets left out
    json.dumps(result, allow_nan=False)


def test_episode_outcome_of_an_episode_without_touch():
    outcome = EpisodeOutcome()
    outcome.step({"frame": 1, "contact_force": 0.0})
    outcome.step({"frame": 2, "contact_force": 0.0, "frames": 99})
    result = outcome.result()
    # The counts are the outcome's own, over a task field of the same name.
    assert result["frames"] == 2 and result["frame"] == 2
    assert result["first_force_frame"] is None and result["peak_contact_force"] == 0.0


def _record(tmp_path: Path, **fields) -> Path:
    (tmp_path / "eval.json").write_text(json.dumps({"task": "T", "contact": "none", **fields}))
    return tmp_path


def test_outcome_table_sets_failures_against_successes(tmp_path, capsys):
    outcomes = [
        {"is_success": True, "frames": 30, "peak_force": 20.0, "failed": False, "gap": 0.1},
        {"is_success": True, "frames": 40, "peak_force": 30.0, "failed": False, "gap": 0.1},
        {"is_success": False, "frames": 60, "peak_force": 55.0, "failed": True, "gap": 0.1},
        {"is_success": False, "frames": 60, "peak_force": None, "failed": False, "gap": 0.1},
    ]
    rows = outcome_table.main([str(_record(tmp_path, outcomes=outcomes))])
    # gap is the same everywhere and is_success is what the rows are split by: left out.
    assert rows == [
        ("failed", 0.0, 0.5, 1),
        ("frames", 35.0, 60.0, 2),
        ("peak_force", 25.0, 55.0, 1),  # the null is no value, not a zero
    ]
    printed = capsys.readouterr().out
    assert "2 successes, 2 failures" in printed and "1/2" in printed


def test_outcome_table_says_when_there_is_no_failure(tmp_path, capsys):
    outcomes = [{"is_success": True, "frames": 30}, {"is_success": True, "frames": 40}]
    rows = outcome_table.main([str(_record(tmp_path, outcomes=outcomes))])
    assert rows == [("frames", 35.0, None, 0)]
    printed = capsys.readouterr().out
    assert "2 successes, 0 failures" in printed and "no failures to set apart" in printed
    assert "0/0" not in printed


def test_outcome_table_names_a_record_without_outcomes(tmp_path, capsys):
    with pytest.raises(ValueError, match="no 'outcomes_mean_action'.*--eval-only"):
        outcome_table.load_outcomes(_record(tmp_path, successes=[True]), mean_action=True)
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"outcomes": [')
    for argv, message in (
        ([str(_record(tmp_path, successes=[True])), "--mean-action"], "--eval-only"),
        ([str(tmp_path / "missing")], "no evaluation record at"),
        ([str(corrupt)], "corrupt.json: not a JSON evaluation record"),
    ):
        with pytest.raises(SystemExit) as stop:
            outcome_table.main(argv)
        assert stop.value.code == 2 and message in capsys.readouterr().err
