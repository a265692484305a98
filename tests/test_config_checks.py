"""contact_gym.config_checks and the configs that use it beyond the envs'."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from contact_gym.config_checks import check_ranges, check_values
from contact_gym.control import IKConfig
from perception.data import GenerationConfig
from policies.exploration import OUConfig
from policies.reactive import ReactivePolicyConfig
from policies.scripted import BookPolicyConfig, PokePolicyConfig, PushPolicyConfig


@dataclass
class _Example:
    gain: float = 1.0
    limits: tuple[float, float] = (0.0, 2.0)
    nested: tuple = ((1.0, 2.0), "name", None)
    table: np.ndarray | None = None
    label: str = "x"
    flag: bool = True


def test_check_values_reaches_every_number_and_names_the_field():
    check_values(_Example(table=np.ones(3)), positive=("gain",), at_least_zero=("limits",))
    for kwargs, rules, message in (
        ({"gain": float("nan")}, {}, "_Example.gain must be finite, got nan"),
        ({"nested": ((1.0, float("inf")), "name")}, {}, "_Example.nested must be finite"),
        ({"table": np.array([1.0, np.nan])}, {}, "_Example.table must be finite"),
        ({"gain": 0.0}, {"positive": ("gain",)}, "_Example.gain must be positive, got 0.0"),
        ({"limits": (-1.0, 2.0)}, {"at_least_zero": ("limits",)}, "limits must be at least 0"),
    ):
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
            check_values(_Example(**kwargs), **rules)
    with pytest.raises(TypeError, match=r"_Example has no fields \['gian'\]"):
        check_values(_Example(), positive=("gian",))
    with pytest.raises(ValueError, match=r"_Example.limits must be \(low, high\), low <= high"):
        check_ranges(_Example(limits=(3.0, 2.0)), ("limits",))


@pytest.mark.parametrize(
    ("config", "field", "value", "message"),
    [
        (IKConfig, "dt", float("nan"), "must be finite"),
        (IKConfig, "pos_tol", 0.0, "must be positive"),
        (OUConfig, "sigma_xy", -0.1, "must be at least 0"),
        (OUConfig, "radius_range", (0.7, 0.35), r"must be \(low, high\)"),
        (BookPolicyConfig, "search_speed", float("nan"), "must be finite"),
        (PushPolicyConfig, "push_speed", float("inf"), "must be finite"),
        (PokePolicyConfig, "press", float("nan"), "must be finite"),
        (ReactivePolicyConfig, "lift", float("nan"), "must be finite"),
        (GenerationConfig, "episodes", float("nan"), "must be finite"),
    ],
)
def test_configs_refuse_numbers_they_could_not_act_on(config, field, value, message):
    with pytest.raises(ValueError, match=rf"{config.__name__}\.{field} {message}"):
        config(**{field: value})
    config()  # the defaults pass
