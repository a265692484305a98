"""``ContactPanda-v0``: a torque-controlled Panda holding a random object in random clutter.

Timing
------
Physics runs at 500 Hz (2 ms steps), the controller at ``control_hz`` (50 Hz: the target
of the Cartesian impedance controller moves, Coriolis and nullspace torques update) and the
camera at ``frame_hz`` (10 Hz). One ``env.step`` is one camera frame: 5 control ticks of 10
physics steps each, then one render.

Action
------
The desired displacement of the EE target, metres, world frame:

* ``action_mode="frame"`` (default): shape (3,), the displacement over the whole frame,
  spread evenly over its control ticks; clipped to +-``max_tick_displacement`` x ticks.
* ``action_mode="tick"``: shape (ticks_per_frame, 3), one displacement per 50 Hz control
  tick, as the exploration policy of Appendix A produces it; each clipped to
  +-``max_tick_displacement``.

The target then is clipped to the box ``target_low``/``target_high``. Its orientation stays
constant (gripper down), tracked with very low rotational stiffness so the held object can
rotate in contact. Actions with NaN/inf or of the wrong shape raise ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from contact_gym import camera as cam
from contact_gym import contacts as con
from contact_gym import control, robot, scene
from contact_gym.config_checks import check_values

OBS_KEYS = ("depth", "rgb", "proprio", "ee_pixel", "held_mask", "target_offset")
DEFAULT_OBS_KEYS = ("depth", "proprio", "ee_pixel")
#: Layout of ``obs["proprio"]``: 7 joint angles (rad), 7 joint velocities (rad/s),
#: EE position (m, world), EE orientation quaternion (w, x, y, z, world).
PROPRIO_SLICES = {
    "qpos": slice(0, 7),
    "qvel": slice(7, 14),
    "ee_pos": slice(14, 17),
    "ee_quat": slice(17, 21),
}
PROPRIO_DIM = 21
#: Finite bounds of the proprio Box (far outside what the arm reaches: rad, rad/s, m).
PROPRIO_BOUND = 1e3
#: The warnings MuJoCo raises when it resets mjData after an instability (consecutive ids).
_INSTABILITY_WARNINGS = slice(
    int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADCTRL) + 1
)


@dataclass
class EnvConfig:
    """Timing, action and labelling parameters of ContactPanda environments.

    Attributes
    ----------
    frame_hz:
        Camera (and ``env.step``) rate, Hz.
    control_hz:
        Controller rate, Hz; must divide the physics rate and be a multiple of frame_hz.
    episode_seconds:
        Episode length, s; the episode ends by truncation after
        ``episode_seconds * frame_hz`` steps.
    action_mode:
        ``"frame"`` or ``"tick"`` (see the module docstring).
    max_tick_displacement:
        Largest EE target displacement per control tick, m (2.5 m/s at 50 Hz).
    target_low, target_high:
        Box (world frame, m) that the impedance target is clipped to.
    start_radius, start_angle, start_height:
        Ranges of the random start EE position in polar coordinates about the robot
        base: radius (m), angle from the x axis (rad), height above the table (m).
    heatmap_sigma:
        Standard deviation of the Gaussian blur of the contact map, px.
    contact_tolerance:
        Besides the touching contacts, report the held object's contacts with a partner it
        does not touch this instant where the surfaces are at most this far apart, m
        (force 0). MuJoCo contacts chatter at the 2 ms physics step (the object lifts by a
        fraction of a millimetre and lands again), so with 0 whether a frame shows contact
        is close to random; 1 mm, below what the camera resolves, makes contacts
        sustained (see :mod:`contact_gym.contacts`). The physics does not depend on it.
    visibility_tol:
        A contact is occluded when the rendered depth at its pixel is nearer than its own
        depth by more than this, m.
    settle_retries:
        How many fresh scenes (and start poses) to try when the start-pose IK misses or
        settling diverges.
    start_tolerance:
        Largest accepted start-pose IK error, m (and 10x this in rad).
    depth_noise:
        Sensor noise of the depth camera: a :class:`contact_gym.noise.DepthNoise` preset
        (``"tof"``, ``"mild"``) applied to ``obs["depth"]`` and to
        :meth:`ContactPandaEnv.render_object_reference`, with its own random stream from the
        episode seed (the scene and labels are the same with or without it; contact
        visibility is judged on the clean depth). None (default): clean rendered depth.
    joint_velocity_noise_std:
        Std of white Gaussian noise added to the joint velocities in ``obs["proprio"]``,
        rad/s, drawn afresh every frame from its own random stream of the episode seed (the
        scene, the labels and the depth noise are the same with or without it). A real
        Panda's joint velocities are differentiated encoder readings, noisier than its
        angles; the simulator's are exact, and at a touch they tell where it pushed
        (``examples/gap_side_probe.py``). Only the observation is noisy: the impedance
        controller and the labels read the true state. 0 (default): exact velocities.
    """

    frame_hz: float = 10.0
    control_hz: float = 50.0
    episode_seconds: float = 15.0
    action_mode: str = "frame"
    max_tick_displacement: float = 0.05
    target_low: tuple[float, float, float] = (-0.2, -0.85, -0.05)
    target_high: tuple[float, float, float] = (0.9, 0.85, 0.8)
    start_radius: tuple[float, float] = (0.4, 0.65)
    start_angle: tuple[float, float] = (-0.6, 0.6)
    start_height: tuple[float, float] = (0.3, 0.45)
    heatmap_sigma: float = 2.0
    contact_tolerance: float = 0.001
    visibility_tol: float = 0.01
    settle_retries: int = 5
    start_tolerance: float = 0.005
    depth_noise: str | None = None
    joint_velocity_noise_std: float = 0.0

    def __post_init__(self) -> None:
        if self.action_mode not in ("frame", "tick"):
            raise ValueError(f"action_mode must be 'frame' or 'tick', got {self.action_mode!r}")
        ratio = self.control_hz / self.frame_hz
        if self.frame_hz <= 0 or abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError("control_hz must be a positive integer multiple of frame_hz")
        if not 0 < self.episode_seconds < np.inf:
            raise ValueError(
                f"episode_seconds must be positive and finite, got {self.episode_seconds}"
            )
        if not np.isfinite(self.contact_tolerance) or not 0 <= self.contact_tolerance <= 0.01:
            raise ValueError(
                f"contact_tolerance must be in [0, 0.01] m, got {self.contact_tolerance}"
            )
        if self.depth_noise is not None:
            from contact_gym.noise import DepthNoiseConfig

            DepthNoiseConfig.preset(self.depth_noise)  # an unknown name fails here
        if not np.isfinite(self.joint_velocity_noise_std) or self.joint_velocity_noise_std < 0:
            raise ValueError(
                "joint_velocity_noise_std must be a finite std >= 0 (rad/s), got "
                f"{self.joint_velocity_noise_std}"
            )
        # Last, so that the checks above name a field's own rule first.
        check_values(
            self,
            positive=("max_tick_displacement", "start_tolerance"),
            at_least_zero=("heatmap_sigma", "visibility_tol", "settle_retries"),
        )


class ContactPandaEnv(gym.Env):
    """Franka Panda holding a random object among random clutter, seen by a fixed RGB-D camera.

    Parameters
    ----------
    render_mode:
        None, ``"rgb_array"`` or ``"depth_array"`` (the fixed camera's view).
    width, height:
        Shortcut to override the camera image size, px.
    obs_keys:
        Observation keys, a subset of ``OBS_KEYS``.
    scene_config, camera_config, robot_config, impedance_config, env_config:
        Configuration dataclasses (defaults follow im2contact Appendix A).
    """

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 10}

    def __init__(
        self,
        render_mode: str | None = None,
        width: int | None = None,
        height: int | None = None,
        obs_keys: tuple[str, ...] = DEFAULT_OBS_KEYS,
        scene_config: scene.SceneConfig | None = None,
        camera_config: cam.CameraConfig | None = None,
        robot_config: robot.RobotConfig | None = None,
        impedance_config: control.ImpedanceConfig | None = None,
        env_config: EnvConfig | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}")
        unknown = set(obs_keys) - set(OBS_KEYS)
        if unknown or not obs_keys:
            raise ValueError(f"unknown obs_keys {sorted(unknown)}; choose from {OBS_KEYS}")
        self.render_mode = render_mode
        self.obs_keys = tuple(obs_keys)
        self.scene_cfg = scene_config or scene.SceneConfig()
        cam_cfg = camera_config or cam.CameraConfig()
        if width is not None or height is not None:
            cam_cfg = replace(
                cam_cfg,
                width=cam_cfg.width if width is None else width,
                height=cam_cfg.height if height is None else height,
            )
        self.camera_cfg = cam_cfg
        self.robot_cfg = robot_config or robot.RobotConfig()
        self.impedance_cfg = impedance_config or control.ImpedanceConfig()
        self.cfg = env_config or EnvConfig()

        self.ticks_per_frame = int(round(self.cfg.control_hz / self.cfg.frame_hz))
        self.episode_frames = int(round(self.cfg.episode_seconds * self.cfg.frame_hz))
        self._target_low = np.asarray(self.cfg.target_low, dtype=float)
        self._target_high = np.asarray(self.cfg.target_high, dtype=float)
        self.K = self.camera_cfg.intrinsics()
        self._groups = cam.visible_groups(self.camera_cfg.geometry)

        self._robot_model = robot.load_panda_spec(self.robot_cfg).compile()
        self._ik = control.PandaIK(self._robot_model)
        self._ee_in_hand = scene.ee_pose_in_hand(self._robot_model)
        self._base_spec = self._make_base_spec()
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._renderer: cam.SceneRenderer | None = None
        self._build(scene.sample_scene(self.scene_cfg, np.random.default_rng(0)))

        self.substeps = int(round(1.0 / (self.cfg.control_hz * self.model.opt.timestep)))
        if abs(self.substeps * self.model.opt.timestep * self.cfg.control_hz - 1.0) > 1e-6:
            raise ValueError("control_hz must divide the physics rate (1 / timestep)")

        lim = self.cfg.max_tick_displacement
        if self.cfg.action_mode == "frame":
            lim = lim * self.ticks_per_frame
            self.action_space = spaces.Box(-lim, lim, shape=(3,), dtype=np.float32)
        else:
            self.action_space = spaces.Box(
                -lim, lim, shape=(self.ticks_per_frame, 3), dtype=np.float32
            )
        self.observation_space = self._make_observation_space()
        self._frame = 0
        self._last_obs: dict | None = None
        self._last_depth: np.ndarray | None = None
        self._depth_noise = None
        self._sensor_rng = np.random.default_rng(0)
        self._proprio_rng = np.random.default_rng(1)
        if self.cfg.depth_noise is not None:
            from contact_gym.noise import DepthNoise

            self._depth_noise = DepthNoise(self.cfg.depth_noise)
        self._last_rgb: np.ndarray | None = None

    # ------------------------------------------------------------------ building
    def _make_base_spec(self) -> mujoco.MjSpec:
        spec = scene.build_base_spec(self.scene_cfg, self.camera_cfg, self.robot_cfg)
        control.add_impedance_actuators(spec, self.impedance_cfg)
        return spec

    # Hooks for task environments -------------------------------------------------------
    def _add_episode_fixtures(self, spec: mujoco.MjSpec) -> None:
        """Add this episode's fixed task geometry to ``spec`` (geom group GROUP_FIXTURES,
        contype/conaffinity ``robot.WORLD_*``). Called by ``_build`` before compiling."""

    def _fixture_bodies(self) -> set[int]:
        """Body ids (in ``self.model``) whose geoms count as partner kind "fixture"."""
        return set()

    def _task_observation_space(self) -> dict[str, spaces.Space]:
        """Extra observation entries of a task env (added to the Dict space)."""
        return {}

    def _task_observation(self) -> dict[str, np.ndarray]:
        """Values of the extra observation entries, each frame."""
        return {}

    def _task_reward(self, info: dict) -> tuple[float, bool]:
        """(reward, terminated) of a task env; may add keys such as ``is_success`` to info."""
        return 0.0, False

    def _build(self, sample: scene.SceneSample) -> None:
        spec = self._base_spec.copy()
        scene.add_objects(spec, sample, self._ee_in_hand, self.robot_cfg.compensate_payload)
        self._add_episode_fixtures(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        # Views into mjData, made once: they see what each step writes.
        self._instability_counts = self.data.warning.number[_INSTABILITY_WARNINGS]
        self._qacc = self.data.qacc
        self.sample = sample
        self.index = robot.RobotIndex.from_model(self.model)
        self.info_ids = scene.scene_info(self.model, len(sample.objects), cam.CAMERA_NAME)
        kinds, names = con.geom_kinds(
            self.model,
            table_geoms={self.info_ids.table_geom},
            floor_geoms={self.info_ids.floor_geom},
            object_bodies=set(self.info_ids.object_bodies.tolist()),
            robot_bodies=set(robot.robot_body_ids(self.model).tolist()),
            fixture_bodies=self._fixture_bodies(),
        )
        self.extractor = con.ContactExtractor(
            self.model,
            [self.info_ids.held_geom],
            kinds,
            names,
            tolerance=self.cfg.contact_tolerance,
        )
        self.controller = control.ImpedanceController(
            self.model, self.index, self.info_ids.target_mocap, self.impedance_cfg
        )
        if self._renderer is not None:
            self._renderer.set_model(self.model)

    def _make_observation_space(self) -> spaces.Dict:
        h, w = self.camera_cfg.height, self.camera_cfg.width
        all_spaces = {
            "depth": spaces.Box(0.0, self.camera_cfg.max_depth, (h, w), np.float32),
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "proprio": spaces.Box(-PROPRIO_BOUND, PROPRIO_BOUND, (PROPRIO_DIM,), np.float32),
            "ee_pixel": spaces.Box(-1e4, 1e4, (2,), np.float32),
            "held_mask": spaces.Box(0, 1, (h, w), np.uint8),
            "target_offset": spaces.Box(-PROPRIO_BOUND, PROPRIO_BOUND, (3,), np.float32),
        }
        chosen = {k: all_spaces[k] for k in self.obs_keys}
        chosen.update(self._task_observation_space())
        return spaces.Dict(chosen)

    # ------------------------------------------------------------------ reset
    def _sample_start(self, rng: np.random.Generator) -> np.ndarray:
        r = rng.uniform(*self.cfg.start_radius)
        a = rng.uniform(*self.cfg.start_angle)
        z = rng.uniform(*self.cfg.start_height)
        return np.array([r * np.cos(a), r * np.sin(a), z])

    def _finger_opening(self) -> float:
        """Per-finger opening that closes on the held object where it fits, else fully open."""
        finger_axis = np.array([0.0, 1.0, 0.0])  # EE y: the fingers slide along it
        half = self.sample.held.half_extent_along(finger_axis)
        return float(min(half, robot.FINGER_MAX_OPENING))

    def _place_robot(self, start_pos: np.ndarray) -> bool:
        """Put the arm at the IK solution for ``start_pos`` (gripper down), the fingers on
        the held object, and the impedance target on the EE. False if the IK missed the
        pose by more than ``EnvConfig.start_tolerance``."""
        m, d = self.model, self.data
        q_arm, pos_err, rot_err = self._ik.solve(start_pos, control.DOWN_QUAT)
        d.qpos[self.index.qpos] = q_arm
        opening = self._finger_opening()
        d.qpos[self.index.finger_qpos] = opening
        d.ctrl[self.index.finger_actuators] = opening
        self.controller.posture = q_arm.copy()
        mujoco.mj_forward(m, d)
        self.controller.set_target(d, d.site_xpos[self.index.ee_site].copy(), control.DOWN_QUAT)
        return pos_err <= self.cfg.start_tolerance and rot_err <= 10 * self.cfg.start_tolerance

    def _settle(self) -> bool:
        """Let the objects fall and come to rest; False if the physics diverged."""
        n_ticks = int(round(self.scene_cfg.settle_time * self.cfg.control_hz))
        for _ in range(n_ticks):
            if not self._advance_tick():
                return False
        return True

    def _episode_reset(self, rng: np.random.Generator) -> None:
        """Hook for task environments; default: random clutter scene."""
        for _ in range(max(1, self.cfg.settle_retries)):
            self._build(scene.sample_scene(self.scene_cfg, rng))
            if self._place_robot(self._sample_start(rng)) and self._settle():
                return
        raise RuntimeError(
            "could not reach the start pose and settle a stable scene; check the SceneConfig "
            "ranges and EnvConfig.start_* ranges"
        )

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self._depth_noise is not None or self.cfg.joint_velocity_noise_std > 0:
            # Child streams: drawing sensor noise must not change the scenes that follow, and
            # the proprio noise's grandchild leaves the depth noise as it is without it.
            child = self.np_random.bit_generator.seed_seq.spawn(1)[0]
            self._sensor_rng = np.random.Generator(np.random.PCG64(child))
            self._proprio_rng = np.random.Generator(np.random.PCG64(child.spawn(1)[0]))
        self._episode_reset(self.np_random)
        self._frame = 0
        obs, info = self._observe()
        return obs, info

    # ------------------------------------------------------------------ stepping
    def _advance_tick(self) -> bool:
        """One control tick; False if the physics diverged (MuJoCo then resets mjData)."""
        self.controller.tick(self.data)
        warnings = self._instability_counts  # tolist() is cheaper than a sum
        warnings_before = warnings.tolist()
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        diverged = warnings.tolist() != warnings_before or not np.isfinite(self._qacc).all()
        return not diverged

    def _check_action(self, action) -> np.ndarray:
        arr = np.asarray(action, dtype=np.float64)
        if arr.shape != self.action_space.shape:
            raise ValueError(
                f"action has shape {arr.shape}, expected {self.action_space.shape} "
                f"(action_mode={self.cfg.action_mode!r})"
            )
        if not np.isfinite(arr).all():
            raise ValueError(f"action contains NaN or inf: {arr}")
        arr = np.clip(arr, self.action_space.low, self.action_space.high)
        if self.cfg.action_mode == "frame":
            arr = np.repeat(arr[None] / self.ticks_per_frame, self.ticks_per_frame, axis=0)
        return arr

    def step(self, action):
        if self.data is None or self._last_obs is None:
            raise RuntimeError("call reset() before step()")
        deltas = self._check_action(action)
        saved = self._save_state()
        low, high = self._target_low, self._target_high
        diverged = False
        target = self.controller.target_pos(self.data)
        for delta in deltas:
            # minimum/maximum: np.clip's dispatch costs more than the clipping at 50 Hz.
            target = np.minimum(np.maximum(target + delta, low), high)
            self.controller.set_target(self.data, target)
            if not self._advance_tick():
                diverged = True
                break
        self._frame += 1
        if diverged:
            # Never hand out a corrupt frame: go back to the last good state and stop.
            self._restore_state(saved)
        obs, info = self._observe()
        info["physics_diverged"] = diverged
        reward, terminated = self._task_reward(info)
        truncated = diverged or self._frame >= self.episode_frames
        return obs, reward, terminated, truncated, info

    def _save_state(self) -> np.ndarray:
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def _restore_state(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ observing
    @property
    def T_cam_world(self) -> np.ndarray:
        return cam.extrinsics(self.model, self.data, self.info_ids.camera)

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """EE site position (m) and orientation quaternion (w, x, y, z), world frame."""
        pos = self.data.site_xpos[self.index.ee_site].copy()
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, self.data.site_xmat[self.index.ee_site])
        return pos, quat

    @property
    def renderer(self) -> cam.SceneRenderer:
        """The offscreen renderer, created on first use: an env that was only constructed
        (e.g. by a vector env's parent to read its spaces) holds no GL context, so it can be
        forked safely."""
        if self._renderer is None:
            self._renderer = cam.SceneRenderer(
                self.model, self.camera_cfg.width, self.camera_cfg.height
            )
        return self._renderer

    def render_depth_rgb(self, rgb: bool) -> tuple[np.ndarray | None, np.ndarray]:
        out_rgb, depth = self.renderer.render(
            self.data,
            self.info_ids.camera,
            self._groups,
            rgb=rgb,
            depth=True,
            max_depth=self.camera_cfg.max_depth,
        )
        return out_rgb, depth

    def render_held_mask(self) -> np.ndarray:
        """(H, W) uint8 mask of the held object's visible pixels (one extra render)."""
        seg = self.renderer.render_segmentation(self.data, self.info_ids.camera, self._groups)
        return (seg == self.info_ids.held_geom).astype(np.uint8)

    def render_object_reference(self) -> np.ndarray:
        """Depth image of only the robot and the held object (environment hidden), metres."""
        groups = (
            robot.GROUP_ROBOT_COLLISION
            if self.camera_cfg.geometry == "collision"
            else robot.GROUP_ROBOT_VISUAL,
            robot.GROUP_HELD,
        )
        _, depth = self.renderer.render(
            self.data,
            self.info_ids.camera,
            groups,
            rgb=False,
            depth=True,
            max_depth=self.camera_cfg.max_depth,
        )
        return self._sensed(depth)

    def _sensed(self, depth: np.ndarray) -> np.ndarray:
        """``depth`` as the configured sensor would report it (EnvConfig.depth_noise)."""
        if self._depth_noise is None:
            return depth
        noisy = self._depth_noise(depth, self._sensor_rng)
        noisy[noisy > self.camera_cfg.max_depth] = 0.0  # beyond the range: no return
        return noisy

    def held_object_info(self) -> dict:
        held = self.sample.held.as_dict()
        held["pose_in_ee"] = {"pos": held.pop("pos"), "quat": held.pop("quat")}
        return held

    def _observe(self) -> tuple[dict, dict]:
        want_rgb = "rgb" in self.obs_keys
        rgb, depth = self.render_depth_rgb(want_rgb)
        sensed = self._sensed(depth)  # what the camera reports; labels use the clean depth
        self._last_depth, self._last_rgb = sensed, rgb
        T = self.T_cam_world
        ee_pos, ee_quat = self.ee_pose()
        ee_uv, _ = cam.project(ee_pos, self.K, T)
        obs: dict[str, np.ndarray] = {}
        if "depth" in self.obs_keys:
            obs["depth"] = sensed
        if want_rgb:
            obs["rgb"] = rgb
        if "proprio" in self.obs_keys:
            qvel = self.data.qvel[self.index.dof]
            if self.cfg.joint_velocity_noise_std > 0:
                qvel = qvel + self.cfg.joint_velocity_noise_std * self._proprio_rng.standard_normal(
                    qvel.shape
                )
            obs["proprio"] = np.concatenate(
                [self.data.qpos[self.index.qpos], qvel, ee_pos, ee_quat]
            ).astype(np.float32)
        if "ee_pixel" in self.obs_keys:
            obs["ee_pixel"] = np.clip(ee_uv[0], -1e4, 1e4).astype(np.float32)
        if "held_mask" in self.obs_keys:
            obs["held_mask"] = self.render_held_mask()
        if "target_offset" in self.obs_keys:
            # Opt-in (m, world): actions move the target, not the EE, and its lead (the
            # spring's stretch) sets the force of the next touch, which proprio cannot show.
            offset = self.controller.target_pos(self.data) - ee_pos
            obs["target_offset"] = np.clip(offset, -PROPRIO_BOUND, PROPRIO_BOUND).astype(np.float32)
        obs.update(self._task_observation())
        contacts = self.extractor.extract(self.data, self.K, T, depth, self.cfg.visibility_tol)
        h, w = depth.shape
        cmap = con.contact_map(contacts, h, w)
        info = {
            "contacts": contacts,
            "contact_map": cmap,
            "contact_heatmap": con.heatmap(cmap, self.cfg.heatmap_sigma),
            "K": self.K.copy(),
            "T_cam_world": T,
            "ee_pixel": ee_uv[0].copy(),
            "held_object": self.held_object_info(),
            "frame": self._frame,
            "time": self._frame / self.cfg.frame_hz,
            "target_pos": self.controller.target_pos(self.data),
            "physics_diverged": False,
        }
        self._last_obs = obs
        return obs, info

    def render(self):
        if self.render_mode == "depth_array":
            return self._last_depth.copy() if self._last_depth is not None else None
        if self.render_mode == "rgb_array":
            if self.data is None:
                return None
            rgb, _ = self.render_depth_rgb(rgb=True)
            return rgb
        return None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
