"""Contact-localization metrics: adapted greedy NMS, Hungarian matching, pooled P/R/F1.

This follows Section 3.3, Section 4 and Appendix B (Algorithm 1) of the im2contact paper and
the metric conventions of ``design.md``:

* a predicted contact probability map is reduced to at most 15 discrete peaks with the
  adapted greedy non-maximum suppression (threshold 0.01, radius 5 px), see :func:`nms`;
* ground-truth contact pixels are matched to the peaks with the Hungarian algorithm; a match
  15 px or farther is not a true positive, see :func:`match`;
* precision, recall and F1 are pooled over all frames of a test set, together with the
  average true-positive distance in pixels, see :class:`ContactMetrics`.

Pixels are ``(u, v)`` = (column, row) floats with the origin at the top-left pixel's centre;
images are indexed ``[v, u]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = [
    "ContactMetrics",
    "FALSE_POSITIVE_KINDS",
    "MatchResult",
    "MetricsConfig",
    "false_positive_breakdown",
    "gt_pixels_from_map",
    "match",
    "nms",
]


@dataclass(frozen=True)
class MetricsConfig:
    """Parameters of the contact-localization metrics (paper Sec. 3.3, Sec. 4, App. B).

    Attributes
    ----------
    nms_threshold : float
        Probability threshold ``p_t`` (unitless, in ``[0, 1]``). Only pixels with a score
        strictly greater than it are NMS candidates (Algorithm 1 uses ``P > p_t``); a pixel
        scoring exactly ``nms_threshold`` is rejected.
    nms_radius_px : float
        Suppression radius ``r_nms`` in pixels. A selected peak suppresses candidates at a
        Euclidean pixel distance strictly less than this.
    max_peaks : int
        Maximum number of peaks ``K_iter`` kept per frame (count, >= 0).
    match_threshold_px : float
        Matching distance threshold in pixels. A ground-truth/peak match at this distance or
        farther is not a true positive.
    """

    nms_threshold: float = 0.01
    nms_radius_px: float = 5.0
    max_peaks: int = 15
    match_threshold_px: float = 15.0

    def __post_init__(self) -> None:
        _check_nms_params(self.nms_threshold, self.nms_radius_px, self.max_peaks)
        _check_match_threshold(self.match_threshold_px)


@dataclass(frozen=True, eq=False)
class MatchResult:
    """Outcome of matching one frame's ground-truth pixels to predicted peaks.

    Attributes
    ----------
    tp : int
        True positives: Hungarian matches closer than the match threshold.
    fp : int
        False positives: predicted peaks that are not part of a true positive
        (``n_pred - tp``).
    fn : int
        False negatives: ground-truth pixels that are not part of a true positive
        (``n_gt - tp``).
    tp_distances : numpy.ndarray
        ``(tp,)`` float64 pixel distances of the true-positive matches, ordered by
        ground-truth index.
    pairs : numpy.ndarray
        ``(tp, 2)`` int64 array of ``(gt_index, pred_index)`` of the true-positive matches,
        in the same order as ``tp_distances``.
    """

    tp: int
    fp: int
    fn: int
    tp_distances: np.ndarray
    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------


def _check_nms_params(threshold: float, radius: float, max_peaks: int) -> None:
    if not isinstance(threshold, (int, float, np.integer, np.floating)) or not math.isfinite(
        float(threshold)
    ):
        raise ValueError(f"NMS threshold must be a finite number, got {threshold!r}")
    if not isinstance(radius, (int, float, np.integer, np.floating)) or not (
        math.isfinite(float(radius)) and float(radius) > 0.0
    ):
        raise ValueError(f"NMS radius must be a finite number > 0 (pixels), got {radius!r}")
    if isinstance(max_peaks, bool) or not isinstance(max_peaks, (int, np.integer)):
        raise ValueError(f"max_peaks must be an integer, got {max_peaks!r}")
    if max_peaks < 0:
        raise ValueError(f"max_peaks must be >= 0, got {max_peaks}")


def _check_match_threshold(threshold_px: float) -> None:
    if not isinstance(threshold_px, (int, float, np.integer, np.floating)) or not (
        math.isfinite(float(threshold_px)) and float(threshold_px) > 0.0
    ):
        raise ValueError(
            f"match threshold must be a finite number > 0 (pixels), got {threshold_px!r}"
        )


def _as_prob_map(prob: np.ndarray) -> np.ndarray:
    arr = np.asarray(prob)
    if arr.ndim != 2:
        raise ValueError(f"prob must be a 2-D (H, W) array, got shape {arr.shape}")
    if arr.dtype.kind != "f":
        raise ValueError(f"prob must be a floating-point array, got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("prob contains non-finite values (NaN or inf)")
    return arr


def _as_pixels(uv: np.ndarray, name: str) -> np.ndarray:
    try:
        arr = np.asarray(uv, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an (N, 2) array of (u, v) pixels: {exc}") from exc
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must be an (N, 2) array of (u, v) pixels, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")
    return arr


# --------------------------------------------------------------------------------------------
# NMS
# --------------------------------------------------------------------------------------------


def _disk_size(radius: float) -> int:
    """Number of integer pixel offsets at Euclidean distance ``< radius`` (centre included)."""
    r = math.ceil(radius)
    d = np.arange(-r, r + 1)
    return int(np.count_nonzero(d[:, None] ** 2 + d[None, :] ** 2 < radius * radius))


def nms(
    prob: np.ndarray,
    threshold: float = 0.01,
    radius: float = 5.0,
    max_peaks: int = 15,
) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a contact probability map to discrete peaks (paper Algorithm 1, Appendix B).

    1. Candidates are the pixels with ``prob > threshold`` (strictly greater: a pixel scoring
       exactly ``threshold`` is rejected).
    2. Candidates are sorted by descending score with a stable sort over raster order
       (row ``v`` first, then column ``u``), so exact ties are broken deterministically: the
       tied pixel that comes first in raster order (top-most, then left-most) ranks first.
    3. For ``k = 1 .. min(max_peaks, |C|)`` the ``k``-th surviving candidate becomes a peak and
       suppresses the candidates within Euclidean distance ``< radius`` of it that rank after
       it in the sorted order.

    Tie semantics: Algorithm 1 literally removes neighbours with ``P < P_k`` (strictly lower
    score), under which two equal-valued adjacent pixels would both survive and a flat
    plateau would yield one peak per pixel. This implementation keeps the literal rule and
    additionally suppresses equal-score neighbours that come later in the sorted order, so a
    plateau yields peaks at least ``radius`` apart, deterministically. With no exact ties the
    result equals the literal algorithm. The distance in line 4 of Algorithm 1 is read as the
    plain Euclidean pixel distance (the squared terms inside the norm are a typo).

    Algorithm 1 returns the whole surviving candidate set after ``K_iter`` iterations; here
    only the (at most ``max_peaks``) candidates that were selected as peaks are returned.

    Note that this greedy NMS is not a local-maximum test: any candidate at distance
    ``>= radius`` from every higher-ranked peak becomes a peak itself, so a wide blob whose
    tail stays above ``threshold`` beyond ``radius`` yields extra peaks in the tail.

    Cost: a linear-time partial selection of the top ``max_peaks * n_disk`` ranked candidates
    (``n_disk`` = pixels of a disk of the radius, 69 for 5 px), a stable sort of those, and at
    most ``max_peaks`` vectorized distance tests over them; about 1-2 ms on a dense 240 x 320
    map.

    Parameters
    ----------
    prob : numpy.ndarray
        ``(H, W)`` floating-point contact probability map (typically in ``[0, 1]``), indexed
        ``[v, u]``. Must be finite.
    threshold : float, optional
        Candidate threshold ``p_t`` (probability); pixels scoring ``<= threshold`` are
        rejected. Default 0.01.
    radius : float, optional
        Suppression radius ``r_nms`` in pixels (> 0). Default 5.0.
    max_peaks : int, optional
        Maximum number of peaks ``K_iter`` (>= 0). Default 15.

    Returns
    -------
    peaks_uv : numpy.ndarray
        ``(N, 2)`` float64 array of peak pixels ``(u, v)`` = (column, row), ``N <= max_peaks``,
        sorted by descending score (ties in raster order).
    scores : numpy.ndarray
        ``(N,)`` float64 scores ``prob[v, u]`` of the peaks.

    Raises
    ------
    ValueError
        If ``prob`` is not a 2-D floating-point array, contains NaN or inf, or a parameter is
        out of range.
    """
    arr = _as_prob_map(prob)
    _check_nms_params(threshold, radius, max_peaks)

    flat = arr.reshape(-1)
    cand = np.flatnonzero(flat > threshold)  # raster order
    empty = (np.zeros((0, 2), dtype=np.float64), np.zeros((0,), dtype=np.float64))
    if cand.size == 0 or max_peaks == 0:
        return empty

    cand_scores = flat[cand].astype(np.float64)
    # The first `max_peaks` peaks lie within the top `max_peaks * n_disk` ranked candidates
    # (each peak consumes itself plus at most n_disk - 1 suppressed neighbours), so only that
    # prefix of the ranking is needed. Take every candidate scoring >= the prefix's last score
    # (all ties included, which keeps it an exact prefix of the full ranking) and sort it.
    side = 2 * math.ceil(float(radius)) + 1
    if cand.size > max_peaks * side * side:  # else the prefix is the whole list anyway
        budget = max_peaks * _disk_size(float(radius))
        cut = np.partition(cand_scores, cand.size - budget)[cand.size - budget]
        top = cand_scores >= cut
        cand = cand[top]
        cand_scores = cand_scores[top]
    order = np.argsort(-cand_scores, kind="stable")  # descending, ties by raster order
    cand = cand[order]
    cand_scores = cand_scores[order]
    width = arr.shape[1]
    rows = (cand // width).astype(np.int64)
    cols = (cand % width).astype(np.int64)

    r2 = float(radius) ** 2
    alive = np.ones(cand.size, dtype=bool)
    selected: list[int] = []
    pos = 0
    n = cand.size
    while len(selected) < max_peaks and pos < n:
        # Next surviving candidate in sorted order (it outranks every other survivor).
        rel = np.argmax(alive[pos:])
        if not alive[pos + rel]:
            break
        k = pos + int(rel)
        selected.append(k)
        alive[k] = False
        # Suppress later-ranked candidates within the radius (strictly lower or equal score).
        rest = slice(k + 1, n)
        d2 = (rows[rest] - rows[k]) ** 2 + (cols[rest] - cols[k]) ** 2
        alive[rest] &= d2 >= r2
        pos = k + 1

    sel = np.asarray(selected, dtype=np.int64)
    peaks_uv = np.stack([cols[sel], rows[sel]], axis=1).astype(np.float64)
    return peaks_uv, cand_scores[sel]


# --------------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------------


def match(gt_uv: np.ndarray, pred_uv: np.ndarray, threshold_px: float = 15.0) -> MatchResult:
    """Match ground-truth contact pixels to predicted peaks with the Hungarian algorithm.

    The assignment is computed first over the full Euclidean pixel-distance matrix
    (``scipy.optimize.linear_sum_assignment``, minimum total distance, ``min(n_gt, n_pred)``
    pairs); afterwards every assigned pair at distance ``>= threshold_px`` is discarded and is
    not a true positive (paper Sec. 4: "a match 15 px or farther is not a true positive").
    Because the threshold is applied after the assignment, the true-positive count is that of
    the minimum-distance assignment, not necessarily the maximum number of pairs closer than
    the threshold.

    Parameters
    ----------
    gt_uv : numpy.ndarray
        ``(M, 2)`` ground-truth contact pixels ``(u, v)``; an empty array (any shape with size
        0) means no ground truth.
    pred_uv : numpy.ndarray
        ``(N, 2)`` predicted peaks ``(u, v)``; an empty array means no predictions.
    threshold_px : float, optional
        Match distance threshold in pixels (> 0); a pair at this distance or farther is not a
        true positive. Default 15.0.

    Returns
    -------
    MatchResult
        ``tp``, ``fp = N - tp``, ``fn = M - tp``, the true-positive distances (ordered by
        ground-truth index) and the ``(gt_index, pred_index)`` pairs.

    Raises
    ------
    ValueError
        If an input is not an ``(N, 2)`` finite array or the threshold is not > 0.
    """
    gt = _as_pixels(gt_uv, "gt_uv")
    pred = _as_pixels(pred_uv, "pred_uv")
    _check_match_threshold(threshold_px)
    n_gt, n_pred = gt.shape[0], pred.shape[0]
    if n_gt == 0 or n_pred == 0:
        return MatchResult(
            tp=0,
            fp=n_pred,
            fn=n_gt,
            tp_distances=np.zeros((0,), dtype=np.float64),
            pairs=np.zeros((0, 2), dtype=np.int64),
        )

    diff = gt[:, None, :] - pred[None, :, :]
    dist = np.sqrt(np.sum(diff * diff, axis=-1))
    gi, pi = linear_sum_assignment(dist)
    d = dist[gi, pi]
    keep = d < float(threshold_px)
    tp = int(np.count_nonzero(keep))
    pairs = np.stack([gi[keep], pi[keep]], axis=1).astype(np.int64)
    return MatchResult(
        tp=tp,
        fp=n_pred - tp,
        fn=n_gt - tp,
        tp_distances=d[keep].astype(np.float64),
        pairs=pairs,
    )


def gt_pixels_from_map(contact_map: np.ndarray) -> np.ndarray:
    """Return the ``(u, v)`` pixels of the nonzero entries of a binary contact map.

    Parameters
    ----------
    contact_map : numpy.ndarray
        ``(H, W)`` binary map (e.g. ``info["contact_map"]``, uint8), indexed ``[v, u]``.

    Returns
    -------
    numpy.ndarray
        ``(N, 2)`` float64 array of ``(u, v)`` = (column, row), in raster order.

    Raises
    ------
    ValueError
        If ``contact_map`` is not 2-D.
    """
    arr = np.asarray(contact_map)
    if arr.ndim != 2:
        raise ValueError(f"contact_map must be a 2-D (H, W) array, got shape {arr.shape}")
    v, u = np.nonzero(arr)
    return np.stack([u, v], axis=1).astype(np.float64)


# --------------------------------------------------------------------------------------------
# Pooled accumulator
# --------------------------------------------------------------------------------------------


class ContactMetrics:
    """Accumulate contact-localization counts over frames and compute pooled metrics.

    Counts are pooled over all frames (not averaged per frame):
    ``precision = TP / (TP + FP)``, ``recall = TP / (TP + FN)``,
    ``f1 = 2 P R / (P + R)``. Conventions for empty denominators: ``precision = 1.0`` when
    ``TP + FP == 0`` (no predictions, so none were wrong), ``recall = 1.0`` when
    ``TP + FN == 0`` (no ground truth, so none was missed), ``f1 = 0.0`` when
    ``P + R == 0``. ``avg_tp_distance_px`` is the mean pixel distance over all true positives
    of all frames, ``nan`` if there are none.

    Parameters
    ----------
    config : MetricsConfig, optional
        NMS and matching parameters; defaults to the paper's values.

    Examples
    --------
    >>> m = ContactMetrics()
    >>> _ = m.update_peaks(np.array([[10.0, 10.0]]), np.array([[12.0, 10.0]]))
    >>> m.compute()["f1"]
    1.0
    """

    def __init__(self, config: MetricsConfig | None = None) -> None:
        self.config = config if config is not None else MetricsConfig()
        self.reset()

    def reset(self) -> None:
        """Clear all accumulated counts."""
        self.tp = 0
        self.fp = 0
        self.fn = 0
        self.frames = 0
        self._distances: list[np.ndarray] = []

    def update(self, prob_map: np.ndarray, gt_uv: np.ndarray) -> MatchResult:
        """Add one frame given its predicted probability map.

        Runs :func:`nms` on ``prob_map`` with the config's parameters, then :func:`match`.

        Parameters
        ----------
        prob_map : numpy.ndarray
            ``(H, W)`` floating-point contact probability map.
        gt_uv : numpy.ndarray
            ``(M, 2)`` ground-truth contact pixels ``(u, v)`` (may be empty).

        Returns
        -------
        MatchResult
            The frame's match result.
        """
        c = self.config
        peaks, _ = nms(prob_map, c.nms_threshold, c.nms_radius_px, c.max_peaks)
        return self.update_peaks(peaks, gt_uv)

    def update_peaks(self, pred_uv: np.ndarray, gt_uv: np.ndarray) -> MatchResult:
        """Add one frame given already extracted peaks.

        Parameters
        ----------
        pred_uv : numpy.ndarray
            ``(N, 2)`` predicted contact pixels ``(u, v)`` (may be empty).
        gt_uv : numpy.ndarray
            ``(M, 2)`` ground-truth contact pixels ``(u, v)`` (may be empty).

        Returns
        -------
        MatchResult
            The frame's match result.
        """
        res = match(gt_uv, pred_uv, self.config.match_threshold_px)
        self.tp += res.tp
        self.fp += res.fp
        self.fn += res.fn
        self.frames += 1
        if res.tp:
            self._distances.append(res.tp_distances)
        return res

    def merge(self, other: ContactMetrics) -> ContactMetrics:
        """Add the counts of another accumulator (e.g. from another worker) into this one.

        Parameters
        ----------
        other : ContactMetrics
            Accumulator to merge; it is not modified.

        Returns
        -------
        ContactMetrics
            ``self``, for chaining.

        Raises
        ------
        ValueError
            If ``other`` is not a :class:`ContactMetrics` or uses a different config.
        """
        if not isinstance(other, ContactMetrics):
            raise ValueError(f"can only merge a ContactMetrics, got {type(other).__name__}")
        if other.config != self.config:
            raise ValueError(
                f"cannot merge metrics with different configs: {self.config} vs {other.config}"
            )
        self.tp += other.tp
        self.fp += other.fp
        self.fn += other.fn
        self.frames += other.frames
        self._distances.extend([d.copy() for d in other._distances])  # safe if other is self
        return self

    def compute(self) -> dict[str, float | int]:
        """Return the pooled metrics.

        Returns
        -------
        dict
            ``precision``, ``recall``, ``f1`` (floats in ``[0, 1]``), ``avg_tp_distance_px``
            (float pixels, ``nan`` without true positives), ``tp``, ``fp``, ``fn``,
            ``frames`` (ints).
        """
        tp, fp, fn = self.tp, self.fp, self.fn
        precision = tp / (tp + fp) if tp + fp > 0 else 1.0
        recall = tp / (tp + fn) if tp + fn > 0 else 1.0
        f1 = 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
        if self._distances:
            avg = float(np.mean(np.concatenate(self._distances)))
        else:
            avg = float("nan")
        return {
            "precision": float(precision),
            "recall": float(recall),
            "f1": float(f1),
            "avg_tp_distance_px": avg,
            "tp": int(tp),
            "fp": int(fp),
            "fn": int(fn),
            "frames": int(self.frames),
        }


#: Kinds of false-positive peaks told apart by :func:`false_positive_breakdown`.
FALSE_POSITIVE_KINDS = ("duplicate", "near_in_time", "empty_frame", "elsewhere")


def false_positive_breakdown(
    frames: Sequence[tuple[int, int, np.ndarray, np.ndarray]],
    threshold_px: float = 15.0,
    window: int = 3,
) -> dict[str, int]:
    """Sort the false-positive peaks of a test set by where they are (a diagnostic).

    ``frames`` holds ``(episode, frame, gt_uv, pred_uv)`` per frame, ``gt_uv`` (M, 2) and
    ``pred_uv`` (N, 2) pixels. Every peak that :func:`match` leaves unmatched is counted once,
    as the first kind that applies:

    * ``duplicate``: within ``threshold_px`` of a ground-truth pixel of its own frame
      (typically one that another peak matched: a blob with several peaks);
    * ``near_in_time``: within ``threshold_px`` of a ground-truth pixel of another frame of the
      same episode at most ``window`` frames away (contact predicted early or late);
    * ``empty_frame``: its frame has no ground truth;
    * ``elsewhere``: none of these.

    Returns the counts of the four kinds and ``tp`` / ``fp`` (pooled like
    :class:`ContactMetrics`).
    """
    _check_match_threshold(threshold_px)
    if window < 0:
        raise ValueError(f"window must be >= 0, got {window}")
    gt_at = {}
    for ep, t, gt, _ in frames:
        gt_at[(int(ep), int(t))] = _as_pixels(np.asarray(gt, np.float64), "gt_uv")

    def near(points: np.ndarray, p: np.ndarray) -> bool:
        return len(points) > 0 and float(np.min(np.linalg.norm(points - p, axis=1))) < threshold_px

    counts = dict.fromkeys(FALSE_POSITIVE_KINDS, 0) | {"tp": 0, "fp": 0}
    for ep, t, gt, pred in frames:
        ep, t = int(ep), int(t)
        gt = gt_at[(ep, t)]
        pred = _as_pixels(np.asarray(pred, np.float64), "pred_uv")
        r = match(gt, pred, threshold_px)
        counts["tp"] += r.tp
        counts["fp"] += r.fp
        matched = set(r.pairs[:, 1].tolist())
        others = [
            gt_at[(ep, t + d)] for d in range(-window, window + 1) if d and (ep, t + d) in gt_at
        ]
        for j in range(len(pred)):
            if j in matched:
                continue
            p = pred[j]
            if near(gt, p):
                kind = "duplicate"
            elif any(near(o, p) for o in others):
                kind = "near_in_time"
            elif len(gt) == 0:
                kind = "empty_frame"
            else:
                kind = "elsewhere"
            counts[kind] += 1
    return counts
