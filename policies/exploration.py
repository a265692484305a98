"""Ornstein-Uhlenbeck exploration of im2contact Appendix A.

The desired EE position follows ``dx = theta (mu(x) - x) dt + sigma dW`` at 50 Hz, with
independent x-y and z processes:

* x, y: theta = 20, sigma = 0.2; the drift is active only outside a polar rectangle around
  the robot (radius 0.35-0.7 m, angle +-2.2 rad): each of its four half-spaces pulls the
  target back to its boundary when the target leaves it. Inside, the x-y target is a
  Wiener process.
* z: theta = 1, sigma = 0.05, drifting to a fixed height above the table. The paper says
  0.2 m without naming its EE frame; our EE is the TCP between the finger pads, 0.119 m
  below the flange, and we default to 0.1 m (TCP), i.e. ~0.22 m at the flange. Measured
  over 3 episodes (450 frames, seeds 0-2): TCP at 0.2 m gave contact in 10% of frames,
  at 0.1 m in 31%.

The policy emits *displacements* of the desired position, so it plugs into any
ContactPanda env: in ``action_mode="tick"`` it returns one 50 Hz displacement per control
tick of the frame (exactly the paper's process); in ``action_mode="frame"`` it returns their
sum over the frame (the env then spreads it evenly over the ticks).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from contact_gym.config_checks import check_ranges, check_values


@dataclass
class OUConfig:
    """Parameters of the exploration process (SI units; angles in rad).

    Attributes
    ----------
    rate_hz:
        Rate at which desired positions are sampled, Hz.
    theta_xy, sigma_xy:
        Gain (1/s) and noise scale (m/sqrt(s)) of the x-y process.
    radius_range:
        Radial bounds of the polar rectangle, m.
    angle_range:
        Angular bounds of the polar rectangle, rad.
    theta_z, sigma_z:
        Gain (1/s) and noise scale (m/sqrt(s)) of the z process.
    z_mean:
        Height of the EE (TCP) that the z process drifts to, m above the table (table
        top = world z 0); see the module docstring for why 0.1 m.
    """

    rate_hz: float = 50.0
    theta_xy: float = 20.0
    sigma_xy: float = 0.2
    radius_range: tuple[float, float] = (0.35, 0.7)
    angle_range: tuple[float, float] = (-2.2, 2.2)
    theta_z: float = 1.0
    sigma_z: float = 0.05
    z_mean: float = 0.1

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=("rate_hz",),
            at_least_zero=("theta_xy", "sigma_xy", "theta_z", "sigma_z"),
        )
        check_ranges(self, ("radius_range", "angle_range"))


def polar_drift_target(xy: np.ndarray, cfg: OUConfig) -> np.ndarray:
    """Closest point of the polar rectangle to ``xy`` (``xy`` itself when inside)."""
    r = float(np.hypot(xy[0], xy[1]))
    a = float(np.arctan2(xy[1], xy[0]))
    r_c = float(np.clip(r, *cfg.radius_range))
    a_c = float(np.clip(a, *cfg.angle_range))
    if r_c == r and a_c == a:
        return np.asarray(xy, dtype=float).copy()
    return np.array([r_c * np.cos(a_c), r_c * np.sin(a_c)])


class OUExplorationPolicy:
    """Seeded OU exploration; call :meth:`reset` with the EE position at episode start."""

    def __init__(self, cfg: OUConfig | None = None, seed: int | None = None):
        self.cfg = cfg or OUConfig()
        self.rng = np.random.default_rng(seed)
        self.desired: np.ndarray | None = None

    def reset(self, ee_pos: np.ndarray, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.desired = np.asarray(ee_pos, dtype=float).copy()

    def tick(self) -> np.ndarray:
        """Advance one 1/rate_hz step; returns the displacement of the desired position (m)."""
        if self.desired is None:
            raise RuntimeError("call reset(ee_pos) before tick()")
        cfg, dt = self.cfg, 1.0 / self.cfg.rate_hz
        x = self.desired
        mu_xy = polar_drift_target(x[:2], cfg)
        noise = self.rng.standard_normal(3) * np.sqrt(dt)
        dxy = cfg.theta_xy * (mu_xy - x[:2]) * dt + cfg.sigma_xy * noise[:2]
        dz = cfg.theta_z * (cfg.z_mean - x[2]) * dt + cfg.sigma_z * noise[2]
        delta = np.array([dxy[0], dxy[1], dz])
        self.desired = x + delta
        return delta

    def ticks(self, n: int) -> np.ndarray:
        """(n, 3) displacements for n consecutive ticks."""
        return np.stack([self.tick() for _ in range(n)])

    def act(self, env) -> np.ndarray:
        """Action for one frame of a ContactPanda env, in its action mode."""
        base = env.unwrapped
        deltas = self.ticks(base.ticks_per_frame)
        if base.cfg.action_mode == "tick":
            return deltas.astype(np.float32)
        return deltas.sum(axis=0).astype(np.float32)
