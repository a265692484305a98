"""The reactive book-insertion teacher and the pooled touch memory it shares with agents."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from contact_gym.envs.book_insertion import BookInsertionEnv, make_no_slide
from contact_gym.wrappers import ContactMemory, Im2ContactObservation, farthest_points
from policies.reactive import ReactiveBookPolicy

SMALL = {"width": 160, "height": 120}


def test_aim_from_a_touch_goes_past_the_felt_edge_or_probes_about_the_estimate():
    policy = ReactiveBookPolicy()  # a 3 cm thick book
    half, top = 0.015, 0.17
    reach = half + policy.cfg.edge_margin

    def aim(ys, bottom, estimate=0.0):
        touch = np.array([[0.55, y, top] for y in ys])
        return policy.aim_from(touch, bottom, estimate)

    # Supported from its +y end (0.015) to an edge at 0.005: the centre (0) lies below the
    # span's middle, the gap beyond its low end; and mirrored.
    assert aim([0.005, 0.015], 0.0) == pytest.approx(0.005 - reach)
    assert aim([-0.015, -0.002], 0.0) == pytest.approx(-0.002 + reach)
    # Moving toward that aim keeps it: the memory is fixed, the centre stays on its side.
    assert aim([0.005, 0.015], 0.005 - reach) == pytest.approx(0.005 - reach)
    # A neighbour's top (the span nearly the book's thickness): probes about the estimate,
    # +1, -1, +2, -2 steps, each from where the last touch was.
    step = policy.cfg.probe_step
    probes = [0.0]
    for _ in range(4):
        here = probes[-1]
        probes.append(aim([here - half, here + half], here, estimate=0.0))
    assert probes == pytest.approx([0.0, step, -step, 2 * step, -2 * step])


def test_reactive_policy_reads_the_gap_on_no_slide_and_keeps_no_hidden_state():
    """On BookInsertionNoSlide-v0 it succeeds in 9 of seeds 1,000,000-9 (92 of 100 from
    1,000,000; README), sliding at most the allowed 2 cm, some after setting the book down
    on the row and reading the touch. Its action is a function of the frame, the commanded
    target and the pooled touch: a fresh copy given those acts the same."""
    env = make_no_slide(**SMALL)
    policy = ReactiveBookPolicy.for_env(env)
    successes, read_touches = 0, 0
    for seed in range(1_000_000, 1_000_010):
        obs, info = env.reset(seed=seed)
        policy.reset()
        lifted, done, frame = False, False, 0
        while not done:
            if frame == 25:  # a fresh policy given the same target and touch
                twin = ReactiveBookPolicy.for_env(env)
                twin.target, twin.touch = policy.target.copy(), policy.touch.copy()
                twin._touching = policy._touching
            action = policy(obs, info)
            if frame == 25:
                np.testing.assert_array_equal(twin(obs, info), action)
            lifted |= bool(action[2] > 0)  # only a touch on the row makes it lift
            obs, _, terminated, truncated, info = env.step(action)
            done, frame = terminated or truncated, frame + 1
        if info["is_success"]:
            successes += 1
            assert info["slide"] <= env.task_cfg.max_slide
            read_touches += lifted
    env.close()
    assert successes >= 9
    assert read_touches >= 3  # not only books that dropped straight in


def test_farthest_points_keep_the_extremes():
    pts = np.array([[0, 0.0, 0], [0, 0.01, 0], [0, 0.03, 0], [0.1, 0.02, 0], [0, 0.0, 0]])
    chosen = farthest_points(pts, 3)
    assert chosen[0] == 0  # the smallest y (the first of the tie)
    assert set(chosen) == {0, 3, 2}
    np.testing.assert_array_equal(farthest_points(pts, 9), np.arange(5))
    # Repeated points are not chosen twice.
    same = np.zeros((6, 3))
    np.testing.assert_array_equal(farthest_points(same, 3), [0])


def test_pooled_touch_memory_holds_the_whole_touch_and_a_new_touch_replaces_it():
    """Set down on the row, rocked along y while pressing, lifted, set down again: the
    pooled memory's rows are rows seen in the current touch, its lowest y among them, and
    it spans at least half the touch's y range; the second touch starts afresh."""
    env = ContactMemory(Im2ContactObservation(BookInsertionEnv(**SMALL)), pool_touch=True)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    seen: list[np.ndarray] = []
    touches, pressed, lifting = 0, 0, 0
    touching = False
    for t in range(80):
        if lifting:
            action, lifting = [0.0, 0.0, 0.02], lifting - 1
        elif touching:
            action, pressed = [0.0, 0.004 if t % 2 else -0.004, -0.002], pressed + 1
            if pressed == 6:
                lifting, pressed = 6, 0
        else:
            action = [0.0, 0.0, -0.01]
        obs, *_ = env.step(np.array(action, np.float32))
        rows = obs["contact_points"][obs["contact_points"][:, 2] > 0]
        if len(rows):
            if not touching:
                seen, touches = [], touches + 1
            seen.append(rows)
            pooled = np.vstack(seen)
            memory = obs["contact_memory"][obs["contact_memory"][:, 2] > 0]
            assert 0 < len(memory) <= 5
            for row in memory:  # each remembered row was seen in this touch
                assert np.isclose(pooled, row).all(axis=1).any()
            assert memory[:, 4].min() == pytest.approx(pooled[:, 4].min())
            span = pooled[:, 4].max() - pooled[:, 4].min()
            assert np.ptp(memory[:, 4]) >= 0.5 * span
        touching = len(rows) > 0
        if touches == 2 and not touching:
            break
    assert touches >= 2, "the book touched the row fewer than twice"
    env.close()


def test_reactive_teacher_reads_what_the_pooled_memory_shows():
    """The teacher pools the simulator's row-top contacts over a touch as the wrapper pools
    the agent's points: in most frames of a touch both span the same y range to a
    millimetre (they differ where a contact is below the teacher's 0.2 N, which the agent's
    points keep: 1 of 8 such frames over seeds 1,000,000-9)."""
    env = ContactMemory(Im2ContactObservation(make_no_slide(**SMALL)), pool_touch=True)
    policy = ReactiveBookPolicy.for_env(env)
    agree = differ = 0
    for seed in range(1_000_000, 1_000_010):
        obs, info = env.reset(seed=seed)
        policy.reset()
        done = False
        while not done:
            action = policy(obs, info)
            if policy._touching:  # row-top contacts this frame
                memory = obs["contact_memory"][obs["contact_memory"][:, 2] > 0]
                on_top = memory[np.abs(memory[:, 5] - obs["task"][3]) < policy.cfg.contact_band]
                felt = (policy.touch[:, 1].min(), policy.touch[:, 1].max())
                same = len(on_top) > 0 and np.allclose(
                    (on_top[:, 4].min(), on_top[:, 4].max()), felt, atol=1e-3
                )
                agree, differ = agree + same, differ + (not same)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
    env.close()
    assert agree >= 5 and agree >= 4 * differ


def test_scripted_command_line_runs_the_reactive_policy(capsys):
    from policies import scripted

    scripted._main(["--task", "book-no-slide", "--policy", "reactive", "--seeds", "1"])
    assert "book-no-slide: 1/1 successes" in capsys.readouterr().out
    for bad, message in (
        (["--task", "poke", "--policy", "reactive"], "acts on the book tasks"),
        (["--task", "book", "--policy", "reactive", "--side-hint"], "has neither"),
        (["--task", "book", "--policy", "reactive", "--no-read-edge"], "has neither"),
    ):
        with pytest.raises(SystemExit):
            scripted._main([*bad, "--seeds", "1"])
        assert message in capsys.readouterr().err
