"""The README's pictures: the envs (draw_scenes.py) and an agent's contact observations."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import gymnasium as gym
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

import draw_observation  # noqa: E402
import draw_scenes  # noqa: E402

from policies.scripted import SCRIPTED_POLICIES, ground_truth_contacts  # noqa: E402


def test_the_kept_frame_is_the_first_with_the_most_in_image_contacts():
    frames = 20
    drawn, t, count = draw_scenes.best_contact_frame("BookInsertion-v0", 4, frames, scale=1)
    # The same episode again, counting each frame's in-image contacts.
    env = gym.make("BookInsertion-v0")
    policy = SCRIPTED_POLICIES["BookInsertion-v0"].for_env(env, contact_fn=ground_truth_contacts)
    policy.reset()
    obs, info = env.reset(seed=4)
    counts = []
    for _ in range(frames):
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        counts.append(int(info["contacts"].in_image.sum()))
        if terminated or truncated:
            break
    env.close()
    assert max(counts) > 0, "this seed's episode should touch within 2 s"
    assert count == max(counts)
    assert t == pytest.approx((counts.index(max(counts)) + 1) / 10)
    assert drawn.shape == (240, 320, 3)


def test_main_tiles_the_panels_into_one_image_and_leaves_nothing_else(tmp_path, capsys):
    out = tmp_path / "pics" / "scenes.png"
    args = ["--envs", "ContactPanda-v0", "ToolPoke-v0", "--frames", "2", "--scale", "1"]
    assert draw_scenes.main([*args, "--out", str(out)]) == out
    image = cv2.imread(str(out))
    assert image.shape == (240, 640, 3)  # two 320x240 panels side by side
    assert [p.name for p in out.parent.iterdir()] == ["scenes.png"]
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--envs", "Pendulum-v1"], "unknown env 'Pendulum-v1'"),
        (["--frames", "0"], "must be at least 1"),
    ],
)
def test_bad_arguments_are_refused_by_name(tmp_path, capsys, args, message):
    out = tmp_path / "s.png"
    with pytest.raises(SystemExit):
        draw_scenes.main([*args, "--out", str(out)])
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_observation_picture_has_a_row_per_source(tmp_path, capsys):
    out = tmp_path / "obs.png"
    args = ["--frames", "16", "--scale", "1", "--out", str(out)]
    assert draw_observation.main(args) == out
    image = cv2.imread(str(out))
    assert image.shape == (480, 640, 3)  # camera and heatmap panels, ground truth over model
    # Seed 4's book touches the row by frame 15: the ground-truth heatmap panel has colour
    # beyond jet's background blue (its own maximum is drawn red).
    heat = image[:240, 320:]
    assert (heat[..., 2] > 200).any()
    assert "frame 15" in capsys.readouterr().out
    assert [p.name for p in tmp_path.iterdir()] == ["obs.png"]


def test_observation_picture_refuses_unknown_weights(tmp_path, capsys):
    with pytest.raises(SystemExit):
        draw_observation.main(
            ["--model-weights", "im2contact_nope", "--out", str(tmp_path / "o.png")]
        )
    assert "im2contact_nope" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        draw_observation.main(["--seed", "-1", "--out", str(tmp_path / "o.png")])
    assert "--seed -1: must be at least 0" in capsys.readouterr().err
