"""The perception command lines: input they cannot use is a one-line error, exit status 2."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

from perception.cli import input_errors_exit

SHIPPED = str(Path(__file__).parents[1] / "perception" / "weights" / "im2contact_small.pt")


def test_input_errors_exit_names_the_problem_and_lets_other_errors_through(capsys):
    with pytest.raises(SystemExit) as stop, input_errors_exit("prog"):
        raise FileNotFoundError("no such thing")
    assert stop.value.code == 2 and capsys.readouterr().err == "prog: no such thing\n"
    with pytest.raises(RuntimeError), input_errors_exit("prog"):  # a fault, not bad input
        raise RuntimeError("bug")
    with pytest.raises(ValueError), input_errors_exit("prog"):
        raise ValueError("not asked for")
    with pytest.raises(SystemExit), input_errors_exit("prog", ValueError):
        raise ValueError("asked for")


@pytest.mark.parametrize(
    ("module", "argv"),
    [
        ("perception.train", ["--data", "{data}", "--out-dir", "{tmp}/run"]),
        ("perception.ablate", ["--data", "{data}", "--seeds", "1", "--out", "{tmp}/abl"]),
        (
            "perception.calibrate",
            [SHIPPED, "--data", "{data}", "--episodes", "0-1"]
            + ["--out", "{tmp}/cal.pt", "--no-progress"],
        ),  # fmt: skip
        ("perception.visualize", ["--data", "{data}", "--out", "{tmp}/f.png"]),
        ("perception.evaluate", [SHIPPED, "--data", "{data}", "--no-progress"]),
    ],
)
def test_a_folder_that_is_not_a_dataset_is_named(tmp_path, capsys, module, argv):
    data = tmp_path / "not_a_dataset"
    data.mkdir()
    argv = [a.format(data=data, tmp=tmp_path) for a in argv]
    main = importlib.import_module(module).main
    try:
        code = main(argv)  # perception.evaluate returns its exit status
    except SystemExit as stop:
        code = stop.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{module}: ") and "manifest.json not found" in err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not_a_dataset"]  # nothing written


def test_a_missing_checkpoint_is_named(tmp_path, capsys):
    from perception.evaluate import main

    assert main([str(tmp_path / "nope.pt"), "--data", str(tmp_path)]) == 2
    assert "no checkpoint file at" in capsys.readouterr().err


def test_ablate_refuses_no_seeds(tmp_path, capsys):
    from perception.ablate import main

    with pytest.raises(SystemExit) as stop:
        main(["--data", str(tmp_path), "--seeds", "0", "--out", str(tmp_path / "abl")])
    assert stop.value.code == 2 and "--seeds must be at least 1" in capsys.readouterr().err
