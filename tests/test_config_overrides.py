"""Config fields from command-line text, and the scripted baselines' --task-config."""

import pytest

from contact_gym.config_overrides import override_values, parse_overrides, with_overrides
from contact_gym.envs.book_insertion import BookInsertionConfig, no_slide_task_config
from policies import scripted


def test_task_config_overrides_are_typed_and_checked():
    cfg = with_overrides(
        BookInsertionConfig(),
        {"slide_weight": "2", "max_slide": "0.03", "gap_y_range": "[-0.05, 0.05]"},
    )
    assert cfg.slide_weight == 2.0 and isinstance(cfg.slide_weight, float)
    assert cfg.max_slide == 0.03 and cfg.gap_y_range == (-0.05, 0.05)
    with pytest.raises(ValueError, match="no such field; fields: .*slide_weight"):
        with_overrides(BookInsertionConfig(), {"slide_wieght": "0"})
    with pytest.raises(ValueError, match="is a float"):
        with_overrides(BookInsertionConfig(), {"slide_weight": "'heavy'"})
    with pytest.raises(ValueError, match="not a Python literal"):
        with_overrides(BookInsertionConfig(), {"slide_weight": "heavy"})
    with pytest.raises(ValueError, match="expected FIELD=VALUE"):
        parse_overrides(["slide_weight"])
    assert parse_overrides(["a=1", " b = None "]) == {"a": "1", "b": "None"}
    assert override_values({"a": "True", "b": "[1, 2]"}) == {"a": ("bool", True), "b": (1, 2)}


def test_scripted_env_changes_the_registered_task_config():
    env = scripted.scripted_env("book", {"max_slide": "0.04"}, episode_seconds=2.0)
    try:
        assert env.task_cfg == BookInsertionConfig(max_slide=0.04)
        assert env.cfg.episode_seconds == 2.0
    finally:
        env.close()
    # Overrides apply to the registered variant's config, not to the dataclass defaults.
    env = scripted.scripted_env("book-no-slide", {"max_slide": "0.03"})
    try:
        registered = no_slide_task_config()
        assert registered.slide_weight != BookInsertionConfig().slide_weight
        assert env.task_cfg.slide_weight == registered.slide_weight
        assert env.task_cfg.max_slide == 0.03
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown task 'shelf'"):
        scripted.scripted_env("shelf")


def test_scripted_tasks_take_their_timing_and_policy_from_the_table(capsys):
    from contact_gym.envs.book_insertion import default_env_config, gentle_env_config

    env = scripted.scripted_env("book-no-slide")
    try:
        assert env.cfg == gentle_env_config() != default_env_config()
    finally:
        env.close()
    env = scripted.scripted_env("book")
    try:
        assert env.cfg == default_env_config()
    finally:
        env.close()
    scripted._main(["--task", "book", "--seeds", "1", "--episode-seconds", "0.5"])
    out = capsys.readouterr().out
    assert "slid" in out and "book: " in out and "/1 successes" in out
    scripted._main(["--task", "poke", "--seeds", "1", "--episode-seconds", "0.5"])
    out = capsys.readouterr().out
    assert "slid" not in out and "poke: " in out and "/1 successes" in out


def test_scripted_cli_names_a_bad_task_config_field(capsys):
    with pytest.raises(SystemExit) as stop:
        scripted._main(["--task", "poke", "--seeds", "1", "--task-config", "max_slid=0.04"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "max_slid: ToolPokeConfig has no such field" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seeds", "0"], "--seeds must be at least 1 and --first-seed at least 0, got 0"),
        (["--first-seed", "-1"], "--first-seed at least 0, got 20 and -1"),
        (["--episode-seconds", "0"], "--episode-seconds 0.0: must be positive and finite"),
        (["--episode-seconds", "inf"], "--episode-seconds inf: must be positive and finite"),
    ],
)
def test_scripted_cli_refuses_no_episodes_and_bad_lengths(capsys, argv, message):
    with pytest.raises(SystemExit) as stop:
        scripted._main(["--task", "book", *argv])
    assert stop.value.code == 2 and message in capsys.readouterr().err
