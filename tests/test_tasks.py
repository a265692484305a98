"""Task environments (BookInsertion, ToolPush, ToolPoke) and their scripted baselines."""

from __future__ import annotations

import dataclasses
import warnings

import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from contact_gym import camera
from contact_gym.envs.book_insertion import (
    ROW_BOOK_PREFIX,
    BookInsertionConfig,
    BookInsertionEnv,
    default_env_config,
    make_no_slide,
)
from contact_gym.envs.contact_panda import PROPRIO_SLICES, EnvConfig
from contact_gym.envs.tool_poke import ToolPokeConfig, ToolPokeEnv
from contact_gym.envs.tool_push import ToolPushConfig, ToolPushEnv
from policies.scripted import (
    BookInsertionPolicy,
    BookPolicyConfig,
    ToolPokePolicy,
    ToolPushPolicy,
    contacts_from_heatmap,
    no_contacts,
    run_episode,
)

SMALL = {"width": 160, "height": 120}


@pytest.fixture(scope="module")
def book_env():
    env = BookInsertionEnv(**SMALL)
    yield env
    env.close()


@pytest.fixture(scope="module")
def push_env():
    env = ToolPushEnv(**SMALL)
    yield env
    env.close()


def _ee(obs) -> np.ndarray:
    return np.asarray(obs["proprio"][PROPRIO_SLICES["ee_pos"]], float)


def _drive(env, goal_ee: np.ndarray, max_steps: int = 60, tol: float = 0.002):
    """Move the EE target straight to ``goal_ee`` (bounded steps) until the EE is there."""
    bound = float(env.action_space.high[0])
    for _ in range(max_steps):
        delta = np.clip(goal_ee - env.controller.target_pos(env.data), -bound, bound)
        obs, reward, terminated, truncated, info = env.step(delta.astype(np.float32))
        if (
            terminated
            or truncated
            or (np.linalg.norm(_ee(obs) - goal_ee) < tol and np.abs(delta).max() < 1e-4)
        ):
            break
    return obs, reward, terminated, truncated, info


# ---------------------------------------------------------------------- BookInsertion
def test_book_env_checker(book_env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(book_env, skip_render_check=True)


def test_book_spaces_and_info(book_env):
    obs, info = book_env.reset(seed=0)
    assert book_env.observation_space.contains(obs)
    assert obs["task"].shape == (4,) and obs["task"].dtype == np.float32
    np.testing.assert_allclose(book_env.action_space.high, 0.02)
    for key in ("is_success", "insertion_depth", "gap_y", "gap_width", "clearance"):
        assert key in info
    assert info["is_success"] is False and info["insertion_depth"] == 0.0
    # The start IK is seeded with a gripper-down posture: the EE starts where sampled.
    assert np.linalg.norm(_ee(obs) - book_env.params.start_pos) < 0.005
    assert info["book_bottom"][2] > info["row_top"] + book_env.task_cfg.start_clearance[0] - 0.005
    assert book_env.episode_frames == 100
    with pytest.raises(ValueError):
        BookInsertionEnv(**SMALL, env_config=EnvConfig(action_mode="tick"))
    with pytest.raises(ValueError):
        BookInsertionConfig(clearance_range=(0.02, 0.003))
    with pytest.raises(ValueError):
        BookInsertionConfig(insert_depth=0.5)


def test_book_reset_determinism(book_env):
    obs_a, info_a = book_env.reset(seed=7)
    step_a = book_env.step(np.array([0.0, 0.01, -0.01], np.float32))
    obs_b, info_b = book_env.reset(seed=7)
    step_b = book_env.step(np.array([0.0, 0.01, -0.01], np.float32))
    np.testing.assert_array_equal(obs_a["task"], obs_b["task"])
    np.testing.assert_array_equal(obs_a["proprio"], obs_b["proprio"])
    np.testing.assert_array_equal(step_a[0]["proprio"], step_b[0]["proprio"])
    assert step_a[1] == step_b[1]
    assert info_a["gap_y"] == info_b["gap_y"] and info_a["clearance"] == info_b["clearance"]
    obs_c, info_c = book_env.reset(seed=8)
    assert info_c["gap_y"] != info_a["gap_y"]


def test_book_params_randomize_within_ranges(book_env):
    cfg = book_env.task_cfg
    draws = [book_env._sample_params(np.random.default_rng(s)) for s in range(200)]
    clearance = np.array([p.clearance for p in draws])
    gap_y = np.array([p.gap_y for p in draws])
    est_err = np.array([p.estimate[1] - p.gap_y for p in draws])
    assert clearance.min() >= cfg.clearance_range[0] and clearance.max() <= cfg.clearance_range[1]
    assert clearance.max() - clearance.min() > 0.5 * np.ptp(cfg.clearance_range)
    assert gap_y.min() >= cfg.gap_y_range[0] and gap_y.max() <= cfg.gap_y_range[1]
    assert np.ptp(gap_y) > 0.5 * np.ptp(cfg.gap_y_range)
    # The policy sees the gap only through noise of the configured size.
    assert 0.6 * cfg.gap_y_noise_std < est_err.std() < 1.4 * cfg.gap_y_noise_std
    for p in draws[:20]:
        books = p.row_books
        for (y0, t0), (y1, t1) in zip(books[:-1], books[1:], strict=True):
            assert y1 - t1 / 2 >= y0 + t0 / 2 - 1e-9  # no overlapping books
        assert min(t for _, t in books) >= cfg.row_book_thickness_range[0]


def test_book_gap_geometry_in_model(book_env):
    """The compiled row has exactly one gap, of the book's thickness plus the clearance."""
    cfg = book_env.task_cfg
    for seed in (1, 2):
        _, info = book_env.reset(seed=seed)
        m = book_env.model
        spans = []
        for g in range(m.ngeom):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            if name.startswith(ROW_BOOK_PREFIX):
                y, half = m.geom_pos[g][1], m.geom_size[g][1]
                spans.append((y - half, y + half))
        spans.sort()
        gaps = [b[0] - a[1] for a, b in zip(spans[:-1], spans[1:], strict=True)]
        big = [gp for gp in gaps if gp > 1e-6]
        assert len(big) == 1
        assert big[0] == pytest.approx(info["gap_width"], abs=1e-9)
        clearance = big[0] - cfg.book_size[1]
        assert cfg.clearance_range[0] <= clearance <= cfg.clearance_range[1]
        assert clearance == pytest.approx(info["clearance"], abs=1e-9)


def test_book_contacts_on_row_are_fixtures(book_env):
    """Lowering the book onto a neighbour of the gap: contacts with partner kind fixture."""
    obs, info = book_env.reset(seed=3)
    hang = book_env.task_cfg.book_size[2]
    side_y = info["gap_y"] + info["gap_width"] / 2 + 0.03  # over the neighbouring book
    x = book_env.task_cfg.shelf_x
    _drive(book_env, np.array([x, side_y, info["row_top"] + 0.02 + hang]))
    obs, *_, info = _drive(book_env, np.array([x, side_y, info["row_top"] - 0.01 + hang]), 15)
    contacts = info["contacts"]
    assert len(contacts) > 0
    assert set(contacts.partner_kind) == {"fixture"}
    assert all(str(n).startswith(ROW_BOOK_PREFIX) for n in contacts.partner)
    assert info["insertion_depth"] == 0.0 and not info["is_success"]
    assert info["book_bottom"][2] == pytest.approx(info["row_top"], abs=3e-3)


def test_book_reward_increases_towards_gap_and_success(book_env):
    """An oracle that knows the true gap: reward rises from start to above the gap to
    inserted, and the inserted book counts as success (terminates the episode)."""
    _, info = book_env.reset(seed=5)
    cfg = book_env.task_cfg
    hang = cfg.book_size[2]
    r_start = book_env._task_reward(info)[0]
    gap = np.array([cfg.shelf_x, info["gap_y"]])
    obs, r_above, term, _, info = _drive(book_env, np.array([*gap, info["row_top"] + 0.01 + hang]))
    assert not term and r_above > r_start
    obs, r_half, term, _, info = _drive(book_env, np.array([*gap, info["row_top"] - 0.04 + hang]))
    assert not term and r_half > r_above and 0.03 < info["insertion_depth"] < cfg.insert_depth
    obs, r_end, term, _, info = _drive(book_env, np.array([*gap, info["row_top"] - 0.1 + hang]))
    assert term and info["is_success"]
    assert info["insertion_depth"] >= cfg.insert_depth
    assert r_end > r_half + cfg.success_bonus / 2
    # No step but the successful one pays: holding the book short of success never does
    # better than inserting it.
    assert max(r_start, r_above, r_half) <= 0.0 < r_end


def test_book_peak_force_limit_fails_a_hard_press():
    """With ``peak_force_limit``, pressing the row hard before inserting forfeits success."""
    limit = 10.0
    strict = BookInsertionEnv(**SMALL, task_config=BookInsertionConfig(peak_force_limit=limit))
    for env, pressed in ((strict, True), (strict, False)):
        _, info = env.reset(seed=5)
        assert info["peak_force"] == 0.0
        cfg, hang = env.task_cfg, env.task_cfg.book_size[2]
        x, top = cfg.shelf_x, info["row_top"]
        if pressed:  # 4 cm into a neighbour of the gap: ~16 N at 400 N/m
            side_y = info["gap_y"] + info["gap_width"] / 2 + 0.03
            _drive(env, np.array([x, side_y, top + 0.02 + hang]))
            *_, info = _drive(env, np.array([x, side_y, top - 0.04 + hang]), 15)
            assert info["peak_force"] > limit
            _drive(env, np.array([x, side_y, top + 0.02 + hang]))
        gap = np.array([x, info["gap_y"]])
        _drive(env, np.array([*gap, top + 0.01 + hang]))
        _, reward, term, _, info = _drive(env, np.array([*gap, top - 0.1 + hang]))
        assert info["insertion_depth"] >= cfg.insert_depth
        assert info["is_success"] is (not pressed) and term is (not pressed)
        assert info["peak_force"] >= info["contact_force"]
        if pressed:
            assert reward < 0.0  # no success bonus
    strict.close()
    with pytest.raises(ValueError, match="peak_force_limit"):
        BookInsertionConfig(peak_force_limit=0.0)


def test_book_limit_penalty_charges_frames_over_the_limit():
    """``limit_penalty`` is subtracted at each frame above ``peak_force_limit``, not below."""
    limit, penalty = 10.0, 7.0
    rewards = {}
    for charged in (0.0, penalty):
        cfg = BookInsertionConfig(peak_force_limit=limit, limit_penalty=charged)
        env = BookInsertionEnv(**SMALL, task_config=cfg)
        _, info = env.reset(seed=5)
        x, top, hang = cfg.shelf_x, info["row_top"], cfg.book_size[2]
        side_y = info["gap_y"] + info["gap_width"] / 2 + 0.03
        _, above, *_, info_above = _drive(env, np.array([x, side_y, top + 0.02 + hang]))
        _, pressed, *_, info_pressed = _drive(env, np.array([x, side_y, top - 0.04 + hang]), 15)
        rewards[charged] = (above, pressed)
        env.close()
    assert info_above["contact_force"] <= limit < info_pressed["contact_force"]
    assert rewards[penalty][0] == pytest.approx(rewards[0.0][0])
    assert rewards[0.0][1] - rewards[penalty][1] == pytest.approx(penalty)
    with pytest.raises(ValueError, match="limit_penalty"):
        BookInsertionConfig(limit_penalty=-1.0)


def test_book_gentle_variant_is_registered():
    """BookInsertionGentle-v0: v0's env with the peak force limit, 2 cm noise and 6 s
    episodes; configs given to gym.make replace its own."""
    import gymnasium as gym

    from contact_gym.envs.book_insertion import gentle_task_config

    env = gym.make("BookInsertionGentle-v0", **SMALL)
    base = env.unwrapped
    assert isinstance(base, BookInsertionEnv)
    assert base.task_cfg == gentle_task_config()
    assert base.task_cfg.peak_force_limit == 40.0 and base.task_cfg.gap_y_noise_std == 0.02
    assert base.task_cfg.limit_penalty == base.task_cfg.success_bonus
    assert base.episode_frames == 60
    _, info = env.reset(seed=0)
    assert info["peak_force"] == 0.0
    env.close()
    other = gentle_task_config(peak_force_limit=25.0)
    env = gym.make("BookInsertionGentle-v0", task_config=other, **SMALL)
    assert env.unwrapped.task_cfg.peak_force_limit == 25.0
    assert env.unwrapped.task_cfg.force_weight == 0.1
    env.close()
    v0 = BookInsertionConfig()
    assert v0.peak_force_limit is None and v0.limit_penalty == 0.0  # v0 unchanged


def test_book_max_slide_fails_a_sweep_on_the_row():
    """``max_slide``: sliding the book along the row's top is summed in ``info["slide"]`` and
    charged ``slide_weight`` per metre; past ``max_slide`` an insertion no longer succeeds.
    Moving the book lifted off the row does not count."""
    weight = 100.0
    cfg = BookInsertionConfig(max_slide=0.02, slide_weight=weight, peak_force_limit=None)
    env = BookInsertionEnv(**SMALL, task_config=cfg)
    hang = cfg.book_size[2]
    for slid in (True, False):
        _, info = env.reset(seed=5)
        assert info["slide"] == 0.0
        x, top, gap_y = cfg.shelf_x, info["row_top"], info["gap_y"]
        side_y = gap_y + info["gap_width"] / 2 + 0.05  # on a neighbour's top, 5 cm off
        _drive(env, np.array([x, side_y, top + 0.01 + hang]))
        assert env.slide == 0.0
        # Set down on the row with a light press (~4 N at 400 N/m).
        *_, info = _drive(env, np.array([x, side_y, top - 0.01 + hang]), 10)
        assert env.resting_on_row(info["contacts"], info["book_bottom"])
        before = info["slide"]
        assert before < 0.005  # setting down barely moves the bottom sideways
        if slid:  # the target 4 cm along the row's top, pressed on it, away from the gap
            for _ in range(8):
                *_, info = env.step(np.array([0.0, 0.005, 0.0], np.float32))
            assert info["slide"] > before + 0.02
        _drive(env, np.array([x, info["book_bottom"][1], top + 0.01 + hang]))
        lifted = env.slide
        _drive(env, np.array([x, gap_y, top + 0.01 + hang]))
        assert env.slide == pytest.approx(lifted)  # moved in the air: not counted
        *_, term, _, info = _drive(env, np.array([x, gap_y, top - 0.1 + hang]))
        assert info["insertion_depth"] >= cfg.insert_depth
        assert info["is_success"] is (not slid) and term is (not slid)
        assert info["slide"] <= cfg.max_slide or slid
    env.close()
    # The charge: the same slide with and without slide_weight, reward for reward.
    charged = {}
    for w in (0.0, weight):
        env = BookInsertionEnv(**SMALL, task_config=dataclasses.replace(cfg, slide_weight=w))
        _, info = env.reset(seed=5)
        side_y = info["gap_y"] + info["gap_width"] / 2 + 0.05
        _drive(env, np.array([cfg.shelf_x, side_y, info["row_top"] + 0.01 + hang]))
        _drive(env, np.array([cfg.shelf_x, side_y, info["row_top"] - 0.01 + hang]), 10)
        slide0 = env.slide
        total = 0.0
        for _ in range(4):
            _, reward, *_, info = env.step(np.array([0.0, 0.005, 0.0], np.float32))
            total += reward
        charged[w] = (total, info["slide"] - slide0)
        env.close()
    assert charged[0.0][1] == pytest.approx(charged[weight][1]) and charged[0.0][1] > 0.001
    assert charged[0.0][0] - charged[weight][0] == pytest.approx(weight * charged[0.0][1])
    for bad in ({"max_slide": -0.01}, {"slide_weight": -1.0}, {"on_top_band": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            BookInsertionConfig(**bad)


def test_book_landing_speed_weight_charges_a_fast_set_down():
    """``landing_speed_weight``: a frame that sets the book down on the row (or drops it just
    above the top) faster than ``landing_speed`` is charged the weight per m/s of excess;
    the same descent high above the row, or a slow one, is not."""
    weight, free = 20.0, 0.1
    cfg = BookInsertionConfig(landing_speed_weight=weight, landing_speed=free)
    hang = cfg.book_size[2]
    runs = {}
    for w in (0.0, weight):
        env = BookInsertionEnv(
            **SMALL, task_config=dataclasses.replace(cfg, landing_speed_weight=w)
        )
        _, info = env.reset(seed=5)
        x, top = cfg.shelf_x, info["row_top"]
        side_y = info["gap_y"] + info["gap_width"] / 2 + 0.05  # over a neighbour
        _drive(env, np.array([x, side_y, top + 0.12 + hang]))
        frames = []
        for _ in range(10):  # 2 cm a frame from 12 cm above the top onto it
            before = info["book_bottom"][2]
            _, reward, *_, info = env.step(np.array([0.0, 0.0, -0.02], np.float32))
            frames.append((reward, before, info["book_bottom"][2], info["row_top"]))
        runs[w] = frames
        frame_hz = env.cfg.frame_hz
        env.close()
    charged = 0
    for (free_r, before, after, top), (paid_r, *_) in zip(runs[0.0], runs[weight], strict=True):
        speed = max(0.0, before - after) * frame_hz
        in_band = -cfg.on_top_band <= after - top <= cfg.landing_band
        expected = weight * max(0.0, speed - free) if in_band else 0.0
        assert free_r - paid_r == pytest.approx(expected, abs=1e-6)
        charged += expected > 0
        if after - top > cfg.landing_band:
            assert paid_r == free_r  # high above the row: free at any speed
    assert charged >= 1  # the landing frame was fast enough to pay
    for bad in ({"landing_speed_weight": -1.0}, {"landing_speed": -0.1}, {"landing_band": -0.01}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            BookInsertionConfig(**bad)


def _slide_on_row(env, info: dict, frames: int) -> list[tuple[float, dict]]:
    """Set the book on the row 5 cm beside the gap, then slide it along the row's top by
    5 mm a frame for ``frames`` frames; (reward, info) of each sliding frame."""
    cfg = env.task_cfg
    x, top, hang = cfg.shelf_x, info["row_top"], cfg.book_size[2]
    side_y = info["gap_y"] + info["gap_width"] / 2 + 0.05
    _drive(env, np.array([x, side_y, top + 0.01 + hang]))
    _drive(env, np.array([x, side_y, top - 0.01 + hang]), 10)
    slid = []
    for _ in range(frames):
        _, reward, *_, info = env.step(np.array([0.0, 0.005, 0.0], np.float32))
        slid.append((reward, info))
    return slid


def test_book_forfeit_depth_pays_no_depth_once_failed():
    """``forfeit_depth``: a book slid past ``max_slide`` and then pushed into the gap earns
    the depth term without it and not with it; the rewards agree until ``info["failed"]``."""
    cfg = BookInsertionConfig(max_slide=0.02, peak_force_limit=None)
    hang = cfg.book_size[2]
    runs = {}
    for forfeit in (False, True):
        env = BookInsertionEnv(**SMALL, task_config=dataclasses.replace(cfg, forfeit_depth=forfeit))
        _, info = env.reset(seed=5)
        assert info["failed"] is False
        x, top, gap_y = cfg.shelf_x, info["row_top"], info["gap_y"]
        # 4 cm along the row's top: past the 2 cm allowance.
        slid = _slide_on_row(env, info, 8)
        steps = [(r, i["failed"], i["insertion_depth"]) for r, i in slid]
        info = slid[-1][1]
        _drive(env, np.array([x, info["book_bottom"][1], top + 0.01 + hang]))
        _drive(env, np.array([x, gap_y, top + 0.01 + hang]))
        for _ in range(15):  # down into the gap
            goal = np.array([x, gap_y, top - 0.1 + hang])
            delta = np.clip(goal - env.controller.target_pos(env.data), -0.02, 0.02)
            _, reward, *_, info = env.step(delta.astype(np.float32))
            steps.append((reward, info["failed"], info["insertion_depth"]))
        assert info["failed"] and not info["is_success"]
        assert info["insertion_depth"] >= cfg.insert_depth
        runs[forfeit] = steps
        env.close()
    for (kept, failed, depth), (forfeited, failed_too, _) in zip(*runs.values(), strict=True):
        assert failed == failed_too
        credit = cfg.depth_weight * min(depth / cfg.insert_depth, 1.0) if failed else 0.0
        assert kept - forfeited == pytest.approx(credit, abs=1e-9)
    assert runs[False][-1][0] - runs[True][-1][0] == pytest.approx(cfg.depth_weight)


def test_book_fail_reward_replaces_the_shaped_reward_once_failed():
    """``fail_reward``: the rewards agree with the shaped ones until ``info["failed"]`` and
    are the constant from that frame on, the failing frame included."""
    cfg = BookInsertionConfig(max_slide=0.02, peak_force_limit=None)
    runs = {}
    for fail_reward in (None, -4.0):
        env = BookInsertionEnv(
            **SMALL, task_config=dataclasses.replace(cfg, fail_reward=fail_reward)
        )
        _, info = env.reset(seed=5)
        # 5 cm along the row's top: past the 2 cm allowance.
        runs[fail_reward] = [(r, i["failed"]) for r, i in _slide_on_row(env, info, 10)]
        env.close()
    shaped, constant = runs[None], runs[-4.0]
    assert [f for _, f in shaped] == [f for _, f in constant]
    assert not shaped[0][1] and shaped[-1][1]
    for (kept, failed), (paid, _) in zip(shaped, constant, strict=True):
        assert paid == (-4.0 if failed else pytest.approx(kept, abs=1e-9))
    assert any(failed and kept != -4.0 for kept, failed in shaped)


def test_book_no_slide_variant_is_registered():
    """BookInsertionNoSlide-v0: the gentle variant with a 2 cm slide allowance."""
    import gymnasium as gym

    from contact_gym.envs.book_insertion import gentle_task_config, no_slide_task_config

    env = gym.make("BookInsertionNoSlide-v0", **SMALL)
    base = env.unwrapped
    assert base.task_cfg == no_slide_task_config()
    assert base.task_cfg.max_slide == 0.02 and base.task_cfg.slide_weight == 250.0
    gentle = dataclasses.asdict(gentle_task_config())
    diff = {k for k, v in dataclasses.asdict(base.task_cfg).items() if gentle[k] != v}
    assert diff == {"max_slide", "slide_weight"}
    assert base.episode_frames == 60
    env.close()
    assert BookInsertionConfig().max_slide is None  # v0 unchanged
    assert gentle_task_config().max_slide is None


def test_book_no_slide_passes_reading_the_gap_and_fails_the_sweep():
    """On BookInsertionNoSlide-v0 the scripted policy that reads the gap from its first
    touch succeeds, the same policy sweeping along the row inserts the book but slid too far
    on the way (seed 1; over seeds 0-99: 90 vs 43 successes, README)."""
    from contact_gym.envs.book_insertion import make_no_slide

    env = make_no_slide(**SMALL)
    limit = env.task_cfg.max_slide
    results = {}
    for read in (True, False):
        policy = BookInsertionPolicy.for_env(env, config=BookPolicyConfig(read_edge=read))
        results[read] = run_episode(env, policy, 1)
    env.close()
    read, sweep = results[True]["info"], results[False]["info"]
    assert results[True]["success"] and read["slide"] <= limit
    assert not results[False]["success"] and sweep["slide"] > limit
    assert sweep["insertion_depth"] >= env.task_cfg.insert_depth  # found the gap all the same


def test_book_scripted_policy_tight_clearance():
    """The contact-guided policy finds and fills a 3 mm-clearance gap from a noisy estimate."""
    env = BookInsertionEnv(
        **SMALL,
        task_config=BookInsertionConfig(clearance_range=(0.003, 0.003)),
        env_config=dataclasses.replace(default_env_config(), episode_seconds=10.0),
    )
    policy = BookInsertionPolicy.for_env(env)
    for seed in (9, 31):
        r = run_episode(env, policy, seed)
        assert r["success"], r["info"]["insertion_depth"]
        assert r["info"]["clearance"] == pytest.approx(0.003)
        # The estimate was off by far more than the clearance: the gap was found by search.
        assert abs(env.params.estimate[1] - env.params.gap_y) > 0.015
    env.close()


def test_book_policy_reads_the_gap_from_a_touch():
    """Set down on a neighbour's edge, the supported span gives the gap's edge and side."""
    policy = BookInsertionPolicy()  # 3 cm thick book
    top, width, half = 0.17, 0.04, 0.015

    def gap(ys, estimate=0.0, bottom=0.0):  # ys: contact y relative to the bottom centre
        pts = np.array([[0.55, bottom + y, top] for y in ys], float).reshape(-1, 3)
        return policy.gap_from_touch(pts, bottom, top, estimate, width)

    reach = half + policy.cfg.edge_margin  # the book goes just past the felt edge
    # Supported from the +y end to an edge 5 mm right of the centre: the gap's +y edge is
    # there, the gap on its -y side.
    assert gap([0.005, half]) == pytest.approx(0.005 - reach)
    assert gap([-half, -0.002]) == pytest.approx(-0.002 + reach)
    assert gap([0.005, half], bottom=0.1) == pytest.approx(0.105 - reach)
    # A lone pivot line: the gap lies on the side nearer the estimate...
    assert gap([0.002], estimate=0.03) == pytest.approx(0.002 + reach)
    assert gap([0.002], estimate=-0.03) == pytest.approx(0.002 - reach)
    # ... unless an earlier touch felt the row solid there.
    pts = np.array([[0.55, 0.002, top]])
    solid = [(0.004, 0.034)]
    assert policy.gap_from_touch(pts, 0.0, top, 0.03, width, solid) == pytest.approx(0.002 - reach)
    # On a neighbour's top (both ends), nothing on the row, or contacts off the row's top.
    assert gap([-half, half]) is None
    assert gap([]) is None
    assert policy.gap_from_touch(np.array([[0.55, half, top + 0.05]]), 0.0, top, 0, width) is None


def test_book_policy_reading_the_edge_is_faster_than_searching(book_env):
    """Off by about a book's thickness, the read touch finds the gap sooner than the sweep."""
    seed = next(s for s in range(100) if _estimate_error(book_env, s) > 0.012)
    read = run_episode(book_env, BookInsertionPolicy.for_env(book_env), seed)
    sweep = BookInsertionPolicy.for_env(book_env, config=BookPolicyConfig(read_edge=False))
    searched = run_episode(book_env, sweep, seed)
    assert read["success"] and searched["success"]
    assert read["steps"] < searched["steps"]


def _estimate_error(env, seed: int) -> float:
    env.reset(seed=seed)
    return abs(float(env.params.estimate[1] - env.params.gap_y))


def test_book_policy_without_contact_signal(book_env):
    """With an empty contact signal the policy falls back on proprioception (EE stalls)."""
    policy = BookInsertionPolicy.for_env(book_env, contact_fn=lambda obs, info: np.zeros((0, 3)))
    assert run_episode(book_env, policy, 2)["success"]


# ---------------------------------------------------------------------- ToolPush
def test_push_env_checker(push_env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(push_env, skip_render_check=True)


def test_push_determinism_and_ranges(push_env):
    cfg = push_env.task_cfg
    obs_a, info_a = push_env.reset(seed=4)
    obs_b, info_b = push_env.reset(seed=4)
    np.testing.assert_array_equal(obs_a["task"], obs_b["task"])
    np.testing.assert_array_equal(obs_a["proprio"], obs_b["proprio"])
    goals, dists = [], []
    for seed in range(4):
        obs, info = push_env.reset(seed=seed)
        goal, obj = info["goal"], info["object_pos"][:2]
        np.testing.assert_allclose(obs["task"][:2], goal, atol=1e-6)
        assert np.linalg.norm(obs["task"][2:] - obj) < 5 * cfg.object_noise_std + 1e-6
        assert np.all(goal >= cfg.goal_region_low) and np.all(goal <= cfg.goal_region_high)
        dists.append(np.linalg.norm(goal - push_env._object_sample.pos[:2]))
        goals.append(goal)
        assert not info["is_success"]
        assert np.linalg.norm(_ee(obs) - push_env._start_pos) < 0.005
    assert np.ptp(np.array(goals), axis=0).min() > 0.01
    assert min(dists) >= cfg.goal_distance_range[0] - 1e-9
    assert max(dists) <= cfg.goal_distance_range[1] + 1e-9
    with pytest.raises(ValueError):
        ToolPushConfig(object_shapes=("sphere",))


def test_push_teleported_object_succeeds_and_reward_rises(push_env):
    _, info = push_env.reset(seed=1)
    r_start = push_env._task_reward(info)[0]
    body = int(push_env.info_ids.object_bodies[0])
    adr = push_env.model.jnt_qposadr[push_env.model.body_jntadr[body]]
    halfway = 0.5 * (info["object_pos"][:2] + info["goal"])
    push_env.data.qpos[adr : adr + 2] = halfway
    mujoco.mj_forward(push_env.model, push_env.data)
    r_half = push_env._task_reward(push_env._observe()[1])[0]
    push_env.data.qpos[adr : adr + 2] = info["goal"]
    mujoco.mj_forward(push_env.model, push_env.data)
    info_goal = push_env._observe()[1]
    r_goal, terminated = push_env._task_reward(info_goal)
    assert r_start < r_half < r_goal and terminated and info_goal["is_success"]


def test_push_scripted_policy_and_object_contacts(push_env):
    policy = ToolPushPolicy.for_env(push_env)
    obs, info = push_env.reset(seed=0)
    policy.reset()
    kinds: set[str] = set()
    terminated = truncated = False
    while not (terminated or truncated):
        obs, _, terminated, truncated, info = push_env.step(policy(obs, info))
        kinds |= set(info["contacts"].partner_kind)
    assert terminated and info["is_success"]
    assert "object" in kinds


# ---------------------------------------------------------------------- ToolPoke
@pytest.fixture(scope="module")
def poke_env():
    env = ToolPokeEnv(**SMALL)
    yield env
    env.close()


def test_poke_env_checker(poke_env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(poke_env, skip_render_check=True)


def test_poke_grasp_is_random_and_hides_the_tip(poke_env):
    """The in-hand tilt puts the tip beyond the success radius from below the EE, seeded."""
    cfg = poke_env.task_cfg
    offsets, azimuths = [], []
    for seed in range(6):
        obs, info = poke_env.reset(seed=seed)
        assert obs["task"].shape == (2,)
        np.testing.assert_allclose(obs["task"], info["mark"], atol=1e-6)
        assert cfg.tilt_range[0] <= info["tool_tilt"] <= cfg.tilt_range[1]
        tip, ee = info["tool_tip"], _ee(obs)
        assert tip[2] > cfg.start_tip_clearance[0] - 0.01  # starts above the table
        offsets.append(np.linalg.norm(tip[:2] - ee[:2]))
        azimuths.append(info["tool_tilt_azimuth"])
        assert not info["is_success"]
    assert min(offsets) > cfg.success_radius
    assert np.ptp(azimuths) > 1.0
    obs_a, info_a = poke_env.reset(seed=3)
    obs_b, info_b = poke_env.reset(seed=3)
    np.testing.assert_array_equal(obs_a["proprio"], obs_b["proprio"])
    np.testing.assert_array_equal(info_a["tool_tip"], info_b["tool_tip"])
    with pytest.raises(ValueError, match="tilt_range"):
        ToolPokeConfig(tilt_range=(0.5, 0.2))
    with pytest.raises(ValueError, match="tilt_range"):
        ToolPokeConfig(tilt_range=(0.2, 1.6))


def test_poke_contact_guided_policy_succeeds_where_blind_fails(poke_env):
    """Seeing where the stick touches is what solves the task: the blind policy presses
    beside the mark (the env's success needs a steady press within the radius)."""
    seen = ToolPokePolicy.for_env(poke_env)
    blind = ToolPokePolicy.for_env(poke_env, contact_fn=no_contacts)
    for seed in (1, 3):
        r_seen = run_episode(poke_env, seen, seed)
        assert r_seen["success"], seed
        assert r_seen["info"]["tip_mark_distance"] <= poke_env.task_cfg.success_radius
        r_blind = run_episode(poke_env, blind, seed)
        assert not r_blind["success"], seed
        assert r_blind["info"]["table_force"] > 0  # it did press, in the wrong place
        assert r_blind["info"]["tip_mark_distance"] > poke_env.task_cfg.success_radius


def test_poke_success_needs_a_steady_press(poke_env, monkeypatch):
    """Success takes hold_frames of table force >= min_force within the radius, moving at
    most hold_motion: passing over the mark, touching without force, or pressing beside
    the mark is not success; the reward rises toward the mark."""
    import dataclasses as dc

    from contact_gym.contacts import ContactSet

    env, cfg = poke_env, poke_env.task_cfg
    env.reset(seed=2)

    def table_contact(force: float) -> ContactSet:
        one = ContactSet.empty()
        return dc.replace(
            one,
            pos_world=np.zeros((1, 3)),
            force_normal=np.array([force]),
            partner_kind=np.array(["table"], dtype=object),
        )

    def run(tips, force: float) -> list[tuple[float, bool]]:
        env._held.clear()
        out = []
        for xy in tips:
            monkeypatch.setattr(env, "tool_tip", lambda xy=xy: np.array([*xy, 0.0]))
            out.append(env._task_reward({"contacts": table_contact(force)}))
        return out

    mark = env.mark
    still = [mark + [0.005, 0.0]] * cfg.hold_frames
    sliding = [mark + [0.008 * (i - 1), 0.0] for i in range(cfg.hold_frames)]
    beside = [mark + [cfg.success_radius + 0.005, 0.0]] * cfg.hold_frames
    steady = run(still, 5.0)
    assert [s for _, s in steady] == [False] * (cfg.hold_frames - 1) + [True]
    assert not any(s for _, s in run(sliding, 5.0))  # over the mark, but moving
    assert not any(s for _, s in run(still, 0.5 * cfg.min_force))  # no real press
    assert not any(s for _, s in run(beside, 5.0))
    far, near = run([mark + [0.06, 0.0]], 5.0)[0][0], run([mark + [0.01, 0.0]], 5.0)[0][0]
    assert far < near


# ---------------------------------------------------------------------- contact signal
def test_contacts_from_heatmap_back_projects_to_world():
    cfg = camera.CameraConfig(**SMALL)
    K = cfg.intrinsics()
    env = ToolPushEnv(**SMALL)
    env.reset(seed=0)
    T = env.T_cam_world
    env.close()
    point = np.array([0.5, 0.05, 0.02])
    uv, z = camera.project(point[None], K, T)
    u, v = np.rint(uv[0]).astype(int)
    heat = np.zeros((SMALL["height"], SMALL["width"]), np.float32)
    depth = np.zeros_like(heat)
    heat[v, u], depth[v, u] = 1.0, z[0]
    back = contacts_from_heatmap(heat, depth, K, T)
    assert back.shape == (1, 3)
    # Exact up to the pixel rounding (a pixel is ~5 mm at this distance and image size).
    assert np.linalg.norm(back[0] - point) < 0.01


def test_book_policy_reads_the_gap_side_from_contacts():
    """Contacts on one side of the book's bottom point away from the gap; on both: no hint.
    A rocking book shows one end of its supported span per frame: frames are pooled."""
    policy = BookInsertionPolicy()
    bottom, top, half = np.array([0.55, 0.0, 0.17]), 0.17, 0.015

    def side(*frames):
        policy.reset()
        return [policy._gap_side(np.asarray(f, float).reshape(-1, 3), bottom, top) for f in frames][
            -1
        ]

    right = [[0.50, 0.8 * half, top], [0.60, 0.8 * half, top]]
    left = [[0.50, -0.8 * half, top]]
    assert side(right) == -1.0 and side(left) == 1.0
    assert side([[0.50, -half, top], [0.60, half, top]]) == 0.0  # both ends: no hint
    assert side(np.zeros((0, 3))) == 0.0
    assert side([[0.50, 0.8 * half, top + 0.05]]) == 0.0  # not on the row's top
    # Supported from the book's -y corner to a neighbour's edge at +0.4 half thickness:
    # alone, the edge contact would point to -y; pooled with the corner it points to +y.
    corner, edge = [[0.5, -half, top]], [[0.5, 0.4 * half, top]]
    assert side(edge) == -1.0
    assert side(corner, edge) == 1.0


def test_book_policy_bottom_centre_follows_the_ee_tilt():
    policy = BookInsertionPolicy()
    ee = np.array([0.5, 0.0, 0.4])
    down = np.array([0.0, 1.0, 0.0, 0.0])  # gripper down: EE z = -world z
    np.testing.assert_allclose(policy.bottom_centre(ee, down), ee - [0, 0, policy.hang])
    # Tilted by 0.1 rad about world x: the bottom swings sideways in y.
    half = 0.05
    tilt = np.array([np.cos(half), np.sin(half), 0.0, 0.0])
    q = np.array(
        [  # tilt * down (Hamilton product, w x y z)
            tilt[0] * down[0] - tilt[1] * down[1],
            tilt[0] * down[1] + tilt[1] * down[0],
            0.0,
            0.0,
        ]
    )
    bottom = policy.bottom_centre(ee, q)
    assert abs(abs(bottom[1]) - policy.hang * np.sin(0.1)) < 1e-9


def test_book_policy_probes_beside_a_solid_touch():
    """Set down on a neighbour's top (no edge felt), the policy lifts the book and sets it
    down a step to the side instead of sliding it along the row, which NoSlide forbids."""
    env = make_no_slide(**SMALL)
    seed = 9  # the estimate is off by more than the gap's half width: the first touch is solid
    policy = BookInsertionPolicy.for_env(env)
    probed = run_episode(env, policy, seed)
    assert policy.probes >= 1 and len(policy.solid) >= 1
    assert probed["success"]
    assert probed["info"]["slide"] < env.task_cfg.max_slide
    sweep = BookInsertionPolicy.for_env(env, config=BookPolicyConfig(probe_step=0.0))
    swept = run_episode(env, sweep, seed)
    assert swept["info"]["slide"] > probed["info"]["slide"]
    env.close()


@pytest.mark.parametrize(
    ("config", "field", "value", "message"),
    [
        (BookInsertionConfig, "gap_y_noise_std", -0.01, "must be at least 0"),
        (BookInsertionConfig, "book_mass", 0.0, "must be positive"),
        (BookInsertionConfig, "book_friction", float("nan"), "must be finite"),
        (BookInsertionConfig, "clearance_range", (0.01, float("inf")), "must be finite"),
        (BookInsertionConfig, "force_weight", -1.0, "must be at least 0"),
        (ToolPokeConfig, "tool_mass", -0.1, "must be positive"),
        (ToolPokeConfig, "success_bonus", float("-inf"), "must be finite"),
        (ToolPushConfig, "object_mass_range", (0.0, 0.5), "must be positive"),
        (ToolPushConfig, "object_noise_std", -0.001, "must be at least 0"),
    ],
)
def test_task_configs_name_a_field_no_physics_could_use(config, field, value, message):
    with pytest.raises(ValueError, match=rf"{config.__name__}\.{field} {message}"):
        config(**{field: value})
    config()  # the defaults pass
