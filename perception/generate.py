"""Generate contact-perception training data from ContactPanda rollouts.

Usage::

    python -m perception.generate --episodes 1000 --workers 8 --out data/contacts

Episodes run under the OU exploration policy (``--task ToolPoke-v0``: that task env under
its noisy scripted baseline, frames to fine-tune a model on with ``perception.train
--init``) and are written in chunks of
``--episodes-per-shard`` episodes to HDF5 shards (format: :mod:`perception.data`). Each
chunk is :func:`perception.data.generate_chunk`, a pure function of the config and its
episode ids, so the data do not depend on ``--workers`` or on the backend.

Backends: ``--workers 1`` runs everything in this process (easy to debug); more workers are
``multiprocessing`` processes started with the *spawn* method (each creates its own env and
its own EGL context, which must not be inherited through ``fork``) that take chunks from a
queue and report progress and finished shards back; only this process writes
``manifest.json``. ``--backend ray`` runs the chunks as Ray tasks on a local Ray instance or,
with ``--address``, on a cluster (:mod:`perception.ray_backend`; needs ``pip install
contact-gym[ray]``); with it ``--workers`` is the CPUs of a local instance, or caps the tasks
in flight on a cluster. Another backend only needs a ``run(cfg, tasks, out_dir,
on_progress, on_done)`` method, see :class:`InProcessBackend`.

Interrupting (Ctrl-C, SIGTERM, even SIGKILL) loses at most the chunks in flight: finished
shards are in the manifest; workers notice a dead parent and stop. Rerunning the same
command resumes: shards listed in the manifest with a matching checksum are kept, stale
temporary files and unlisted shards are removed, and only the missing chunks run. A
different config for an existing output directory is an error unless ``--overwrite``. A
run holds an exclusive lock on ``--out/.generate.lock``, so two runs cannot write one
directory at once.
"""

from __future__ import annotations

import argparse
import fcntl
import os
import queue
import signal
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any

from perception.data import (
    COMPRESSIONS,
    FLOW_KINDS,
    FLOW_PRESETS,
    MANIFEST_NAME,
    SHARD_RE,
    TASK_ENVS,
    TMP_RE,
    ConfigMismatchError,
    CorruptDataError,
    GenerationAborted,
    GenerationConfig,
    Manifest,
    ShardRecord,
    _jsonable,
    close_cached_envs,
    config_diff,
    generate_chunk,
    plan_chunks,
    record_from_shard,
    sha256_file,
    shard_name,
    versions,
)

__all__ = [
    "GenerationSummary",
    "InProcessBackend",
    "LocalProcessBackend",
    "main",
    "prepare_output",
    "run_generation",
]

Task = tuple[int, list[int]]
LOCK_NAME = ".generate.lock"
#: Seconds between a worker's progress messages (the first frame is reported at once).
PROGRESS_INTERVAL_S = 0.2


# ---------------------------------------------------------------------------- output dir
def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def prepare_output(
    cfg: GenerationConfig, out_dir: str | os.PathLike, overwrite: bool = False, log=print
) -> tuple[Manifest, list[Task], list[str]]:
    """Make ``out_dir`` ready for (resumed) generation.

    Returns the manifest (saved, holding only valid shards), the chunks still to generate
    and the names of the shards kept from an earlier run.
    """
    out = os.fspath(out_dir)
    os.makedirs(out, exist_ok=True)
    manifest_path = os.path.join(out, MANIFEST_NAME)
    names = os.listdir(out)
    if overwrite:
        for name in names:
            if SHARD_RE.match(name) or TMP_RE.match(name) or name == MANIFEST_NAME:
                _remove(os.path.join(out, name))
        names = os.listdir(out)

    new_config = cfg.to_dict()
    if os.path.exists(manifest_path):
        try:
            manifest = Manifest.load(out)
        except CorruptDataError as e:
            raise CorruptDataError(
                e.path, e.reason + "; use --overwrite to start over or choose another --out"
            ) from e
        diff = config_diff(_with_defaults(manifest.config), new_config)
        old_episodes = int(manifest.config.get("episodes", 0))
        if cfg.episodes > old_episodes:
            # Growing a dataset keeps its shards: episode seeds depend only on the base
            # seed and the episode id, so the first episodes are the same either way.
            diff = [d for d in diff if not d.startswith("episodes:")]
        if diff:
            # The options a user typed (task, size, ...) before the env records they imply.
            diff.sort(key=lambda d: d.startswith("environment."))
            shown = "; ".join(diff[:8]) + (f"; ... ({len(diff)} in all)" if len(diff) > 8 else "")
            raise ConfigMismatchError(
                f"{manifest_path} was written with a different config ({shown}). Rerun with "
                "the same options to resume, pass --overwrite to start over, or choose "
                "another --out."
            )
        old_versions, now = manifest.versions, versions()
        changed = {k: (old_versions.get(k), v) for k, v in now.items() if old_versions.get(k) != v}
        if changed and manifest.shards:
            warnings.warn(f"resuming {out} with different package versions {changed}", stacklevel=2)
        manifest.versions = now
        manifest.config = new_config
    elif any(SHARD_RE.match(n) for n in names):
        raise ConfigMismatchError(
            f"{out} holds shard files but no {MANIFEST_NAME}; pass --overwrite to start over "
            "or choose another --out"
        )
    else:
        manifest = Manifest.new(out, cfg)

    for name in names:  # stale temporary files of a killed run
        if TMP_RE.match(name):
            _remove(os.path.join(out, name))
            log(f"removed stale temporary file {name}")
    planned = plan_chunks(cfg)
    expected = {shard_name(c): ids for c, ids in planned}
    kept = []
    for name in sorted(manifest.shards):
        entry = manifest.shards[name]
        path = os.path.join(out, name)
        ok = (
            expected.get(name) == [int(e) for e in entry["episodes"]]
            and os.path.isfile(path)
            and sha256_file(path) == entry["sha256"]
        )
        if ok:
            kept.append(name)
        else:
            log(f"{name} is missing or does not match the manifest; regenerating it")
            manifest.remove_shard(name)
            _remove(path)
    for name in sorted(os.listdir(out)):  # renamed, but the run died before recording it
        if SHARD_RE.match(name) and name not in manifest.shards:
            path = os.path.join(out, name)
            try:
                rec = record_from_shard(path, cfg)
            except CorruptDataError as e:
                log(f"{name} is not in the manifest and not usable ({e.reason}); regenerating it")
                _remove(path)
                continue
            manifest.add_shard(rec)
            kept.append(name)
            log(f"{name} was complete but not in the manifest; recorded it")
    manifest.complete = len(kept) == len(planned)
    manifest.save()
    pending = [(c, ids) for c, ids in planned if shard_name(c) not in manifest.shards]
    return manifest, pending, kept


# Fields whose default changed when they were added: what a manifest without them meant.
_LEGACY_DEFAULTS: dict[str, Any] = {"compression": "gzip"}


def _with_defaults(old_config: dict[str, Any]) -> dict[str, Any]:
    """A manifest's config with the fields added since it was written at their defaults.

    Fields are added with a default that reproduces the earlier behaviour, so a dataset of
    an older version can still be resumed or grown.
    """
    defaults = {
        f.name: _LEGACY_DEFAULTS.get(f.name, f.default)
        for f in fields(GenerationConfig)
        if f.default is not MISSING and f.name not in old_config
    }
    out = {**defaults, **old_config}
    env = old_config.get("environment")
    if isinstance(env, dict):
        # The same for the env's own config records (e.g. EnvConfig.depth_noise).
        env = dict(env)
        for name, current in GenerationConfig(episodes=1).env_configs().items():
            if isinstance(env.get(name), dict):
                fresh = _jsonable(asdict(type(current)()))
                env[name] = {**{k: v for k, v in fresh.items() if k not in env[name]}, **env[name]}
        out["environment"] = env
    return out


class OutputLockedError(RuntimeError):
    """Another generation run holds the output directory."""


class _DirLock:
    """Exclusive lock of an output directory for the duration of a run."""

    def __init__(self, out_dir: str):
        self.path = os.path.join(out_dir, LOCK_NAME)
        self.fd: int | None = None

    def __enter__(self):
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            self.fd = None
            raise OutputLockedError(
                f"another perception.generate run is writing {os.path.dirname(self.path)}"
            ) from None
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


# ------------------------------------------------------------------------------ backends
class InProcessBackend:
    """Runs the chunks one after another in this process (``--workers 1``)."""

    workers = 1

    def run(
        self,
        cfg: GenerationConfig,
        tasks: Sequence[Task],
        out_dir: str,
        on_progress: Callable[[int], None],
        on_done: Callable[[ShardRecord], None],
    ) -> None:
        for _, ids in tasks:
            on_done(generate_chunk(cfg, ids, out_dir, progress=on_progress, abort=_stopping))


_stop_requested = False


def _stop_flag(signum, frame) -> None:
    """SIGTERM in a worker: finish the current frame, remove the tmp file, exit."""
    global _stop_requested
    _stop_requested = True


def _stop_and_interrupt(signum, frame) -> None:
    """SIGTERM in the coordinating process: like Ctrl-C (the flag survives a swallowed
    exception, e.g. one raised while a finalizer runs)."""
    _stop_flag(signum, frame)
    raise KeyboardInterrupt


def _stopping() -> bool:
    return _stop_requested


def _worker_main(cfg, out_dir, tasks, results, parent_pid) -> None:
    """Loop of one spawned worker: take chunks until the sentinel, report back."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    signal.signal(signal.SIGTERM, _stop_flag)  # -> generate_chunk aborts, removes its tmp
    # One core per worker: OpenCV's pool, and Mesa's llvmpipe rasterizer (CPU EGL) read
    # LP_NUM_THREADS when the env creates its GL context. GPU EGL ignores it.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    import cv2

    cv2.setNumThreads(1)

    def abort() -> bool:
        return _stop_requested or os.getppid() != parent_pid

    # Frames are reported in batches: a message per frame woke the parent ~100 times a
    # second per worker, and with as many workers as cores it took time from them.
    unreported = 0
    last_report = time.monotonic()

    def progress(n: int) -> None:
        nonlocal unreported, last_report
        unreported += n
        now = time.monotonic()
        if now - last_report >= PROGRESS_INTERVAL_S:
            flush_progress()
            last_report = now

    def flush_progress() -> None:
        nonlocal unreported
        if unreported:
            results.put(("progress", unreported))
            unreported = 0

    pid = os.getpid()
    try:
        while True:
            try:
                task = tasks.get(timeout=1.0)
            except queue.Empty:
                if abort():
                    return
                continue
            if task is None:
                return
            chunk_index, ids = task
            results.put(("start", chunk_index, pid))
            try:
                rec = generate_chunk(cfg, ids, out_dir, progress=progress, abort=abort)
            except GenerationAborted:
                return
            except Exception:
                results.put(("error", chunk_index, traceback.format_exc()))
                return
            flush_progress()
            results.put(("done", rec, pid))
    finally:
        close_cached_envs()


class WorkerError(RuntimeError):
    """A worker process failed."""


def _get(q, timeout: float):
    try:
        return q.get(timeout=timeout)
    except queue.Empty:
        return None


def _worker_failure(procs, remaining: int) -> str | None:
    for p in procs:
        if p.exitcode not in (None, 0):
            return f"worker {p.name} (pid {p.pid}) died with exit code {p.exitcode}"
    if all(p.exitcode is not None for p in procs):
        return f"all workers exited with {remaining} chunk(s) left"
    return None


class LocalProcessBackend:
    """``workers`` spawned processes taking chunks from a queue."""

    def __init__(self, workers: int):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers

    def run(
        self,
        cfg: GenerationConfig,
        tasks: Sequence[Task],
        out_dir: str,
        on_progress: Callable[[int], None],
        on_done: Callable[[ShardRecord], None],
    ) -> None:
        import multiprocessing as mp

        if not tasks:
            return
        ctx = mp.get_context("spawn")
        task_q, result_q = ctx.Queue(), ctx.Queue()
        for t in tasks:
            task_q.put(t)
        n_proc = min(self.workers, len(tasks))
        for _ in range(n_proc):
            task_q.put(None)
        procs = [
            ctx.Process(
                target=_worker_main,
                args=(cfg, out_dir, task_q, result_q, os.getpid()),
                name=f"generate-worker-{i}",
                daemon=True,
            )
            for i in range(n_proc)
        ]
        for p in procs:
            p.start()
        remaining = len(tasks)
        in_flight: dict[int, int] = {}  # worker pid -> chunk it is working on

        def handle(msg) -> None:
            nonlocal remaining
            if msg[0] == "progress":
                on_progress(msg[1])
            elif msg[0] == "start":
                in_flight[msg[2]] = msg[1]
            elif msg[0] == "done":
                rec = msg[1]
                in_flight.pop(msg[2], None)
                remaining -= 1
                on_done(rec)
            else:
                _, chunk_index, tb = msg
                raise WorkerError(f"worker failed on chunk {chunk_index}:\n{tb}")

        try:
            next_check = time.monotonic() + 1.0
            while remaining:
                if _stop_requested:
                    raise KeyboardInterrupt
                msg = _get(result_q, 0.5)
                if msg is not None:
                    handle(msg)
                if msg is not None and time.monotonic() < next_check:
                    continue
                next_check = time.monotonic() + 1.0
                if not any(p.exitcode is not None for p in procs):
                    continue
                while (msg := _get(result_q, 0.2)) is not None:  # drain what was sent
                    handle(msg)
                for p in procs:
                    if p.exitcode not in (None, 0) and p.pid in in_flight:
                        raise WorkerError(
                            f"worker {p.name} (pid {p.pid}) died with exit code {p.exitcode} "
                            f"while generating chunk {in_flight[p.pid]}"
                        )
                if remaining and all(p.exitcode is not None for p in procs):
                    raise WorkerError(f"all workers exited with {remaining} chunk(s) left")
        finally:
            for p in procs:
                if p.is_alive() and remaining:
                    p.terminate()
            for p in procs:
                p.join(timeout=10)
                if p.is_alive():
                    p.kill()
                    p.join()
            task_q.cancel_join_thread()
            task_q.close()
            result_q.close()


# ------------------------------------------------------------------------------- running
@dataclass
class GenerationSummary:
    out_dir: str
    frames: int = 0
    episodes: int = 0
    shards_written: int = 0
    shards_kept: int = 0
    seconds: float = 0.0
    #: seconds until the first frame was reported (process start-up, env creation, resume)
    startup_seconds: float = 0.0
    workers: int = 1
    contact_frames: int = 0
    in_image_contact_frames: int = 0
    timing: dict[str, float] = field(
        default_factory=lambda: {
            "reset": 0.0,
            "step": 0.0,
            "flow": 0.0,
            "write": 0.0,
            "finalize": 0.0,
        }
    )
    records: list[ShardRecord] = field(default_factory=list)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def steady_fps(self) -> float:
        """Frames/s after start-up (from the first reported frame on)."""
        dt = self.seconds - self.startup_seconds
        return (self.frames - 1) / dt if self.frames > 1 and dt > 0 else self.fps

    def text(self) -> str:
        if not self.frames:
            return f"{self.out_dir}: nothing to do ({self.shards_kept} shard(s) already complete)"
        share = self.contact_frames / self.frames
        share_img = self.in_image_contact_frames / self.frames
        per = {k: 1e3 * v / self.frames for k, v in self.timing.items()}
        return (
            f"{self.out_dir}: {self.frames} frames ({self.episodes} episodes, "
            f"{self.shards_written} shard(s) written, {self.shards_kept} kept) in "
            f"{self.seconds:.1f} s: {self.fps:.1f} frames/s, "
            f"{self.fps / self.workers:.1f} frames/s per worker ({self.workers} worker(s)); "
            f"{self.steady_fps:.1f} frames/s after {self.startup_seconds:.1f} s start-up; "
            f"frames with contact {100 * share:.1f}% (in image {100 * share_img:.1f}%)\n"
            f"worker time per frame: env step {per['step']:.1f} ms, flow {per['flow']:.1f} ms, "
            f"write {per['write']:.1f} ms, close+checksum+fsync {per['finalize']:.1f} ms, "
            f"reset+obj_ref {per['reset']:.1f} ms"
        )


def run_generation(
    cfg: GenerationConfig,
    out_dir: str | os.PathLike,
    workers: int = 1,
    overwrite: bool = False,
    progress: bool = True,
    backend=None,
    log=print,
) -> GenerationSummary:
    """Generate (or resume generating) the dataset of ``cfg`` into ``out_dir``."""
    from tqdm import tqdm

    out = os.fspath(out_dir)
    os.makedirs(out, exist_ok=True)
    if backend is None:
        backend = InProcessBackend() if workers <= 1 else LocalProcessBackend(workers)
    summary = GenerationSummary(out_dir=out, workers=getattr(backend, "workers", workers))
    t_start = time.perf_counter()
    with _DirLock(out):
        manifest, pending, kept = prepare_output(cfg, out, overwrite=overwrite, log=log)
        summary.shards_kept = len(kept)
        summary.workers = max(1, min(summary.workers, len(pending)))
        if kept:
            log(f"resuming {out}: {len(kept)} shard(s) complete, {len(pending)} to generate")
        total = sum(len(ids) for _, ids in pending) * cfg.frames_per_episode
        bar = tqdm(
            total=total, unit="frame", desc="generate", disable=not progress, dynamic_ncols=True
        )

        def on_progress(n: int) -> None:
            if not summary.startup_seconds:
                summary.startup_seconds = time.perf_counter() - t_start
            bar.update(n)

        def on_done(rec: ShardRecord) -> None:
            manifest.add_shard(rec)
            manifest.complete = len(manifest.shards) == len(plan_chunks(cfg))
            manifest.save()
            summary.records.append(rec)
            summary.frames += rec.num_frames
            summary.episodes += len(rec.episodes)
            summary.shards_written += 1
            summary.contact_frames += rec.contact_frames
            summary.in_image_contact_frames += rec.in_image_contact_frames
            for k in summary.timing:
                summary.timing[k] += rec.timing.get(k, 0.0)

        try:
            backend.run(cfg, pending, out, on_progress, on_done)
        finally:
            bar.close()
            # a backend may learn its parallelism only when it runs (Ray: the cluster's CPUs)
            summary.workers = max(1, min(getattr(backend, "workers", 1), len(pending) or 1))
    summary.seconds = time.perf_counter() - t_start
    return summary


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m perception.generate",
        description="Generate contact-perception training data (HDF5 shards + manifest.json) "
        "from ContactPanda rollouts under the OU exploration policy, or from a task env's "
        "rollouts (--task).",
    )
    p.add_argument("--episodes", type=int, required=True, help="number of episodes")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="local backend: worker processes (default 1: in-process); ray backend: CPUs of "
        "a new local Ray instance (default: all cores), or with --address the most tasks "
        "in flight",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local processes (default) or Ray tasks (pip install contact-gym[ray])",
    )
    p.add_argument(
        "--address",
        default=None,
        help="ray backend: cluster address ('auto': the cluster of this node, HOST:6379, "
        "ray://HOST:10001); default: RAY_ADDRESS, else a new local Ray instance",
    )
    p.add_argument(
        "--ray-transfer",
        choices=("shared", "object-store"),
        default="shared",
        help="ray backend: tasks write shards into --out, which all nodes must share "
        "(default), or ship them to this process through the object store",
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--episodes-per-shard", type=int, default=10)
    p.add_argument(
        "--frames-per-episode", type=int, default=None, help="default: the full episode (150)"
    )
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--rgb", action="store_true", help="also store RGB images")
    p.add_argument("--flow", choices=FLOW_KINDS, default="dis_depth")
    p.add_argument("--flow-preset", choices=FLOW_PRESETS, default="fast")
    p.add_argument(
        "--flow-quantum", type=float, default=1.0 / 64.0, help="round stored flow to this, px"
    )
    p.add_argument(
        "--compression",
        choices=tuple(COMPRESSIONS),
        default="zstd",
        help="codec of the image datasets (default zstd; datasets made before it are gzip: "
        "pass --compression gzip to grow one)",
    )
    p.add_argument("--compression-level", type=int, default=1, help="codec level (default 1)")
    p.add_argument(
        "--size-range",
        type=float,
        nargs=2,
        default=None,
        metavar=("LOW", "HIGH"),
        help="object dimension range, m (shifted sets; default Appendix A's)",
    )
    p.add_argument(
        "--camera-offset",
        type=float,
        nargs=3,
        default=None,
        metavar=("DX", "DY", "DZ"),
        help="camera position shift, m (shifted sets)",
    )
    p.add_argument(
        "--task",
        choices=sorted(TASK_ENVS),
        default=None,
        help="record this task env under its noisy scripted baseline instead of "
        "ContactPanda-v0 under OU exploration (data to fine-tune a model on a task)",
    )
    p.add_argument("--overwrite", action="store_true", help="discard existing data in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = GenerationConfig(
            episodes=args.episodes,
            seed=args.seed,
            episodes_per_shard=args.episodes_per_shard,
            frames_per_episode=args.frames_per_episode,
            width=args.width,
            height=args.height,
            rgb=args.rgb,
            flow=args.flow,
            flow_preset=args.flow_preset,
            flow_quantum=args.flow_quantum,
            compression=args.compression,
            compression_level=args.compression_level,
            size_range=args.size_range,
            camera_offset=args.camera_offset,
            task=args.task,
        )
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"error: --workers must be >= 1, got {args.workers}", file=sys.stderr)
        return 2
    backend = None
    if args.backend == "ray":
        try:
            import ray  # noqa: F401

            from perception.ray_backend import RayBackend
        except ImportError:
            print("error: --backend ray needs ray: pip install 'contact-gym[ray]'", file=sys.stderr)
            return 2
        local = args.address is None and not os.environ.get("RAY_ADDRESS")
        backend = RayBackend(
            address=args.address,
            num_cpus=args.workers if local else None,
            max_in_flight=None if local else args.workers,
            transfer=args.ray_transfer.replace("-", "_"),
        )
    elif args.address is not None:
        print("error: --address needs --backend ray", file=sys.stderr)
        return 2
    import threading

    global _stop_requested
    _stop_requested = False
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        old_handler = signal.signal(signal.SIGTERM, _stop_and_interrupt)
    try:
        summary = run_generation(
            cfg,
            args.out,
            workers=args.workers or 1,
            overwrite=args.overwrite,
            progress=not args.no_progress,
            backend=backend,
        )
    except (
        ConfigMismatchError,
        CorruptDataError,
        WorkerError,
        OutputLockedError,
        ConnectionError,
    ) as e:  # ConnectionError: no Ray cluster at --address
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, GenerationAborted):
        print(
            f"\ninterrupted: finished shards in {args.out} are kept; rerun the same command "
            "to resume",
            file=sys.stderr,
        )
        return 130
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
    print(summary.text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
