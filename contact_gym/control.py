"""Cartesian impedance control of the Panda and mink inverse kinematics.

The impedance law ``F = K (x_d - x) - D xdot`` (translation) and ``M = K_r theta - D_r w``
(orientation, axis-angle error) is realized by six MuJoCo actuators with *site
transmission*: each applies a force (or moment) at the EE site along one axis of the
target frame, mapped to joint torques through the site Jacobian (``tau = J^T F``). MuJoCo
evaluates it at every physics step in C with implicit damping, which is both faster and
more stable than a Python torque loop (a Python controller at every 2 ms step costs more
than the physics). The target frame is a mocap body moved at the control rate.

On top, at every control tick (50 Hz), Python adds the Coriolis/centrifugal part of
``qfrc_bias`` (gravity is compensated per physics step by MuJoCo's ``gravcomp``) and a
nullspace posture torque ``(I - J^T J^{+T}) K_n (q_0 - q)``. The total actuator torque per
joint is clamped to the real Panda's limits by ``actuatorfrcrange`` (see ``robot.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from contact_gym import robot
from contact_gym.config_checks import check_values
from contact_gym.scene import TARGET_SITE

IMPEDANCE_ACTUATORS = tuple(f"impedance_{a}" for a in ("x", "y", "z", "rx", "ry", "rz"))

#: EE orientation used as the constant desired orientation: gripper pointing down (EE z =
#: -world z), EE x along world x. Quaternion (w, x, y, z).
DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])


@dataclass
class ImpedanceConfig:
    """Gains of the Cartesian impedance controller.

    Attributes
    ----------
    stiffness_pos:
        Translational stiffness, N/m (low, so contacts are compliant).
    stiffness_rot:
        Rotational stiffness, N m/rad (very low, so the held object rotates in contact,
        as in Appendix A).
    damping_ratio:
        Damping as a fraction of critical, from MuJoCo's reflected inertia per axis.
    max_force:
        Limit of the impedance force per axis, N.
    max_torque:
        Limit of the impedance moment per axis, N m.
    nullspace_stiffness:
        Joint-space stiffness of the nullspace posture task, N m/rad.
    """

    stiffness_pos: float = 400.0
    stiffness_rot: float = 3.0
    damping_ratio: float = 1.0
    max_force: float = 60.0
    max_torque: float = 6.0
    nullspace_stiffness: float = 5.0

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=("stiffness_pos", "stiffness_rot", "max_force", "max_torque"),
            at_least_zero=("damping_ratio", "nullspace_stiffness"),
        )


def add_impedance_actuators(spec: mujoco.MjSpec, cfg: ImpedanceConfig) -> None:
    """Six site-transmission actuators pulling the EE site onto the target site."""
    for i, name in enumerate(IMPEDANCE_ACTUATORS):
        act = spec.add_actuator(name=name, target=robot.EE_SITE)
        act.trntype = mujoco.mjtTrn.mjTRN_SITE
        act.refsite = TARGET_SITE
        gear = np.zeros(6)
        gear[i] = 1.0
        act.gear = gear
        rotational = i >= 3
        kp = cfg.stiffness_rot if rotational else cfg.stiffness_pos
        act.set_to_position(kp=kp, dampratio=cfg.damping_ratio)
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        limit = cfg.max_torque if rotational else cfg.max_force
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-limit, limit]


def _as_slice(idx: np.ndarray) -> slice | np.ndarray:
    idx = np.asarray(idx)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


class ImpedanceController:
    """Per-tick part of the controller (Coriolis and nullspace torques, target update)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        index: robot.RobotIndex,
        target_mocap: int,
        cfg: ImpedanceConfig,
        posture: np.ndarray | None = None,
    ):
        self.model, self.index, self.cfg = model, index, cfg
        self.target_mocap = target_mocap
        self.posture = robot.HOME_QPOS.copy() if posture is None else np.asarray(posture, float)
        # Work arrays, reused every tick: at 50 Hz allocating them costs more than the maths.
        self._jac_full = np.zeros((6, model.nv))  # rows 0-2 positional, 3-5 rotational
        n = len(index.dof)
        self._jac = np.zeros((6, n))
        self._jjt = np.zeros((6, 6))
        self._damping = 1e-4 * np.eye(6)
        self._jjt_inv_jp = np.zeros(6)
        self._jp = np.zeros(6)
        self._coriolis = np.zeros(n)
        self._posture_torque = np.zeros(n)
        self._tau = np.zeros(n)
        # Contiguous index ranges as slices: cheaper than fancy indexing at 50 Hz.
        self._dof = _as_slice(index.dof)
        self._qpos = _as_slice(index.qpos)
        self._torque_ctrl = _as_slice(index.torque_actuators)

    def set_target(self, data: mujoco.MjData, pos: np.ndarray, quat: np.ndarray | None = None):
        data.mocap_pos[self.target_mocap] = pos
        if quat is not None:
            data.mocap_quat[self.target_mocap] = quat

    def target_pos(self, data: mujoco.MjData) -> np.ndarray:
        return data.mocap_pos[self.target_mocap].copy()

    def tick(self, data: mujoco.MjData) -> None:
        """Update the joint torques that MuJoCo's actuators do not compute themselves."""
        dof, jac, full = self._dof, self._jac, self._jac_full
        coriolis = np.subtract(data.qfrc_bias[dof], data.qfrc_gravcomp[dof], out=self._coriolis)
        mujoco.mj_jacSite(self.model, data, full[:3], full[3:], self.index.ee_site)
        jac[:] = full[:, dof]
        # Nullspace projector (I - J^T J^{+T}) with a damped pseudo-inverse J^+. MuJoCo's
        # Cholesky on the 6x6 system: a third of np.linalg.solve's per-call cost at 50 Hz.
        jjt = self._jjt
        mujoco.mju_mulMatMatT(jjt, jac, jac)
        jjt += self._damping
        mujoco.mju_cholFactor(jjt, 0.0)
        posture_torque = np.subtract(self.posture, data.qpos[self._qpos], out=self._posture_torque)
        posture_torque *= self.cfg.nullspace_stiffness
        mujoco.mju_cholSolve(self._jjt_inv_jp, jjt, np.matmul(jac, posture_torque, out=self._jp))
        tau_null = np.subtract(
            posture_torque, np.matmul(jac.T, self._jjt_inv_jp, out=self._tau), out=self._tau
        )
        data.ctrl[self._torque_ctrl] = coriolis + tau_null


@dataclass
class IKConfig:
    """mink inverse kinematics used to reach a start pose at reset.

    Attributes
    ----------
    max_iters:
        Iteration cap of the differential IK loop.
    dt:
        Integration step of each iteration, s.
    pos_tol, rot_tol:
        Convergence tolerances, m and rad.
    posture_cost:
        Weight of the posture regularizer towards the home posture.
    solver:
        QP solver name passed to ``mink.solve_ik``.
    """

    max_iters: int = 200
    dt: float = 0.05
    pos_tol: float = 5e-4
    rot_tol: float = 2e-3
    posture_cost: float = 1e-2
    solver: str = "daqp"

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=("max_iters", "dt", "pos_tol", "rot_tol"),
            at_least_zero=("posture_cost",),
        )


class PandaIK:
    """Solve for arm joint angles that put the EE site at a world pose (robot-only model)."""

    def __init__(self, robot_model: mujoco.MjModel, cfg: IKConfig | None = None):
        self.cfg = cfg or IKConfig()
        self.model = robot_model
        self.configuration = mink.Configuration(robot_model)
        self.frame_task = mink.FrameTask(
            robot.EE_SITE, "site", position_cost=1.0, orientation_cost=1.0, lm_damping=1e-6
        )
        self.posture_task = mink.PostureTask(robot_model, cost=self.cfg.posture_cost)
        self.limits = [mink.ConfigurationLimit(robot_model)]
        index = robot.RobotIndex.from_model(robot_model)
        self.qpos_idx = index.qpos
        self.q_home = robot_model.qpos0.copy()
        self.q_home[self.qpos_idx] = robot.HOME_QPOS

    def solve(
        self, pos: np.ndarray, quat: np.ndarray = DOWN_QUAT, q_init: np.ndarray | None = None
    ) -> tuple[np.ndarray, float, float]:
        """Returns ``(q_arm, pos_err_m, rot_err_rad)``."""
        q0 = self.q_home.copy() if q_init is None else q_init
        self.configuration.update(q0)
        self.posture_task.set_target(self.q_home)
        target = mink.SE3.from_rotation_and_translation(mink.SO3(np.asarray(quat, float)), pos)
        self.frame_task.set_target(target)
        tasks = [self.frame_task, self.posture_task]
        pos_err = rot_err = np.inf
        for _ in range(self.cfg.max_iters):
            err = self.frame_task.compute_error(self.configuration)
            pos_err, rot_err = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
            if pos_err < self.cfg.pos_tol and rot_err < self.cfg.rot_tol:
                break
            vel = mink.solve_ik(
                self.configuration, tasks, self.cfg.dt, self.cfg.solver, 1e-3, limits=self.limits
            )
            self.configuration.integrate_inplace(vel, self.cfg.dt)
        return self.configuration.q[self.qpos_idx].copy(), pos_err, rot_err
