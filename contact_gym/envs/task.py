"""Common base of the task environments (BookInsertion-v0, ToolPush-v0, ...)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from contact_gym import control, scene
from contact_gym.envs.contact_panda import ContactPandaEnv, EnvConfig

#: Rotational stiffness of task envs when no ImpedanceConfig is given, N m/rad. Stiffer than
#: the base env's 3 N m/rad so a long held object (a 20 cm book, a 16 cm stick) tilts less
#: while it slides (the scripted book policy also fills 3 mm gaps at 3 N m/rad, a little
#: slower).
DEFAULT_STIFFNESS_ROT = 30.0


def default_scene_config() -> scene.SceneConfig:
    """Scene of the task envs when none is given: no clutter, a 0.3 s settle."""
    return scene.SceneConfig(n_objects=0, settle_time=0.3)


def default_impedance_config() -> control.ImpedanceConfig:
    """Impedance gains of the task envs when none are given (stiffer rotation)."""
    return control.ImpedanceConfig(stiffness_rot=DEFAULT_STIFFNESS_ROT)


class FrameTaskEnv(ContactPandaEnv):
    """A ContactPanda task: frame actions in a smaller box, stiffer rotation, no clutter.

    Parameters
    ----------
    env_config:
        Must use ``action_mode="frame"``.
    impedance_config:
        Defaults to the base gains with ``stiffness_rot=DEFAULT_STIFFNESS_ROT``.
    scene_config:
        Defaults to no environment objects and a 0.3 s settle.
    max_frame_displacement:
        Action bound per axis and frame, m.
    **kwargs:
        Passed on to :class:`ContactPandaEnv` (``width``, ``height``, ``obs_keys``, ...).
    """

    def __init__(
        self,
        env_config: EnvConfig,
        impedance_config: control.ImpedanceConfig | None = None,
        scene_config: scene.SceneConfig | None = None,
        max_frame_displacement: float = 0.02,
        **kwargs,
    ):
        if env_config.action_mode != "frame":
            raise ValueError(f"{type(self).__name__} supports action_mode='frame' only")
        if max_frame_displacement <= 0:
            raise ValueError("max_frame_displacement must be positive")
        super().__init__(
            env_config=env_config,
            impedance_config=impedance_config or default_impedance_config(),
            scene_config=scene_config or default_scene_config(),
            **kwargs,
        )
        lim = min(max_frame_displacement, self.cfg.max_tick_displacement * self.ticks_per_frame)
        self.action_space = spaces.Box(-lim, lim, shape=(3,), dtype=np.float32)

    #: Names of :meth:`privileged_state`'s entries, in order (a task env sets its own).
    PRIVILEGED_FIELDS: tuple[str, ...] = ()

    def privileged_state(self) -> np.ndarray:
        """What the simulator knows of the task and the agent does not see (float64,
        ``PRIVILEGED_FIELDS`` in order): for an asymmetric critic
        (:class:`contact_gym.wrappers.PrivilegedState`), never for a policy that must run
        on a robot."""
        raise NotImplementedError(f"{type(self).__name__} defines no privileged state")
