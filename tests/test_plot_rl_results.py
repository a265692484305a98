"""The results figure's data: parsed with named errors, summarized as the README writes it."""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import cv2
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import plot_rl_results  # noqa: E402

README = Path(__file__).resolve().parents[1] / "README.md"
HEADER = "task,setting,source,stochastic,mean_action,steps,held_out\n"


def test_every_shipped_line_is_what_the_readme_reports():
    lines = plot_rl_results.load_results()
    readme = README.read_text()
    missing = [
        (line.task, line.setting, line.source, line.summary())
        for line in lines
        if line.summary() not in readme and line.per_seed() not in readme
    ]
    assert not missing, f"in docs/rl_results_summary.csv but not in the README: {missing}"
    assert {line.source for line in lines} == set(plot_rl_results.SOURCES)


def test_summaries_are_the_mean_and_standard_error_over_seeds():
    seeds = [77.0, 69.0, 68.0]
    mean, error = plot_rl_results.mean_and_error(seeds)
    assert mean == pytest.approx(statistics.mean(seeds))
    assert error == pytest.approx(statistics.stdev(seeds) / 3**0.5)  # 2.85, not pstdev's 4.0
    assert plot_rl_results.format_mean(seeds) == "71.3% ± 2.8"
    assert plot_rl_results.format_mean([75.0, 66.0]) == "70.5% ± 4.5"
    assert plot_rl_results.format_mean([84.0]) == "84%"
    # A mean of four seeds can end in an exact half: rounded up, not to even.
    assert plot_rl_results.format_mean([63.0, 75.0, 46.0, 85.0]) == "67.3% ± 8.4"
    assert plot_rl_results.format_mean([69.0, 38.0, 54.0, 70.0]) == "57.8% ± 7.5"
    line = plot_rl_results.ResultLine("T", "S", "none", (28.0, 0.0), (26.0, 0.0), 1, 100)
    assert line.summary() == "14.0% ± 14.0 (13.0% ± 13.0)"
    assert line.per_seed() == "28% (26%), 0% (0%)"


def test_the_lead_compares_the_seeds_both_sources_ran():
    # Ground truth on seeds 0-1, none on seeds 0-3: seeds 2-3 of none have no counterpart.
    lead = plot_rl_results.paired_lead([96.0, 92.0], [49.0, 46.0, 50.0, 18.0])
    assert lead == pytest.approx(46.5)  # not 94.0 - 40.75
    assert plot_rl_results.paired_lead([80.0, 70.0], [60.0, 40.0]) == pytest.approx(25.0)


def test_figure_is_written_whole(tmp_path):
    pytest.importorskip("matplotlib")
    out = plot_rl_results.plot_results(plot_rl_results.load_results(), tmp_path / "f" / "r.png")
    image = cv2.imread(str(out))
    assert image is not None and image.shape[0] > 400 and image.shape[1] > 800
    assert [p.name for p in out.parent.iterdir()] == ["r.png"]  # no temporary file left


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ("T,S,ground_truth,99 120,90 90,1,100", "between 0 and 100"),
        ("T,S,robot,90,90,1,100", "unknown source 'robot'"),
        ("T,S,none,90 80,90,1,100", "2 stochastic figures but 1 mean-action"),
        ("T,S,none,ninety,90,1,100", "separated by spaces"),
        ("T,S,none,90,90,many,100", "integers"),
        ("T,S,none,90,90,1", "expected 7 fields"),
    ],
)
def test_bad_lines_are_refused_naming_the_problem(tmp_path, row, message):
    path = tmp_path / "r.csv"
    path.write_text("# a comment\n" + HEADER + row + "\n")
    with pytest.raises(ValueError, match=message) as caught:
        plot_rl_results.load_results(path)
    assert "data line 1" in str(caught.value)


def test_bad_files_are_refused(tmp_path):
    path = tmp_path / "r.csv"
    path.write_text(HEADER + "T,S,none,90,90,1,100\nT,S,none,80,80,1,100\n")
    with pytest.raises(ValueError, match="appears twice"):
        plot_rl_results.load_results(path)
    path.write_text("task,setting\nT,S\n")
    with pytest.raises(ValueError, match="expected the columns"):
        plot_rl_results.load_results(path)
    path.write_text(HEADER)
    with pytest.raises(ValueError, match="no results"):
        plot_rl_results.load_results(path)


def test_a_missing_results_file_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        plot_rl_results.main(["--csv", str(tmp_path / "r.csv"), "--out", str(tmp_path / "f.png")])
    assert stop.value.code == 2 and "r.csv: no such file" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
