"""perception.pretrain end to end on a tiny dataset: generate, train, calibrate, write."""

from __future__ import annotations

import json

import pytest

from perception.checkpoint import load_checkpoint
from perception.pretrain import main


def test_pretrain_generates_trains_and_calibrates_on_held_apart_episodes(tmp_path):
    data, out = tmp_path / "data", tmp_path / "model.pt"
    argv = [
        "--data", str(data), "--episodes", "3", "--calibration-episodes", "1",
        "--frames-per-episode", "4", "--gen-workers", "1", "--epochs", "1",
        "--train-frames-per-epoch", "8", "--val-fraction", "0.3", "--threads", "1",
        "--no-bf16", "--no-progress", "--out", str(out), "--log-dir", str(tmp_path / "tb"),
    ]  # fmt: skip
    result = main(argv)
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["complete"] and len(manifest["episodes"]) == 4
    ckpt = load_checkpoint(out)
    info = ckpt.train_info
    # Episode 3 calibrated the model and neither trained nor validated it.
    assert sorted(info["train_episodes"] + info["val_episodes"]) == [0, 1, 2]
    assert info["calibration"]["episodes"] == [3]
    offset = info["calibration"]["offset"]
    assert result["calibration"]["offset"] == offset
    metrics = json.loads(out.with_suffix(".json").read_text())
    assert metrics["calibration"]["episodes"] == [3]
    assert metrics["calibration"]["offset"] == offset
    assert (tmp_path / "model_last.pt").is_file()


def test_pretrain_rejects_negative_calibration_episodes(tmp_path):
    with pytest.raises(SystemExit):
        main(["--data", str(tmp_path / "d"), "--calibration-episodes", "-1"])
