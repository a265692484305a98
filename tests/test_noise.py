"""Tests of contact_gym.noise: the depth-noise model and camera pose jitter."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from contact_gym.noise import (
    CameraJitterConfig,
    DepthNoise,
    DepthNoiseConfig,
    jitter_extrinsics,
)

H, W = 240, 320


def _scene() -> np.ndarray:
    """A tilted table plane with a box on it and a no-return band at the top."""
    u = np.arange(W, dtype=np.float32)[None, :]
    depth = np.broadcast_to(0.8 + 0.001 * u, (H, W)).copy()
    depth[60:180, 100:220] -= 0.15
    depth[:10] = 0.0
    return depth


def _only(**fields) -> DepthNoiseConfig:
    """A config with every effect off except the given fields."""
    off = dict(
        axial_a=0.0,
        axial_b=0.0,
        lateral_std_px=0.0,
        edge_dropout_prob=0.0,
        hole_count=(0, 0),
        quantization_m=0.0,
        max_range=0.0,
        min_range=0.0,
    )
    off.update(fields)
    return DepthNoiseConfig(**off)


@pytest.mark.parametrize("preset", ["tof", "mild"])
def test_same_seed_same_output_different_seed_differs(preset: str) -> None:
    noise = DepthNoise(preset)
    depth = _scene()
    a = noise(depth, np.random.default_rng(123))
    b = noise(depth, np.random.default_rng(123))
    c = noise(depth, np.random.default_rng(124))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # The input is not modified.
    np.testing.assert_array_equal(depth, _scene())


def test_output_is_new_float32_nonnegative() -> None:
    depth = _scene()
    for preset in ("tof", "mild", "none"):
        out = DepthNoise(preset)(depth, np.random.default_rng(0))
        assert out.dtype == np.float32
        assert out.shape == depth.shape
        assert out is not depth
        assert np.all(np.isfinite(out))
        assert out.min() >= 0.0
    # A plane so close that Gaussian noise would push much of it below zero.
    near = np.full((H, W), 0.003, np.float32)
    out = DepthNoise(_only(axial_a=0.01))(near, np.random.default_rng(0))
    assert out.min() >= 0.0
    assert (out == 0).mean() > 0.3  # those negatives became no return
    # float64 input is accepted and gives float32.
    out = DepthNoise("tof")(depth.astype(np.float64), np.random.default_rng(0))
    assert out.dtype == np.float32


def test_zeros_preserved() -> None:
    depth = _scene()
    depth[100:140, 20:60] = 0.0
    depth[200, 300] = np.nan  # non-finite input counts as no return
    for preset in ("tof", "mild"):
        for seed in range(3):
            out = DepthNoise(preset)(depth, np.random.default_rng(seed))
            assert np.all(out[depth == 0] == 0)
            assert out[200, 300] == 0


def test_disabled_is_identity() -> None:
    depth = _scene()
    cfg = DepthNoiseConfig.none()
    assert cfg.enabled is False
    out = DepthNoise(cfg)(depth, np.random.default_rng(0))
    np.testing.assert_array_equal(out, depth)
    assert out is not depth


@pytest.mark.parametrize("quantize", [0.0, 0.001])
def test_axial_std_grows_with_depth(quantize: float) -> None:
    cfg = DepthNoiseConfig.tof().replace(
        lateral_std_px=0.0, edge_dropout_prob=0.0, hole_count=(0, 0), quantization_m=quantize
    )
    noise = DepthNoise(cfg)
    stds = {}
    for z in (0.5, 2.0):
        out = noise(np.full((H, W), z, np.float32), np.random.default_rng(7))
        assert np.all(out > 0)
        stds[z] = float(out.std())
        assert float(out.mean()) == pytest.approx(z, abs=2e-4)
        expected = float(cfg.sigma_z(z))
        assert stds[z] == pytest.approx(np.hypot(expected, quantize / np.sqrt(12)), rel=0.05)
    assert stds[2.0] > 3.0 * stds[0.5]


def test_edge_pixels_dropped_at_step() -> None:
    depth = np.full((H, W), 0.6, np.float32)
    depth[:, W // 2 :] = 1.0  # a 0.4 m step between columns W/2 - 1 and W/2
    c = W // 2
    # Certain dropout, band dilated by one pixel: columns c-2 .. c+1 are gone, nothing else.
    out = DepthNoise(_only(edge_dropout_prob=1.0, edge_width_px=1))(depth, np.random.default_rng(0))
    dropped_cols = np.flatnonzero((out == 0).all(axis=0))
    np.testing.assert_array_equal(dropped_cols, np.arange(c - 2, c + 2))
    assert np.count_nonzero(out == 0) == 4 * H
    # Without dilation only the two pixels at the jump.
    out = DepthNoise(_only(edge_dropout_prob=1.0, edge_width_px=0))(depth, np.random.default_rng(0))
    np.testing.assert_array_equal(np.flatnonzero((out == 0).any(axis=0)), [c - 1, c])
    # Probability 0.5: about half of the band, never away from the edge.
    out = DepthNoise(_only(edge_dropout_prob=0.5, edge_width_px=2))(depth, np.random.default_rng(0))
    band = out[:, c - 3 : c + 3]
    assert 0.4 < (band == 0).mean() < 0.6
    assert np.all(out[:, : c - 3] > 0) and np.all(out[:, c + 3 :] > 0)
    # A jump below the threshold is no edge.
    small = np.full((H, W), 0.6, np.float32)
    small[:, c:] = 0.61
    out = DepthNoise(_only(edge_dropout_prob=1.0, edge_threshold=0.02))(
        small, np.random.default_rng(0)
    )
    assert np.all(out > 0)


def test_edge_dropout_on_full_model() -> None:
    depth = np.full((H, W), 0.6, np.float32)
    depth[:, W // 2 :] = 1.0
    out = DepthNoise("tof")(depth, np.random.default_rng(0))
    c = W // 2
    near_edge = (out[:, c - 2 : c + 2] == 0).mean()
    far = (out[:, : c - 20] == 0).mean()
    assert near_edge > 0.4
    assert near_edge > 5 * far


@pytest.mark.parametrize("q", [0.001, 0.005])
def test_quantization_step(q: float) -> None:
    depth = _scene()
    out = DepthNoise(DepthNoiseConfig.tof().replace(quantization_m=q))(
        depth, np.random.default_rng(0)
    )
    valid = out[out > 0].astype(np.float64)
    steps = valid / q
    np.testing.assert_allclose(steps, np.rint(steps), atol=1e-3)
    assert np.unique(np.rint(steps)).size > 10  # not collapsed to a single value


def test_range_limits() -> None:
    depth = np.full((H, W), 1.0, np.float32)
    depth[:, :100] = 3.5
    depth[:, 200:] = 0.1
    out = DepthNoise(_only(max_range=3.0, min_range=0.2))(depth, np.random.default_rng(0))
    assert np.all(out[:, :100] == 0)
    assert np.all(out[:, 200:] == 0)
    assert np.all(out[:, 110:190] == 1.0)


def test_holes() -> None:
    depth = np.full((H, W), 1.0, np.float32)
    cfg = _only(hole_count=(3, 3), hole_radius_px=(5.0, 5.0))
    out = DepthNoise(cfg)(depth, np.random.default_rng(0))
    n_zero = np.count_nonzero(out == 0)
    # Three discs of radius 5 (~80 px each), possibly overlapping or cut by the border.
    assert 20 <= n_zero <= 3 * 100
    assert np.all(out[out > 0] == 1.0)
    none = DepthNoise(_only(hole_count=(0, 0)))(depth, np.random.default_rng(0))
    assert np.all(none == 1.0)


def test_lateral_jitter_moves_edges_only() -> None:
    depth = np.full((H, W), 0.6, np.float32)
    depth[:, W // 2 :] = 1.0
    out = DepthNoise(_only(lateral_std_px=0.5))(depth, np.random.default_rng(0))
    c = W // 2
    # Values are only ever taken from the input (nearest neighbour, no mixing at edges).
    assert set(np.unique(out)) <= {np.float32(0.6), np.float32(1.0)}
    assert np.all(out[:, : c - 5] == 0.6) and np.all(out[:, c + 5 :] == 1.0)
    assert 0.05 < (out[:, c - 1] == 1.0).mean() < 0.4  # the edge became ragged
    out2 = DepthNoise(_only(lateral_std_px=0.5))(depth, np.random.default_rng(0))
    np.testing.assert_array_equal(out, out2)


def test_input_validation() -> None:
    noise = DepthNoise("tof")
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="2-D"):
        noise(np.ones((4, 5, 1), np.float32), rng)
    with pytest.raises(ValueError, match="2-D"):
        noise(np.ones(5, np.float32), rng)
    with pytest.raises(ValueError, match="float"):
        noise(np.ones((4, 5), np.uint16), rng)
    with pytest.raises(ValueError, match="numpy array"):
        noise([[1.0, 2.0]], rng)
    with pytest.raises(ValueError, match="empty"):
        noise(np.ones((0, 5), np.float32), rng)
    with pytest.raises(TypeError, match="Generator"):
        noise(np.ones((4, 5), np.float32), 0)


def test_config_presets_and_validation() -> None:
    assert DepthNoiseConfig.preset("tof") == DepthNoiseConfig.tof()
    assert DepthNoiseConfig.preset("mild") == DepthNoiseConfig.mild()
    assert DepthNoiseConfig.preset("none").enabled is False
    assert DepthNoiseConfig.mild().sigma_z(2.0) < DepthNoiseConfig.tof().sigma_z(2.0)
    with pytest.raises(ValueError, match="preset"):
        DepthNoiseConfig.preset("kinect")
    with pytest.raises(ValueError, match="edge_dropout_prob"):
        DepthNoiseConfig(edge_dropout_prob=1.5)
    with pytest.raises(ValueError, match="axial_a"):
        DepthNoiseConfig(axial_a=-0.001)
    with pytest.raises(ValueError, match="hole_count"):
        DepthNoiseConfig(hole_count=(3, 1))
    with pytest.raises(ValueError, match="min_range"):
        DepthNoiseConfig(min_range=2.0, max_range=1.0)


def _camera_pose() -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [2.2, 0.1, -0.7]).as_matrix()
    T[:3, 3] = [0.1, -0.3, 1.2]
    return T


def _assert_rigid(T: np.ndarray) -> None:
    assert T.shape == (4, 4)
    R = T[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-10)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-10)
    np.testing.assert_array_equal(T[3], [0.0, 0.0, 0.0, 1.0])


def test_jitter_extrinsics_rigid_and_close() -> None:
    T = _camera_pose()
    rng = np.random.default_rng(0)
    angles, shifts = [], []
    for _ in range(200):
        J = jitter_extrinsics(T, rng, trans_std_m=0.01, rot_std_rad=0.01)
        _assert_rigid(J)
        dR = J[:3, :3] @ T[:3, :3].T
        angles.append(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec()))
        # Camera centre in the world: -R^T t.
        c_T = -T[:3, :3].T @ T[:3, 3]
        c_J = -J[:3, :3].T @ J[:3, 3]
        shifts.append(np.linalg.norm(c_J - c_T))
    angles, shifts = np.array(angles), np.array(shifts)
    assert angles.max() < 0.06 and shifts.max() < 0.06
    # Rotation-vector norm of N(0, s^2 I3) has mean s * 2 sqrt(2 / pi) ~ 1.6 s.
    assert np.mean(angles) == pytest.approx(0.016, rel=0.15)
    assert np.mean(shifts) == pytest.approx(0.016, rel=0.15)
    assert angles.min() > 0 and shifts.min() > 0
    # The input is not modified.
    np.testing.assert_array_equal(T, _camera_pose())


def test_jitter_extrinsics_deterministic_and_validated() -> None:
    T = _camera_pose()
    a = jitter_extrinsics(T, np.random.default_rng(5))
    b = jitter_extrinsics(T, np.random.default_rng(5))
    c = jitter_extrinsics(T, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    np.testing.assert_allclose(
        jitter_extrinsics(T, np.random.default_rng(0), 0.0, 0.0), T, atol=1e-12
    )
    with pytest.raises(ValueError, match="4x4"):
        jitter_extrinsics(T[:3], np.random.default_rng(0))
    bad = T.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(ValueError, match="rotation"):
        jitter_extrinsics(bad, np.random.default_rng(0))
    with pytest.raises(TypeError, match="Generator"):
        jitter_extrinsics(T, 0)


def test_camera_jitter_config() -> None:
    T = _camera_pose()
    cfg = CameraJitterConfig(trans_std_m=0.02, rot_std_rad=0.0)
    J = cfg.apply(T, np.random.default_rng(0))
    _assert_rigid(J)
    np.testing.assert_allclose(J[:3, :3], T[:3, :3], atol=1e-12)
    assert 0 < np.linalg.norm(J[:3, 3] - T[:3, 3]) < 0.1
    off = CameraJitterConfig(enabled=False).apply(T, np.random.default_rng(0))
    np.testing.assert_array_equal(off, T)
    with pytest.raises(ValueError, match="trans_std_m"):
        CameraJitterConfig(trans_std_m=-1.0)


def test_non_contiguous_input() -> None:
    depth = _scene()
    noise = DepthNoise("tof")
    ref = noise(depth, np.random.default_rng(3))
    for view in (np.asfortranarray(depth), np.pad(depth, ((0, 0), (0, 1)))[:, :W]):
        np.testing.assert_array_equal(noise(view, np.random.default_rng(3)), ref)
