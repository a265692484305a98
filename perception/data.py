"""Contact-perception data: generation of HDF5 shards, the manifest, verification, dataset.

Training data comes from ContactPanda rollouts under the OU exploration policy
(:mod:`policies.exploration`, im2contact Appendix A), or, with ``GenerationConfig.task``,
from a task env's rollouts under its noisy scripted baseline
(:mod:`policies.noisy_scripted`), to fine-tune a model on that task. Episodes are grouped into *chunks*
of ``episodes_per_shard`` contiguous episode ids; :func:`generate_chunk` renders one
chunk into one shard file and is a pure function of ``(config, episode ids)``: the data do
not depend on which worker or backend ran it (``perception.generate`` runs chunks on local
processes; a Ray task can call :func:`generate_chunk` the same way).

Seeds
-----
Episode ``e`` of a run with base seed ``s`` uses ``episode_seed(s, e) = s * 100003 + e``
for ``env.reset(seed=...)`` and ``policy_seed(episode_seed)`` (a SeedSequence-derived
integer, so the policy's noise is not the env's random stream) for the policy. An episode
is named by its env and its env seed: a task's episode 3 is not ContactPanda-v0's.

File format (``format_version`` 1)
----------------------------------
An output directory holds ``manifest.json`` and shard files ``shard-{chunk:05d}.h5``; chunk
``c`` holds episodes ``c * episodes_per_shard`` up to (excluding)
``(c + 1) * episodes_per_shard`` (fewer in the last chunk). A shard is written as
``.shard-{chunk:05d}.h5.tmp`` and ``os.replace``-d to its name when complete.

Shard root attrs: ``format_version`` (1), ``contact_gym_version``, ``chunk_index``,
``episodes`` (ids), ``config`` (JSON of the generation config).

Group ``episodes/{episode_id:06d}``, with ``T`` recorded frames of size ``H x W``; frame
``t`` is the observation *after* the ``t``-th ``env.step`` (the reset observation is only
the previous image of frame 0's flow):

=========================  ===============  =================================================
dataset                    shape, dtype     content
=========================  ===============  =================================================
``depth``                  (T,H,W) uint16   depth in mm, ``round(depth_m * 1000)`` clipped to
                                            65535; 0 = no return. chunks (1,H,W), the
                                            config's codec (zstd 1; gzip 1 + shuffle before
                                            ``compression`` existed)
``rgb`` (if enabled)       (T,H,W,3) uint8  RGB; chunks (1,H,W,3), the codec
``flow``                   (T,H,W,2) f16    ``(du, dv)`` px from the previous frame to this
                                            one (the flow kind of the config; zeros for
                                            ``"none"``), rounded to ``flow_quantum`` (1/64
                                            px); chunks (1,H,W,2), the codec
``ee_uv``                  (T,2) float32    EE pixel ``(u, v)``
``proprio``                (T,21) float32   ``obs["proprio"]``
``contact_offsets``        (T+1,) int64     contacts of frame t: rows
                                            ``offsets[t]:offsets[t+1]`` of the arrays below
``contact_uv``             (N,2) float32    pixel ``(u, v)`` (meaningful where in_image)
``contact_pos``            (N,3) float32    position, world frame, m
``contact_depth``          (N,) float32     camera depth, m
``contact_visible``        (N,) bool        in the image and not occluded
``contact_in_image``       (N,) bool        projects into the image, in front of the camera
``contact_force``          (N,) float32     normal force, N
``contact_partner_kind``   (N,) uint8       index into ``contact_gym.contacts.PARTNER_KINDS``
``obj_ref``                (H,W) uint16     mm depth of only the robot and the held object,
                                            rendered right after reset (im2contact §3.3)
=========================  ===============  =================================================

Episode attrs: ``seed`` (int), ``policy_seed`` (int), ``K`` (3,3) float64,
``T_cam_world`` (4,4) float64 (the camera is fixed), ``held_object`` (JSON string of
``info["held_object"]``), ``num_frames`` (= T), ``diverged`` (bool: the physics diverged and
the episode stops before the diverged frame), and on ``obj_ref`` the attr ``obj_ref_ee_uv``
(2,) float32, the EE pixel at reset.

``manifest.json`` (written atomically by the coordinating process, after every completed
shard)::

    {"format_version": 1, "complete": bool,
     "config": {...GenerationConfig fields..., "environment": {...env/scene/camera/robot/
                impedance/OU configs...}},
     "versions": {"contact_gym", "mujoco", "numpy", "h5py", "hdf5", "opencv", "python"},
     "shards": {filename: {"sha256", "episodes": [ids], "frames": n, "bytes",
                           "contact_frames"}},
     "episodes": {str(id): {"seed", "policy_seed", "shard", "frames", "diverged"}}}

Reading: :func:`verify_dataset` checks checksums and structure and raises
:class:`CorruptDataError` naming the bad file; :class:`ContactFrameDataset` serves frames
as torch tensors; :func:`split_episodes` makes a deterministic train/val split.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import re
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import h5py
import hdf5plugin  # registers the zstd filter with HDF5: needed to read and write shards
import numpy as np
import torch

from contact_gym.config_checks import check_values
from perception.atomic import atomic_open

__all__ = [
    "FORMAT_VERSION",
    "MANIFEST_NAME",
    "MAX_GT",
    "ConfigMismatchError",
    "ContactFrameDataset",
    "CorruptDataError",
    "GenerationAborted",
    "GenerationConfig",
    "Manifest",
    "ShardRecord",
    "close_cached_envs",
    "config_diff",
    "episode_seed",
    "generate_chunk",
    "plan_chunks",
    "policy_seed",
    "quantize_flow",
    "record_from_shard",
    "sha256_file",
    "shard_name",
    "shared_episodes",
    "split_episodes",
    "tmp_name",
    "verify_dataset",
    "versions",
]

FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
#: Padding length of ``gt_uv`` in dataset items.
MAX_GT = 32
SEED_STRIDE = 100003
FLOW_KINDS = ("dis_depth", "dis_rgb", "none")
FLOW_PRESETS = ("ultrafast", "fast", "medium")
SHARD_RE = re.compile(r"^shard-(\d{5,})\.h5$")
TMP_RE = re.compile(r"^\.shard-(\d{5,})\.h5\.tmp$")

FRAME_DATASETS = ("depth", "flow", "ee_uv", "proprio")
CONTACT_DATASETS = (
    "contact_uv",
    "contact_pos",
    "contact_depth",
    "contact_visible",
    "contact_in_image",
    "contact_force",
    "contact_partner_kind",
)


# --------------------------------------------------------------------------------- errors
class CorruptDataError(ValueError):
    """A data file is missing, truncated, fails its checksum or lacks expected content."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path = os.fspath(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self):
        return (type(self), (self.path, self.reason))


class ConfigMismatchError(ValueError):
    """An output directory already holds data generated with a different config."""


class GenerationAborted(RuntimeError):
    """Generation of a chunk stopped early (its partial file was removed)."""


# --------------------------------------------------------------------------------- config
# codec -> allowed compression_level range
COMPRESSIONS: dict[str, tuple[int, int]] = {"zstd": (1, 22), "gzip": (0, 9), "none": (0, 9)}


#: Task envs whose rollouts can be recorded (``GenerationConfig.task``): env id -> module and
#: class names of the env and of its task config.
TASK_ENVS: dict[str, tuple[str, str, str]] = {
    "BookInsertion-v0": (
        "contact_gym.envs.book_insertion",
        "BookInsertionEnv",
        "BookInsertionConfig",
    ),
    "ToolPush-v0": ("contact_gym.envs.tool_push", "ToolPushEnv", "ToolPushConfig"),
    "ToolPoke-v0": ("contact_gym.envs.tool_poke", "ToolPokeEnv", "ToolPokeConfig"),
}


def _task_parts(task: str):
    """(module, env class, task config class) of a :data:`TASK_ENVS` id."""
    import importlib

    module_name, env_name, config_name = TASK_ENVS[task]
    module = importlib.import_module(module_name)
    return module, getattr(module, env_name), getattr(module, config_name)


def _default_episode_frames(task: str | None = None) -> int:
    from contact_gym.envs.contact_panda import EnvConfig

    env_cfg = (
        EnvConfig(action_mode="tick") if task is None else _task_parts(task)[0].default_env_config()
    )
    return int(round(env_cfg.episode_seconds * env_cfg.frame_hz))


@dataclass(frozen=True)
class GenerationConfig:
    """What a generation run produces; everything here is recorded in the manifest.

    Attributes
    ----------
    episodes:
        Number of episodes (ids ``0 .. episodes - 1``).
    seed:
        Base seed; see :func:`episode_seed`.
    episodes_per_shard:
        Episodes per chunk, i.e. per shard file.
    frames_per_episode:
        Frames recorded per episode; None means the env's full episode (150 at 10 Hz),
        resolved at construction. At most the full episode.
    width, height:
        Image size, px.
    rgb:
        Also store RGB images.
    flow:
        ``"dis_depth"``, ``"dis_rgb"`` (see :mod:`perception.flow`) or ``"none"`` (zeros).
    flow_preset:
        DIS preset, ``"ultrafast"``, ``"fast"`` or ``"medium"``.
    compression:
        Codec of the image datasets: ``"zstd"`` (HDF5 filter from ``hdf5plugin``; measured
        here on depth + flow frames: 0.8 ms to write and 0.7 ms to read a frame, 54 kB),
        ``"gzip"`` (with byte shuffle; built into HDF5, readable by any HDF5 tool: 1.8 /
        1.7 ms, 57 kB; datasets written before this option are gzip) or ``"none"``
        (0.4 / 0.4 ms, 461 kB).
    compression_level:
        Level of the codec: gzip 0..9, zstd 1..22; ignored for ``"none"``.
    flow_quantum:
        The stored flow is rounded to multiples of this, px (0: no rounding beyond
        float16). The default 1/64 px is far below DIS's accuracy, exact in float16 below
        32 px, and makes the flow ~4x smaller and ~3x faster to compress than raw float16.
    size_range:
        Override of the object dimension range (environment and held objects), m; None keeps
        Appendix A's (0.02, 0.3). For shifted test sets with unseen object sizes.
    camera_offset:
        Shift of the camera position (world frame, m), None for the default pose. The camera
        keeps looking at the same point, so this is a pose change of the whole test set, as
        after moving a real camera.
    task:
        None: ContactPanda-v0 (Appendix A's clutter and random held objects) under the OU
        exploration policy. A task env id of :data:`TASK_ENVS` (``"ToolPoke-v0"``, ...):
        that env with its default configs, driven by its scripted baseline with correlated
        action noise and blind episodes (:class:`policies.noisy_scripted.NoisyScriptedPolicy`),
        to fine-tune a model on a task's own objects and motions. Episodes then follow the
        task's length and end early where the task terminates (success).
    """

    episodes: int = 1
    seed: int = 0
    episodes_per_shard: int = 10
    frames_per_episode: int | None = None
    width: int = 320
    height: int = 240
    rgb: bool = False
    flow: str = "dis_depth"
    flow_preset: str = "fast"
    compression: str = "zstd"
    compression_level: int = 1
    flow_quantum: float = 1.0 / 64.0
    size_range: tuple[float, float] | None = None
    camera_offset: tuple[float, float, float] | None = None
    task: str | None = None

    def __post_init__(self) -> None:
        check_values(self)  # every number finite
        if self.task is not None and self.task not in TASK_ENVS:
            raise ValueError(
                f"task must be None (ContactPanda-v0) or one of {sorted(TASK_ENVS)}, "
                f"got {self.task!r}"
            )
        if self.task is not None and self.size_range is not None:
            raise ValueError("size_range applies to ContactPanda-v0's objects, not to a task env")
        full = _default_episode_frames(self.task)
        if self.frames_per_episode is None:
            object.__setattr__(self, "frames_per_episode", full)
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        if self.episodes_per_shard < 1:
            raise ValueError(f"episodes_per_shard must be >= 1, got {self.episodes_per_shard}")
        if not 1 <= self.frames_per_episode <= full:
            raise ValueError(
                f"frames_per_episode must be in [1, {full}] (the env's episode), "
                f"got {self.frames_per_episode}"
            )
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image size too small: {self.width}x{self.height}")
        if self.flow not in FLOW_KINDS:
            raise ValueError(f"flow must be one of {FLOW_KINDS}, got {self.flow!r}")
        if self.flow_preset not in FLOW_PRESETS:
            raise ValueError(f"flow_preset must be one of {FLOW_PRESETS}, got {self.flow_preset!r}")
        if not (np.isfinite(self.flow_quantum) and 0 <= self.flow_quantum <= 1):
            raise ValueError(f"flow_quantum must be in [0, 1] px, got {self.flow_quantum}")
        if self.compression not in COMPRESSIONS:
            raise ValueError(
                f"compression must be one of {tuple(COMPRESSIONS)}, got {self.compression!r}"
            )
        lo, hi = COMPRESSIONS[self.compression]
        if not lo <= self.compression_level <= hi:
            raise ValueError(
                f"compression_level for {self.compression} must be in {lo}..{hi}, "
                f"got {self.compression_level}"
            )
        if self.size_range is not None:
            object.__setattr__(self, "size_range", tuple(float(x) for x in self.size_range))
            lo, hi = self.size_range
            if not 0 < lo <= hi:
                raise ValueError(
                    f"size_range must be (low, high) with 0 < low <= high, got {self.size_range}"
                )
        if self.camera_offset is not None:
            offset = tuple(float(x) for x in self.camera_offset)
            if len(offset) != 3 or not np.isfinite(offset).all():
                raise ValueError(f"camera_offset must be 3 finite metres, got {offset}")
            object.__setattr__(self, "camera_offset", offset)

    # The env is built from exactly these configs, and the manifest records them.
    def env_configs(self) -> dict[str, Any]:
        from contact_gym import camera, control, robot, scene
        from contact_gym.envs.contact_panda import EnvConfig

        scene_kw = {} if self.size_range is None else {"size_range": self.size_range}
        camera_kw: dict[str, Any] = {"width": self.width, "height": self.height}
        if self.camera_offset is not None:
            default = camera.CameraConfig()
            camera_kw["position"] = tuple(np.add(default.position, self.camera_offset).tolist())
        if self.task is not None:
            from contact_gym.envs import task as task_env

            module, _, config_cls = _task_parts(self.task)
            return {
                "task_config": config_cls(),
                "scene_config": task_env.default_scene_config(),
                "camera_config": camera.CameraConfig(**camera_kw),
                "robot_config": robot.RobotConfig(),
                "impedance_config": task_env.default_impedance_config(),
                "env_config": module.default_env_config(),
            }
        return {
            "scene_config": scene.SceneConfig(**scene_kw),
            "camera_config": camera.CameraConfig(**camera_kw),
            "robot_config": robot.RobotConfig(),
            "impedance_config": control.ImpedanceConfig(),
            "env_config": EnvConfig(action_mode="tick"),
        }

    def obs_keys(self) -> tuple[str, ...]:
        keys = ("depth", "proprio", "ee_pixel")
        if self.rgb or self.flow == "dis_rgb":
            keys += ("rgb",)
        return keys

    def to_dict(self) -> dict[str, Any]:
        """JSON-able record of the config, including the environment and policy configs."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        env = {k: asdict(v) for k, v in self.env_configs().items()}
        if self.task is None:
            from policies.exploration import OUConfig

            env["ou_config"] = asdict(OUConfig())
        else:
            from policies.noisy_scripted import ScriptedNoiseConfig

            env["env_id"] = self.task
            env["scripted_noise_config"] = asdict(ScriptedNoiseConfig())
        env["seed_rule"] = f"episode_seed = seed * {SEED_STRIDE} + episode_id"
        out["environment"] = env
        return _jsonable(out)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GenerationConfig:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _jsonable(x: Any) -> Any:
    """Convert numpy arrays/scalars and tuples into plain JSON types (recursively)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def config_diff(old: dict[str, Any], new: dict[str, Any], prefix: str = "") -> list[str]:
    """Human-readable list of the keys where two config dicts differ."""
    out = []
    old, new = _jsonable(old), _jsonable(new)
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k, "<missing>"), new.get(k, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_diff(a, b, prefix + k + ".")
        elif a != b:
            out.append(f"{prefix}{k}: {a!r} != {b!r}")
    return out


def contact_tolerance_of(config: dict[str, Any]) -> float:
    """The contact-label tolerance (m) a dataset's manifest ``config`` was generated with.

    Datasets made before ``EnvConfig.contact_tolerance`` existed have touching-only labels: 0.
    """
    env = (config.get("environment") or {}).get("env_config") or {}
    return float(env.get("contact_tolerance", 0.0))


def episode_seed(base_seed: int, episode_id: int) -> int:
    """Seed of ``env.reset`` for an episode: ``base_seed * 100003 + episode_id``."""
    return int(base_seed) * SEED_STRIDE + int(episode_id)


def shared_episodes(
    ids: Iterable[int],
    seed: int | None,
    other_ids: Iterable[int],
    other_seed: int | None,
    task: str | None = None,
    other_task: str | None = None,
) -> set[int]:
    """The ids of ``ids`` (of data with base seed ``seed``) that are episodes of ``other_ids``.

    An episode is its env and its env seed: the same ids of data generated from another base
    seed, or of another env (``task``, :attr:`GenerationConfig.task`; None is
    ContactPanda-v0), are other episodes. Where either base seed is unknown (None: not
    recorded), ids of the same env are compared.
    """
    if task != other_task:
        return set()
    if seed is None or other_seed is None:
        return {int(e) for e in ids} & {int(e) for e in other_ids}
    others = {episode_seed(other_seed, e) for e in other_ids}
    return {int(e) for e in ids if episode_seed(seed, e) in others}


def policy_seed(ep_seed: int) -> int:
    """Seed of the policy of the episode with env seed ``ep_seed`` (a separate stream)."""
    return int(np.random.SeedSequence([int(ep_seed), 1]).generate_state(1, np.uint32)[0])


def shard_name(chunk_index: int) -> str:
    return f"shard-{int(chunk_index):05d}.h5"


def tmp_name(chunk_index: int) -> str:
    return f".shard-{int(chunk_index):05d}.h5.tmp"


def plan_chunks(cfg: GenerationConfig) -> list[tuple[int, list[int]]]:
    """``(chunk_index, episode_ids)`` of every chunk of a run."""
    k = cfg.episodes_per_shard
    return [
        (c, list(range(c * k, min((c + 1) * k, cfg.episodes))))
        for c in range((cfg.episodes + k - 1) // k)
    ]


def _chunk_index(cfg: GenerationConfig, episode_ids: list[int]) -> int:
    if not episode_ids:
        raise ValueError("episode_ids is empty")
    c = episode_ids[0] // cfg.episodes_per_shard
    expected = dict(plan_chunks(cfg)).get(c)
    if expected != episode_ids:
        raise ValueError(
            f"episode_ids {episode_ids} are not a chunk of this config "
            f"(episodes_per_shard={cfg.episodes_per_shard}, episodes={cfg.episodes})"
        )
    return c


def versions() -> dict[str, str]:
    import cv2
    import mujoco

    import contact_gym

    return {
        "contact_gym": contact_gym.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
        "h5py": h5py.version.version,
        "hdf5plugin": hdf5plugin.version,
        "hdf5": h5py.version.hdf5_version,
        "opencv": cv2.__version__,
        "python": platform.python_version(),
    }


def sha256_file(path: str | os.PathLike, fsync: bool = False) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
        if fsync:
            os.fsync(f.fileno())
    return h.hexdigest()


def _write_json_atomic(path: str, obj: Any) -> None:
    with atomic_open(path, "w", fsync=True) as f:
        json.dump(obj, f, indent=1, sort_keys=True)


# ------------------------------------------------------------------------------- records
@dataclass
class ShardRecord:
    """What :func:`generate_chunk` produced: one shard file (already renamed into place).

    ``timing`` holds seconds spent in ``reset`` (reset + object reference), ``step`` (env
    steps incl. rendering and contact extraction), ``flow``, ``write`` (conversion and
    HDF5 writes), ``finalize`` (closing the file, checksum, fsync, rename) and ``total``.
    """

    filename: str
    chunk_index: int
    episodes: list[int]
    seeds: list[int]
    policy_seeds: list[int]
    frames: list[int]
    diverged: list[bool]
    sha256: str
    bytes: int
    contact_frames: int
    in_image_contact_frames: int
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(sum(self.frames))


@dataclass
class Manifest:
    """In-memory ``manifest.json`` (episode ids as ints here, as strings in the file)."""

    root: str
    config: dict[str, Any]
    versions: dict[str, str]
    shards: dict[str, dict[str, Any]] = field(default_factory=dict)
    episodes: dict[int, dict[str, Any]] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    complete: bool = False

    @property
    def path(self) -> str:
        return os.path.join(self.root, MANIFEST_NAME)

    @property
    def episode_ids(self) -> list[int]:
        return sorted(self.episodes)

    @property
    def num_frames(self) -> int:
        return int(sum(e["frames"] for e in self.episodes.values()))

    @property
    def generation_config(self) -> GenerationConfig:
        return GenerationConfig.from_dict(self.config)

    def shard_path(self, filename: str) -> str:
        return os.path.join(self.root, filename)

    @classmethod
    def new(cls, root: str | os.PathLike, cfg: GenerationConfig) -> Manifest:
        return cls(root=os.fspath(root), config=cfg.to_dict(), versions=versions())

    @classmethod
    def load(cls, root: str | os.PathLike) -> Manifest:
        root = os.fspath(root)
        path = os.path.join(root, MANIFEST_NAME)
        if not os.path.isfile(path):
            raise CorruptDataError(path, "manifest.json not found (not a generated dataset?)")
        try:
            with open(path) as f:
                d = json.load(f)
            fv = d["format_version"]
            if fv != FORMAT_VERSION:
                raise CorruptDataError(
                    path, f"format_version {fv} is not supported (expected {FORMAT_VERSION})"
                )
            return cls(
                root=root,
                config=d["config"],
                versions=d.get("versions", {}),
                shards=d["shards"],
                episodes={int(k): v for k, v in d["episodes"].items()},
                format_version=fv,
                complete=bool(d.get("complete", False)),
            )
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as e:
            if isinstance(e, CorruptDataError):
                raise
            raise CorruptDataError(path, f"invalid manifest: {type(e).__name__}: {e}") from e

    def to_json(self) -> dict[str, Any]:
        return {
            "format_version": self.format_version,
            "complete": self.complete,
            "config": self.config,
            "versions": self.versions,
            "shards": self.shards,
            "episodes": {str(k): self.episodes[k] for k in sorted(self.episodes)},
        }

    def save(self) -> None:
        _write_json_atomic(self.path, self.to_json())

    def add_shard(self, rec: ShardRecord) -> None:
        self.shards[rec.filename] = {
            "sha256": rec.sha256,
            "episodes": list(rec.episodes),
            "frames": rec.num_frames,
            "bytes": rec.bytes,
            "contact_frames": rec.contact_frames,
        }
        for eid, s, ps, n, div in zip(
            rec.episodes, rec.seeds, rec.policy_seeds, rec.frames, rec.diverged, strict=True
        ):
            self.episodes[int(eid)] = {
                "seed": int(s),
                "policy_seed": int(ps),
                "shard": rec.filename,
                "frames": int(n),
                "diverged": bool(div),
            }

    def remove_shard(self, filename: str) -> None:
        entry = self.shards.pop(filename, None)
        if entry is not None:
            for eid in entry["episodes"]:
                self.episodes.pop(int(eid), None)


# ------------------------------------------------------------------------------ generation
_ENV_CACHE: dict[tuple, Any] = {}


def _get_env(cfg: GenerationConfig):
    """This process's ContactPanda env for ``cfg`` (built once; reused across chunks).

    Every episode starts with ``env.reset(seed=...)``, which rebuilds the scene, so reuse
    does not change the data.
    """
    # Everything the env is built from: a cached env of another scene or camera must not be
    # reused.
    key = (
        cfg.task,
        cfg.obs_keys(),
        json.dumps(_jsonable({k: asdict(v) for k, v in cfg.env_configs().items()}), sort_keys=True),
    )
    env = _ENV_CACHE.get(key)
    if env is None:
        import contact_gym  # noqa: F401  (sets MUJOCO_GL before mujoco is used)
        from contact_gym.envs.contact_panda import ContactPandaEnv

        for old in _ENV_CACHE.values():
            old.close()
        _ENV_CACHE.clear()
        env_cls = ContactPandaEnv if cfg.task is None else _task_parts(cfg.task)[1]
        env = env_cls(obs_keys=cfg.obs_keys(), **cfg.env_configs())
        _ENV_CACHE[key] = env
    return env


def close_cached_envs() -> None:
    """Close the env(s) that :func:`generate_chunk` keeps per process."""
    for env in _ENV_CACHE.values():
        env.close()
    _ENV_CACHE.clear()


def _make_flow_source(cfg: GenerationConfig):
    from perception.flow import make_flow

    if cfg.flow == "none":
        return make_flow("none", input_kind="depth")
    return make_flow(cfg.flow, preset=cfg.flow_preset)


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """float metres -> uint16 millimetres (0 stays 0 = no return; non-finite -> 0)."""
    d = np.multiply(np.asarray(depth, np.float32), np.float32(1000.0))
    d[~np.isfinite(d)] = 0.0
    np.rint(d, out=d)
    return np.clip(d, 0, 65535, out=d).astype(np.uint16)


def quantize_flow(flow: np.ndarray, quantum: float) -> np.ndarray:
    """Flow as stored: rounded to multiples of ``quantum`` px (if > 0), float16."""
    flow = np.asarray(flow, np.float32)
    if quantum > 0:
        flow = np.rint(flow / np.float32(quantum)) * np.float32(quantum)
    # torch's vectorized cast: bit-identical to numpy's (round to nearest even), ~25x faster
    return torch.from_numpy(np.ascontiguousarray(flow)).to(torch.float16).numpy()


_KIND_INDEX: dict[str, int] | None = None


def _partner_kind_codes(kinds: np.ndarray) -> np.ndarray:
    global _KIND_INDEX
    if _KIND_INDEX is None:
        from contact_gym.contacts import PARTNER_KINDS

        _KIND_INDEX = {k: i for i, k in enumerate(PARTNER_KINDS)}
    other = _KIND_INDEX["other"]
    return np.array([_KIND_INDEX.get(str(k), other) for k in kinds], dtype=np.uint8)


def _codec_options(compression: str, level: int) -> dict[str, Any]:
    """``create_dataset`` keywords of a GenerationConfig codec."""
    if compression == "zstd":
        # Byte shuffle measured no faster and only 15% smaller with zstd; plain zstd reads
        # at twice gzip's speed.
        return dict(hdf5plugin.Zstd(clevel=level))
    if compression == "gzip":
        return {"compression": "gzip", "compression_opts": level, "shuffle": True}
    return {}


def _frame_dataset(group, name, n, shape, dtype, codec: dict[str, Any]):
    """Per-frame image dataset, one chunk per frame, resizable along the frame axis."""
    return group.create_dataset(
        name,
        shape=(n, *shape),
        maxshape=(None, *shape),
        chunks=(1, *shape),
        dtype=dtype,
        track_times=False,
        **codec,
    )


def _write_episode(
    env,
    flow_src,
    cfg: GenerationConfig,
    episode_id: int,
    episodes_group: h5py.Group,
    timing: dict[str, float],
    progress: Callable[[int], None] | None,
    abort: Callable[[], bool] | None,
) -> tuple[int, bool, int, int]:
    """Roll out and write one episode; returns (frames, diverged, contact, in-image frames)."""
    from contact_gym.envs.contact_panda import PROPRIO_SLICES

    clock = time.perf_counter
    seed = episode_seed(cfg.seed, episode_id)
    p_seed = policy_seed(seed)
    T, H, W = cfg.frames_per_episode, cfg.height, cfg.width
    codec = _codec_options(cfg.compression, cfg.compression_level)

    t0 = clock()
    obs, info = env.reset(seed=seed)
    obj_ref = env.render_object_reference()
    if cfg.task is None:
        from policies.exploration import OUExplorationPolicy

        ou = OUExplorationPolicy(seed=p_seed)
        ou.reset(obs["proprio"][PROPRIO_SLICES["ee_pos"]])

        def policy(obs, info):
            return ou.act(env)
    else:
        from policies.noisy_scripted import NoisyScriptedPolicy

        policy = NoisyScriptedPolicy(env, cfg.task)
        policy.reset(seed=p_seed)
    t1 = clock()
    timing["reset"] += t1 - t0

    g = episodes_group.create_group(f"{episode_id:06d}")
    ds_depth = _frame_dataset(g, "depth", T, (H, W), np.uint16, codec)
    ds_flow = _frame_dataset(g, "flow", T, (H, W, 2), np.float16, codec)
    ds_rgb = _frame_dataset(g, "rgb", T, (H, W, 3), np.uint8, codec) if cfg.rgb else None
    ds_ref = g.create_dataset("obj_ref", data=depth_to_mm(obj_ref), track_times=False)
    ds_ref.attrs["obj_ref_ee_uv"] = np.asarray(obs["ee_pixel"], np.float32)
    timing["write"] += clock() - t1

    kind = flow_src.input_kind
    prev = obs[kind]
    ee_uv, proprio, offsets = [], [], [0]
    c_uv, c_pos, c_depth, c_vis, c_in, c_force, c_kind = [], [], [], [], [], [], []
    n = contact_frames = in_image_frames = 0
    diverged = False
    for t in range(T):
        if abort is not None and abort():
            raise GenerationAborted(f"aborted in episode {episode_id}, frame {t}")
        t0 = clock()
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        t1 = clock()
        timing["step"] += t1 - t0
        if info.get("physics_diverged", False):
            diverged = True  # the env handed back the last good state again: drop it
            break
        curr = obs[kind]
        fl = flow_src(prev, curr)
        prev = curr
        t2 = clock()
        timing["flow"] += t2 - t1

        ds_depth[t] = depth_to_mm(obs["depth"])
        ds_flow[t] = quantize_flow(fl, cfg.flow_quantum)
        if ds_rgb is not None:
            ds_rgb[t] = obs["rgb"]
        ee_uv.append(np.asarray(obs["ee_pixel"], np.float32))
        proprio.append(np.asarray(obs["proprio"], np.float32))
        c = info["contacts"]
        m = len(c)
        offsets.append(offsets[-1] + m)
        if m:
            c_uv.append(np.asarray(c.pixel, np.float32).reshape(m, 2))
            c_pos.append(np.asarray(c.pos_world, np.float32).reshape(m, 3))
            c_depth.append(np.asarray(c.cam_depth, np.float32))
            c_vis.append(np.asarray(c.visible, bool))
            c_in.append(np.asarray(c.in_image, bool))
            c_force.append(np.asarray(c.force_normal, np.float32))
            c_kind.append(_partner_kind_codes(c.partner_kind))
            contact_frames += 1
            in_image_frames += int(np.any(c.in_image))
        n += 1
        timing["write"] += clock() - t2
        if progress is not None:
            progress(1)
        if terminated or truncated:
            break

    t0 = clock()
    if n < T:
        for ds in (ds_depth, ds_flow, ds_rgb):
            if ds is not None:
                ds.resize(n, axis=0)

    def cat(parts, shape, dtype):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype)

    small = {
        "ee_uv": np.asarray(ee_uv, np.float32).reshape(n, 2),
        "proprio": np.asarray(proprio, np.float32).reshape(n, -1 if n else 21),
        "contact_offsets": np.asarray(offsets, np.int64),
        "contact_uv": cat(c_uv, (0, 2), np.float32),
        "contact_pos": cat(c_pos, (0, 3), np.float32),
        "contact_depth": cat(c_depth, (0,), np.float32),
        "contact_visible": cat(c_vis, (0,), bool),
        "contact_in_image": cat(c_in, (0,), bool),
        "contact_force": cat(c_force, (0,), np.float32),
        "contact_partner_kind": cat(c_kind, (0,), np.uint8),
    }
    for name, arr in small.items():
        g.create_dataset(name, data=arr, track_times=False)
    g.attrs["seed"] = seed
    g.attrs["policy_seed"] = p_seed
    g.attrs["K"] = np.asarray(info["K"], np.float64)
    g.attrs["T_cam_world"] = np.asarray(info["T_cam_world"], np.float64)
    g.attrs["held_object"] = json.dumps(_jsonable(info["held_object"]), sort_keys=True)
    g.attrs["num_frames"] = n
    g.attrs["diverged"] = diverged
    timing["write"] += clock() - t0
    return n, diverged, contact_frames, in_image_frames


def generate_chunk(
    cfg: GenerationConfig,
    episode_ids: Sequence[int],
    out_dir: str | os.PathLike,
    *,
    progress: Callable[[int], None] | None = None,
    abort: Callable[[], bool] | None = None,
) -> ShardRecord:
    """Generate one chunk of episodes into ``out_dir/shard-{chunk:05d}.h5``.

    A pure function of ``(cfg, episode_ids)`` as far as the file content goes: it can run in
    any process (it builds, and then reuses, one env per process). ``episode_ids`` must be
    exactly one chunk of :func:`plan_chunks`. The shard is written to
    ``.shard-{chunk:05d}.h5.tmp``, fsync-ed, checksummed and renamed; on any error or
    interruption the temporary file is removed. ``progress(n)`` is called after every
    recorded frame; ``abort()`` is polled before every step and, if it returns True, raises
    :class:`GenerationAborted`. The manifest is not touched: the coordinating process
    records the returned :class:`ShardRecord` (see :meth:`Manifest.add_shard`).
    """
    ids = [int(e) for e in episode_ids]
    c = _chunk_index(cfg, ids)
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    final, tmp = os.path.join(out_dir, shard_name(c)), os.path.join(out_dir, tmp_name(c))
    clock = time.perf_counter
    t_start = clock()
    timing = {"reset": 0.0, "step": 0.0, "flow": 0.0, "write": 0.0, "finalize": 0.0}
    env = _get_env(cfg)
    flow_src = _make_flow_source(cfg)
    from contact_gym import __version__ as cg_version

    seeds = [episode_seed(cfg.seed, e) for e in ids]
    frames, diverged = [], []
    contact_frames = in_image_frames = 0
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["contact_gym_version"] = cg_version
            f.attrs["chunk_index"] = c
            f.attrs["episodes"] = np.asarray(ids, np.int64)
            f.attrs["config"] = json.dumps(cfg.to_dict(), sort_keys=True)
            group = f.create_group("episodes")
            for eid in ids:
                n, div, cf, inf = _write_episode(
                    env, flow_src, cfg, eid, group, timing, progress, abort
                )
                frames.append(n)
                diverged.append(div)
                contact_frames += cf
                in_image_frames += inf
            t0 = clock()
        sha = sha256_file(tmp, fsync=True)
        if abort is not None and abort():
            raise GenerationAborted(f"aborted before renaming {tmp}")
        os.replace(tmp, final)
        _fsync_dir(out_dir)
        timing["finalize"] += clock() - t0
    except BaseException:
        try:
            os.remove(tmp)
        except FileNotFoundError:
            pass
        raise
    timing["total"] = clock() - t_start
    return ShardRecord(
        filename=shard_name(c),
        chunk_index=c,
        episodes=ids,
        seeds=seeds,
        policy_seeds=[policy_seed(s) for s in seeds],
        frames=frames,
        diverged=diverged,
        sha256=sha,
        bytes=os.path.getsize(final),
        contact_frames=contact_frames,
        in_image_contact_frames=in_image_frames,
        timing=timing,
    )


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# ------------------------------------------------------------------------------ verifying
def check_shard(path: str, manifest: Manifest, entry: dict[str, Any]) -> None:
    """Open a shard and check that it holds the episodes and datasets the manifest lists."""
    cfg = manifest.config
    H, W = int(cfg["height"]), int(cfg["width"])
    try:
        with h5py.File(path, "r") as f:
            if int(f.attrs.get("format_version", -1)) != FORMAT_VERSION:
                raise CorruptDataError(path, "missing or wrong format_version attribute")
            for eid in entry["episodes"]:
                key = f"episodes/{int(eid):06d}"
                if key not in f:
                    raise CorruptDataError(path, f"missing group {key}")
                g = f[key]
                n = int(manifest.episodes[int(eid)]["frames"])
                expect = {
                    "depth": (n, H, W),
                    "flow": (n, H, W, 2),
                    "ee_uv": (n, 2),
                    "proprio": (n, 21),
                    "contact_offsets": (n + 1,),
                    "obj_ref": (H, W),
                }
                if cfg.get("rgb"):
                    expect["rgb"] = (n, H, W, 3)
                for name in (*expect, *CONTACT_DATASETS):
                    if name not in g:
                        raise CorruptDataError(path, f"missing dataset {key}/{name}")
                for name, shape in expect.items():
                    if g[name].shape != shape:
                        raise CorruptDataError(
                            path, f"{key}/{name} has shape {g[name].shape}, expected {shape}"
                        )
                n_contacts = int(g["contact_offsets"][-1])
                for name in CONTACT_DATASETS:
                    if g[name].shape[0] != n_contacts:
                        raise CorruptDataError(
                            path, f"{key}/{name} has {g[name].shape[0]} rows, expected {n_contacts}"
                        )
    except CorruptDataError:
        raise
    except (OSError, KeyError, ValueError, RuntimeError) as e:
        raise CorruptDataError(path, f"cannot read HDF5 file ({type(e).__name__}: {e})") from e


def verify_dataset(root: str | os.PathLike, checksums: bool = True) -> Manifest:
    """Check a dataset directory and return its manifest.

    Every shard listed in ``manifest.json`` must exist, match its sha256 (unless
    ``checksums=False``), open with h5py and hold the listed episodes with the expected
    datasets and shapes. Raises :class:`CorruptDataError` naming the offending file.
    """
    manifest = Manifest.load(root)
    for name, entry in sorted(manifest.shards.items()):
        path = manifest.shard_path(name)
        if not os.path.isfile(path):
            raise CorruptDataError(path, "shard listed in manifest.json is missing")
        if checksums:
            sha = sha256_file(path)
            if sha != entry["sha256"]:
                raise CorruptDataError(
                    path,
                    f"sha256 {sha[:16]}... does not match manifest.json "
                    f"({entry['sha256'][:16]}...): the file is truncated or modified",
                )
        check_shard(path, manifest, entry)
    return manifest


def record_from_shard(path: str | os.PathLike, cfg: GenerationConfig) -> ShardRecord:
    """Rebuild the :class:`ShardRecord` of a complete shard file of ``cfg``.

    For a shard that was renamed into place but never recorded in the manifest (the
    coordinating process died in between). Raises :class:`CorruptDataError` unless the file
    is a complete, readable shard of exactly this config and one of its chunks.
    """
    path = os.fspath(path)
    name = os.path.basename(path)
    chunks = {shard_name(c): (c, ids) for c, ids in plan_chunks(cfg)}
    if name not in chunks:
        raise CorruptDataError(path, "not a shard name of this config")
    c, ids = chunks[name]
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            if int(attrs.get("format_version", -1)) != FORMAT_VERSION:
                raise CorruptDataError(path, "missing or wrong format_version attribute")
            diff = config_diff(json.loads(attrs.get("config", "{}")), cfg.to_dict())
            if diff:
                raise CorruptDataError(path, f"written with another config ({diff[0]})")
            if int(attrs["chunk_index"]) != c or list(map(int, attrs["episodes"])) != ids:
                raise CorruptDataError(path, "chunk index or episode ids do not match")
            seeds, p_seeds, frames, diverged = [], [], [], []
            contact_frames = in_image_frames = 0
            for eid in ids:
                g = f[f"episodes/{eid:06d}"]
                seeds.append(int(g.attrs["seed"]))
                p_seeds.append(int(g.attrs["policy_seed"]))
                frames.append(int(g.attrs["num_frames"]))
                diverged.append(bool(g.attrs["diverged"]))
                off = g["contact_offsets"][()]
                counts = np.diff(off)
                contact_frames += int(np.count_nonzero(counts))
                in_img = g["contact_in_image"][()]
                in_image_frames += sum(
                    bool(in_img[a:b].any()) for a, b in zip(off[:-1], off[1:], strict=True)
                )
    except CorruptDataError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
        raise CorruptDataError(path, f"cannot read HDF5 file ({type(e).__name__}: {e})") from e
    rec = ShardRecord(
        filename=name,
        chunk_index=c,
        episodes=ids,
        seeds=seeds,
        policy_seeds=p_seeds,
        frames=frames,
        diverged=diverged,
        sha256=sha256_file(path),
        bytes=os.path.getsize(path),
        contact_frames=contact_frames,
        in_image_contact_frames=in_image_frames,
    )
    probe = Manifest(root=os.path.dirname(path), config=cfg.to_dict(), versions={})
    probe.add_shard(rec)
    check_shard(path, probe, probe.shards[name])
    return rec


# ------------------------------------------------------------------------------- dataset
def _split_key(seed: int, episode_id: int) -> int:
    digest = hashlib.sha256(f"{int(seed)}:{int(episode_id)}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


def split_episodes(
    manifest: Manifest | str | os.PathLike | Sequence[int],
    val_fraction: float = 0.1,
    seed: int = 0,
) -> tuple[list[int], list[int]]:
    """Deterministic train/validation split of episode ids.

    Episodes are ranked by a hash of ``(seed, episode_id)``; the ``round(val_fraction * N)``
    lowest (at least 1 when ``val_fraction > 0`` and N >= 2) go to validation. The
    assignment depends only on the ids and the seed, not on their order or on workers.
    Accepts a :class:`Manifest`, a dataset directory or a sequence of ids.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if isinstance(manifest, Manifest):
        ids = manifest.episode_ids
    elif isinstance(manifest, (str, os.PathLike)):
        ids = Manifest.load(manifest).episode_ids
    else:
        ids = sorted(int(e) for e in manifest)
    n_val = int(round(val_fraction * len(ids)))
    if val_fraction > 0 and len(ids) >= 2:
        n_val = max(n_val, 1)
    ranked = sorted(ids, key=lambda e: (_split_key(seed, e), e))
    val = sorted(ranked[:n_val])
    train = sorted(ranked[n_val:])
    return train, val


class ContactFrameDataset(torch.utils.data.Dataset):
    """Frames of a generated dataset as dicts of torch tensors.

    Items (``H x W`` = the generated image size):

    * ``depth`` (1,H,W) float32 metres (0 = no return);
    * ``flow`` (2,H,W) float32 ``(du, dv)`` px, if ``load_flow``;
    * ``obj_ref`` (1,H,W) float32 metres (full frame) and ``obj_ref_ee_uv`` (2,) float32,
      if ``load_obj_ref``;
    * ``ee_uv`` (2,) float32;
    * ``target`` (1,H,W) float32: ``contact_gym.contacts.heatmap`` (``heatmap_sigma`` px)
      of the binary map of in-image contacts (only visible ones unless
      ``include_occluded``), built like ``contact_gym.contacts.contact_map`` from the stored
      pixels;
    * ``gt_uv`` (32,2) float32: the distinct contact pixels of that binary map, ``(u, v)`` in
      raster order (as ``perception.metrics.gt_pixels_from_map``), zero-padded;
      ``gt_count`` int64 (how many rows are valid, at most 32); ``gt_visible`` (32,) bool
      (some contact at that pixel is visible);
    * ``episode``, ``frame`` int64.

    Shapes are fixed, so the default collate works. HDF5 files are opened lazily, once per
    process (DataLoader workers each open their own) and kept open; nothing is preloaded.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        episodes: Sequence[int] | None = None,
        heatmap_sigma: float = 1.25,
        load_flow: bool = True,
        load_obj_ref: bool = True,
        verify: bool = True,
        include_occluded: bool = True,
    ):
        self.root = os.fspath(root)
        self.manifest = verify_dataset(self.root) if verify else Manifest.load(self.root)
        available = self.manifest.episodes
        if episodes is None:
            ids = self.manifest.episode_ids
        else:
            ids = [int(e) for e in episodes]
            missing = [e for e in ids if e not in available]
            if missing:
                raise KeyError(f"episodes {missing[:10]} are not in the dataset at {self.root}")
        self.episode_ids = ids
        frames = np.array([available[e]["frames"] for e in ids], dtype=np.int64)
        self._starts = np.concatenate([[0], np.cumsum(frames)]).astype(np.int64)
        self._shards = [available[e]["shard"] for e in ids]
        self.height = int(self.manifest.config["height"])
        self.width = int(self.manifest.config["width"])
        self.heatmap_sigma = float(heatmap_sigma)
        self.load_flow = load_flow
        self.load_obj_ref = load_obj_ref
        self.include_occluded = include_occluded
        self._files: dict[str, h5py.File] = {}
        self._pid: int | None = None
        self._contacts: OrderedDict[int, tuple] = OrderedDict()

    def __len__(self) -> int:
        return int(self._starts[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """``(episode_id, frame)`` of a dataset index."""
        n = len(self)
        if index < 0:
            index += n
        if not 0 <= index < n:
            raise IndexError(f"index {index} out of range for {n} frames")
        k = int(np.searchsorted(self._starts, index, side="right")) - 1
        return k, int(index - self._starts[k])

    # -- file handling
    def _file(self, shard: str) -> h5py.File:
        pid = os.getpid()
        if self._pid != pid:  # forked into a DataLoader worker: never share handles
            self._files = {}
            self._contacts = OrderedDict()
            self._pid = pid
        f = self._files.get(shard)
        if f is None:
            path = self.manifest.shard_path(shard)
            try:
                f = h5py.File(path, "r")
            except OSError as e:
                raise CorruptDataError(path, f"cannot open HDF5 file ({e})") from e
            self._files[shard] = f
        return f

    def close(self) -> None:
        for f in self._files.values():
            try:
                f.close()
            except Exception:
                pass
        self._files = {}

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_files"] = {}
        state["_contacts"] = OrderedDict()
        state["_pid"] = None
        return state

    def _episode_contacts(self, k: int, g: h5py.Group) -> tuple:
        hit = self._contacts.get(k)
        if hit is not None:
            self._contacts.move_to_end(k)
            return hit
        value = (
            g["contact_offsets"][()],
            g["contact_uv"][()],
            g["contact_in_image"][()],
            g["contact_visible"][()],
        )
        self._contacts[k] = value
        if len(self._contacts) > 256:
            self._contacts.popitem(last=False)
        return value

    def contact_pixels(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Distinct integer contact pixels ``(u, v)`` (raster order) and their visibility."""
        k, t = self.locate(index)
        return self._pixels(k, t, self._group(k))

    def _group(self, k: int) -> h5py.Group:
        return self._file(self._shards[k])[f"episodes/{self.episode_ids[k]:06d}"]

    def _pixels(self, k: int, t: int, g: h5py.Group) -> tuple[np.ndarray, np.ndarray]:
        offsets, uv, in_img, vis = self._episode_contacts(k, g)
        sl = slice(int(offsets[t]), int(offsets[t + 1]))
        mask = in_img[sl] if self.include_occluded else vis[sl]
        if not mask.any():
            return np.zeros((0, 2), np.int64), np.zeros(0, bool)
        sel = uv[sl][mask]
        u = np.clip(np.rint(sel[:, 0]).astype(np.int64), 0, self.width - 1)
        v = np.clip(np.rint(sel[:, 1]).astype(np.int64), 0, self.height - 1)
        flat = v * self.width + u
        uniq, inverse = np.unique(flat, return_inverse=True)
        visible = np.zeros(uniq.shape[0], bool)
        np.logical_or.at(visible, inverse, vis[sl][mask])
        return np.stack([uniq % self.width, uniq // self.width], axis=1), visible

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        from contact_gym.contacts import heatmap

        k, t = self.locate(int(index))
        path = self.manifest.shard_path(self._shards[k])
        try:
            g = self._group(k)
            depth = g["depth"][t].astype(np.float32) * np.float32(1e-3)
            item = {"depth": torch.from_numpy(depth[None])}
            if self.load_flow:
                flow = g["flow"][t].astype(np.float32)
                item["flow"] = torch.from_numpy(np.ascontiguousarray(flow.transpose(2, 0, 1)))
            if self.load_obj_ref:
                ref = g["obj_ref"]
                item["obj_ref"] = torch.from_numpy(
                    ref[()].astype(np.float32)[None] * np.float32(1e-3)
                )
                item["obj_ref_ee_uv"] = torch.from_numpy(
                    np.asarray(ref.attrs["obj_ref_ee_uv"], np.float32).reshape(2)
                )
            item["ee_uv"] = torch.from_numpy(np.asarray(g["ee_uv"][t], np.float32).reshape(2))
            pix, visible = self._pixels(k, t, g)
        except CorruptDataError:
            raise
        except (OSError, KeyError, ValueError, RuntimeError) as e:
            raise CorruptDataError(
                path, f"cannot read episode {self.episode_ids[k]} frame {t} ({e})"
            ) from e
        binary = np.zeros((self.height, self.width), np.uint8)
        binary[pix[:, 1], pix[:, 0]] = 1
        item["target"] = torch.from_numpy(heatmap(binary, self.heatmap_sigma)[None])
        m = min(len(pix), MAX_GT)
        gt = np.zeros((MAX_GT, 2), np.float32)
        gt[:m] = pix[:m]
        gt_vis = np.zeros(MAX_GT, bool)
        gt_vis[:m] = visible[:m]
        item["gt_uv"] = torch.from_numpy(gt)
        item["gt_count"] = torch.tensor(m, dtype=torch.int64)
        item["gt_visible"] = torch.from_numpy(gt_vis)
        item["episode"] = torch.tensor(self.episode_ids[k], dtype=torch.int64)
        item["frame"] = torch.tensor(t, dtype=torch.int64)
        return item
