"""``ToolPush-v0``: push a box or cylinder on the table to a goal with a held stick.

Scene
-----
No clutter: one free object (a box or an upright cylinder, partner kind ``"object"``) rests
on the table; a flat goal marker (visual only, no collision) lies on the table. The robot
holds a stick (a thin box of ``tool_size``, gripper pointing down) whose tip hangs
``tool_size[2] - grasp_offset`` below the EE site, and starts with the tip above the
object's top, away from it.

Observation
-----------
The base ContactPanda keys plus ``obs["task"]`` (4,) float32:
``[goal_x, goal_y, object_x, object_y]`` where the object position is a tracker's
estimate with fresh Gaussian noise (``object_noise_std``) every frame.

Success, reward, termination
----------------------------
Success (and termination) when the object's centre is within ``success_tolerance`` of the
goal (x-y). Dense reward:

``- object_weight * |object - goal| - tool_weight * max(0, |tip - object| - reach)
- force_weight * max(0, F - force_threshold) + success_bonus * success``

with distances in the x-y plane and ``F`` the summed normal force of the stick's contacts.
Episodes truncate after ``episode_seconds`` (15 s by default).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from gymnasium import spaces

from contact_gym import control, robot, scene
from contact_gym.config_checks import check_ranges, check_values
from contact_gym.envs.contact_panda import EnvConfig
from contact_gym.envs.task import FrameTaskEnv

GOAL_BODY = "push_goal"


def default_env_config() -> EnvConfig:
    """Timing of ToolPush-v0: 10 Hz, 15 s episodes, target box over the table."""
    return EnvConfig(
        episode_seconds=15.0,
        action_mode="frame",
        target_low=(0.2, -0.45, 0.02),
        target_high=(0.85, 0.45, 0.7),
    )


@dataclass
class ToolPushConfig:
    """Task parameters of ToolPush-v0 (metres, kilograms, newtons).

    Attributes
    ----------
    tool_size:
        Held stick full extents (x, y, length along the EE z axis), m.
    tool_mass, tool_friction:
        Stick mass (kg) and sliding friction.
    grasp_offset:
        Height of the stick's top end above the EE site, m.
    object_shapes:
        Shapes of the pushed object, equal probability: ``"box"`` and/or ``"cylinder"``.
    object_width_range:
        Box side lengths (x and y, each) or cylinder diameter, uniform, m.
    object_height_range:
        Object height, uniform, m.
    object_mass_range, object_friction_range:
        Object mass (kg) and sliding friction, uniform. (MuJoCo uses the larger of the
        object's and the table's friction.)
    object_region_low, object_region_high:
        x-y box of the object's start position, m.
    goal_distance_range:
        Distance of the goal from the object's start, uniform, m.
    goal_region_low, goal_region_high:
        x-y box the goal must lie in (resampled directions until it does), m.
    start_tip_clearance:
        Range of the tool tip's start height above the object's top, m.
    start_distance_range:
        x-y distance of the start EE from the object, uniform, m.
    object_noise_std:
        Per-frame noise of the object position estimate in ``obs["task"]``, m.
    success_tolerance:
        x-y distance of object to goal that counts as success, m.
    object_weight, tool_weight, force_weight, success_bonus:
        Reward weights (per m, per m, per N, once).
    reach:
        Tool-object distance below which the reaching term is zero, m.
    force_threshold:
        Contact force above which the force penalty starts, N.
    goal_radius:
        Radius of the (visual) goal marker, m.
    """

    tool_size: tuple[float, float, float] = (0.02, 0.02, 0.16)
    tool_mass: float = 0.1
    tool_friction: float = 0.5
    grasp_offset: float = 0.02
    object_shapes: tuple[str, ...] = ("box", "cylinder")
    object_width_range: tuple[float, float] = (0.05, 0.08)
    object_height_range: tuple[float, float] = (0.04, 0.07)
    object_mass_range: tuple[float, float] = (0.2, 0.5)
    object_friction_range: tuple[float, float] = (0.3, 0.6)
    object_region_low: tuple[float, float] = (0.45, -0.15)
    object_region_high: tuple[float, float] = (0.6, 0.15)
    goal_distance_range: tuple[float, float] = (0.1, 0.2)
    goal_region_low: tuple[float, float] = (0.35, -0.3)
    goal_region_high: tuple[float, float] = (0.7, 0.3)
    start_tip_clearance: tuple[float, float] = (0.03, 0.08)
    start_distance_range: tuple[float, float] = (0.1, 0.2)
    object_noise_std: float = 0.002
    success_tolerance: float = 0.03
    object_weight: float = 10.0
    tool_weight: float = 2.0
    reach: float = 0.06
    force_weight: float = 0.02
    force_threshold: float = 20.0
    success_bonus: float = 10.0
    goal_radius: float = 0.03

    def __post_init__(self) -> None:
        check_values(
            self,
            positive=(
                "tool_size",
                "tool_mass",
                "tool_friction",
                "object_width_range",
                "object_height_range",
                "object_mass_range",
                "object_friction_range",
                "reach",
                "goal_radius",
                "success_tolerance",
            ),
            at_least_zero=(
                "object_noise_std",
                "object_weight",
                "tool_weight",
                "force_weight",
                "force_threshold",
                "success_bonus",
            ),
        )
        check_ranges(
            self,
            (
                "object_width_range",
                "object_height_range",
                "object_mass_range",
                "object_friction_range",
                "goal_distance_range",
                "start_tip_clearance",
                "start_distance_range",
            ),
        )
        for shape in self.object_shapes:
            if shape not in ("box", "cylinder"):
                raise ValueError(f"ToolPushConfig.object_shapes: unknown shape {shape!r}")
        if not self.object_shapes:
            raise ValueError("ToolPushConfig.object_shapes must not be empty")


class ToolPushEnv(FrameTaskEnv):
    """Push an object to a goal with a held stick (see the module docstring).

    Parameters
    ----------
    task_config:
        :class:`ToolPushConfig`.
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
        task_config: ToolPushConfig | None = None,
        env_config: EnvConfig | None = None,
        impedance_config: control.ImpedanceConfig | None = None,
        scene_config: scene.SceneConfig | None = None,
        max_frame_displacement: float = 0.02,
        **kwargs,
    ):
        self.task_cfg = task_config or ToolPushConfig()
        cfg = self.task_cfg
        self.goal = 0.5 * (np.asarray(cfg.goal_region_low) + np.asarray(cfg.goal_region_high))
        self._object_sample = self._make_object(None)
        self._start_pos = np.array([0.4, 0.0, 0.3])
        self._estimate = np.zeros(2)
        self._noise_rng = np.random.default_rng(0)
        super().__init__(
            env_config or default_env_config(),
            impedance_config,
            scene_config,
            max_frame_displacement,
            **kwargs,
        )

    # ------------------------------------------------------------------ sampling
    @property
    def tool_length(self) -> float:
        """Distance from the EE site down to the stick's tip, m."""
        return float(self.task_cfg.tool_size[2] - self.task_cfg.grasp_offset)

    def _make_object(self, rng: np.random.Generator | None) -> scene.ObjectSample:
        cfg = self.task_cfg

        def draw(lo_hi):
            return float(rng.uniform(*lo_hi)) if rng is not None else 0.5 * sum(lo_hi)

        shape = (
            cfg.object_shapes[int(rng.integers(len(cfg.object_shapes)))]
            if rng is not None
            else "box"
        )
        height = draw(cfg.object_height_range)
        if shape == "box":
            size = np.array([draw(cfg.object_width_range), draw(cfg.object_width_range), height])
        else:
            size = np.array([draw(cfg.object_width_range), height])
        mass, friction = draw(cfg.object_mass_range), draw(cfg.object_friction_range)
        if rng is not None:
            xy = rng.uniform(cfg.object_region_low, cfg.object_region_high)
            yaw = rng.uniform(-np.pi, np.pi)
            rgba = np.concatenate([rng.uniform(0.15, 0.9, size=3), [1.0]])
        else:
            xy = 0.5 * (np.asarray(cfg.object_region_low) + np.asarray(cfg.object_region_high))
            yaw, rgba = 0.0, np.array([0.2, 0.5, 0.8, 1.0])
        pos = np.array([xy[0], xy[1], height / 2.0 + 1e-3])
        quat = np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])
        return scene.ObjectSample(shape, size, mass, friction, pos, quat, rgba)

    def _sample_goal(self, obj_xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        cfg = self.task_cfg
        low, high = np.asarray(cfg.goal_region_low), np.asarray(cfg.goal_region_high)
        goal = np.clip(obj_xy, low, high)
        for _ in range(100):
            r = rng.uniform(*cfg.goal_distance_range)
            a = rng.uniform(-np.pi, np.pi)
            cand = obj_xy + r * np.array([np.cos(a), np.sin(a)])
            if np.all(cand >= low) and np.all(cand <= high):
                return cand
        return goal

    def _tool(self) -> scene.ObjectSample:
        cfg = self.task_cfg
        size = np.asarray(cfg.tool_size, dtype=float)
        return scene.ObjectSample(
            "box",
            size,
            cfg.tool_mass,
            cfg.tool_friction,
            np.array([0.0, 0.0, size[2] / 2.0 - cfg.grasp_offset]),
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.array([0.85, 0.75, 0.2, 1.0]),
        )

    # ------------------------------------------------------------------ hooks
    def _add_episode_fixtures(self, spec: mujoco.MjSpec) -> None:
        body = spec.worldbody.add_body(name=GOAL_BODY, pos=[self.goal[0], self.goal[1], 0.0])
        body.add_geom(
            name="push_goal_marker",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[self.task_cfg.goal_radius, 0.0005, 0.0],
            pos=[0.0, 0.0, 0.0005],
            rgba=[0.1, 0.8, 0.2, 1.0],
            contype=0,
            conaffinity=0,
            group=robot.GROUP_FIXTURES,
        )

    def _fixture_bodies(self) -> set[int]:
        return {int(self.model.body(GOAL_BODY).id)}

    def _task_observation_space(self) -> dict[str, spaces.Space]:
        return {"task": spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)}

    def _task_observation(self) -> dict[str, np.ndarray]:
        # A fresh tracker estimate of the object's position every frame.
        noise = self._noise_rng.normal(size=2) * self.task_cfg.object_noise_std
        self._estimate = self.object_pos()[:2] + noise
        return {"task": np.concatenate([self.goal, self._estimate]).astype(np.float32)}

    def _episode_reset(self, rng: np.random.Generator) -> None:
        cfg = self.task_cfg
        for _ in range(max(1, self.cfg.settle_retries)):
            obj = self._make_object(rng)
            self._object_sample = obj
            self.goal = self._sample_goal(obj.pos[:2], rng)
            r = rng.uniform(*cfg.start_distance_range)
            a = rng.uniform(-np.pi, np.pi)
            start_xy = obj.pos[:2] + r * np.array([np.cos(a), np.sin(a)])
            start_xy = np.clip(start_xy, [0.35, -0.3], [0.7, 0.3])
            top = obj.size[-1]
            z = top + rng.uniform(*cfg.start_tip_clearance) + self.tool_length
            self._start_pos = np.array([start_xy[0], start_xy[1], z])
            self._build(scene.SceneSample(objects=[obj], held=self._tool()))
            if self._place_robot(self._start_pos) and self._settle():
                break
        else:
            raise RuntimeError("could not settle the ToolPush scene")
        self._noise_rng = np.random.default_rng(rng.integers(2**63))

    # ------------------------------------------------------------------ task state
    def object_pos(self) -> np.ndarray:
        return self.data.xpos[int(self.info_ids.object_bodies[0])].copy()

    def tool_tip(self) -> np.ndarray:
        """World position of the centre of the stick's lower end, m."""
        g = self.info_ids.held_geom
        axis = self.data.geom_xmat[g].reshape(3, 3)[:, 2]
        return self.data.geom_xpos[g] + axis * self.task_cfg.tool_size[2] / 2.0

    PRIVILEGED_FIELDS = (
        "goal_dx",  # the goal minus the object's centre, world frame, m
        "goal_dy",
        "object_dx",  # the object's centre minus the tool's tip, world frame, m
        "object_dy",
        "object_dz",
    )

    def privileged_state(self) -> np.ndarray:
        """Where the goal is from the object and the object from the tool's tip
        (``PRIVILEGED_FIELDS``; units there)."""
        obj = self.object_pos()
        return np.array([*(self.goal - obj[:2]), *(obj - self.tool_tip())])

    def _task_reward(self, info: dict) -> tuple[float, bool]:
        cfg = self.task_cfg
        obj = self.object_pos()
        tip = self.tool_tip()
        dist = float(np.linalg.norm(obj[:2] - self.goal))
        tool_dist = float(np.linalg.norm(tip[:2] - obj[:2]))
        contacts = info["contacts"]
        force = contacts.total_normal_force
        success = dist <= cfg.success_tolerance
        reward = (
            -cfg.object_weight * dist
            - cfg.tool_weight * max(0.0, tool_dist - cfg.reach)
            - cfg.force_weight * max(0.0, force - cfg.force_threshold)
            + cfg.success_bonus * float(success)
        )
        info.update(
            is_success=bool(success),
            object_pos=obj,
            goal=self.goal.copy(),
            object_goal_distance=dist,
            tool_tip=tip,
            contact_force=force,
        )
        return float(reward), bool(success)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self._task_reward(info)
        return obs, info
