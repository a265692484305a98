"""Checks that configuration dataclasses share: each names the field it refuses."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np


def check_ranges(config: object, names: tuple[str, ...]) -> None:
    """Raise ``ValueError`` naming the field if one of ``config``'s ``(low, high)`` fields has
    ``low > high``."""
    for name in names:
        lo, hi = getattr(config, name)
        if not lo <= hi:
            raise ValueError(f"{type(config).__name__}.{name} must be (low, high), low <= high")


def _numbers(value: object) -> Iterator[float]:
    """The numbers in ``value``: itself, or those nested in its tuples, lists and arrays."""
    if isinstance(value, np.ndarray):
        yield from value.ravel().tolist()
    elif isinstance(value, (tuple, list)):
        for item in value:
            yield from _numbers(item)
    elif isinstance(value, (int, float, np.number)):
        yield value


def check_values(
    config: object, positive: tuple[str, ...] = (), at_least_zero: tuple[str, ...] = ()
) -> None:
    """Raise ``ValueError`` naming the field if a number of ``config`` (or of one of its
    tuple fields) is NaN or infinite, or one in ``positive`` is not above 0, or one in
    ``at_least_zero`` is below 0 (a tuple or array: each of its numbers)."""
    cls = type(config).__name__
    fields = dataclasses.fields(config)
    unknown = sorted(set(positive + at_least_zero) - {f.name for f in fields})
    if unknown:  # a misspelt rule would check nothing
        raise TypeError(f"check_values: {cls} has no fields {unknown}")
    for field in fields:
        value = getattr(config, field.name)
        numbers = list(_numbers(value))
        if not all(np.isfinite(v) for v in numbers):
            raise ValueError(f"{cls}.{field.name} must be finite, got {value}")
        if field.name in positive and not all(v > 0 for v in numbers):
            raise ValueError(f"{cls}.{field.name} must be positive, got {value}")
        if field.name in at_least_zero and not all(v >= 0 for v in numbers):
            raise ValueError(f"{cls}.{field.name} must be at least 0, got {value}")
