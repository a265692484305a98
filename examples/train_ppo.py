"""Train a contact-aware PPO agent on a contact-gym task, evaluate it, save a video.

    python examples/train_ppo.py                                   # BookInsertion-v0, GT contacts
    python examples/train_ppo.py --contact none --timesteps 40000
    python examples/train_ppo.py --task ToolPoke-v0 --contact ground_truth   # contact decides
    python examples/train_ppo.py --task ToolPush-v0 --contact model
    python examples/train_ppo.py --task BookInsertionNoSlide-v0 --bc-episodes 1000 \
        --learning-rate 3e-5 --target-kl 0.02 --timesteps 100000    # warm start by cloning
    python examples/train_ppo.py --task BookInsertionNoSlide-v0 --residual 0.1 \
        --timesteps 100000                          # correct the scripted baseline (residual RL)

``--contact`` chooses what the agent sees besides proprioception and the task observation:
``none``; ``ground_truth`` (the simulator's contacts as a heatmap crop and top-K points);
``model`` (the same, predicted by the shipped im2contact weights from depth). Writes the
model, ``eval.json`` (success rate over held-out seeds), ``eval.mp4`` (an evaluation
episode with the contact heatmap over the camera image) and TensorBoard logs to ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys
import time
from pathlib import Path

# Idle OpenMP threads must not spin: each env subprocess runs its own torch (the contact
# model), and spinning threads made it ~10x slower on a 2-core machine.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import RecurrentPPO
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import contact_gym  # noqa: F401  (registers the envs)
from contact_gym.config_overrides import override_values, parse_overrides, with_overrides
from perception.atomic import atomic_path
from perception.predictor import PRETRAINED
from perception.train import write_json
from policies.agent_env import (
    AGENT_ENV_OPTIONS,
    CONTACT_MODEL_PRECISIONS,
    MAP_KEYS,
    contact_model_uses_bf16,
    default_image_size,
    make_agent_env,
    newest_frame,
    vector_keys,
)
from policies.asymmetric import AsymmetricPolicy
from policies.checkpoints import Checkpoint, PeriodicCheckpoint, latest_checkpoint
from policies.evaluation import evaluate_policy
from policies.extractors import ContactFeaturesExtractor, set_bf16
from policies.imitation import (
    CLONE_LEARNING_RATE,
    CLONE_LR_SCHEDULES,
    CloneRegularizer,
    CriticWarmup,
    Demonstrations,
    behaviour_clone,
    collect_demonstrations,
    dagger,
)
from policies.progress import ProgressLog
from policies.reactive import ReactiveBookPolicy
from policies.saved_agent import load_normalization
from policies.scripted import SCRIPTED_POLICIES, BookPolicyBase
from policies.selection import BestCheckpoint

#: ``--teacher``: the teachers of ``--bc-episodes`` other than the task's scripted baseline.
TEACHERS = {"reactive": ReactiveBookPolicy}
#: Seeds at and above this are never used for training.
EVAL_SEED_BASE = 1_000_000
#: ``--select-best`` scores the policy on seeds from here (+ 1,000 x training seed + i):
#: apart from training, demonstration and held-out evaluation seeds.
VALIDATION_SEED_BASE = 2_000_000
#: Teacher and DAgger episodes (``--bc-episodes``, ``--dagger-rounds``) reset with seeds
#: from here (+ 10,000 x training seed + i): training seeds, apart from the evaluation's.
DEMO_SEED_BASE = 500_000
DEMO_SEEDS_PER_TRAINING_SEED = 10_000
#: PPO's rollout and update sizes (``--n-steps``, ``--batch-size``, ``--n-epochs``): frames
#: per env per rollout, frames per minibatch, passes over a rollout.
PPO_N_STEPS, PPO_BATCH_SIZE, PPO_N_EPOCHS = 512, 256, 10
#: Values of the options left out when training. ``--eval-only`` takes those left out from
#: the training's eval.json instead, so a saved agent is evaluated as it was trained.
TRAINING_DEFAULTS = {
    "task": "BookInsertion-v0",
    "contact": "ground_truth",
    "model_map": "probability",
    "seed": 0,
}


#: Settings an agent's observations or network depend on: ``--init-from`` needs the same
#: (but for ``CURRICULUM_SETTINGS``, checked by the observation space they give).
AGENT_SETTINGS = (
    "task",
    "contact",
    "model_map",
    "model_weights",
    "image_size",
    "heatmap_crop",
    "observe_target",
    "frame_stack",
    "stack_vectors_only",
    "hide_joint_velocities",
    "contact_memory",
    "pool_touch",
    "contact_offsets",
    "recurrent",
    "task_config",
    "env_config",
    "residual",
    "residual_blind_base",
    "privileged_critic",
    "separate_critic",
)
#: The part of ``AGENT_SETTINGS`` that ``--eval-only`` may set itself (another source).
SOURCE_SETTINGS = ("task", "contact", "model_map", "model_weights")
#: The part of ``AGENT_SETTINGS`` that ``--init-from`` may change (a curriculum) while the
#: observation and action spaces they give stay the saved agent's.
CURRICULUM_SETTINGS = ("task_config", "env_config")
#: The fields of ``EnvConfig`` (``--env-config``) that ``--eval-only`` may change from the
#: training's: the sensors' noise, not the task or its timing. Such an evaluation is stored
#: apart (``eval_<source>_<field>-<value>.json``).
SENSOR_FIELDS = ("joint_velocity_noise_std", "depth_noise")
#: The on/off switches of ``AGENT_SETTINGS`` (absent from an older eval.json: off), each with
#: how an agent trained without it was trained (for the error that refuses to evaluate it
#: with the switch on).
SWITCH_SETTINGS = {
    "observe_target": "without obs['target_offset']",
    "stack_vectors_only": "with every key stacked",
    "hide_joint_velocities": "with the joint velocities",
    "contact_memory": "without obs['contact_memory']",
    "pool_touch": "with the latest frame's contacts as its memory",
    "contact_offsets": "without obs['contact_offsets']",
    "recurrent": "with a feed-forward policy",
    "residual_blind_base": "on a base that reads the contacts it is given",
    "privileged_critic": "with a critic that sees only what the actor sees",
    "separate_critic": "with one features extractor shared by the actor and the critic",
}


def contact_model_bf16(args) -> bool | None:
    """What ``eval.json`` records as ``contact_model_bf16``: whether the contact model ran
    under bfloat16 autocast (``--contact-model-precision``); None where no model ran."""
    if args.contact != "model" or args.blind_contacts:
        return None
    return contact_model_uses_bf16(args.contact_model_precision)


def image_size_from_args(args) -> tuple[int, int]:
    """``--image-size`` as given, else the contact source's default
    (:func:`~policies.agent_env.default_image_size`)."""
    if args.image_size is not None:
        return tuple(args.image_size)
    return default_image_size(args.contact)


def env_from_args(args):
    """The agent's env as the parsed options describe it (:func:`make_agent_env`)."""
    options = {name: getattr(args, name) for name in AGENT_ENV_OPTIONS}
    return make_agent_env(args.task, args.contact, args.image_size, **options)


def task_ids() -> list[str]:
    """The registered environments of contact-gym that ``--task`` can train on."""
    return sorted(
        env_id
        for env_id, spec in gym.registry.items()
        if str(spec.entry_point).startswith("contact_gym.") and env_id != "ContactPanda-v0"
    )


def training_vec_env(args, parser: argparse.ArgumentParser):
    """The ``--n-envs`` training envs (subprocesses from two on).

    An env that fails to build in a subprocess kills it, and SB3 then reports only the
    broken pipe; the same env is then built here, so that its own error is the one raised
    (a ValueError as a usage error, like a bad ``--task-config``)."""
    vec_cls = SubprocVecEnv if args.n_envs > 1 else DummyVecEnv
    try:
        return make_vec_env(
            lambda: env_from_args(args),
            n_envs=args.n_envs,
            seed=args.seed,
            vec_env_cls=vec_cls,
            vec_env_kwargs={"start_method": "spawn"} if vec_cls is SubprocVecEnv else None,
        )
    except (EOFError, ConnectionError):
        try:
            env_from_args(args).close()
        except ValueError as err:
            parser.error(str(err))
        raise


def evaluate(
    model: PPO | RecurrentPPO,
    stats: VecNormalize,
    args,
    episodes: int,
    video: Path | None,
    deterministic: bool = False,
    seed_base: int = EVAL_SEED_BASE,
) -> dict:
    """:func:`~policies.evaluation.evaluate_policy` on held-out seeds (``seed_base + 1000 x
    training seed + i``; the validation seeds with ``seed_base=VALIDATION_SEED_BASE``) in
    the env ``args`` describe; the first episode is recorded."""
    seeds = [seed_base + args.seed * 1000 + i for i in range(episodes)]
    return evaluate_policy(
        model, stats, lambda: env_from_args(args), seeds, video, deterministic=deterministic
    )


def evaluate_both(model, stats: VecNormalize, args, video: Path | None) -> dict:
    """:func:`evaluate` of the stochastic policy (recording ``video``) and of its mean
    action on the same held-out seeds, the latter's figures under ``*_mean_action``."""
    result = evaluate(model, stats, args, args.eval_episodes, video)
    mean_action = evaluate(model, stats, args, args.eval_episodes, None, deterministic=True)
    result["success_rate_mean_action"] = mean_action["success_rate"]
    result["successes_mean_action"] = mean_action["successes"]
    result["outcomes_mean_action"] = mean_action["outcomes"]
    return result


def _observation_source(
    contact: str, model_map: str | None, model_weights: str | None = None
) -> str:
    """Name of a contact source: ``model_peaks``, ``model_peaks_<checkpoint stem>``, ..."""
    if contact != "model":
        return contact
    name = f"{contact}_{model_map}" if model_map else contact
    return f"{name}_{Path(model_weights).stem}" if model_weights else name


def changed_fields(trained: dict[str, str], typed: dict[str, str]) -> list[str]:
    """The fields of ``typed`` overrides whose value differs from (or is absent in) the
    ``trained`` record's, compared by value (:func:`override_values`)."""
    old, new = override_values(trained), override_values(typed)
    return [key for key in typed if key not in old or old[key] != new[key]]


def registered_configs(task: str) -> tuple[object | None, object]:
    """The task config (None if the task has none) and the ``EnvConfig`` that ``task``'s
    registered id builds its env with."""
    env = gym.make(task)
    try:
        return getattr(env.unwrapped, "task_cfg", None), env.unwrapped.cfg
    finally:
        env.close()


def config_changes(
    registered: object | None, trained: dict[str, str], typed: dict[str, str], flag: str
) -> list[str]:
    """The fields of ``typed`` overrides that set ``registered`` (a config dataclass) to
    another value than the ``trained`` overrides leave it at: a typed field equal to the
    registered default is no change for an agent trained without it. Without a config
    (None) every field that :func:`changed_fields` finds counts."""
    fields = changed_fields(trained, typed)
    if not fields or registered is None:
        return fields
    before = with_overrides(registered, trained, flag)
    after = with_overrides(registered, typed, flag)
    return [key for key in fields if getattr(before, key) != getattr(after, key)]


class EvalOnlyMismatch(ValueError):
    """An ``--eval-only`` option that does not fit the agent it would evaluate.

    A ``ValueError`` for code that calls :func:`main`; run as a script, the message is a
    usage error (exit status 2), not a traceback.
    """


def fill_from_training(args, trained: dict, out: Path) -> None:
    """Complete ``--eval-only`` options from the training's record (its eval.json).

    Options left out (None) take the training's values: the task, the seed (which picks the
    held-out evaluation seeds), the contact source and, for the same ``model`` source, its
    map and weights. Typed options that would feed the agent other observations than it
    was trained on (another task or camera size, another heatmap window, contacts for an
    agent trained without them) raise :class:`EvalOnlyMismatch`; another contact source is allowed
    (the result is stored apart). Without an eval.json the training defaults apply.
    """
    task = trained.get("task")
    if args.task is not None and task is not None and args.task != task:
        raise EvalOnlyMismatch(
            f"--task {args.task}: the agent in {out} was trained on {task} (eval.json), whose "
            "observations it expects; evaluate it there"
        )
    # The EE pixel and the heatmap window are in image pixels: other sizes than the
    # training's would feed the agent other observations.
    for key, flag in (("image_size", "--image-size"), ("heatmap_crop", "--heatmap-crop")):
        recorded, value = trained.get(key), getattr(args, key)
        if recorded is None:
            continue
        recorded = tuple(recorded)
        if value is None:
            setattr(args, key, recorded)
        elif tuple(value) != recorded:
            raise EvalOnlyMismatch(
                f"{flag} {value[0]} {value[1]}: the agent in {out} was trained with "
                f"{recorded[0]}x{recorded[1]} (eval.json), and its EE pixel and contact "
                "heatmap are in image pixels; evaluate with that"
            )
    trained_stack = int(trained.get("frame_stack", 1))
    if args.frame_stack is not None and args.frame_stack != trained_stack:
        raise EvalOnlyMismatch(
            f"--frame-stack {args.frame_stack}: the agent in {out} was trained on "
            f"{trained_stack} stacked frames (eval.json); evaluate it with that"
        )
    args.frame_stack = trained_stack
    # Switches the agent's inputs or network depend on: one trained without a switch cannot
    # be evaluated with it, and one trained with it keeps it.
    for key, trained_as in SWITCH_SETTINGS.items():
        recorded = bool(trained.get(key, False))
        if getattr(args, key) and not recorded:
            raise EvalOnlyMismatch(
                f"--{key.replace('_', '-')}: the agent in {out} was trained {trained_as} "
                "(eval.json); evaluate it without the flag"
            )
        setattr(args, key, recorded)
    trained_residual = trained.get("residual")
    if args.residual is not None and args.residual != trained_residual:
        raise EvalOnlyMismatch(
            f"--residual {args.residual}: the agent in {out} was trained "
            + (
                "acting alone"
                if trained_residual is None
                else f"with --residual {trained_residual}"
            )
            + " (eval.json); evaluate it with that"
        )
    args.residual = trained_residual
    trained_config = dict(trained.get("task_config") or {})
    trained_env = dict(trained.get("env_config") or {})
    typed_config, typed = dict(args.task_config or {}), dict(args.env_config or {})
    # The registered configs are read (an env built) only when a typed field differs from
    # the record as spelt: it may still be the registered default the agent trained with.
    registered_task = registered_env = None
    if changed_fields(trained_config, typed_config) or changed_fields(trained_env, typed):
        registered_task, registered_env = registered_configs(
            args.task or task or TRAINING_DEFAULTS["task"]
        )
    if config_changes(registered_task, trained_config, typed_config, "--task-config"):
        raise EvalOnlyMismatch(
            f"--task-config {args.task_config}: the agent in {out} was trained on "
            f"{trained_config or 'the registered config'} (eval.json); evaluate it there"
        )
    args.task_config = trained_config
    sensors = config_changes(registered_env, trained_env, typed, "--env-config")
    other = sorted(set(sensors) - set(SENSOR_FIELDS))
    if other:
        raise EvalOnlyMismatch(
            f"--env-config {typed}: the agent in {out} was trained on "
            f"{trained_env or 'the registered env config'} (eval.json); of its fields only the "
            f"sensors' ({', '.join(SENSOR_FIELDS)}) may differ in an evaluation, not {other}"
        )
    # Only the sensors that differ in value: evaluate_saved stores those apart.
    args.env_config = {**trained_env, **{key: typed[key] for key in sensors}}
    for key in ("task", "seed", "contact"):
        if getattr(args, key) is None:
            setattr(args, key, trained.get(key, TRAINING_DEFAULTS[key]))
    trained_contact = trained.get("contact", args.contact)
    if (trained_contact == "none") != (args.contact == "none"):
        raise EvalOnlyMismatch(
            f"--contact {args.contact}: the agent in {out} was trained with --contact "
            f"{trained_contact}; an agent trained with contact observations needs a source of "
            "them (ground_truth or model), one trained without needs --contact none"
        )
    if args.model_weights is not None and args.contact != "model":
        raise EvalOnlyMismatch(
            f"--model-weights needs --contact model; the agent in {out} was trained with "
            f"--contact {trained_contact}: pass --contact model to feed it the model's contacts"
        )
    if args.contact_model_precision != "auto" and args.contact != "model":
        raise EvalOnlyMismatch(
            f"--contact-model-precision needs --contact model; the agent in {out} was trained "
            f"with --contact {trained_contact}: pass --contact model to feed it the model's "
            "contacts"
        )
    same_model = args.contact == "model" and trained_contact == "model"
    if args.model_map is None:
        args.model_map = trained.get("model_map") if same_model else None
        args.model_map = args.model_map or TRAINING_DEFAULTS["model_map"]
    if args.model_weights is None and same_model:
        args.model_weights = trained.get("model_weights")
    args.image_size = image_size_from_args(args)


def evaluate_saved(args, out: Path) -> dict:
    """Evaluate ``out/model.zip`` with its ``vecnormalize.pkl``.

    Evaluated with the contact source and sensors it was trained with, the result updates
    ``out/eval.json``; with another source (e.g. a ground-truth agent fed the model's
    contacts) it goes to ``out/eval_<source>.json``, with other sensor noise
    (``SENSOR_FIELDS`` of ``--env-config``) to ``out/eval_<source>_<field>-<value>.json``,
    and the training's own result is kept. The camera
    size is the training's (recorded in ``eval.json``): the EE pixel and the heatmap crop
    are in image pixels, so another size would feed the agent other observations. Options
    left out are the training's (:func:`fill_from_training`).
    """
    for name in ("model.zip", "vecnormalize.pkl"):
        if not (out / name).is_file():
            raise FileNotFoundError(f"--eval-only needs {out / name} from a training run")
    path = out / "eval.json"
    trained = json.loads(path.read_text()) if path.is_file() else {}
    fill_from_training(args, trained, out)
    model_map = args.model_map if args.contact == "model" else None
    weights = args.model_weights if args.contact == "model" else None
    source = _observation_source(args.contact, model_map, weights)
    trained_contact = trained.get("contact", args.contact)
    trained_source = _observation_source(
        trained_contact, trained.get("model_map"), trained.get("model_weights")
    )
    trained_env = dict(trained.get("env_config") or {})
    sensors = {k: args.env_config[k] for k in changed_fields(trained_env, args.env_config)}
    if args.blind_contacts and trained_contact == "none":
        raise EvalOnlyMismatch(
            f"--blind-contacts: the agent in {out} was trained with --contact none; it has no "
            "contact observations to blank"
        )
    if args.blind_contacts and args.residual is not None:
        raise EvalOnlyMismatch(
            f"--blind-contacts: the agent in {out} corrects a scripted baseline (--residual "
            f"{args.residual}), which would still read the contacts; it blanks an agent's "
            "contacts only where the agent acts alone"
        )
    if source != trained_source or sensors or args.blind_contacts:
        tags = [k + "-" + re.sub(r"[^\w.+-]", "", v) for k, v in sorted(sensors.items())]
        tags += ["blind"] if args.blind_contacts else []
        path = out / f"eval_{'_'.join([source, *tags])}.json"
    algorithm = RecurrentPPO if args.recurrent else PPO
    model = algorithm.load(out / "model.zip", device="cpu")
    set_bf16(model.policy, args.bf16)
    stats = load_normalization(
        out / "vecnormalize.pkl", model.observation_space, str(out / "model.zip")
    )
    video = None if args.no_video else path.with_suffix(".mp4")
    result = evaluate_both(model, stats, args, video)
    # What the training recorded of the agent and its run; task and contact source are this
    # evaluation's own (set below).
    keep = tuple(k for k in AGENT_SETTINGS if k not in SOURCE_SETTINGS) + (
        "timesteps",
        "n_envs",
        "train_seconds",
        "bc_episodes",
        "dagger_rounds",
        "bc",
        "bc_regularizer",
        "learning_rate",
        "lr_schedule",
        "target_kl",
        "n_steps",
        "batch_size",
        "n_epochs",
        "freeze_normalization",
        "critic_warmup",
        "critic_warmup_updates",
        "selection",
        "init_from",
        "init_task_config",
        "init_env_config",
    )
    result.update({k: trained[k] for k in keep if k in trained})
    result.update(
        task=args.task,
        contact=args.contact,
        model_map=model_map,
        model_weights=weights,
        contact_model_bf16=contact_model_bf16(args),
        seed=args.seed,
        bf16=args.bf16,
        # The training's compute setting, which its train_seconds were measured with (an
        # earlier --eval-only's record holds it as train_bf16, its own run as bf16).
        train_bf16=bool(trained.get("train_bf16", trained.get("bf16", False))),
    )
    if source != trained_source:
        result["trained_contact"] = trained_source
    if args.blind_contacts:
        result["blind_contacts"] = True
    if sensors:
        result.update(env_config=args.env_config, trained_env_config=trained_env)
    write_json(path, result)
    trained_sensors = trained_env or "the registered ones"
    print(
        f"{args.task} contact={source}{' blinded' if args.blind_contacts else ''} (trained "
        f"with {trained_source})"
        + (f", sensors {sensors} (trained with {trained_sensors})" if sensors else "")
        + ": success "
        f"{result['success_rate']:.0%} (mean action: {result['success_rate_mean_action']:.0%}) "
        f"over {args.eval_episodes} held-out seeds ({path})"
    )
    return result


def warm_start(model: PPO, venv: VecNormalize, args) -> tuple[dict, Demonstrations]:
    """``--bc-episodes``: clone the task's scripted baseline into ``model`` (and set
    ``venv``'s normalization from its episodes), then ``--dagger-rounds`` of DAgger; returns
    what eval.json records of it and the demonstrations (with DAgger's frames).

    The teacher reads the simulator's contacts whatever the agent is given, so agents with
    other ``--contact`` sources clone the same episodes and differ only in what they see.
    """
    env = env_from_args(args)
    scripted = (TEACHERS.get(args.teacher) or SCRIPTED_POLICIES[args.task]).for_env(env)
    if args.frame_stack > 1:
        # The scripted baseline acts on the current frame: the newest of the stack.
        def teacher(obs: dict, info: dict) -> np.ndarray:
            return scripted(newest_frame(env, obs), info)
    else:
        teacher = scripted
    first = DEMO_SEED_BASE + DEMO_SEEDS_PER_TRAINING_SEED * args.seed
    seeds = [first + i for i in range(args.bc_episodes)]
    bound = env.unwrapped.action_space.high
    demos = collect_demonstrations(env, teacher, seeds, bound, reset_teacher=scripted.reset)
    collected, teacher_success = len(demos), demos.success_rate
    if args.bc_successful_only:
        if not any(demos.successes):
            env.close()
            raise RuntimeError(
                f"--bc-successful-only: the teacher succeeded in none of its {len(seeds)} "
                "episodes; nothing to clone"
            )
        demos = demos.successful()
    report = behaviour_clone(
        model,
        venv,
        demos,
        epochs=args.bc_epochs,
        seed=args.seed,
        lr_schedule=args.bc_lr_schedule,
    )
    kept = ""
    if args.bc_successful_only:
        kept = f", cloned the {len(demos.seeds)} successful ({len(demos)} frames)"
    print(
        f"behaviour cloning: {args.bc_episodes} teacher episodes ({teacher_success:.0%} "
        f"successful, {collected} frames{kept}), action NLL {report.policy_nll[-1]:.3f}, "
        f"policy std {report.action_std[-1]:.3f}"
    )
    record = {
        "episodes": args.bc_episodes,
        "epochs": args.bc_epochs,
        "lr_schedule": args.bc_lr_schedule,
        "frames": collected,
        "teacher_success_rate": teacher_success,
        "successful_only": args.bc_successful_only,
        "cloned_episodes": len(demos.seeds),
        "cloned_frames": len(demos),
        "first_epoch_policy_nll": report.policy_nll[0],
        "final_policy_nll": report.policy_nll[-1],
        "final_value_mse": report.value_mse[-1],
        "final_action_std": report.action_std[-1],
    }
    if args.dagger_rounds:
        demos, rounds = dagger(
            model,
            venv,
            env,
            teacher,
            demos,
            args.dagger_rounds,
            args.dagger_episodes,
            first + args.bc_episodes,
            bound,
            epochs=args.dagger_epochs,
            reset_teacher=scripted.reset,
            sync_teacher=lambda: scripted.sync_target(env),
            seed=args.seed,
        )
        for r in rounds:
            print(
                f"DAgger round {r.round}: the policy succeeded in {r.policy_success_rate:.0%} "
                f"of {len(r.seeds)} training episodes; refitted on {r.frames} frames"
            )
        record["dagger"] = [
            {k: v for k, v in dataclasses.asdict(r).items() if k != "seeds"} for r in rounds
        ]
        record["dagger_episodes"], record["dagger_epochs"] = (
            args.dagger_episodes,
            args.dagger_epochs,
        )
    env.close()
    return record, demos


def step_size(args) -> float | LinearSchedule:
    """PPO's learning rate for ``--learning-rate`` and ``--lr-schedule``: the constant, or
    SB3's schedule of the progress remaining (1 at the run's first step, 0 at its last)."""
    if args.lr_schedule == "linear":
        return LinearSchedule(args.learning_rate, 0.0, 1.0)
    return args.learning_rate


def new_agent(venv, args, out: Path) -> tuple[PPO | RecurrentPPO, VecNormalize]:
    """A fresh PPO (or RecurrentPPO) agent on ``venv``, wrapped in a new VecNormalize."""
    venv = VecNormalize(venv, norm_obs_keys=vector_keys(venv.observation_space), gamma=0.98)
    policy_kwargs = {
        "log_std_init": -0.5,
        "features_extractor_class": ContactFeaturesExtractor,
        # Named, not judged from shapes: 8+ stacked frames of a vector look like a map.
        "features_extractor_kwargs": {
            "map_keys": tuple(k for k in MAP_KEYS if k in venv.observation_space.spaces)
        },
        "net_arch": {"pi": [128, 128], "vf": [128, 128]},
    }
    if args.recurrent:
        policy_kwargs["lstm_hidden_size"] = 128
    if args.separate_critic:
        # The control for --privileged-critic: its networks without its privileged input.
        policy_kwargs["share_features_extractor"] = False
    algorithm, policy = (
        (RecurrentPPO, "MultiInputLstmPolicy") if args.recurrent else (PPO, "MultiInputPolicy")
    )
    if args.privileged_critic:
        policy = AsymmetricPolicy
    model = algorithm(
        policy,
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        learning_rate=step_size(args),
        target_kl=args.target_kl,
        gamma=0.98,
        ent_coef=0.0,
        policy_kwargs=policy_kwargs,
        tensorboard_log=str(out / "tb"),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    return model, venv


def check_init_from(init: Path, args) -> dict[str, dict]:
    """``--init-from``: that the agent saved in ``init`` was trained with the observations
    and network of this run (``AGENT_SETTINGS``); ``ValueError`` naming the one that
    differs, ``FileNotFoundError`` without a saved agent there.

    The task's and env's configs (``--task-config``, ``--env-config``) may differ, a
    curriculum (e.g. a slide allowance imposed on an agent trained without one), as long as
    the observation space they give is the saved agent's. Returns those of the two that
    differ, as the saved agent was trained with them (empty when none does)."""
    for name in ("model.zip", "vecnormalize.pkl", "eval.json"):
        if not (init / name).is_file():
            raise FileNotFoundError(f"--init-from needs {init / name} from a training run")
    record = json.loads((init / "eval.json").read_text())
    changed: dict[str, dict] = {}
    for key in AGENT_SETTINGS:
        if key in ("model_map", "model_weights") and args.contact != "model":
            continue
        mine, theirs = getattr(args, key), record.get(key, TRAINING_DEFAULTS.get(key))
        if key in CURRICULUM_SETTINGS:
            if override_values(mine) != override_values(theirs):
                changed[key] = dict(theirs or {})
            continue
        if key in SWITCH_SETTINGS:
            theirs = bool(theirs)
        elif key == "frame_stack":
            theirs = int(theirs or 1)
        elif isinstance(mine, tuple | list):
            mine, theirs = list(mine), None if theirs is None else list(theirs)
        if mine != theirs:
            raise ValueError(
                f"--init-from {init}: that agent was trained with {key}={theirs!r}, this run "
                f"has {key}={mine!r}; its observations or network would not match"
            )
    if changed:
        saved = load_from_zip_file(init / "model.zip", device="cpu")[0]
        env = env_from_args(args)
        spaces = {"observation": env.observation_space, "action": env.action_space}
        env.close()
        for kind, space in spaces.items():
            if space != saved[kind + "_space"]:
                flags = " and ".join("--" + k.replace("_", "-") for k in changed)
                raise ValueError(
                    f"--init-from {init}: this run's {flags} give another {kind} space than "
                    f"that agent was trained with ({changed}); its network would not match"
                )
    return changed


def continue_from(init: Path, venv, args, out: Path) -> tuple[PPO | RecurrentPPO, VecNormalize]:
    """``--init-from``: the agent saved in ``init`` (its weights and normalization, checked
    by :func:`check_init_from`) on ``venv``, to train on with this run's learning rate,
    ``target_kl``, rollout and update sizes and seed."""
    stats = VecNormalize.load(str(init / "vecnormalize.pkl"), venv)
    stats.training, stats.norm_reward = True, True
    algorithm = RecurrentPPO if args.recurrent else PPO
    # SB3 sets these before it builds the rollout buffer, so the buffer takes n_steps.
    model = algorithm.load(
        init / "model.zip",
        env=stats,
        device="cpu",
        tensorboard_log=str(out / "tb"),
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
    )
    model.learning_rate, model.target_kl = step_size(args), args.target_kl
    model._setup_lr_schedule()  # the optimizer's rate is read from this schedule
    model.set_random_seed(args.seed)
    return model, stats


#: Options a --resume may change from the interrupted run's: how long it trains in all and
#: how it is evaluated and checkpointed, not what or how it learns.
RESUME_FREE_OPTIONS = (
    "timesteps",
    "eval_episodes",
    "no_video",
    "out",
    "resume",
    "checkpoint_every",
    "bf16",
)
#: Options whose state lives outside the saved agent (demonstrations, a value-head warm-up,
#: the best policy so far, the agent trained on): a run with them cannot be resumed.
NOT_RESUMABLE_OPTIONS = ("bc_episodes", "critic_warmup", "select_best", "init_from")


def resume_settings(args) -> dict:
    """The options a --resume must share with the run it resumes (JSON values)."""
    settings = {k: v for k, v in sorted(vars(args).items()) if k not in RESUME_FREE_OPTIONS}
    # As run.json reads it back: tuples as lists, paths as strings.
    return json.loads(json.dumps(settings, default=str))


def resume_checkpoint(
    args, settings: dict, out: Path, parser: argparse.ArgumentParser
) -> Checkpoint:
    """``--resume``: the latest checkpoint in ``out/checkpoints``, checked against this
    run's options (``settings``: :func:`resume_settings`; a usage error naming what does
    not fit)."""
    used = [key for key in NOT_RESUMABLE_OPTIONS if getattr(args, key)]
    if used:
        parser.error(
            f"--resume: a run with --{used[0].replace('_', '-')} keeps state outside the saved "
            "agent and cannot be resumed"
        )
    try:
        checkpoint = latest_checkpoint(out / "checkpoints")
    except ValueError as err:
        parser.error(f"--resume: {err}")
    if checkpoint is None:
        parser.error(
            f"--resume: {out / 'checkpoints'} holds no checkpoint (a run writes them with "
            "--checkpoint-every)"
        )
    theirs, mine = checkpoint.record.get("settings", {}), settings
    differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
    if differ:
        parser.error(
            f"--resume: {checkpoint.path} was trained with other options: "
            + ", ".join(f"{k}={theirs.get(k)!r} (now {mine.get(k)!r})" for k in differ)
        )
    if checkpoint.timesteps > args.timesteps:
        parser.error(
            f"--resume: {checkpoint.path} has trained {checkpoint.timesteps} steps, more than "
            f"--timesteps {args.timesteps}"
        )
    return checkpoint


def build_parser() -> argparse.ArgumentParser:
    """The command line of :func:`main` (options left out parse as None: see there)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # Options default to None so that --eval-only can tell the left-out ones, which it
    # takes from the training's eval.json, from the typed ones (TRAINING_DEFAULTS).
    parser.add_argument("--task", default=None, help="default BookInsertion-v0")
    parser.add_argument(
        "--contact",
        choices=("none", "ground_truth", "model"),
        default=None,
        help="contact observations (default ground_truth)",
    )
    parser.add_argument(
        "--model-map",
        choices=("probability", "peaks"),
        default=None,
        help="--contact model: the network's probability map (default), or its NMS peaks "
        "drawn as ground truth's heatmap is (same scale as ground truth; see "
        "Im2ContactObservation)",
    )
    parser.add_argument(
        "--model-weights",
        default=None,
        metavar="CKPT",
        help="--contact model: this checkpoint (a file, or a shipped name such as "
        "im2contact_small_poke, fine-tuned on ToolPoke-v0) instead of the default weights",
    )
    parser.add_argument("--timesteps", type=int, default=40_000)
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument(
        "--seed", type=int, default=None, help="training seed (default 0); picks the held-out seeds"
    )
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument(
        "--image-size",
        type=int,
        nargs=2,
        default=None,
        metavar=("H", "W"),
        help="camera image size; default 120 160 (240 320 for --contact model); with "
        "--eval-only, the size the agent was trained at",
    )
    parser.add_argument(
        "--heatmap-crop",
        type=int,
        nargs=2,
        default=None,
        metavar=("H", "W"),
        help="contact heatmap window around the EE, px; default 90 110 (the paper's). It is "
        "in pixels: scale it with --image-size to keep the scene area it shows",
    )
    parser.add_argument(
        "--observe-target",
        action="store_true",
        help="add obs['target_offset'], how far the impedance target leads the EE (m, world): "
        "the spring stretch that sets the force of the next touch; with --eval-only, taken "
        "from the training",
    )
    parser.add_argument(
        "--frame-stack",
        type=int,
        default=None,
        metavar="N",
        help="give the agent the last N frames of every observation key (default 1: only "
        "the current one; the policy has no other memory); with --eval-only, the training's",
    )
    parser.add_argument(
        "--stack-vectors-only",
        action="store_true",
        help="with --frame-stack: stack every key but the contact heatmap, which stays the "
        "current frame's (8 frames on the book tasks: 13 kB a frame instead of 82 kB, for "
        "--bc-episodes); with --eval-only, taken from the training",
    )
    parser.add_argument(
        "--hide-joint-velocities",
        action="store_true",
        help="zero the joint velocities in obs['proprio'], which tell the side of a touch "
        "nearly as the contacts do (examples/gap_side_probe.py); with --eval-only, taken from "
        "the training",
    )
    parser.add_argument(
        "--contact-memory",
        action="store_true",
        help="add obs['contact_memory'] and obs['contact_memory_age']: the contact points of "
        "the latest frame that had any, and how long ago (s), so the policy still knows "
        "where the book touched once it is lifted; needs --contact ground_truth or model; "
        "with --eval-only, taken from the training",
    )
    parser.add_argument(
        "--pool-touch",
        action="store_true",
        help="--contact-memory remembers the latest touch (the frames of contact in a row), "
        "pooled: its K points spread farthest apart, not only its last frame's "
        "(contact_gym.wrappers.ContactMemory pool_touch); with --eval-only, taken from the "
        "training",
    )
    parser.add_argument(
        "--contact-offsets",
        action="store_true",
        help="add obs['contact_offsets']: the contact points in the EE frame (score, x, y, z; "
        "m), where on the book it touches (with --contact-memory, their memory too); needs "
        "--contact ground_truth or model; with --eval-only, taken from the training",
    )
    parser.add_argument(
        "--recurrent",
        action="store_true",
        help="train an LSTM policy (sb3-contrib's RecurrentPPO, 128 units, actor and critic "
        "each their own) instead of the feed-forward one, so the agent can carry what it "
        "felt through the episode; with --eval-only, taken from the training",
    )
    parser.add_argument(
        "--privileged-critic",
        action="store_true",
        help="an asymmetric actor-critic: the critic also reads obs['privileged'], the "
        "task's simulator state (on the book tasks the gap's true place from the book, its "
        "width, the book's tilt, the slide and peak force so far), the actor never does, so the trained "
        "policy acts on what a robot sees (policies.asymmetric.AsymmetricPolicy); with "
        "--eval-only, taken from the training",
    )
    parser.add_argument(
        "--separate-critic",
        action="store_true",
        help="give the critic its own features extractor (SB3's share_features_extractor="
        "False), reading what the actor reads: --privileged-critic's networks without its "
        "privileged input, the control that tells which of the two made its difference; "
        "with --eval-only, taken from the training",
    )
    parser.add_argument(
        "--task-config",
        nargs="+",
        default=None,
        metavar="FIELD=VALUE",
        help="change fields of the task's config dataclass from the registered id's, e.g. "
        "--task-config slide_weight=0 max_slide=None (values are Python literals); recorded "
        "in eval.json; with --eval-only, the training's",
    )
    parser.add_argument(
        "--env-config",
        nargs="+",
        default=None,
        metavar="FIELD=VALUE",
        help="change fields of the task's EnvConfig (contact_gym.envs) from the registered "
        "id's, e.g. --env-config joint_velocity_noise_std=0.05 (rad/s), or \"depth_noise='tof'\" "
        "(a string's quotes quoted for the shell); recorded in eval.json; with --eval-only, "
        "the training's, of which the sensors' fields (joint_velocity_noise_std, depth_noise) "
        "may be changed to evaluate the agent under other noise (stored apart)",
    )
    parser.add_argument(
        "--residual",
        type=float,
        default=None,
        metavar="SCALE",
        help="residual RL: the agent's action corrects the task's scripted baseline "
        "(policies.residual.ResidualAction) by at most SCALE x the action bound, and "
        "obs['base_action'] shows the baseline's action; the baseline reads the contacts the "
        "agent is given (none with --contact none). Default: the agent acts alone; with "
        "--eval-only, the training's",
    )
    parser.add_argument(
        "--residual-blind-base",
        action="store_true",
        help="--residual: the baseline reads no contacts whatever --contact gives the agent, so "
        "agents with and without contacts correct the same controller; with --eval-only, "
        "the training's",
    )
    parser.add_argument(
        "--bc-episodes",
        type=int,
        default=0,
        metavar="N",
        help="warm-start PPO by behaviour cloning: run the task's scripted baseline "
        "(policies.scripted, with the simulator's contacts, whatever --contact gives the "
        "agent) for N episodes in the agent's env, fit the policy and value head to them, "
        "then train PPO for --timesteps (0: evaluate the cloned policy). Default 0: no warm "
        "start; not with --recurrent",
    )
    parser.add_argument(
        "--teacher",
        choices=tuple(TEACHERS),
        default=None,
        help="--bc-episodes: the teacher to clone; 'reactive' (book tasks): "
        "policies.reactive.ReactiveBookPolicy, which acts on the current frame and the "
        "latest touch, what --contact-memory --pool-touch shows the agent (default: the "
        "task's scripted baseline, policies.scripted)",
    )
    parser.add_argument(
        "--critic-warmup",
        type=int,
        default=0,
        metavar="STEPS",
        help="the first STEPS of --timesteps update only the value function, with the policy "
        "and the normalization held (policies.imitation.CriticWarmup): the cloned or saved "
        "policy's critic learns its own returns before PPO moves it; needs --bc-episodes or "
        "--init-from (default 0: off)",
    )
    parser.add_argument(
        "--bc-successful-only",
        action="store_true",
        help="clone the teacher's successful --bc-episodes only (filtered behaviour cloning: "
        "its failures slide, press or time out); DAgger's rounds are kept whole",
    )
    parser.add_argument(
        "--bc-epochs",
        type=int,
        default=30,
        help="passes over the demonstrations (--bc-episodes; default %(default)s)",
    )
    parser.add_argument(
        "--bc-lr-schedule",
        choices=CLONE_LR_SCHEDULES,
        default="constant",
        help=f"the cloning fit's step size (Adam, {CLONE_LEARNING_RATE:g}): constant, or "
        "annealed to 0 over the --bc-epochs on a cosine (default %(default)s); DAgger's "
        "refits keep it constant",
    )
    parser.add_argument(
        "--bc-coef",
        type=float,
        default=0.0,
        metavar="C",
        help="keep the cloning loss in PPO's training (policies.imitation.CloneRegularizer): "
        "after each PPO update, --bc-batches steps on C x the teacher actions' negative "
        "log-likelihood over the --bc-episodes demonstrations, C decaying by --bc-coef-decay "
        "per update (default 0: off)",
    )
    parser.add_argument(
        "--bc-coef-decay",
        type=float,
        default=0.95,
        help="factor on --bc-coef per PPO update (default %(default)s; 1: constant)",
    )
    parser.add_argument(
        "--bc-batches",
        type=int,
        default=10,
        help="cloning steps of 256 frames after each PPO update (--bc-coef; default %(default)s)",
    )
    parser.add_argument(
        "--dagger-rounds",
        type=int,
        default=0,
        metavar="R",
        help="after --bc-episodes, R rounds of DAgger: the cloned policy's mean action drives "
        "--dagger-episodes episodes, the scripted baseline labels their frames, and the "
        "policy is fitted again on all frames so far (default 0)",
    )
    parser.add_argument(
        "--dagger-episodes",
        type=int,
        default=200,
        help="episodes per DAgger round (default %(default)s)",
    )
    parser.add_argument(
        "--dagger-epochs",
        type=int,
        default=10,
        help="passes over all frames per DAgger round (default %(default)s)",
    )
    parser.add_argument(
        "--learning-rate", type=float, default=3e-4, help="PPO's Adam step size (default 3e-4)"
    )
    parser.add_argument(
        "--lr-schedule",
        choices=("constant", "linear"),
        default="constant",
        help="PPO's step size over the run: constant at --learning-rate, or linear from it "
        "to 0 at --timesteps (the PPO paper's annealing; with --init-from, over this run's "
        "steps) (default %(default)s)",
    )
    parser.add_argument(
        "--target-kl",
        type=float,
        default=None,
        help="stop an update's epochs once the policy's approximate KL divergence from the "
        "rollout's passes 1.5x this (SB3's target_kl; default None: no limit); keeps a "
        "warm-started policy from being torn from what it was fitted to",
    )
    parser.add_argument(
        "--n-steps",
        type=int,
        default=PPO_N_STEPS,
        help="PPO's rollout: frames per env between updates (an update learns from "
        "n-steps x n-envs frames; default %(default)s). Longer rollouts average the policy "
        "gradient over more episodes (on the NoSlide warm start 2048 did not lift the "
        "clones: docs/rl_results.md)",
    )
    parser.add_argument(
        "--batch-size",
        type=int,
        default=PPO_BATCH_SIZE,
        help="PPO's minibatch, frames (at most n-steps x n-envs; default %(default)s)",
    )
    parser.add_argument(
        "--n-epochs",
        type=int,
        default=PPO_N_EPOCHS,
        help="PPO's passes over each rollout (default %(default)s)",
    )
    parser.add_argument(
        "--freeze-normalization",
        action="store_true",
        help="keep the observation and return normalization (VecNormalize's statistics) "
        "fixed during PPO at those of the warm start (--bc-episodes: the demonstrations') or "
        "of the --init-from agent, so a cloned policy's inputs keep the scale it was fitted "
        "in; needs --bc-episodes or --init-from",
    )
    parser.add_argument(
        "--init-from",
        type=Path,
        default=None,
        metavar="DIR",
        help="train on from the agent saved in DIR (model.zip, vecnormalize.pkl, eval.json; "
        "e.g. a --bc-episodes --timesteps 0 run) instead of a fresh one; it must have been "
        "trained with the same task, contact source and observation options, and may have "
        "been trained with another --task-config or --env-config (a curriculum) that gives "
        "the same observation space; the saved agent's are recorded as init_task_config, "
        "init_env_config",
    )
    parser.add_argument(
        "--select-best",
        type=int,
        default=0,
        metavar="EPISODES",
        help="score the stochastic policy's success rate on EPISODES validation seeds "
        "(apart from the held-out ones) at the start, every --select-every steps and at the "
        "end of training, and keep the best-scoring policy with its normalization: it is the "
        "one saved and evaluated (default 0: off, the last policy); recorded as selection",
    )
    parser.add_argument(
        "--select-every",
        type=int,
        default=10_000,
        metavar="STEPS",
        help="--select-best: env steps (all envs together) between scorings (default 10000)",
    )
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=0,
        metavar="STEPS",
        help="write a checkpoint (the agent and its normalization) to --out/checkpoints/ "
        "every STEPS env steps (all envs together), each complete or absent, the older "
        "deleted, so that an interrupted run can go on with --resume (default 0: none)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="go on from the latest checkpoint in --out/checkpoints/ (--checkpoint-every) "
        "to --timesteps in all; the other options must be the interrupted run's. Continues "
        "the step-size schedule and the normalization statistics; the envs restart their "
        "episodes, so the result is not bit for bit an uninterrupted run's",
    )
    parser.add_argument(
        "--bf16",
        action="store_true",
        help="run the features extractor's heatmap CNN under bfloat16 autocast (cloning, "
        "PPO and evaluation): its minibatches 1.7-1.9x faster on a CPU with AMX (a cloning "
        "fit 1.5x), slower without bfloat16 units (benchmarks/extractor_speed.py); a "
        "compute setting, not the agent's",
    )
    parser.add_argument(
        "--contact-model-precision",
        choices=CONTACT_MODEL_PRECISIONS,
        default="auto",
        help="how --contact model runs its network: auto (default) bfloat16 autocast where "
        "the CPU has bfloat16 units, float32 elsewhere; fp32 or bf16 force one (e.g. to "
        "evaluate an agent as it was trained on another host; eval.json records "
        "contact_model_bf16). A compute setting, not the agent's",
    )
    parser.add_argument("--no-video", action="store_true")
    parser.add_argument(
        "--blind-contacts",
        action="store_true",
        help="with --eval-only: show the agent no contact at any frame (its contact heatmap "
        "and points all zeros, what it sees when nothing touches; contact_gym.wrappers."
        "BlindContacts), a test-time ablation of how much its success owes to its contact "
        "observations; writes eval_<source>_blind.json. Needs an agent trained with "
        "contacts, acting alone",
    )
    parser.add_argument(
        "--eval-only",
        action="store_true",
        help="skip training: evaluate the agent saved in --out; options left out are the "
        "training's (eval.json), another --contact source than the training's writes "
        "eval_<source>.json",
    )
    return parser


def with_training_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """``args`` with the options left out (None) as a training takes them:
    ``TRAINING_DEFAULTS``, the camera size of the contact source, one frame, the registered
    task config. Returns ``args``, changed in place."""
    for key, value in TRAINING_DEFAULTS.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    args.image_size = image_size_from_args(args)
    args.frame_stack = 1 if args.frame_stack is None else args.frame_stack
    args.task_config = args.task_config or {}
    args.env_config = args.env_config or {}
    return args


def check_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Turn the ``--task-config``/``--env-config`` items into overrides and refuse, as a usage
    error naming the options, any combination that would fail later or mean nothing: before
    the output folder is made and before the env subprocesses start."""
    try:
        args.task_config = parse_overrides(args.task_config)
        args.env_config = parse_overrides(args.env_config, "--env-config")
    except ValueError as err:
        parser.error(str(err))
    if args.frame_stack is not None and args.frame_stack < 1:
        parser.error(f"--frame-stack {args.frame_stack}: must be at least 1")
    if args.stack_vectors_only and not args.eval_only and (args.frame_stack or 1) < 2:
        parser.error(
            "--stack-vectors-only chooses what --frame-stack stacks: it needs --frame-stack 2 "
            "or more"
        )
    if args.residual is not None and not 0 < args.residual <= 2:
        parser.error(f"--residual {args.residual}: must be in (0, 2] (fraction of the bound)")
    if args.residual_blind_base and args.residual is None and not args.eval_only:
        parser.error("--residual-blind-base chooses the base of --residual: it needs --residual")
    if args.residual is not None and args.bc_episodes:
        parser.error(
            "--residual starts from the scripted baseline itself: not with --bc-episodes, "
            "which clones it into a policy acting alone"
        )
    if args.bc_episodes < 0 or args.bc_epochs < 1:
        parser.error("--bc-episodes must be at least 0 and --bc-epochs at least 1")
    if args.bc_lr_schedule != "constant" and not args.bc_episodes:
        parser.error("--bc-lr-schedule sets the cloning fit's step size: it needs --bc-episodes")
    if args.dagger_rounds < 0 or args.dagger_episodes < 1 or args.dagger_epochs < 1:
        parser.error("--dagger-rounds must be at least 0, --dagger-episodes/-epochs at least 1")
    if args.bc_coef < 0 or not 0 <= args.bc_coef_decay <= 1 or args.bc_batches < 1:
        parser.error("--bc-coef must be at least 0, --bc-coef-decay in [0, 1], --bc-batches >= 1")
    if args.freeze_normalization and not (args.bc_episodes or args.init_from is not None):
        parser.error(
            "--freeze-normalization keeps the normalization a warm start or a saved agent "
            "set; a fresh agent has none yet: it needs --bc-episodes or --init-from"
        )
    if args.bc_coef and not (args.bc_episodes and args.timesteps > 0):
        parser.error(
            "--bc-coef keeps cloning the --bc-episodes demonstrations during PPO: it needs "
            "--bc-episodes and --timesteps > 0"
        )
    if args.critic_warmup < 0 or args.critic_warmup >= max(args.timesteps, 1):
        parser.error("--critic-warmup must be at least 0 and below --timesteps")
    if args.critic_warmup and not (args.bc_episodes or args.init_from is not None):
        parser.error(
            "--critic-warmup fits the critic to a warm-started or saved policy; a fresh "
            "agent's policy has nothing to keep: it needs --bc-episodes or --init-from"
        )
    if args.critic_warmup and args.recurrent:
        parser.error("--critic-warmup holds a feed-forward policy; not with --recurrent")
    if not 1 <= args.eval_episodes <= 1000:
        parser.error(
            "--eval-episodes must be in [1, 1000] (the held-out seeds of one training seed), "
            f"got {args.eval_episodes}"
        )
    if args.select_best < 0 or args.select_best > 1000 or args.select_every < 1:
        parser.error(
            "--select-best must be in [0, 1000] (validation seeds of one training seed) and "
            "--select-every at least 1"
        )
    if args.select_best and (args.eval_only or args.timesteps == 0):
        parser.error(
            "--select-best chooses among a training's policies: not with --eval-only, and it "
            "needs --timesteps > 0"
        )
    if args.bc_successful_only and not args.bc_episodes:
        parser.error("--bc-successful-only filters the --bc-episodes demonstrations: it needs them")
    if args.teacher is not None and not args.bc_episodes:
        parser.error("--teacher chooses whom --bc-episodes clones: it needs --bc-episodes")
    task = args.task or TRAINING_DEFAULTS["task"]
    if args.teacher == "reactive" and not issubclass(
        SCRIPTED_POLICIES.get(task, object), BookPolicyBase
    ):
        parser.error(f"--teacher reactive acts on the book tasks; {task} is not one")
    if args.pool_touch and not args.contact_memory and not args.eval_only:
        # (--eval-only takes both from the training.)
        parser.error("--pool-touch chooses what --contact-memory remembers: it needs it")
    if args.dagger_rounds and not args.bc_episodes:
        parser.error("--dagger-rounds refines a cloned policy: it needs --bc-episodes")
    if args.bc_episodes + args.dagger_rounds * args.dagger_episodes > DEMO_SEEDS_PER_TRAINING_SEED:
        parser.error(
            f"--bc-episodes + --dagger-rounds x --dagger-episodes must be at most "
            f"{DEMO_SEEDS_PER_TRAINING_SEED} (the demonstration seeds of one training seed)"
        )
    if args.separate_critic and args.privileged_critic:
        parser.error(
            "--privileged-critic already gives the critic its own features extractor; "
            "--separate-critic is its control, without the privileged state"
        )
    if args.privileged_critic and args.recurrent:
        parser.error(
            "--privileged-critic gives the feed-forward PPO its critic; not with --recurrent"
        )
    if args.bc_episodes and args.recurrent:
        parser.error("--bc-episodes warm-starts the feed-forward policy; not with --recurrent")
    if args.init_from is not None and (args.bc_episodes or args.eval_only):
        parser.error(
            "--init-from starts training from a saved agent: not with --bc-episodes "
            "(which starts from the scripted baseline) or --eval-only"
        )
    if args.learning_rate <= 0 or (args.target_kl is not None and args.target_kl <= 0):
        parser.error("--learning-rate and --target-kl must be positive")
    if min(args.n_steps, args.batch_size, args.n_epochs) < 1:
        parser.error("--n-steps, --batch-size and --n-epochs must be at least 1")
    for flag, size in (("--image-size", args.image_size), ("--heatmap-crop", args.heatmap_crop)):
        if size is not None and min(size) < 1:
            parser.error(f"{flag} {size[0]} {size[1]}: rows and columns must be at least 1")
    if args.n_envs < 1:
        parser.error(f"--n-envs {args.n_envs}: must be at least 1")
    if args.n_steps * args.n_envs < 2:  # SB3 asserts it (advantages need two frames)
        parser.error("--n-steps x --n-envs must be at least 2 (frames in a rollout)")
    if args.batch_size > args.n_steps * args.n_envs:
        parser.error(
            f"--batch-size {args.batch_size} is more than a rollout holds (--n-steps "
            f"{args.n_steps} x --n-envs {args.n_envs} = {args.n_steps * args.n_envs} frames)"
        )
    if args.checkpoint_every < 0:
        parser.error(f"--checkpoint-every {args.checkpoint_every}: must be at least 0 (0: none)")
    if args.resume and args.eval_only:
        parser.error("--resume goes on training; --eval-only takes a trained agent")
    if args.bc_episodes and args.eval_only:
        parser.error("--bc-episodes is part of training; --eval-only takes a trained agent")
    if args.contact_model_precision != "auto" and (
        args.contact not in ("model", None) or (args.contact is None and not args.eval_only)
    ):
        # --eval-only may take --contact model from the training (checked there).
        parser.error(
            f"--contact-model-precision {args.contact_model_precision} sets how --contact "
            f"model runs its network; --contact {args.contact or 'ground_truth'} runs none"
        )
    if args.blind_contacts and not args.eval_only:
        parser.error(
            "--blind-contacts blanks a trained agent's contacts at test time: it needs "
            "--eval-only (an agent trained blind is --contact none)"
        )
    if args.timesteps < 0 or (args.timesteps == 0 and not args.bc_episodes):
        parser.error("--timesteps must be positive (0 only with --bc-episodes: the clone alone)")
    for flag in ("contact_memory", "contact_offsets"):
        if getattr(args, flag) and args.contact == "none":
            parser.error(
                f"--{flag.replace('_', '-')} needs contact observations "
                "(--contact ground_truth or model)"
            )
    if args.model_weights is not None:
        # --eval-only may take --contact model from the training (checked there).
        if args.contact not in ("model", None) or (args.contact is None and not args.eval_only):
            parser.error("--model-weights needs --contact model")
        if args.model_weights not in PRETRAINED and not Path(args.model_weights).is_file():
            parser.error(
                f"--model-weights {args.model_weights}: no such file, nor a name of the "
                f"shipped weights {sorted(PRETRAINED)}"
            )


def training_record(
    args: argparse.Namespace,
    checkpoint: Checkpoint | None,
    warmup: CriticWarmup | None,
    selector: BestCheckpoint | None,
    init_configs: dict[str, dict],
    train_s: float,
    eval_s: float,
) -> dict:
    """What ``eval.json`` records of a training run besides its evaluation: every setting that
    shaped the agent (so ``--eval-only`` can rebuild its env and a table can cite it), where it
    resumed, what the warm-up and the selection did, and the seconds spent."""
    return dict(
        task=args.task,
        contact=args.contact,
        model_map=args.model_map if args.contact == "model" else None,
        model_weights=args.model_weights,
        contact_model_bf16=contact_model_bf16(args),
        timesteps=args.timesteps,
        n_envs=args.n_envs,
        seed=args.seed,
        image_size=list(args.image_size),
        heatmap_crop=None if args.heatmap_crop is None else list(args.heatmap_crop),
        observe_target=args.observe_target,
        frame_stack=args.frame_stack,
        stack_vectors_only=args.stack_vectors_only,
        hide_joint_velocities=args.hide_joint_velocities,
        contact_memory=args.contact_memory,
        pool_touch=args.pool_touch,
        contact_offsets=args.contact_offsets,
        recurrent=args.recurrent,
        privileged_critic=args.privileged_critic,
        separate_critic=args.separate_critic,
        task_config=args.task_config,
        env_config=args.env_config,
        residual=args.residual,
        residual_blind_base=args.residual_blind_base,
        bc_episodes=args.bc_episodes,
        teacher=args.teacher,
        dagger_rounds=args.dagger_rounds,
        learning_rate=args.learning_rate,
        lr_schedule=args.lr_schedule,
        target_kl=args.target_kl,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        freeze_normalization=args.freeze_normalization,
        critic_warmup=args.critic_warmup,
        checkpoint_every=args.checkpoint_every or None,
        resumed_from=None if checkpoint is None else checkpoint.timesteps,
        critic_warmup_updates=None if warmup is None else warmup.updates,
        selection=None if selector is None else {"episodes": args.select_best, **selector.record()},
        init_from=None if args.init_from is None else str(args.init_from),
        **{"init_" + k: v for k, v in init_configs.items()},
        bf16=args.bf16,
        train_seconds=round(train_s, 1),
        eval_seconds=round(eval_s, 1),
    )


def main(argv: list[str] | None = None) -> dict:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_options(parser, args)
    # The options as a training would take them (for --eval-only, only to name the folder).
    named = {
        k: v if getattr(args, k) is None else getattr(args, k) for k, v in TRAINING_DEFAULTS.items()
    }
    # Checked before the output folder is made, and before the env subprocesses would die
    # of it with only a broken pipe to show.
    if named["task"] not in gym.registry:
        parser.error(
            f"--task {named['task']}: no such registered environment; contact-gym's tasks: "
            f"{', '.join(task_ids())}"
        )
    if named["task"] == "ContactPanda-v0":
        parser.error(
            "--task ContactPanda-v0: the exploration env has no reward or success to learn; "
            f"contact-gym's tasks: {', '.join(task_ids())}"
        )
    if named["seed"] < 0:
        parser.error(f"--seed {named['seed']}: must be at least 0 (Gymnasium seeds)")
    out = (
        args.out or Path("outputs") / f"ppo_{named['task']}_{named['contact']}_seed{named['seed']}"
    )
    if args.eval_only:
        # Before the folder is made: a mistyped --out must not leave an empty one behind.
        missing = [name for name in ("model.zip", "vecnormalize.pkl") if not (out / name).is_file()]
        if missing:
            parser.error(
                f"--eval-only: {out} has no {' and no '.join(missing)}; it needs the --out "
                "folder of a training run"
            )
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)

    if args.eval_only:
        return evaluate_saved(args, out)
    with_training_defaults(args)
    for flag, used in (("--bc-episodes", args.bc_episodes), ("--residual", args.residual)):
        if used and args.task not in SCRIPTED_POLICIES:
            parser.error(
                f"{flag}: {args.task} has no scripted baseline to build on; tasks with one: "
                f"{', '.join(sorted(SCRIPTED_POLICIES))}"
            )

    if args.task_config or args.env_config:
        # Checked here, where a bad field is a clear error, not in the env subprocesses.
        try:
            env_from_args(args).close()
        except ValueError as err:
            parser.error(str(err))
    init_configs: dict[str, dict] = {}
    if args.init_from is not None:
        try:
            init_configs = check_init_from(args.init_from, args)
        except (ValueError, FileNotFoundError) as err:
            parser.error(str(err))
    # Taken before anything below could change args.
    settings = resume_settings(args) if args.resume or args.checkpoint_every else {}
    checkpoint = resume_checkpoint(args, settings, out, parser) if args.resume else None
    venv = training_vec_env(args, parser)
    if checkpoint is not None:
        model, venv = continue_from(checkpoint.path, venv, args, out)
        print(f"--resume: from {checkpoint.path} ({checkpoint.timesteps} steps trained)")
    elif args.init_from is not None:
        model, venv = continue_from(args.init_from, venv, args, out)
    else:
        model, venv = new_agent(venv, args, out)
    set_bf16(model.policy, args.bf16)
    t0 = time.perf_counter()
    clone, demos = warm_start(model, venv, args) if args.bc_episodes else (None, None)
    clone_s = time.perf_counter() - t0
    regularizer = None
    if args.bc_coef:
        regularizer = CloneRegularizer(
            demos, venv, args.bc_coef, args.bc_coef_decay, args.bc_batches, seed=args.seed
        )
    if args.freeze_normalization:
        # The scale the agent was fitted in (the demonstrations' or the saved agent's) stays:
        # VecNormalize's running update would move a cloned policy's inputs under it as
        # PPO's rollouts leave the demonstrations' states.
        venv.training = False
    callbacks = [regularizer] if regularizer is not None else []
    warmup = None
    if args.critic_warmup:
        warmup = CriticWarmup(args.critic_warmup, venv)
        callbacks.append(warmup)
    selector = None
    if args.select_best:
        selector = BestCheckpoint(
            lambda m: evaluate(
                m, venv, args, args.select_best, None, seed_base=VALIDATION_SEED_BASE
            )["success_rate"],
            args.select_every,
            venv,
        )
        callbacks.append(selector)
    if args.checkpoint_every:
        callbacks.append(
            PeriodicCheckpoint(args.checkpoint_every, out / "checkpoints", {"settings": settings})
        )
    # SB3's bar draws only on a terminal: written to a log, a line a minute instead.
    on_terminal = sys.stderr.isatty()
    if not on_terminal:
        callbacks.append(ProgressLog(every_s=60.0))
    done = checkpoint.timesteps if checkpoint is not None else 0
    if args.timesteps > done:
        try:
            # A resumed run keeps its step count, so the step-size schedule goes on from there.
            model.learn(
                total_timesteps=args.timesteps - done,
                progress_bar=on_terminal,
                callback=callbacks or None,
                reset_num_timesteps=checkpoint is None,
            )
        except KeyboardInterrupt:
            saved = latest_checkpoint(out / "checkpoints") if args.checkpoint_every else None
            print(
                f"\ninterrupted at step {model.num_timesteps}; "
                + (
                    "no checkpoint was written (--checkpoint-every)"
                    if saved is None
                    else f"the latest checkpoint is {saved.path}: the same command with "
                    "--resume goes on from it"
                ),
                file=sys.stderr,
            )
            raise
    if selector is not None:
        selector.restore()
        print(
            f"--select-best: kept the policy of step {selector.best_step} "
            f"({selector.best_score:.0%} of {args.select_best} validation seeds; scored "
            + ", ".join(f"{s}: {v:.0%}" for s, v in selector.history)
            + ")"
        )
    del demos  # the demonstrations can take GBs; evaluation does not need them
    train_s = time.perf_counter() - t0
    # Each complete or absent: an interrupted save leaves no half-written agent to load.
    with atomic_path(out / "model.zip") as tmp:
        model.save(tmp)
    with atomic_path(out / "vecnormalize.pkl") as tmp:
        venv.save(str(tmp))
    venv.close()

    t0 = time.perf_counter()
    video = None if args.no_video else out / "eval.mp4"
    result = evaluate_both(model, venv, args, video)
    result.update(
        training_record(
            args, checkpoint, warmup, selector, init_configs, train_s, time.perf_counter() - t0
        )
    )
    if clone is not None:
        result["bc"] = {**clone, "seconds": round(clone_s, 1)}
    if regularizer is not None:
        result["bc_regularizer"] = {
            "coef": args.bc_coef,
            "decay": args.bc_coef_decay,
            "batches": args.bc_batches,
            "updates": regularizer.updates,
            "final_weight": regularizer.history[-1][0] if regularizer.history else None,
            "final_policy_nll": regularizer.history[-1][1] if regularizer.history else None,
        }
    write_json(out / "eval.json", result)
    print(
        f"{args.task} contact={args.contact}: success {result['success_rate']:.0%} "
        f"(mean action: {result['success_rate_mean_action']:.0%}) over "
        f"{args.eval_episodes} held-out seeds; trained {args.timesteps} steps"
        + ("" if checkpoint is None else f" (resumed at {checkpoint.timesteps})")
        + f" in {train_s:.0f} s;"
        f" wrote {out}"
    )
    return result


def cli(argv: list[str] | None = None) -> dict:
    """:func:`main` as the command line runs it: a mismatched ``--eval-only`` option is a
    usage error that names it (exit status 2), an interrupt ends with status 130 and the
    note of what it left (no traceback)."""
    try:
        return main(argv)
    except EvalOnlyMismatch as err:
        build_parser().error(str(err))
    except KeyboardInterrupt:
        sys.exit(130)  # what was saved has been said; a traceback would bury it


if __name__ == "__main__":
    cli()
