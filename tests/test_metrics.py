"""Tests for perception.metrics: adapted greedy NMS, Hungarian matching, pooled P/R/F1."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from perception.metrics import (
    ContactMetrics,
    MatchResult,
    MetricsConfig,
    gt_pixels_from_map,
    match,
    nms,
)

H, W = 60, 80


def blob(u: float, v: float, sigma: float = 1.0, amp: float = 0.9, shape=(H, W)) -> np.ndarray:
    """Gaussian blob centred at pixel (u, v) = (column, row)."""
    vv, uu = np.mgrid[0 : shape[0], 0 : shape[1]]
    return amp * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2.0 * sigma**2))


def reference_nms(
    prob: np.ndarray, threshold: float, radius: float, max_peaks: int, literal: bool
) -> list[tuple[int, int]]:
    """Pure-Python transcription of Algorithm 1 (returns (u, v) of the first K survivors).

    ``literal=True`` removes only strictly lower-scoring neighbours (the paper's rule);
    ``literal=False`` also removes later-ranked equal-scoring neighbours (the module's rule).
    """
    h, w = prob.shape
    cands = [(v, u) for v in range(h) for u in range(w) if prob[v, u] > threshold]
    cands.sort(key=lambda c: -prob[c])  # Python's sort is stable: ties stay in raster order
    for k in range(min(max_peaks, len(cands))):
        if k >= len(cands):  # fewer survivors than iterations: nothing left to suppress with
            break
        vk, uk = cands[k]
        pk = prob[vk, uk]
        kept = cands[: k + 1]
        for v, u in cands[k + 1 :]:
            near = math.hypot(v - vk, u - uk) < radius
            lower = prob[v, u] < pk if literal else prob[v, u] <= pk
            if not (near and lower):
                kept.append((v, u))
        cands = kept
    return [(u, v) for v, u in cands[:max_peaks]]


# --------------------------------------------------------------------------------------------
# NMS
# --------------------------------------------------------------------------------------------


def test_empty_map_has_no_peaks():
    peaks, scores = nms(np.zeros((H, W)))
    assert peaks.shape == (0, 2)
    assert scores.shape == (0,)
    assert peaks.dtype == np.float64


def test_single_blob_gives_one_peak_at_centre_in_uv_order():
    prob = blob(40, 30)  # column 40, row 30
    peaks, scores = nms(prob)
    assert peaks.shape == (1, 2)
    np.testing.assert_array_equal(peaks, [[40.0, 30.0]])
    assert scores[0] == pytest.approx(0.9)
    assert prob[int(peaks[0, 1]), int(peaks[0, 0])] == scores[0]  # indexed [v, u]


def test_float32_map_is_accepted():
    peaks, scores = nms(blob(12, 7).astype(np.float32))
    np.testing.assert_array_equal(peaks, [[12.0, 7.0]])
    assert scores.dtype == np.float64


def test_two_blobs_3px_apart_give_one_peak():
    # Sharp blobs (sigma 0.6): the weaker blob's above-threshold pixels all lie within 5 px
    # of the stronger blob's centre, so they are all suppressed.
    prob = np.maximum(blob(30, 20, sigma=0.6, amp=0.9), blob(33, 20, sigma=0.6, amp=0.8))
    peaks, scores = nms(prob)
    np.testing.assert_array_equal(peaks, [[30.0, 20.0]])
    assert scores[0] == pytest.approx(0.9)


def test_two_blobs_10px_apart_give_two_peaks_sorted_by_score():
    prob = np.maximum(blob(30, 20, amp=0.7), blob(40, 20, amp=0.9))
    peaks, scores = nms(prob)
    np.testing.assert_array_equal(peaks, [[40.0, 20.0], [30.0, 20.0]])
    np.testing.assert_allclose(scores, [0.9, 0.7])


def test_wide_blob_tail_beyond_radius_gives_extra_peaks():
    # Greedy NMS is not a local-maximum test: tail pixels >= 5 px away from the centre that
    # still score > 0.01 become peaks of their own (documented behaviour of Algorithm 1).
    prob = blob(40, 30, sigma=3.0)
    peaks, _ = nms(prob)
    np.testing.assert_array_equal(peaks[0], [40.0, 30.0])
    assert len(peaks) > 1
    assert np.all(np.hypot(peaks[1:, 0] - 40, peaks[1:, 1] - 30) >= 5.0)


def test_more_than_15_blobs_keeps_the_15_highest():
    prob = np.zeros((H, W))
    centres = []
    amps = np.linspace(0.2, 0.96, 20)
    rng = np.random.default_rng(3)
    rng.shuffle(amps)
    i = 0
    for v in range(5, 60, 12):  # 5 rows
        for u in range(5, 80, 20):  # 4 columns
            prob = np.maximum(prob, blob(u, v, amp=amps[i]))
            centres.append((u, v))
            i += 1
    peaks, scores = nms(prob)
    assert len(peaks) == 15
    best = np.argsort(-amps)[:15]
    np.testing.assert_allclose(scores, amps[best])
    np.testing.assert_array_equal(peaks, np.asarray(centres, dtype=float)[best])
    assert np.all(np.diff(scores) <= 0)


def test_max_peaks_and_radius_arguments_are_used():
    prob = np.zeros((H, W))
    prob[20, 30] = 0.7  # single-pixel spikes 10 px apart
    prob[20, 40] = 0.9
    assert len(nms(prob, max_peaks=1)[0]) == 1
    assert len(nms(prob, max_peaks=0)[0]) == 0
    # A radius larger than the 10 px separation suppresses the second blob.
    np.testing.assert_array_equal(nms(prob, radius=10.5)[0], [[40.0, 20.0]])
    # Exactly 10 px apart is not within a 10 px radius (strict "<").
    assert len(nms(prob, radius=10.0)[0]) == 2


def test_two_equal_adjacent_pixels_give_one_peak_first_in_raster_order():
    prob = np.zeros((H, W))
    prob[10, 21] = 0.5
    prob[10, 20] = 0.5  # same row, left of it: first in raster order
    prob[11, 5] = 0.5  # lower row: later in raster order, far away
    peaks, scores = nms(prob)
    np.testing.assert_array_equal(peaks, [[20.0, 10.0], [5.0, 11.0]])
    np.testing.assert_allclose(scores, [0.5, 0.5])


def test_flat_plateau_is_deterministic_with_one_peak_per_radius():
    prob = np.zeros((H, W))
    prob[10:30, 20:40] = 0.5
    peaks, scores = nms(prob, max_peaks=100)
    peaks2, _ = nms(prob.copy(), max_peaks=100)
    np.testing.assert_array_equal(peaks, peaks2)
    np.testing.assert_array_equal(peaks[0], [20.0, 10.0])  # top-left of the plateau first
    assert np.all(scores == 0.5)
    d = np.hypot(*(peaks[:, None, :] - peaks[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 5.0  # no two peaks within one radius
    # Every plateau pixel is within 5 px of some peak (the plateau is fully covered).
    vv, uu = np.nonzero(prob)
    cover = np.hypot(uu[:, None] - peaks[:, 0], vv[:, None] - peaks[:, 1]).min(axis=1)
    assert cover.max() < 5.0
    # Far fewer peaks than the 400 a literal "strictly lower" rule would keep.
    assert len(peaks) < 40
    expected = reference_nms(prob, 0.01, 5.0, 100, literal=False)
    np.testing.assert_array_equal(peaks, np.asarray(expected, dtype=float))


def test_literal_rule_would_keep_every_plateau_pixel():
    # Documents why the tie rule exists: the literal Algorithm 1 keeps all equal neighbours.
    prob = np.zeros((8, 8))
    prob[2:4, 2:4] = 0.5
    assert len(reference_nms(prob, 0.01, 5.0, 15, literal=True)) == 4
    assert len(nms(prob)[0]) == 1


def test_threshold_is_strict():
    prob = np.zeros((H, W))
    prob[5, 5] = 0.01  # exactly at the threshold: not a candidate
    prob[40, 60] = 0.0100001
    peaks, scores = nms(prob)
    np.testing.assert_array_equal(peaks, [[60.0, 40.0]])
    np.testing.assert_allclose(scores, [0.0100001])
    only_at = np.zeros((H, W))
    only_at[5, 5] = 0.01
    assert len(nms(only_at)[0]) == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_literal_algorithm_without_ties(seed):
    rng = np.random.default_rng(seed)
    prob = rng.random((24, 32)) ** 4  # distinct values; about 30 % at or below 0.01
    peaks, scores = nms(prob)
    expected = reference_nms(prob, 0.01, 5.0, 15, literal=True)
    np.testing.assert_array_equal(peaks, np.asarray(expected, dtype=float))
    np.testing.assert_array_equal(scores, [prob[v, u] for u, v in expected])


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_reference_with_many_ties(seed):
    rng = np.random.default_rng(seed)
    prob = rng.integers(0, 4, size=(24, 32)) / 4.0  # values {0, .25, .5, .75}: many ties
    peaks, _ = nms(prob, max_peaks=30)
    expected = reference_nms(prob, 0.01, 5.0, 30, literal=False)
    np.testing.assert_array_equal(peaks, np.asarray(expected, dtype=float))


def ranked_reference(prob: np.ndarray, max_peaks: int = 15, r2: int = 25) -> np.ndarray:
    """Greedy NMS over the full stable ranking (vectorized per peak; no prefix shortcut)."""
    h, w = prob.shape
    flat = prob.ravel()
    cand = np.flatnonzero(flat > 0.01)
    order = cand[np.argsort(-flat[cand], kind="stable")]
    rows, cols = order // w, order % w
    alive = np.ones(order.size, dtype=bool)
    got = []
    for k in range(order.size):
        if not alive[k]:
            continue
        got.append((cols[k], rows[k]))
        if len(got) == max_peaks:
            break
        alive[k + 1 :] &= (rows[k + 1 :] - rows[k]) ** 2 + (cols[k + 1 :] - cols[k]) ** 2 >= r2
    return np.asarray(got, dtype=float).reshape(-1, 2)


def full_size_maps() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    vv, uu = np.mgrid[0:240, 0:320]
    smooth = 0.9 * np.exp(-((uu - 160.0) ** 2 + (vv - 120.0) ** 2) / (2 * 40.0**2))
    smooth += 0.6 * np.exp(-((uu - 60.0) ** 2 + (vv - 50.0) ** 2) / (2 * 15.0**2))
    smooth += 1e-6 * rng.random((240, 320))  # distinct values, dense candidates
    plateau = np.full((240, 320), 0.3)
    plateau[100:103, 200:260] = 0.5  # a thin ridge of exact ties above a flat floor
    # Worst case for the ranking-prefix shortcut: 15 disjoint cones, each exactly the 69 pixels
    # within 5 px of its centre, every cone ranked entirely above the next, over a dense floor.
    # The 15th peak is then candidate number 14 * 69 + 1 of the ranking.
    cones = 0.02 + 0.005 * rng.random((240, 320))
    for i, (v, u) in enumerate(CONE_CENTRES):
        d = np.hypot(uu - u, vv - v)
        jitter = 1e-5 * rng.random((240, 320))  # no exact ties
        cones = np.where(d < 5.0, 0.95 - 0.05 * i - 0.001 * d - jitter, cones)
    return {"random": rng.random((240, 320)), "smooth": smooth, "plateau": plateau, "cones": cones}


CONE_CENTRES = [(20 + 40 * (i // 5), 20 + 60 * (i % 5)) for i in range(15)]  # (v, u)


@pytest.mark.parametrize("name", ["random", "smooth", "plateau", "cones"])
def test_full_size_maps_match_ranked_reference(name):
    prob = full_size_maps()[name]
    peaks, scores = nms(prob)
    assert len(peaks) == 15
    np.testing.assert_array_equal(peaks, ranked_reference(prob))
    assert np.all(np.diff(scores) <= 0)
    # Clustered maps really exercise suppression: peaks are packed about one radius apart.
    d = np.hypot(*(peaks[:, None, :] - peaks[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 5.0
    if name in ("smooth", "plateau"):
        assert d.min() < 6.0
    if name == "cones":
        np.testing.assert_array_equal(peaks, [[u, v] for v, u in CONE_CENTRES])


def test_full_size_map_is_fast():
    import time

    prob = full_size_maps()["random"]  # every pixel is a candidate: the worst case
    nms(prob)  # warm-up
    t0 = time.perf_counter()
    for _ in range(5):
        nms(prob)
    elapsed = (time.perf_counter() - t0) / 5
    assert elapsed < 0.1  # generous for a shared CI core: about 2 ms on a desktop core


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((2, 3, 4)), "2-D"),
        (np.zeros(5), "2-D"),
        (np.array([[0.1, np.nan]]), "non-finite"),
        (np.array([[0.1, np.inf]]), "non-finite"),
        (np.zeros((3, 3), dtype=np.uint8), "floating"),
    ],
)
def test_nms_rejects_bad_maps(bad, message):
    with pytest.raises(ValueError, match=message):
        nms(bad)


def test_nms_rejects_bad_parameters():
    prob = np.zeros((4, 4))
    with pytest.raises(ValueError, match="radius"):
        nms(prob, radius=0.0)
    with pytest.raises(ValueError, match="max_peaks"):
        nms(prob, max_peaks=-1)
    with pytest.raises(ValueError, match="max_peaks"):
        nms(prob, max_peaks=2.5)
    with pytest.raises(ValueError, match="threshold"):
        nms(prob, threshold=float("nan"))


# --------------------------------------------------------------------------------------------
# Matching
# --------------------------------------------------------------------------------------------


def test_no_ground_truth_makes_all_predictions_false_positives():
    res = match(np.zeros((0, 2)), np.array([[1.0, 2.0], [30.0, 40.0]]))
    assert (res.tp, res.fp, res.fn) == (0, 2, 0)
    assert res.tp_distances.shape == (0,)


def test_no_predictions_makes_all_ground_truth_false_negatives():
    res = match(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]), np.empty((0, 2)))
    assert (res.tp, res.fp, res.fn) == (0, 0, 3)
    res = match([], [])
    assert (res.tp, res.fp, res.fn) == (0, 0, 0)


def test_duplicate_peaks_at_the_same_place():
    res = match(np.array([[10.0, 10.0]]), np.array([[11.0, 10.0], [11.0, 10.0]]))
    assert (res.tp, res.fp, res.fn) == (1, 1, 0)
    np.testing.assert_allclose(res.tp_distances, [1.0])
    res = match(np.array([[10.0, 10.0], [10.0, 10.0]]), np.array([[11.0, 10.0]]))
    assert (res.tp, res.fp, res.fn) == (1, 0, 1)


def test_match_at_exactly_15px_is_not_a_true_positive():
    gt = np.array([[0.0, 0.0]])
    assert match(gt, np.array([[15.0, 0.0]])).tp == 0
    assert match(gt, np.array([[9.0, 12.0]])).tp == 0  # 3-4-5 triangle: exactly 15
    res = match(gt, np.array([[15.0, 0.0]]))
    assert (res.fp, res.fn) == (1, 1)
    res = match(gt, np.array([[14.99, 0.0]]))
    assert (res.tp, res.fp, res.fn) == (1, 0, 0)
    np.testing.assert_allclose(res.tp_distances, [14.99])
    assert match(gt, np.array([[15.0, 0.0]]), threshold_px=15.01).tp == 1


def test_hungarian_beats_greedy_nearest_matching():
    # gt A=(0,0), B=(10,0); predictions X=(6,0), Y=(22,0).
    # Greedy (closest pair first) takes B-X (4 px) and then A-Y (22 px, not a TP): 1 TP.
    # Hungarian minimizes the total distance: A-X (6) + B-Y (12) = 18 < 26: 2 TPs.
    gt = np.array([[0.0, 0.0], [10.0, 0.0]])
    pred = np.array([[6.0, 0.0], [22.0, 0.0]])
    res = match(gt, pred)
    assert (res.tp, res.fp, res.fn) == (2, 0, 0)
    np.testing.assert_allclose(res.tp_distances, [6.0, 12.0])
    np.testing.assert_array_equal(res.pairs, [[0, 0], [1, 1]])


def test_assignment_is_made_before_thresholding():
    # Minimum-total-distance assignment: A-X (14) + B-Y (15) = 29 beats A-Y (35) + B-X (6) =
    # 41, so only A-X is a TP even though the other assignment also has one pair < 15 px.
    gt = np.array([[0.0, 0.0], [20.0, 0.0]])
    pred = np.array([[14.0, 0.0], [35.0, 0.0]])
    res = match(gt, pred)
    assert (res.tp, res.fp, res.fn) == (1, 1, 1)
    np.testing.assert_array_equal(res.pairs, [[0, 0]])


def test_more_gt_than_predictions_and_vice_versa():
    gt = np.array([[0.0, 0.0], [50.0, 0.0], [100.0, 0.0]])
    pred = np.array([[51.0, 0.0]])
    res = match(gt, pred)
    assert (res.tp, res.fp, res.fn) == (1, 0, 2)
    np.testing.assert_array_equal(res.pairs, [[1, 0]])
    res = match(pred, gt)
    assert (res.tp, res.fp, res.fn) == (1, 2, 0)


@pytest.mark.parametrize(
    "gt, pred",
    [
        (np.zeros((2, 3)), np.zeros((1, 2))),
        (np.zeros((1, 2)), np.zeros(4)),
        (np.array([[np.nan, 0.0]]), np.zeros((1, 2))),
    ],
)
def test_match_rejects_bad_input(gt, pred):
    with pytest.raises(ValueError):
        match(gt, pred)


def test_match_rejects_bad_threshold():
    with pytest.raises(ValueError, match="threshold"):
        match(np.zeros((1, 2)), np.zeros((1, 2)), threshold_px=0.0)


# --------------------------------------------------------------------------------------------
# Pooled accumulator
# --------------------------------------------------------------------------------------------

FRAMES = [
    # (pred, gt): per-frame TP/FP/FN noted
    (np.array([[10.0, 10.0], [40.0, 40.0]]), np.array([[12.0, 10.0]])),  # 1 / 1 / 0, d=2
    (np.zeros((0, 2)), np.array([[5.0, 5.0], [60.0, 30.0]])),  # 0 / 0 / 2
    (np.array([[0.0, 0.0]]), np.zeros((0, 2))),  # 0 / 1 / 0
    (np.array([[20.0, 20.0], [50.0, 50.0]]), np.array([[20.0, 24.0], [53.0, 54.0]])),  # 2/0/0
    (np.array([[70.0, 10.0]]), np.array([[70.0, 30.0]])),  # 20 px: 0 / 1 / 1
]


def test_pooled_precision_recall_f1_by_hand():
    m = ContactMetrics()
    for pred, gt in FRAMES:
        m.update_peaks(pred, gt)
    out = m.compute()
    tp, fp, fn = 3, 3, 3
    assert (out["tp"], out["fp"], out["fn"], out["frames"]) == (tp, fp, fn, 5)
    assert out["precision"] == pytest.approx(0.5)
    assert out["recall"] == pytest.approx(0.5)
    assert out["f1"] == pytest.approx(0.5)
    assert out["avg_tp_distance_px"] == pytest.approx((2.0 + 4.0 + 5.0) / 3)
    assert set(out) == {
        "precision",
        "recall",
        "f1",
        "avg_tp_distance_px",
        "tp",
        "fp",
        "fn",
        "frames",
    }


def test_pooled_metrics_asymmetric():
    m = ContactMetrics()
    m.update_peaks(np.array([[0.0, 0.0], [30.0, 0.0], [60.0, 0.0]]), np.array([[1.0, 0.0]]))
    m.update_peaks(np.zeros((0, 2)), np.array([[5.0, 5.0]]))
    out = m.compute()  # TP 1, FP 2, FN 1
    p, r = 1 / 3, 1 / 2
    assert out["precision"] == pytest.approx(p)
    assert out["recall"] == pytest.approx(r)
    assert out["f1"] == pytest.approx(2 * p * r / (p + r))
    assert out["avg_tp_distance_px"] == pytest.approx(1.0)


def test_empty_denominator_conventions():
    m = ContactMetrics()
    out = m.compute()
    assert (out["precision"], out["recall"], out["f1"]) == (1.0, 1.0, 1.0)
    assert math.isnan(out["avg_tp_distance_px"])
    assert out["frames"] == 0
    m.update_peaks(np.zeros((0, 2)), np.array([[1.0, 1.0]]))  # no predictions, one miss
    out = m.compute()
    assert (out["precision"], out["recall"], out["f1"]) == (1.0, 0.0, 0.0)
    m.reset()
    m.update_peaks(np.array([[1.0, 1.0]]), np.zeros((0, 2)))  # no gt, one false alarm
    out = m.compute()
    assert (out["precision"], out["recall"], out["f1"]) == (0.0, 1.0, 0.0)
    assert math.isnan(out["avg_tp_distance_px"])


def test_update_runs_nms_then_match():
    m = ContactMetrics()
    prob = np.maximum(blob(30, 20, amp=0.7), blob(40, 20, amp=0.9))
    res = m.update(prob, np.array([[41.0, 20.0], [70.0, 50.0]]))
    assert isinstance(res, MatchResult)
    assert (res.tp, res.fp, res.fn) == (1, 1, 1)
    m.update(np.zeros((H, W)), gt_pixels_from_map(np.zeros((H, W), dtype=np.uint8)))
    out = m.compute()
    assert (out["tp"], out["fp"], out["fn"], out["frames"]) == (1, 1, 1, 2)
    assert out["avg_tp_distance_px"] == pytest.approx(1.0)


def test_update_uses_config():
    cfg = MetricsConfig(max_peaks=1, match_threshold_px=0.5)
    m = ContactMetrics(cfg)
    prob = np.maximum(blob(30, 20, amp=0.7), blob(40, 20, amp=0.9))
    res = m.update(prob, np.array([[41.0, 20.0], [30.0, 20.0]]))
    # Only the 0.9 peak at (40, 20) is kept; it is 1 px from gt, beyond the 0.5 px threshold.
    assert (res.tp, res.fp, res.fn) == (0, 1, 2)


def test_merge_equals_single_accumulator():
    single = ContactMetrics()
    a, b = ContactMetrics(), ContactMetrics()
    for i, (pred, gt) in enumerate(FRAMES):
        single.update_peaks(pred, gt)
        (a if i % 2 else b).update_peaks(pred, gt)
    b_before = b.compute()
    merged = a.merge(b)
    assert merged is a
    assert b.compute() == b_before  # other is unchanged
    out, ref = merged.compute(), single.compute()
    assert out.keys() == ref.keys()
    for key in ref:
        assert out[key] == pytest.approx(ref[key]), key
    # Merging after pickling (multi-process evaluation) works the same.
    c = ContactMetrics().merge(pickle.loads(pickle.dumps(merged)))
    assert c.compute()["tp"] == ref["tp"]
    # Merging an accumulator into itself doubles the counts and leaves the ratios unchanged.
    c.merge(c)
    assert (c.compute()["tp"], c.compute()["frames"]) == (2 * ref["tp"], 2 * ref["frames"])
    assert c.compute()["f1"] == pytest.approx(ref["f1"])


def test_merge_rejects_mismatched_config():
    with pytest.raises(ValueError, match="config"):
        ContactMetrics().merge(ContactMetrics(MetricsConfig(match_threshold_px=10.0)))


def test_reset_clears_everything():
    m = ContactMetrics()
    for pred, gt in FRAMES:
        m.update_peaks(pred, gt)
    m.reset()
    out = m.compute()
    assert (out["tp"], out["fp"], out["fn"], out["frames"]) == (0, 0, 0, 0)
    assert math.isnan(out["avg_tp_distance_px"])


def test_config_defaults_and_validation():
    cfg = MetricsConfig()
    assert (cfg.nms_threshold, cfg.nms_radius_px, cfg.max_peaks, cfg.match_threshold_px) == (
        0.01,
        5.0,
        15,
        15.0,
    )
    with pytest.raises(ValueError):
        MetricsConfig(nms_radius_px=-1.0)
    with pytest.raises(ValueError):
        MetricsConfig(match_threshold_px=0.0)
    with pytest.raises(ValueError):
        MetricsConfig(max_peaks=-3)


def test_gt_pixels_from_map_returns_uv():
    cmap = np.zeros((H, W), dtype=np.uint8)
    cmap[3, 7] = 1
    cmap[10, 2] = 1
    uv = gt_pixels_from_map(cmap)
    np.testing.assert_array_equal(uv, [[7.0, 3.0], [2.0, 10.0]])
    assert gt_pixels_from_map(np.zeros((4, 4), dtype=np.uint8)).shape == (0, 2)
    with pytest.raises(ValueError, match="2-D"):
        gt_pixels_from_map(np.zeros((2, 2, 2), dtype=np.uint8))


def test_false_positive_breakdown_kinds():
    from perception.metrics import false_positive_breakdown

    none = np.zeros((0, 2))
    frames = [
        # episode 0: a contact at (50, 50) in frames 1-2 only
        (0, 0, none, np.array([[52.0, 50.0]])),  # empty frame, contact 1 frame later
        (0, 1, np.array([[50.0, 50.0]]), np.array([[50.0, 51.0], [56.0, 50.0], [200.0, 9.0]])),
        (0, 2, np.array([[50.0, 50.0]]), np.array([[50.0, 50.0]])),
        (0, 9, none, np.array([[50.0, 50.0]])),  # 7 frames after the contact: out of window
        # episode 1: frame 0 has no ground truth, and episode 0's contact does not count
        (1, 0, none, np.array([[50.0, 50.0]])),
    ]
    c = false_positive_breakdown(frames, threshold_px=15.0, window=3)
    assert c == {
        "duplicate": 1,  # (56, 50) next to the matched (50, 51)
        "near_in_time": 1,  # frame 0's peak
        "empty_frame": 2,  # frame 9 and episode 1
        "elsewhere": 1,  # (200, 9)
        "tp": 2,
        "fp": 5,
    }
    assert false_positive_breakdown(frames, window=0)["near_in_time"] == 0
    assert false_positive_breakdown([])["fp"] == 0
    with pytest.raises(ValueError, match="window"):
        false_positive_breakdown(frames, window=-1)
