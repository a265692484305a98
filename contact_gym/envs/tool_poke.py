"""``ToolPoke-v0``: press the tip of a held stick onto a mark on the table; the grasp is uncertain.

Why this task
-------------
The robot holds a stick whose pose in the hand is not known: it sits tilted from the
gripper axis by an angle drawn from ``tilt_range``, in a random direction, so its tip is
several centimetres to one side of the point below the end effector. Proprioception tells
where the hand is, not where the tip is; the first touch of the table tells where the tip
is, *if* the policy can see where the stick touches. It is the task for which extrinsic
contact perception exists (im2contact's motivation: where a held object touches the
world), with nothing else to substitute for it: the mark itself is seen exactly.

Scene
-----
No clutter: the table and a flat target mark (visual only, no collision). The robot holds a
cylinder stick (``tool_radius``, length from ``tool_length_range``) and starts with the
end effector within ``start_offset_range`` (1 cm) of the point above the mark and the tip
``start_tip_clearance`` above the table.

Observation
-----------
The base ContactPanda keys plus ``obs["task"]`` (2,) float32: the mark's ``(x, y)`` in
the world frame, m. The stick's length and in-hand tilt are in ``info`` only.

Success, reward, termination
----------------------------
The *tip* is the lowest point of the stick's lower end (``info["tool_tip"]``). Success (and
termination) when, for ``hold_frames`` consecutive frames, the stick presses on the table
with at least ``min_force`` (summed normal force of its table contacts), the tip is within
``success_radius`` of the mark (x-y) and it moved at most ``hold_motion`` over those
frames: a steady press on the mark, which a sweep across the table does not make. Dense
reward:

``- dist_weight * |tip - mark|_xy - height_weight * tip_z - force_weight * max(0, F -
force_threshold) + success_bonus * success``

Episodes truncate after ``episode_seconds`` (6 s = 60 steps at 10 Hz by default).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np
from gymnasium import spaces

from contact_gym import control, robot, scene
from contact_gym.config_checks import check_ranges, check_values
from contact_gym.envs.contact_panda import EnvConfig
from contact_gym.envs.task import FrameTaskEnv

MARK_BODY = "poke_mark"


def default_env_config() -> EnvConfig:
    """Timing of ToolPoke-v0: 10 Hz, 6 s episodes, target box over the table."""
    return EnvConfig(
        episode_seconds=6.0,
        action_mode="frame",
        target_low=(0.25, -0.4, 0.0),
        target_high=(0.8, 0.4, 0.6),
    )


@dataclass
class ToolPokeConfig:
    """Task parameters of ToolPoke-v0 (metres, radians, kilograms, newtons).

    Attributes
    ----------
    tool_radius:
        Radius of the held cylinder stick, m.
    tool_length_range:
        Stick length, uniform, m.
    tool_mass, tool_friction:
        Stick mass (kg) and sliding friction.
    grasp_offset:
        Distance of the stick's upper end above the EE site along the stick, m.
    tilt_range:
        In-hand tilt of the stick from the gripper's z axis, uniform, rad; the tilt's
        direction (azimuth) is uniform. The tip (the lowest point of the lower rim) lies
        ``(length - grasp_offset) * sin(tilt) - tool_radius * cos(tilt)`` to the side of
        the point below the EE: 2.4 to 7.4 cm with the defaults, always beyond
        ``success_radius``.
    mark_region_low, mark_region_high:
        x-y box of the mark's position, m.
    start_offset_range:
        x-y distance of the start EE from the mark, uniform in a random direction, m. Small,
        so that the tip starts ``tilt_range``'s offset away from the mark: with a wide range
        the tip would start over the mark by chance, and a blind policy that presses
        straight down would succeed that often.
    start_tip_clearance:
        Height of the tip above the table at the start, uniform, m.
    success_radius:
        x-y distance of the tip from the mark that counts, m.
    min_force:
        The stick must press the table with at least this summed normal force, N.
    hold_frames:
        Consecutive frames the press must last on the mark, >= 1.
    hold_motion:
        The tip may move at most this far (x-y) over the held frames, m.
    dist_weight, height_weight, force_weight, success_bonus:
        Reward weights (per m, per m, per N, once).
    force_threshold:
        Contact force above which the force penalty starts, N.
    mark_radius:
        Radius of the (visual) mark, m.
    """

    tool_radius: float = 0.008
    tool_length_range: tuple[float, float] = (0.15, 0.19)
    tool_mass: float = 0.1
    tool_friction: float = 0.6
    grasp_offset: float = 0.02
    tilt_range: tuple[float, float] = (0.25, 0.5)
    mark_region_low: tuple[float, float] = (0.45, -0.15)
    mark_region_high: tuple[float, float] = (0.6, 0.15)
    start_offset_range: tuple[float, float] = (0.0, 0.01)
    start_tip_clearance: tuple[float, float] = (0.03, 0.08)
    success_radius: float = 0.02
    min_force: float = 1.0
    hold_frames: int = 3
    hold_motion: float = 0.01
    dist_weight: float = 10.0
    height_weight: float = 5.0
    force_weight: float = 0.02
    force_threshold: float = 20.0
    success_bonus: float = 10.0
    mark_radius: float = 0.02

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=("tool_mass", "tool_friction", "mark_radius", "success_radius"),
            at_least_zero=(
                "hold_motion",
                "min_force",
                "dist_weight",
                "height_weight",
                "force_weight",
                "force_threshold",
                "success_bonus",
            ),
        )
        check_ranges(
            self,
            (
                "tool_length_range",
                "tilt_range",
                "start_offset_range",
                "start_tip_clearance",
            ),
        )
        if self.tool_radius <= 0 or self.tool_length_range[0] <= self.grasp_offset:
            raise ValueError("ToolPokeConfig: the stick must be longer than grasp_offset")
        if not (0.0 <= self.tilt_range[0] and self.tilt_range[1] < np.pi / 2):
            raise ValueError("ToolPokeConfig.tilt_range must lie in [0, pi/2)")
        if self.hold_frames < 1:
            raise ValueError(
                f"ToolPokeConfig.hold_frames must be at least 1, got {self.hold_frames}"
            )


class ToolPokeEnv(FrameTaskEnv):
    """Press the tip of a held, uncertainly grasped stick onto a mark (see the module docstring).

    Parameters
    ----------
    task_config:
        :class:`ToolPokeConfig`.
    env_config:
        Defaults to :func:`default_env_config`; must use ``action_mode="frame"``.
    impedance_config:
        Defaults to the base gains with ``stiffness_rot=task.DEFAULT_STIFFNESS_ROT``.
    max_frame_displacement:
        Action bound per axis and frame, m.
    **kwargs:
        Passed on to :class:`ContactPandaEnv` (``width``, ``height``, ``obs_keys``, ...).
    """

    def __init__(
        self,
        task_config: ToolPokeConfig | None = None,
        env_config: EnvConfig | None = None,
        impedance_config: control.ImpedanceConfig | None = None,
        scene_config: scene.SceneConfig | None = None,
        max_frame_displacement: float = 0.02,
        **kwargs,
    ):
        self.task_cfg = task_config or ToolPokeConfig()
        cfg = self.task_cfg
        self.mark = 0.5 * (np.asarray(cfg.mark_region_low) + np.asarray(cfg.mark_region_high))
        self.tool_length = float(np.mean(cfg.tool_length_range))
        self.tilt = float(np.mean(cfg.tilt_range))
        self.tilt_azimuth = 0.0
        self._held: deque[tuple[bool, np.ndarray]] = deque(maxlen=cfg.hold_frames)
        super().__init__(
            env_config or default_env_config(),
            impedance_config,
            scene_config,
            max_frame_displacement,
            **kwargs,
        )

    # ------------------------------------------------------------------ sampling
    def _tool(self) -> scene.ObjectSample:
        """The stick in the EE frame: upper end ``grasp_offset`` above the site, tilted."""
        cfg = self.task_cfg
        c, s = np.cos(self.tilt_azimuth), np.sin(self.tilt_azimuth)
        axis = np.array([-s, c, 0.0])  # horizontal rotation axis: tilts the stick toward (c, s)
        quat = np.zeros(4)
        mujoco.mju_axisAngle2Quat(quat, axis, self.tilt)
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat)
        along = rot.reshape(3, 3)[:, 2]  # the stick's axis in the EE frame (z: out of the hand)
        pos = along * (self.tool_length / 2.0 - cfg.grasp_offset)
        return scene.ObjectSample(
            "cylinder",
            np.array([2.0 * cfg.tool_radius, self.tool_length]),
            cfg.tool_mass,
            cfg.tool_friction,
            pos,
            quat,
            np.array([0.85, 0.75, 0.2, 1.0]),
        )

    def _tip_drop(self) -> float:
        """Height of the EE site above the tip when the hand points straight down, m."""
        cfg = self.task_cfg
        reach = self.tool_length - cfg.grasp_offset
        return float(reach * np.cos(self.tilt) + cfg.tool_radius * np.sin(self.tilt))

    # ------------------------------------------------------------------ hooks
    def _add_episode_fixtures(self, spec: mujoco.MjSpec) -> None:
        body = spec.worldbody.add_body(name=MARK_BODY, pos=[self.mark[0], self.mark[1], 0.0])
        body.add_geom(
            name="poke_mark_disc",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[self.task_cfg.mark_radius, 0.0005, 0.0],
            pos=[0.0, 0.0, 0.0005],
            rgba=[0.9, 0.1, 0.1, 1.0],
            contype=0,
            conaffinity=0,
            group=robot.GROUP_FIXTURES,
        )

    def _fixture_bodies(self) -> set[int]:
        return {int(self.model.body(MARK_BODY).id)}

    def _task_observation_space(self) -> dict[str, spaces.Space]:
        return {"task": spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)}

    def _task_observation(self) -> dict[str, np.ndarray]:
        return {"task": self.mark.astype(np.float32)}

    def _episode_reset(self, rng: np.random.Generator) -> None:
        cfg = self.task_cfg
        for _ in range(max(1, self.cfg.settle_retries)):
            self.mark = rng.uniform(cfg.mark_region_low, cfg.mark_region_high)
            self.tool_length = float(rng.uniform(*cfg.tool_length_range))
            self.tilt = float(rng.uniform(*cfg.tilt_range))
            self.tilt_azimuth = float(rng.uniform(-np.pi, np.pi))
            r = rng.uniform(*cfg.start_offset_range)
            a = rng.uniform(-np.pi, np.pi)
            xy = self.mark + r * np.array([np.cos(a), np.sin(a)])
            z = self._tip_drop() + rng.uniform(*cfg.start_tip_clearance)
            self._build(scene.SceneSample(objects=[], held=self._tool()))
            if self._place_robot(np.array([xy[0], xy[1], z])) and self._settle():
                break
        else:
            raise RuntimeError("could not settle the ToolPoke scene")
        self._held.clear()

    # ------------------------------------------------------------------ task state
    def tool_tip(self) -> np.ndarray:
        """World position of the lowest point of the stick's lower end, m."""
        g = self.info_ids.held_geom
        axis = self.data.geom_xmat[g].reshape(3, 3)[:, 2]
        centre = self.data.geom_xpos[g] + axis * self.tool_length / 2.0
        if axis[2] > 0:  # the geom's +z end is the upper one: use the other end
            centre = self.data.geom_xpos[g] - axis * self.tool_length / 2.0
        down = np.array([0.0, 0.0, -1.0])
        radial = down - np.dot(down, axis) * axis  # the rim's lowest direction
        n = np.linalg.norm(radial)
        return centre + (self.task_cfg.tool_radius * radial / n if n > 1e-9 else 0.0)

    PRIVILEGED_FIELDS = (
        "mark_dx",  # the mark minus the stick's tip, world frame, m
        "mark_dy",
        "tip_z",  # the tip's world z (the table top is at 0), m
        "tool_length",  # m
        "tool_tilt",  # rad, the stick's tilt in the hand
        "tool_tilt_azimuth",  # rad
        "frames_held",  # consecutive frames pressing on the mark so far
    )

    def privileged_state(self) -> np.ndarray:
        """Where the mark is from the stick's tip and how the stick sits in the hand
        (``PRIVILEGED_FIELDS``; units there)."""
        tip = self.tool_tip()
        held = 0
        for pressing, _ in reversed(self._held):
            if not pressing:
                break
            held += 1
        return np.array(
            [*(self.mark - tip[:2]), tip[2], self.tool_length, self.tilt, self.tilt_azimuth, held]
        )

    def _task_reward(self, info: dict) -> tuple[float, bool]:
        cfg = self.task_cfg
        tip = self.tool_tip()
        contacts = info["contacts"]
        force = contacts.total_normal_force
        table_force = float(contacts.force_normal[contacts.partner_kind == "table"].sum())
        dist = float(np.linalg.norm(tip[:2] - self.mark))
        pressing = table_force >= cfg.min_force and dist <= cfg.success_radius
        self._held.append((pressing, tip[:2].copy()))
        success = (
            len(self._held) == cfg.hold_frames
            and all(p for p, _ in self._held)
            and float(np.linalg.norm(self._held[-1][1] - self._held[0][1])) <= cfg.hold_motion
        )
        reward = (
            -cfg.dist_weight * dist
            - cfg.height_weight * max(0.0, float(tip[2]))
            - cfg.force_weight * max(0.0, force - cfg.force_threshold)
            + cfg.success_bonus * float(success)
        )
        info.update(
            is_success=bool(success),
            mark=self.mark.copy(),
            tool_tip=tip,
            tip_mark_distance=dist,
            table_force=table_force,
            contact_force=force,
            tool_length=self.tool_length,
            tool_tilt=self.tilt,
            tool_tilt_azimuth=self.tilt_azimuth,
        )
        return float(reward), bool(success)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)  # _episode_reset cleared _held
        self._task_reward(info)
        self._held.clear()  # the reset frame does not count toward a hold
        return obs, info
