"""The contact heatmap: a windowed blur that must equal blurring the whole frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from contact_gym.contacts import heatmap


def _full_frame_heatmap(binary_map: np.ndarray, sigma: float) -> np.ndarray:
    """The definition: blur the whole frame, scale an isolated contact's peak to 1, clip."""
    delta = np.zeros((64, 64), np.float32)
    delta[32, 32] = 1.0
    peak = cv2.GaussianBlur(delta, (0, 0), sigma).max()
    blurred = cv2.GaussianBlur(binary_map.astype(np.float32), (0, 0), sigma)
    return np.minimum(blurred / peak, 1.0).astype(np.float32)


@pytest.mark.parametrize("sigma", [0.7, 2.0, 3.7, 6.0])
def test_windowed_blur_equals_the_full_frame_blur_also_at_the_image_edges(sigma):
    rng = np.random.default_rng(0)
    for shape in [(240, 320), (45, 55), (7, 9)]:
        h, w = shape
        for trial in range(40):
            binary = np.zeros(shape, np.uint8)
            n = int(rng.integers(1, 6))
            binary[rng.integers(0, h, n), rng.integers(0, w, n)] = 1
            if trial % 2:  # contacts on the border rows and columns, where OpenCV reflects
                binary[0, rng.integers(0, w)] = 1
                binary[rng.integers(0, h), w - 1] = 1
            got = heatmap(binary, sigma)
            assert got.dtype == np.float32 and got.shape == shape
            np.testing.assert_allclose(got, _full_frame_heatmap(binary, sigma), rtol=0, atol=1e-6)


def test_isolated_contact_peaks_at_one_and_empty_map_is_zeros():
    binary = np.zeros((24, 32), np.uint8)
    assert not heatmap(binary, 2.0).any()
    binary[10, 12] = 1
    out = heatmap(binary, 2.0)
    assert out[10, 12] == pytest.approx(1.0) and out.argmax() == 10 * 32 + 12
    assert out[10, 12 + 9] < 1e-3  # beyond 4 sigma
