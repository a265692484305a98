"""What an evaluation episode ended with, so that failures can be read without a replay.

:class:`EpisodeOutcome` follows one episode's ``info`` dicts and keeps, JSON-ready:

- ``frames``: the number of steps taken (10 per second on the task envs);
- ``first_force_frame``: the first step (1-based) at whose end the held object pressed on
  anything with a normal force above 0 (``info["contacts"]``), ``None`` if it never did;
  contacts within the tolerance but not touching have force 0 and do not count;
- ``peak_contact_force``: the largest summed normal force of the held object's contacts at
  the end of a step, N (0 if it never touched);
- every scalar of the last step's ``info``, under its own name and in the task's units
  (e.g. ``is_success``, ``peak_force`` and ``insertion_depth`` on the book tasks,
  ``tip_mark_distance`` and ``table_force`` on ToolPoke, ``TimeLimit.truncated`` where a
  vectorized env adds it); a non-finite float is written as ``None``.

Why an episode failed then reads off the record: on ``BookInsertionGentle-v0`` a
``peak_force`` above 40 (N) with the book at the success depth (``insertion_depth``, m)
says the force limit cost it, an ``insertion_depth`` below 0.02 with ``peak_force`` below
40 a policy too timid to push the book in. The three counts above take precedence over a
last-step field of the same name.
"""

from __future__ import annotations

import math
from numbers import Real

import numpy as np


def _json_scalar(value) -> bool | int | float | None:
    """``value`` as a JSON scalar, or ``None`` for a non-finite float."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    value = float(value)
    return value if math.isfinite(value) else None


def scalar_fields(info: dict) -> dict[str, bool | int | float | None]:
    """The entries of ``info`` that are single real numbers or flags (numpy 0-d arrays
    included), JSON-ready; arrays, complex numbers, contact sets and nested dicts are left
    out."""
    out = {}
    for key, value in info.items():
        if isinstance(value, np.ndarray) and value.ndim == 0:
            value = value.item()
        if isinstance(value, (bool, np.bool_, Real)):  # numpy's reals are Real
            out[key] = _json_scalar(value)
    return out


class EpisodeOutcome:
    """Accumulates one episode's outcome from its steps' ``info`` dicts (module docs)."""

    def __init__(self) -> None:
        self.frames = 0
        self.first_force_frame: int | None = None
        self.peak_contact_force = 0.0
        self._last: dict = {}

    def step(self, info: dict) -> None:
        """Record the ``info`` of the step just taken."""
        self.frames += 1
        contacts = info.get("contacts")
        force = contacts.total_normal_force if contacts is not None else 0.0
        if force > 0 and self.first_force_frame is None:
            self.first_force_frame = self.frames
        self.peak_contact_force = max(self.peak_contact_force, force)
        self._last = info

    def result(self) -> dict[str, bool | int | float | None]:
        """The outcome so far: the last step's scalars and the counts above."""
        return {
            **scalar_fields(self._last),
            "frames": self.frames,
            "first_force_frame": self.first_force_frame,
            "peak_contact_force": _json_scalar(self.peak_contact_force),
        }
