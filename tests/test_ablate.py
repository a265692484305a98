"""End-to-end test of perception.ablate on tiny generated datasets (one epoch per run)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from perception.ablate import aggregate, main, markdown_table
from perception.generate import main as generate
from perception.metrics import FALSE_POSITIVE_KINDS
from perception.train import TrainConfig

# 160 x 120 is the smallest image the default 90 x 110 crop fits in.
TINY = ["--frames-per-episode", "25", "--width", "160", "--height", "120", "--no-progress"]
SMALL = ["--base-channels", "4", "--epochs", "1", "--batch-size", "4", "--no-progress"]

# The module's datasets and ablation runs are built once (about 50 s): with `pytest -n N` its
# tests stay on one worker, so they are not built again on another.
pytestmark = pytest.mark.xdist_group("ablate")


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("ablate")
    data, shifted = root / "data", root / "shifted"
    assert generate(["--episodes", "6", "--out", str(data), *TINY]) == 0
    shift = ["--camera-offset", "0.03", "-0.02", "0.02", "--size-range", "0.3", "0.34"]
    assert generate(["--episodes", "2", "--seed", "500", "--out", str(shifted), *shift, *TINY]) == 0
    return data, shifted


def test_aggregate_mean_and_standard_error() -> None:
    a = aggregate([0.2, 0.4, 0.6])
    assert a["n"] == 3 and a["mean"] == pytest.approx(0.4)
    assert a["se"] == pytest.approx(np.std([0.2, 0.4, 0.6], ddof=1) / np.sqrt(3))
    assert aggregate([0.5]) == {"mean": 0.5, "se": 0.0, "n": 1}
    assert aggregate([float("nan"), None])["n"] == 0  # failed runs do not count


def test_markdown_table_rows_in_order() -> None:
    stats = {"recall": aggregate([0.5, 0.7]), "precision": aggregate([0.1, 0.3])}
    stats |= {"f1": aggregate([0.2, 0.4]), "avg_tp_distance_px": aggregate([3.0, 5.0])}
    md = markdown_table({"U-Net Depth": stats, "im2contact": stats}, "Held-out simulation")
    lines = md.splitlines()
    assert any("Held-out simulation" in x for x in lines)
    rows = [x for x in lines if x.startswith("| U-Net") or x.startswith("| im2contact")]
    assert [r.split("|")[1].strip() for r in rows] == ["U-Net Depth (n=2)", "im2contact (n=2)"]
    assert "0.600 ± 0.100" in rows[0] and "4.00 ± 1.00" in rows[0]  # recall, distance
    single = {k: aggregate([0.25]) for k in ("recall", "precision", "f1", "avg_tp_distance_px")}
    (row,) = [x for x in markdown_table({"w/o crop": single}, "t").splitlines() if "w/o" in x]
    assert row == "| w/o crop (n=1) | 0.250 | 0.250 | 0.250 | 0.25 |"  # no "± 0" for one run


@pytest.fixture(scope="module")
def ablation(datasets, tmp_path_factory) -> tuple[Path, dict]:
    data, shifted = datasets
    out = tmp_path_factory.mktemp("abl") / "abl"
    io = ["--data", str(data), "--shifted-data", str(shifted), "--out", str(out)]
    runs = ["--seeds", "2", "--models", "U-Net Depth", "im2contact"]
    splits = ["--test-fraction", "0.34", "--val-fraction", "0.3"]
    return out, main([*io, *runs, *splits, *SMALL])


def test_ablation_two_models_two_seeds_all_test_sets(ablation) -> None:
    out, report = ablation
    saved = json.loads((out / "ablation.json").read_text())
    assert saved["summary"] == json.loads(json.dumps(report["summary"]))
    assert set(saved["summary"]) == {"sim", "sim+tof", "shifted", "shifted+tof"}
    assert len(saved["runs"]) == 4
    test_eps = set(saved["test_episodes"])
    assert test_eps and test_eps <= set(range(6))
    for run in saved["runs"]:
        ckpt = Path(run["checkpoint"])
        assert ckpt.is_file() and ckpt.is_relative_to(out)
        metrics = json.loads((ckpt.parent / "metrics.json").read_text())
        assert not test_eps & (set(metrics["train_episodes"]) | set(metrics["val_episodes"]))
        for name, m in run["test"].items():
            assert 0.0 <= m["precision"] <= 1.0 and 0.0 <= m["recall"] <= 1.0, name
            assert m["frames"] == (25 * len(test_eps) if name.startswith("sim") else 50), name
    # The data has contacts to find, so the metrics measured something.
    assert all(r["test"]["sim"]["tp"] + r["test"]["sim"]["fn"] > 0 for r in saved["runs"])
    for name in saved["summary"]:
        for model in ("U-Net Depth", "im2contact"):
            assert saved["summary"][name][model]["f1"]["n"] == 2
    md = (out / "ablation.md").read_text()
    for title in ("Held-out simulation", "Shifted test set", "+ tof depth noise"):
        assert title in md
    assert md.count("| im2contact") == 4 + 2  # four test-set tables, two per-run rows
    per_run = md[md.index("### Per run") :].splitlines()
    assert per_run[2] == "| model | seed | best epoch / run | sim F1 | shifted F1 |"
    assert per_run[4].startswith("| U-Net Depth | 0 | 1 / 1 | ")


def test_unknown_model_is_rejected(datasets, tmp_path: Path) -> None:
    data, _ = datasets
    with pytest.raises(ValueError, match="unknown models"):
        main(["--data", str(data), "--models", "U-Net RGB", "--out", str(tmp_path), *SMALL])


def test_evaluate_scores_checkpoints_like_the_ablation(ablation, datasets, capsys) -> None:
    from perception.evaluate import main as evaluate_main

    out, report = ablation
    data, shifted = datasets
    runs = [r for r in report["runs"] if r["seed"] == 0]
    test_eps = ",".join(str(e) for e in report["test_episodes"])
    dump = out / "eval.json"
    args = [r["checkpoint"] for r in runs] + ["--data", str(data), "--shifted-data", str(shifted)]
    bf16 = "--bf16" if TrainConfig().bf16 else "--no-bf16"  # as the ablation evaluated
    opts = ["--episodes", test_eps, bf16, "--out", str(dump), "--breakdown", "--no-progress"]
    assert evaluate_main([*args, *opts]) == 0
    results = json.loads(dump.read_text())["results"]
    assert set(results) == {"sim", "sim+tof", "shifted", "shifted+tof"}
    for run in runs:
        (label,) = [k for k in results["sim"] if k.startswith(run["model"] + " (")]
        for name in results:  # the same frames and noise draws: the same counts
            got, want = results[name][label], run["test"][name]
            assert {k: got[k] for k in ("tp", "fp", "fn", "frames")} == {
                k: want[k] for k in ("tp", "fp", "fn", "frames")
            }, name
            kinds = got["false_positives"]
            assert kinds["fp"] == got["fp"] and kinds["tp"] == got["tp"], name
            assert sum(kinds[k] for k in FALSE_POSITIVE_KINDS) == got["fp"], name
    printed = capsys.readouterr().out
    assert "### shifted+tof" in printed and "±" not in printed  # single runs: no error bars
    assert "False peaks on sim, by kind" in printed

    # Default episodes: the validation episodes the checkpoints recorded.
    assert (
        evaluate_main([*args[:1], "--data", str(data), "--max-frames", "5", "--no-progress"]) == 0
    )
    # A training episode as a test episode is refused.
    train_ep = json.loads((Path(runs[0]["checkpoint"]).parent / "metrics.json").read_text())[
        "train_episodes"
    ][0]
    assert evaluate_main([*args[:1], "--data", str(data), "--episodes", str(train_ep)]) == 2
    assert f"trained on test episodes [{train_ep}]" in capsys.readouterr().err


def test_held_out_episodes_rules() -> None:
    from types import SimpleNamespace

    from perception.evaluate import held_out_episodes

    def ckpt(train, val):
        return SimpleNamespace(train_info={"train_episodes": train, "val_episodes": val}, path="c")

    a, b = ckpt([0, 1, 2], [3, 4]), ckpt([0, 1, 3], [2, 4])
    assert held_out_episodes([a], None) == [3, 4]
    assert held_out_episodes([a, a], [4]) == [4]
    with pytest.raises(ValueError, match="no common validation episodes"):
        held_out_episodes([a, b], None)
    with pytest.raises(ValueError, match="pass --episodes"):
        held_out_episodes([SimpleNamespace(train_info={}, path="old")], None)
    with pytest.raises(ValueError, match=r"trained on test episodes \[3\]"):
        held_out_episodes([a, b], [3, 4])
    # Calibration episodes (perception.calibrate), of every calibration in the chain, too.
    twice = {"episodes": [7], "previous": {"episodes": [5, 6], "previous": None}}
    c = SimpleNamespace(train_info={**a.train_info, "calibration": twice}, path="cal")
    assert held_out_episodes([c], None) == [3, 4]
    for leak in ([7], [6]):
        with pytest.raises(ValueError, match=rf"calibrated on test episodes \[{leak[0]}\]"):
            held_out_episodes([c], [3, *leak])
    # With the base seeds of both datasets known, episodes are compared by env seed.
    s0 = SimpleNamespace(train_info={**a.train_info, "data_seed": 0}, path="s0")
    assert held_out_episodes([s0], [0, 1], data_seed=7) == [0, 1]
    with pytest.raises(ValueError, match=r"trained on test episodes \[1\]$"):
        held_out_episodes([s0], [1, 5], data_seed=0)
    with pytest.raises(ValueError, match="compared by episode id: the base seed of the test"):
        held_out_episodes([s0], [1], data_seed=None)
    with pytest.raises(ValueError, match="compared by episode id: the base seed of the check"):
        held_out_episodes([a], [1], data_seed=7)


def test_shared_episodes_compares_env_seeds() -> None:
    from perception.data import SEED_STRIDE, shared_episodes

    assert shared_episodes([0, 1, 2], 3, [1, 2], 3) == {1, 2}
    assert shared_episodes([0, 1, 2], 3, [1, 2], 4) == set()
    # Different ids can be one episode: id SEED_STRIDE of seed 0 is id 0 of seed 1.
    assert shared_episodes([SEED_STRIDE], 0, [0], 1) == {SEED_STRIDE}
    assert shared_episodes([1, 2], None, [2], 9) == {2}


def test_calibrated_ablation_scores_the_validation_offset(datasets, tmp_path: Path) -> None:
    import torch

    from perception.checkpoint import load_checkpoint
    from perception.evaluate import main as evaluate_main

    data, _ = datasets
    out = tmp_path / "cal"
    args = ["--data", str(data), "--out", str(out), "--seeds", "1", "--models", "im2contact"]
    args += ["--test-fraction", "0.34", "--val-fraction", "0.3", *SMALL]
    with pytest.raises(ValueError, match="select_by"):
        main([*args, "--calibrate"])
    report = main([*args, "--calibrate", "--select-by", "calibrated_f1"])
    (run,) = report["runs"]
    offset = run["calibration_offset"]
    assert offset == run["val"]["calibrated_offset"] and report["calibrated"] is True
    cal, raw = (
        load_checkpoint(run["checkpoint"]),
        load_checkpoint(out / "runs/im2contact/seed0/best.pt"),
    )
    assert Path(run["checkpoint"]).name == "calibrated.pt"
    bias = {k: v for k, v in cal.state_dict.items() if k.startswith("head.") and k.endswith("bias")}
    assert list(bias) == ["head.bias"]
    for k, v in bias.items():
        torch.testing.assert_close(v, raw.state_dict[k] + offset)
    assert cal.train_info["calibration"]["episodes"] == raw.train_info["val_episodes"]
    md = (out / "ablation.md").read_text()
    assert "offset its validation frames chose" in md
    grid = TrainConfig().calibration_offsets
    assert run["calibration_at_grid_edge"] == (offset in (min(grid), max(grid)))
    assert f"| im2contact | 0 | 1 / 1 | {offset:+.2f}" in md
    # The scored checkpoint is the saved one: evaluate gives the same counts.
    dump = tmp_path / "eval.json"
    test_eps = ",".join(str(e) for e in report["test_episodes"])
    bf16 = "--bf16" if TrainConfig().bf16 else "--no-bf16"
    assert evaluate_main([run["checkpoint"], "--data", str(data), "--episodes", test_eps, bf16,
                          "--out", str(dump), "--no-progress"]) == 0  # fmt: skip
    (got,) = json.loads(dump.read_text())["results"]["sim"].values()
    assert {k: got[k] for k in ("tp", "fp", "fn")} == {
        k: run["test"]["sim"][k] for k in ("tp", "fp", "fn")
    }


def test_evaluate_warns_on_test_labels_of_another_tolerance(ablation, datasets, tmp_path) -> None:
    import shutil

    from perception.evaluate import evaluate_checkpoints

    out, report = ablation
    data, shifted = datasets
    run = report["runs"][0]
    test_eps = report["test_episodes"]
    kw = dict(episodes=test_eps, max_frames=5, progress=False)
    same = evaluate_checkpoints([run["checkpoint"]], str(data), shifted_data=str(shifted), **kw)
    assert same["warnings"] == []
    # The same shifted set, declared touching-only as a dataset from before the tolerance.
    old = shutil.copytree(shifted, tmp_path / "old_labels")
    m = json.loads((old / "manifest.json").read_text())
    assert m["config"]["environment"]["env_config"].pop("contact_tolerance") == 0.001
    (old / "manifest.json").write_text(json.dumps(m))
    other = evaluate_checkpoints([run["checkpoint"]], str(data), shifted_data=str(old), **kw)
    (w,) = other["warnings"]
    assert "tolerance 1 mm" in w and str(old) in w and "0 mm" in w


def test_merge_joins_seeds_run_apart_and_refuses_unlike_runs(ablation, datasets, tmp_path) -> None:
    import shutil

    out_a, report_a = ablation
    data, shifted = datasets
    out_b = tmp_path / "b"
    io = ["--data", str(data), "--shifted-data", str(shifted), "--out", str(out_b)]
    splits = ["--test-fraction", "0.34", "--val-fraction", "0.3"]
    report_b = main([*io, "--seeds", "1", "--first-seed", "2", "--models", "im2contact",
                     *splits, *SMALL])  # fmt: skip
    assert [(r["model"], r["seed"]) for r in report_b["runs"]] == [("im2contact", 2)]
    assert (out_b / "runs/im2contact/seed2/best.pt").is_file()

    merged = main(["--merge", str(out_a), str(out_b), "--out", str(tmp_path / "m")])
    assert sorted((r["model"], r["seed"]) for r in merged["runs"]) == [
        ("U-Net Depth", 0), ("U-Net Depth", 1), ("im2contact", 0), ("im2contact", 1),
        ("im2contact", 2),
    ]  # fmt: skip
    f1s = [r["test"]["shifted"]["f1"] for r in merged["runs"] if r["model"] == "im2contact"]
    assert merged["summary"]["shifted"]["im2contact"]["f1"] == aggregate(f1s)
    assert merged["summary"]["sim"]["U-Net Depth"] == report_a["summary"]["sim"]["U-Net Depth"]
    assert "im2contact (n=3)" in (tmp_path / "m" / "ablation.md").read_text()

    with pytest.raises(ValueError, match="'U-Net Depth' seed 0 is in both"):
        main(["--merge", str(out_a), str(out_a), "--out", str(tmp_path / "dup")])
    # Another learning rate in one run's settings: not the same experiment.
    out_c = tmp_path / "c"
    shutil.copytree(out_b, out_c)
    saved = json.loads((out_b / "ablation.json").read_text())
    for run in saved["runs"]:
        run["checkpoint"] = run["checkpoint"].replace(str(out_b), str(out_c))
    (out_c / "ablation.json").write_text(json.dumps(saved))
    metrics = out_c / "runs/im2contact/seed2/metrics.json"
    m = json.loads(metrics.read_text())
    m["train_config"]["lr"] *= 2
    metrics.write_text(json.dumps(m))
    with pytest.raises(ValueError, match=r"other settings.*\['lr'\]"):
        main(["--merge", str(out_a), str(out_c), "--out", str(tmp_path / "lr")])
    saved["test_episodes"] = saved["test_episodes"][:-1] + [99]
    (out_c / "ablation.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="test_episodes differs"):
        main(["--merge", str(out_a), str(out_c), "--out", str(tmp_path / "te")])
    with pytest.raises(FileNotFoundError, match="not an ablation output"):
        main(["--merge", str(out_a), str(tmp_path), "--out", str(tmp_path / "none")])
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "nodata")])  # neither --data nor --merge


def test_episodes_of_another_env_or_of_the_init_checkpoint() -> None:
    from types import SimpleNamespace

    from perception.data import shared_episodes
    from perception.evaluate import held_out_episodes

    # ToolPoke-v0's episode 1 is not ContactPanda-v0's episode 1 (None), even at one seed.
    assert shared_episodes([1, 2], 0, [1], 0, "ToolPoke-v0", None) == set()
    assert shared_episodes([1, 2], 0, [1], 0, "ToolPoke-v0", "ToolPoke-v0") == {1}
    # A fine-tuned checkpoint: trained on ToolPoke episodes 0-1, started from a model trained
    # on ContactPanda episodes 5-6 and calibrated on 7.
    base = {
        "train_episodes": [5, 6],
        "data_seed": 0,
        "calibration": {"episodes": [7], "data_seed": 0},
    }
    info = {"train_episodes": [0, 1], "data_seed": 0, "data_task": "ToolPoke-v0", "init": base}
    tuned = SimpleNamespace(train_info={**info, "val_episodes": [2]}, path="tuned")
    assert held_out_episodes([tuned], [5, 6, 7], data_seed=1) == [5, 6, 7]  # other seed
    assert held_out_episodes([tuned], [0, 1], data_seed=0) == [0, 1]  # ContactPanda's 0, 1
    assert held_out_episodes([tuned], [5], data_seed=0, data_task="ToolPoke-v0") == [5]
    with pytest.raises(ValueError, match=r"trained on test episodes \[6\]"):
        held_out_episodes([tuned], [2, 6], data_seed=0)
    with pytest.raises(ValueError, match=r"calibrated on test episodes \[7\]"):
        held_out_episodes([tuned], [7], data_seed=0)
    with pytest.raises(ValueError, match=r"trained on test episodes \[1\]"):
        held_out_episodes([tuned], [1, 2], data_seed=0, data_task="ToolPoke-v0")
