"""Noise models of a real depth camera and of camera pose jitter.

:class:`DepthNoise` turns a clean rendered depth image into one that looks like a
time-of-flight sensor's (Azure Kinect / Kinect v2 style). It is used to build a shifted
test set that stands in for real data, and environments can apply it to observations.
The effects, in the order they are applied:

1. lateral noise: every pixel samples its value from a randomly shifted position
   (nearest neighbour, so depth is never interpolated across an edge);
2. range limits: depth beyond ``max_range`` (or below ``min_range``) is dropped;
3. edge dropout: pixels next to depth discontinuities are dropped at random;
4. random holes: a few round blobs of missing depth;
5. axial noise: Gaussian noise along z whose std grows with depth,
   ``sigma_z = a + b * (z - z0)**2``;
6. quantization to multiples of ``quantization_m``.

"Dropped" means set to 0.0, the no-return value (``design.md``). Pixels that are 0 in the
input stay 0 and the output is never negative. Given the state of the
``np.random.Generator`` passed in, the output is deterministic.

:func:`jitter_extrinsics` perturbs a camera's ``T_cam_world`` by a small random rigid
motion, standing in for camera pose differences between training and test.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import ndtri

__all__ = [
    "DepthNoiseConfig",
    "DepthNoise",
    "CameraJitterConfig",
    "jitter_extrinsics",
]


# Standard normal samples are drawn from the 2**16 quantiles of N(0, 1) (tails cut at
# +-4.32 sigma, std 0.99999): indexing this table with random uint16 is about 5x faster than
# rng.standard_normal, which alone would use half of the per-frame time budget.
_NORMAL_TABLE = ndtri((np.arange(1 << 16, dtype=np.float64) + 0.5) / (1 << 16)).astype(np.float32)


def _fast_normal(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Approximately standard-normal float32 samples (see ``_NORMAL_TABLE``)."""
    return _NORMAL_TABLE.take(rng.integers(0, 1 << 16, shape, dtype=np.uint16))


def _check_range(name: str, value: tuple, minimum: float, integer: bool = False) -> tuple:
    if len(value) != 2:
        raise ValueError(f"{name} must be a (low, high) pair, got {value!r}")
    lo, hi = value
    if integer:
        lo, hi = int(lo), int(hi)
    else:
        lo, hi = float(lo), float(hi)
    if not (minimum <= lo <= hi):
        raise ValueError(f"{name} must satisfy {minimum} <= low <= high, got {value!r}")
    return (lo, hi)


@dataclass
class DepthNoiseConfig:
    """Parameters of :class:`DepthNoise`. Units: metres and pixels.

    Attributes:
        enabled: if False, :class:`DepthNoise` returns an unchanged float32 copy.
        axial_a: constant term ``a`` of the axial noise std, metres.
        axial_b: quadratic term ``b`` of the axial noise std, metres per metre squared
            (i.e. m^-1): ``sigma_z = a + b * (z - z0)**2``.
        axial_z0: depth ``z0`` at which the axial std is smallest, metres.
        lateral_std_px: std of the per-pixel random lateral shift, pixels; 0 disables it
            (it costs about half of the run time).
        edge_threshold: a depth jump larger than this between 4-neighbours (both valid)
            marks both pixels as edge pixels, metres.
        edge_dropout_prob: probability that a pixel in the (dilated) edge band is dropped.
        edge_width_px: the edge mask is dilated by this many pixels on each side before
            dropout (0: only the pixels at the jump itself).
        hole_count: (min, max) number of random round holes per image, inclusive.
        hole_radius_px: (min, max) radius of a hole, pixels.
        quantization_m: depth is rounded to multiples of this, metres; 0 disables it.
        max_range: depth beyond this is dropped (no return), metres; 0 or inf disables it.
        min_range: depth below this is dropped (too close for the sensor), metres.
    """

    enabled: bool = True
    axial_a: float = 0.0012
    axial_b: float = 0.0019
    axial_z0: float = 0.4
    lateral_std_px: float = 0.0
    edge_threshold: float = 0.02
    edge_dropout_prob: float = 0.5
    edge_width_px: int = 1
    hole_count: tuple[int, int] = (0, 3)
    hole_radius_px: tuple[float, float] = (2.0, 6.0)
    quantization_m: float = 0.001
    max_range: float = 3.86
    min_range: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "axial_a",
            "axial_b",
            "lateral_std_px",
            "edge_threshold",
            "quantization_m",
            "max_range",
            "min_range",
        ):
            v = float(getattr(self, name))
            if not v >= 0.0:  # also rejects NaN
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
            setattr(self, name, v)
        self.axial_z0 = float(self.axial_z0)
        if not np.isfinite(self.axial_z0):
            raise ValueError(f"axial_z0 must be finite, got {self.axial_z0!r}")
        p = float(self.edge_dropout_prob)
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"edge_dropout_prob must be in [0, 1], got {p!r}")
        self.edge_dropout_prob = p
        if int(self.edge_width_px) < 0:
            raise ValueError(f"edge_width_px must be >= 0, got {self.edge_width_px!r}")
        self.edge_width_px = int(self.edge_width_px)
        self.hole_count = _check_range("hole_count", self.hole_count, 0, integer=True)
        self.hole_radius_px = _check_range("hole_radius_px", self.hole_radius_px, 0.0)
        if self.max_range and self.min_range >= self.max_range:
            raise ValueError(
                f"min_range ({self.min_range}) must be below max_range ({self.max_range})"
            )

    def sigma_z(self, z: np.ndarray | float) -> np.ndarray | float:
        """Axial noise std in metres at depth ``z`` (metres)."""
        return self.axial_a + self.axial_b * (np.asarray(z) - self.axial_z0) ** 2

    @classmethod
    def none(cls) -> DepthNoiseConfig:
        """No noise at all (``enabled=False``)."""
        return cls(enabled=False)

    @classmethod
    def tof(cls) -> DepthNoiseConfig:
        """A time-of-flight camera (Azure Kinect WFOV-binned-like range): all effects on."""
        return cls(
            axial_a=0.0012,
            axial_b=0.0019,
            axial_z0=0.4,
            lateral_std_px=0.5,
            edge_threshold=0.02,
            edge_dropout_prob=0.6,
            edge_width_px=1,
            hole_count=(0, 4),
            hole_radius_px=(2.0, 8.0),
            quantization_m=0.001,
            max_range=2.88,
            min_range=0.25,
        )

    @classmethod
    def mild(cls) -> DepthNoiseConfig:
        """Weaker noise: half the axial std, sparse edge dropout, few small holes."""
        return cls(
            axial_a=0.0006,
            axial_b=0.00095,
            axial_z0=0.4,
            lateral_std_px=0.0,
            edge_threshold=0.03,
            edge_dropout_prob=0.25,
            edge_width_px=0,
            hole_count=(0, 1),
            hole_radius_px=(1.0, 4.0),
            quantization_m=0.001,
            max_range=3.86,
            min_range=0.0,
        )

    @classmethod
    def preset(cls, name: str) -> DepthNoiseConfig:
        """A preset by name: ``"none"``, ``"tof"`` or ``"mild"``."""
        presets = {"none": cls.none, "tof": cls.tof, "mild": cls.mild}
        if name not in presets:
            raise ValueError(f"unknown depth-noise preset {name!r}; choose from {list(presets)}")
        return presets[name]()

    def replace(self, **changes) -> DepthNoiseConfig:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


class DepthNoise:
    """Apply :class:`DepthNoiseConfig` noise to depth images: ``noise(depth, rng)``.

    ``config`` may be a :class:`DepthNoiseConfig`, a preset name (``"tof"``, ``"mild"``,
    ``"none"``) or None (the defaults). Lookup tables are built from it here, so build a new
    ``DepthNoise`` rather than mutating ``self.config``.
    """

    def __init__(self, config: DepthNoiseConfig | str | None = None) -> None:
        if config is None:
            config = DepthNoiseConfig()
        elif isinstance(config, str):
            config = DepthNoiseConfig.preset(config)
        self.config = config
        w = config.edge_width_px
        self._kernel = np.ones((2 * w + 1, 2 * w + 1), np.uint8) if w > 0 else None
        self._grid: np.ndarray | None = None
        self._lateral_table: np.ndarray | None = None
        if config.lateral_std_px > 0:
            # rint(std * z) at the 256 quantiles of N(0, 1) (|z| <= 2.88): for std 0.5 px,
            # P(0) = 0.68 and P(+-1) = 0.16 each, as for rounded Gaussian shifts.
            quantiles = ndtri((np.arange(256, dtype=np.float64) + 0.5) / 256)
            table = np.rint(quantiles * config.lateral_std_px)
            self._lateral_table = np.clip(table, -32000, 32000).astype(np.int16)

    def __repr__(self) -> str:
        return f"DepthNoise({self.config!r})"

    def _base_grid(self, h: int, w: int) -> np.ndarray:
        """(h, w, 2) int16 pixel coordinates (u, v), cached per image size."""
        if self._grid is None or self._grid.shape[:2] != (h, w):
            grid = np.empty((h, w, 2), dtype=np.int16)
            grid[..., 0] = np.arange(w, dtype=np.int16)
            grid[..., 1] = np.arange(h, dtype=np.int16)[:, None]
            self._grid = grid
        return self._grid

    def __call__(self, depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        if not isinstance(depth, np.ndarray):
            raise ValueError(f"depth must be a numpy array, got {type(depth).__name__}")
        if depth.ndim != 2:
            raise ValueError(f"depth must be 2-D (H, W), got ndim={depth.ndim} shape={depth.shape}")
        if not np.issubdtype(depth.dtype, np.floating):
            raise ValueError(f"depth must be a float array (metres), got dtype={depth.dtype}")
        if depth.size == 0:
            raise ValueError(f"depth is empty, shape={depth.shape}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a np.random.Generator, got {type(rng).__name__}")

        cfg = self.config
        src = np.asarray(depth, dtype=np.float32)
        # No return in the input: 0, negative or non-finite (NaN compares False). These
        # stay 0 in the output.
        valid_in = (src > 0) & (src < np.inf)
        z = np.ascontiguousarray(np.where(valid_in, src, np.float32(0.0)))
        if not cfg.enabled:
            return z
        h, w = z.shape

        # 1. lateral noise: nearest-neighbour resampling at randomly shifted positions.
        # Nearest-neighbour lookup rounds the shift, so we draw the rounded shifts
        # rint(std * N(0, 1)) directly: random bytes through a 256-entry quantile table
        # (cv2.LUT), several times faster than float normals and float maps.
        if self._lateral_table is not None:
            offsets = cv2.LUT(rng.integers(0, 256, (h, w, 2), np.uint8), self._lateral_table)
            offsets += self._base_grid(h, w)
            z = cv2.remap(z, offsets, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)

        # 2. range limits.
        valid = z > 0
        if cfg.max_range > 0:
            valid &= z <= cfg.max_range
        if cfg.min_range > 0:
            valid &= z >= cfg.min_range

        # 3. edge dropout at depth discontinuities between valid 4-neighbours.
        if cfg.edge_dropout_prob > 0:
            thr = np.float32(cfg.edge_threshold)
            jump_x = (np.abs(z[:, 1:] - z[:, :-1]) > thr) & valid[:, 1:] & valid[:, :-1]
            jump_y = (np.abs(z[1:, :] - z[:-1, :]) > thr) & valid[1:, :] & valid[:-1, :]
            edge = np.zeros((h, w), dtype=np.uint8)
            edge[:, 1:] |= jump_x
            edge[:, :-1] |= jump_x
            edge[1:, :] |= jump_y
            edge[:-1, :] |= jump_y
            if self._kernel is not None:
                edge = cv2.dilate(edge, self._kernel)
            idx = np.flatnonzero(edge)
            if idx.size:
                drop = idx[rng.random(idx.size) < cfg.edge_dropout_prob]
                valid.reshape(-1)[drop] = False

        # 4. random round holes.
        lo, hi = cfg.hole_count
        n_holes = int(rng.integers(lo, hi + 1)) if hi > 0 else 0
        if n_holes:
            centres = rng.random((n_holes, 2)) * (w, h)
            radii = rng.uniform(cfg.hole_radius_px[0], cfg.hole_radius_px[1], n_holes)
            holes = np.zeros((h, w), dtype=np.uint8)
            for (cu, cv), r in zip(centres, radii, strict=True):
                cv2.circle(holes, (int(round(cu)), int(round(cv))), int(round(r)), 1, -1)
            valid &= holes == 0

        # 5. axial noise, std a + b (z - z0)^2.
        if cfg.axial_a > 0 or cfg.axial_b > 0:
            d = z - np.float32(cfg.axial_z0)
            sigma = d * d
            sigma *= np.float32(cfg.axial_b)
            sigma += np.float32(cfg.axial_a)
            sigma *= _fast_normal(rng, (h, w))
            z += sigma

        # 6. quantization.
        if cfg.quantization_m > 0:
            q = np.float32(cfg.quantization_m)
            z /= q
            np.rint(z, out=z)
            z *= q

        valid &= z > 0
        valid &= valid_in
        np.multiply(z, valid, out=z)  # z is finite here, so this zeroes exactly ~valid
        return z


@dataclass
class CameraJitterConfig:
    """Random camera pose perturbation (see :func:`jitter_extrinsics`).

    Attributes:
        enabled: if False, :meth:`apply` returns the pose unchanged (as a copy).
        trans_std_m: std of the camera translation per axis, metres.
        rot_std_rad: std of each rotation-vector component, radians.
    """

    enabled: bool = True
    trans_std_m: float = 0.01
    rot_std_rad: float = 0.01

    def __post_init__(self) -> None:
        for name in ("trans_std_m", "rot_std_rad"):
            v = float(getattr(self, name))
            if not 0.0 <= v < np.inf:
                raise ValueError(f"{name} must be finite and >= 0, got {getattr(self, name)!r}")
            setattr(self, name, v)

    def apply(self, T_cam_world: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Perturb ``T_cam_world`` with this config's stds."""
        if not self.enabled:
            return _check_rigid(T_cam_world).copy()
        return jitter_extrinsics(T_cam_world, rng, self.trans_std_m, self.rot_std_rad)


def _check_rigid(T: np.ndarray, atol: float = 1e-6) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_cam_world must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("T_cam_world has non-finite entries")
    if not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0), atol=atol):
        raise ValueError(f"T_cam_world's last row must be [0, 0, 0, 1], got {T[3]}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) <= 0:
        raise ValueError("T_cam_world's rotation block is not a proper rotation")
    return T


def jitter_extrinsics(
    T_cam_world: np.ndarray,
    rng: np.random.Generator,
    trans_std_m: float = 0.01,
    rot_std_rad: float = 0.01,
) -> np.ndarray:
    """Return ``T_cam_world`` perturbed by a small random rigid motion of the camera.

    The perturbation ``D = [dR | dt]`` is expressed in the camera frame and applied as
    ``D @ T_cam_world``: the camera rotates about its optical centre by the rotation vector
    ``N(0, rot_std_rad^2 I_3)`` and shifts by ``N(0, trans_std_m^2 I_3)`` (metres). The
    result's rotation block is re-projected onto SO(3), so it is a valid rigid transform.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a np.random.Generator, got {type(rng).__name__}")
    if trans_std_m < 0 or rot_std_rad < 0:
        raise ValueError(
            f"stds must be >= 0, got trans_std_m={trans_std_m}, rot_std_rad={rot_std_rad}"
        )
    T = _check_rigid(T_cam_world)
    rotvec = rng.normal(0.0, rot_std_rad, 3) if rot_std_rad > 0 else np.zeros(3)
    dt = rng.normal(0.0, trans_std_m, 3) if trans_std_m > 0 else np.zeros(3)
    dR = Rotation.from_rotvec(rotvec).as_matrix()
    out = np.eye(4)
    out[:3, :3] = Rotation.from_matrix(dR @ T[:3, :3]).as_matrix()
    out[:3, 3] = dR @ T[:3, 3] + dt
    return out
