"""Pixel crop windows, without torch.

The crop U-Net and the observation wrapper both cut the paper's 90 x 110 window around the
end-effector pixel; the wrapper must not import torch (the ground-truth source runs without
it), so the one definition of the window lives here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any


def positive_pair(value: Any, name: str) -> tuple[int, int]:
    """Coerce ``value`` to a pair of positive ints, or raise ``ValueError``."""
    try:
        a, b = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (rows, cols), got {value!r}") from None
    out = []
    for x in (a, b):
        if isinstance(x, bool) or int(x) != x or int(x) <= 0:
            raise ValueError(f"{name} must hold positive integers, got {value!r}")
        out.append(int(x))
    return out[0], out[1]


def crop_window(
    ee_uv: Sequence[float], image_size: Sequence[int], crop_size: Sequence[int]
) -> tuple[int, int]:
    """Integer top-left ``(top, left)`` of the crop window around the end-effector pixel.

    The EE pixel ``(u, v)`` (column, row; float) is rounded to the nearest pixel (half-up,
    ``floor(x + 0.5)``) and placed at crop index ``(rows // 2, cols // 2)``, i.e. at
    ``(45, 55)`` for a 90 x 110 crop: ``top = round(v) - rows // 2``, ``left = round(u) -
    cols // 2``. The window is then clamped so that it lies fully inside the image, so near
    the borders (or for an EE projected outside the image) the EE is no longer at the centre.

    Parameters
    ----------
    ee_uv : sequence of 2 floats
        End-effector pixel ``(u, v)``.
    image_size, crop_size : pair of ints
        ``(H, W)`` of the image and ``(rows, cols)`` of the crop.

    Returns
    -------
    tuple[int, int]
        ``(top, left)`` with ``0 <= top <= H - rows`` and ``0 <= left <= W - cols``.

    Raises
    ------
    ValueError
        Non-finite ``ee_uv`` or a crop larger than the image.
    """
    H, W = positive_pair(image_size, "image_size")
    h, w = positive_pair(crop_size, "crop_size")
    if h > H or w > W:
        raise ValueError(f"crop_size {(h, w)} does not fit in image_size {(H, W)}")
    u, v = (float(x) for x in ee_uv)
    if not (math.isfinite(u) and math.isfinite(v)):
        raise ValueError(f"ee_uv must be finite, got {(u, v)}")
    return window_top_left(u, v, (H, W), (h, w))


def window_top_left(
    u: float, v: float, image_hw: tuple[int, int], crop_hw: tuple[int, int]
) -> tuple[int, int]:
    """:func:`crop_window`'s arithmetic without its checks.

    For a per-step path whose sizes were validated once (the observation wrapper checks its
    crop against the image at construction): Python floats and ints only, no validation.
    """
    (H, W), (h, w) = image_hw, crop_hw
    top = math.floor(v + 0.5) - h // 2
    left = math.floor(u + 0.5) - w // 2
    return min(max(top, 0), H - h), min(max(left, 0), W - w)
