"""The task env as a PPO agent sees it: actions in [-1, 1], contact observations added.

:func:`make_agent_env` stacks the wrappers of ``examples/train_ppo.py``'s options in the
script's order (contact source, blinding, offsets, residual or rescaled actions, memory,
masking, privileged state, frame stacking: each reads what the ones below it give), so an
agent trained by the script can be rebuilt, evaluated or probed from Python with the same
observations::

    from policies.agent_env import make_agent_env
    env = make_agent_env("BookInsertion-v0", "ground_truth", (120, 160))
"""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FrameStackObservation, RescaleAction

import contact_gym  # noqa: F401  (registers the envs)
from contact_gym.config_overrides import with_overrides
from contact_gym.wrappers import (
    BlindContacts,
    ContactMemory,
    ContactOffsets,
    FrameStackKeys,
    Im2ContactObservation,
    MaskProprio,
    PrivilegedState,
)
from perception.predictor import Im2Contact, cpu_has_bf16_units
from policies.residual import ResidualAction
from policies.scripted import (
    SCRIPTED_POLICIES,
    ground_truth_contacts,
    no_contacts,
    observed_contacts,
)

#: Observation keys the features extractor takes as images (CNN); the rest go to its MLP.
MAP_KEYS = ("contact_heatmap",)


def default_image_size(contact: str) -> tuple[int, int]:
    """The camera's (rows, cols) an agent is trained with by default: 240x320 for
    ``contact="model"`` (the network's input size), else 120x160 (a quarter of the pixels
    to render; the ground-truth heatmap is drawn at any size)."""
    return (240, 320) if contact == "model" else (120, 160)


def make_agent_env(
    task: str,
    contact: str,
    image_size: tuple[int, int] | None,
    model_map: str = "probability",
    heatmap_crop: tuple[int, int] | None = None,
    model_weights: str | None = None,
    observe_target: bool = False,
    frame_stack: int = 1,
    contact_memory: bool = False,
    task_config: dict[str, str] | None = None,
    residual: float | None = None,
    residual_blind_base: bool = False,
    contact_offsets: bool = False,
    stack_vectors_only: bool = False,
    hide_joint_velocities: bool = False,
    env_config: dict[str, str] | None = None,
    pool_touch: bool = False,
    privileged_critic: bool = False,
    blind_contacts: bool = False,
    contact_model_precision: str = "auto",
):
    """The task env as the agent sees it: actions in [-1, 1], contact observations added.

    ``heatmap_crop``: (rows, cols) of the contact heatmap's window around the EE, px;
    None: the wrapper's default (90x110). ``model_weights``: the checkpoint of
    ``contact="model"`` (None: the shipped weights). ``observe_target``: add
    ``obs["target_offset"]``, the impedance target's lead over the EE (m, world frame).
    ``frame_stack``: give the agent the last this many frames of every key, oldest first
    (gymnasium's ``FrameStackObservation``, the first frame repeated at the start): the
    policy has no other memory, and a contact seen before the book was lifted is gone
    from the current frame. ``contact_memory``: add the contact points of the latest frame
    that had any and their age (:class:`~contact_gym.wrappers.ContactMemory`); needs
    contact observations. ``task_config``: fields of the task's config dataclass to change
    from the registered id's (``{"slide_weight": "0"}``; :func:`with_overrides`).
    ``residual``: the agent's action corrects the task's scripted baseline by at most this
    fraction of the action bound (:class:`~policies.residual.ResidualAction`, which adds
    ``obs["base_action"]``); None: the agent acts alone. The baseline reads the contacts the
    agent is given (the simulator's for ``ground_truth``, the observed points for ``model``,
    none for ``none``), or none with ``residual_blind_base``. ``contact_offsets``: add
    the contact points in the EE frame (:class:`~contact_gym.wrappers.ContactOffsets`, and
    their memory with ``contact_memory``); needs contact observations.
    ``stack_vectors_only``: with ``frame_stack``, stack every key but the heatmap, which
    stays the current frame's (:class:`~contact_gym.wrappers.FrameStackKeys`): with 8 frames
    of the book tasks' ground-truth observations 13 kB a frame instead of 82 kB.
    ``hide_joint_velocities``: zero the joint velocities in ``obs["proprio"]``
    (:class:`~contact_gym.wrappers.MaskProprio`), which tell a touch's side as the
    contacts do; the baselines behind ``residual`` still read them. ``env_config``: fields
    of the task's :class:`~contact_gym.envs.EnvConfig` to change from the registered id's
    (``{"joint_velocity_noise_std": "0.05"}``), as ``task_config`` does. ``pool_touch``:
    the memory holds the latest touch pooled over its frames (``ContactMemory``'s
    ``pool_touch``); needs ``contact_memory``. ``privileged_critic``: add
    ``obs["privileged"]``, the task's simulator state (:class:`~contact_gym.wrappers.
    PrivilegedState`), for the critic of :class:`~policies.asymmetric.AsymmetricPolicy`
    alone. ``blind_contacts``: the contact observations are kept but show no contact at
    any frame (:class:`~contact_gym.wrappers.BlindContacts`), a test-time ablation; needs
    contact observations and an agent acting alone (a residual's base would still read
    them). With ``contact="model"`` the network is not run (its output would be blanked).
    ``contact_model_precision``: how ``contact="model"`` runs the network, ``"auto"`` (bf16
    autocast where the CPU has bfloat16 units, float32 elsewhere), ``"fp32"`` or ``"bf16"``
    (:func:`contact_model_uses_bf16`); a compute setting, ignored by the other sources.
    """
    model_bf16 = contact_model_uses_bf16(contact_model_precision)
    if frame_stack < 1:
        raise ValueError(f"frame_stack must be at least 1, got {frame_stack}")
    if stack_vectors_only and frame_stack < 2:
        raise ValueError(
            "stack_vectors_only chooses what frame_stack stacks: it needs frame_stack >= 2"
        )
    if pool_touch and not contact_memory:
        raise ValueError("pool_touch chooses what contact_memory remembers: it needs it")
    if contact_memory and contact == "none":
        raise ValueError("contact_memory needs contact observations: contact='none' has none")
    if contact_offsets and contact == "none":
        raise ValueError("contact_offsets needs contact observations: contact='none' has none")
    if blind_contacts and contact == "none":
        raise ValueError("blind_contacts blanks contact observations: contact='none' has none")
    if blind_contacts and residual is not None:
        raise ValueError(
            "blind_contacts blanks the agent's contacts, and the residual's baseline would "
            "still read them: evaluate an agent that acts alone"
        )
    keys = ("proprio", "ee_pixel", "target_offset") if observe_target else ("proprio", "ee_pixel")
    kwargs = {"obs_keys": keys}
    if image_size is not None:
        kwargs["height"], kwargs["width"] = image_size
    env = gym.make(task, **kwargs)
    if task_config or env_config:
        # The registered id's configs, as its factory builds them, with the fields changed.
        configs = {}
        if task_config:
            registered = getattr(env.unwrapped, "task_cfg", None)
            if registered is None:
                env.close()
                raise ValueError(f"--task-config: {task} has no task config to change")
            configs["task_config"] = with_overrides(registered, task_config)
        if env_config:
            configs["env_config"] = with_overrides(env.unwrapped.cfg, env_config, "--env-config")
        env.close()
        env = gym.make(task, **configs, **kwargs)
    crop = {} if heatmap_crop is None else {"crop_size": tuple(heatmap_crop)}
    if contact == "model" and not blind_contacts:
        # One thread per env process.
        predictor = Im2Contact.from_pretrained(model_weights, threads=1, bf16=model_bf16)
        env = Im2ContactObservation(
            env, source="model", predictor=predictor, model_map=model_map, **crop
        )
    elif contact != "none":
        # Ground truth, or a blinded model agent: its blanked map would be thrown away, and
        # ground truth gives the same spaces without running the network at every frame.
        env = Im2ContactObservation(env, source="ground_truth", **crop)
    if blind_contacts:
        # Directly above the source, so that the memory and offsets derive from blanks too.
        env = BlindContacts(env)
    if contact_offsets:
        env = ContactOffsets(env)
    if residual is not None:
        if task not in SCRIPTED_POLICIES:
            raise ValueError(
                f"residual: {task} has no scripted baseline to correct; tasks with one: "
                f"{', '.join(sorted(SCRIPTED_POLICIES))}"
            )
        signal = {"ground_truth": ground_truth_contacts, "model": observed_contacts}
        contact_fn = no_contacts if residual_blind_base else signal.get(contact, no_contacts)
        base = SCRIPTED_POLICIES[task].for_env(env, contact_fn=contact_fn)
        env = ResidualAction(env, base, residual)  # acts in [-1, 1] already
    else:
        # PPO's Gaussian starts with unit std: on the raw +-2 cm box nearly every action
        # would be clipped to a corner. The agent acts in [-1, 1] instead.
        ones = np.ones(env.action_space.shape, dtype=np.float32)
        env = RescaleAction(env, -ones, ones)
    if contact_memory:
        env = ContactMemory(env, pool_touch=pool_touch)
    if hide_joint_velocities:
        env = MaskProprio(env, ("qvel",))
    if privileged_critic:
        env = PrivilegedState(env)
    if frame_stack > 1 and stack_vectors_only:
        maps = tuple(k for k in MAP_KEYS if k in env.observation_space.spaces)
        env = FrameStackKeys(env, frame_stack, exclude=maps)
    elif frame_stack > 1:
        env = FrameStackObservation(env, frame_stack, padding_type="reset")
    return env


#: The values of :func:`make_agent_env`'s ``contact_model_precision``.
CONTACT_MODEL_PRECISIONS = ("auto", "fp32", "bf16")


def contact_model_uses_bf16(precision: str = "auto") -> bool:
    """Whether ``contact="model"`` runs its network under bfloat16 autocast.

    ``"auto"``: bfloat16 where the CPU has bfloat16 units (:func:`~perception.predictor.
    cpu_has_bf16_units`), which run it faster than float32 (env + model ~5% more steps/s
    on an AVX512-BF16 host, the predictor 4.8 against 6.2 ms on an AMX one: docs/
    benchmarks.md); without them oneDNN emulates bfloat16, ~3x slower. ``"fp32"`` /
    ``"bf16"`` force one, e.g. to evaluate an agent as it was trained on another host (its
    ``eval.json`` records ``contact_model_bf16``).
    """
    if precision not in CONTACT_MODEL_PRECISIONS:
        raise ValueError(
            f"contact_model_precision must be one of {', '.join(CONTACT_MODEL_PRECISIONS)}, "
            f"got {precision!r}"
        )
    return cpu_has_bf16_units() if precision == "auto" else precision == "bf16"


#: :func:`make_agent_env`'s options after ``task``, ``contact`` and ``image_size``: the
#: names ``examples/train_ppo.py`` passes its options by and ``eval.json`` records them under.
AGENT_ENV_OPTIONS = tuple(inspect.signature(make_agent_env).parameters)[3:]


def newest_frame(env: gym.Env, obs: dict) -> dict:
    """The current frame of ``env``'s (possibly frame-stacked) observation ``obs``."""
    if isinstance(env, FrameStackKeys):
        return env.newest(obs)
    if isinstance(env, FrameStackObservation):
        return {k: v[-1] for k, v in obs.items()}
    return obs


def vector_keys(space: gym.spaces.Dict) -> list[str]:
    """Observation keys that VecNormalize standardizes (not the heatmap)."""
    return [k for k in space.spaces if k not in MAP_KEYS]
