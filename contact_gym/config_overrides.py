"""Config dataclass fields set from command-line text (``--task-config FIELD=VALUE``).

The training script and the scripted baselines take the task's and the env's config
dataclasses from a registered id and change single fields with ``FIELD=VALUE`` items, the
values Python literals; these functions parse the items, apply them with type checks, and
compare two records of them by value.
"""

from __future__ import annotations

import ast
import dataclasses


def parse_overrides(items: list[str] | None, flag: str = "--task-config") -> dict[str, str]:
    """``["slide_weight=0", ...]`` (``--task-config``, ``--env-config``: ``flag`` in the
    errors) as ``{"slide_weight": "0", ...}``."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ValueError(f"{flag} {item!r}: expected FIELD=VALUE, e.g. slide_weight=0")
        out[key.strip()] = value.strip()
    return out


def override_values(overrides: dict[str, str] | None) -> dict[str, object]:
    """``--task-config``/``--env-config`` overrides by the values they spell, to compare two
    records: ``0`` and ``0.0``, ``[1, 2]`` and ``(1, 2)`` are one value; a bool stays apart
    from the number it equals (``True`` is not ``1``); text that is not a literal stays text."""

    def value(text: str) -> object:
        try:
            parsed = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            return text
        if isinstance(parsed, list):
            parsed = tuple(parsed)
        return ("bool", parsed) if isinstance(parsed, bool) else parsed

    return {key: value(text) for key, text in (overrides or {}).items()}


def with_overrides(config, overrides: dict[str, str], flag: str = "--task-config"):
    """A copy of a config dataclass with fields set from strings (``--task-config``, or
    ``flag`` in the errors).

    Values are Python literals (``0.02``, ``None``, ``True``, ``(0.2, 0.03, 0.15)``); a value
    whose type differs from the field's current one (other than an int for a float, a list
    for a tuple) raises ``ValueError``, as does an unknown field, naming the valid ones.
    """
    names = {f.name for f in dataclasses.fields(config)}
    values = {}
    for key, text in overrides.items():
        if key not in names:
            raise ValueError(
                f"{flag} {key}: {type(config).__name__} has no such field; "
                f"fields: {', '.join(sorted(names))}"
            )
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            raise ValueError(
                f"{flag} {key}={text}: not a Python literal (a number, None, True, a tuple)"
            ) from None
        current = getattr(config, key)
        if isinstance(value, list):
            value = tuple(value)
        if isinstance(current, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if current is not None and value is not None and type(value) is not type(current):
            raise ValueError(
                f"{flag} {key}={text}: {type(config).__name__}.{key} is a "
                f"{type(current).__name__} ({current!r}), got a {type(value).__name__}"
            )
        values[key] = value
    return dataclasses.replace(config, **values)
