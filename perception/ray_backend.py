"""Ray backend of :mod:`perception.generate`: chunks of episodes as Ray tasks on a cluster.

Usage::

    # one machine (starts a local Ray instance with --workers CPUs, default: all cores)
    python -m perception.generate --backend ray --episodes 100 --out data/contacts
    # a running cluster (`ray start --head` on one node, `ray start --address HEAD:6379` on
    # the others), from a node of the cluster:
    python -m perception.generate --backend ray --address auto --episodes 4500 --out /shared/x

Every chunk is one Ray task (``num_cpus=1``) that calls
:func:`perception.data.generate_chunk`, a pure function of ``(config, episode ids)``: the
shards are byte-for-byte those of the local backends, whatever the number of nodes or
workers. The driver (the process running ``perception.generate``) collects the finished
chunks with ``ray.wait`` as they complete and records each in ``manifest.json`` right away, so
an interrupted run resumes exactly like a local one (only the driver writes the manifest).

Storage: by default (``transfer="shared"``) a task writes its shard straight into ``out_dir``,
which must therefore be the same directory on every node (NFS, Lustre, a cloud file
system such as EFS/Filestore, ...); the driver checks that each finished shard is visible to
it with the reported size and stops with an error otherwise. Without shared storage use
``transfer="object_store"`` (``--ray-transfer object-store``): the task writes the shard to a
local temporary directory and returns its bytes through Ray's object store; the driver writes
it into ``out_dir`` (temporary name, fsync, checksum check, rename) -- same files, but every
shard passes through the driver's node (about 90 MB per 10-episode shard at 320x240).

Workers run with ``MUJOCO_GL=egl`` and ``LP_NUM_THREADS=1`` (one rasterizer thread per task
with CPU EGL; ignored by GPU EGL), set in the tasks' ``runtime_env`` (merged with a job-level
one). Ray retries a task whose worker or node died (``max_retries``); an exception raised by
:func:`~perception.data.generate_chunk` stops the run with :class:`WorkerError`. Ctrl-C
cancels the tasks in flight (their temporary files are removed by the task or, if a node is
gone, by the next run's resume).

``ray`` is an optional dependency: ``pip install contact-gym[ray]``.
"""

from __future__ import annotations

import os
import socket
import tempfile
import time
from collections.abc import Callable, Sequence
from typing import Any

from perception.data import (
    GenerationConfig,
    ShardRecord,
    generate_chunk,
    sha256_file,
    shard_name,
    tmp_name,
)

__all__ = ["RayBackend", "WORKER_ENV_VARS", "TRANSFERS"]

Task = tuple[int, list[int]]

#: Environment of every Ray worker that runs a chunk (merged into the task's runtime_env).
WORKER_ENV_VARS = {"MUJOCO_GL": "egl", "LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
TRANSFERS = ("shared", "object_store")
PROGRESS_INTERVAL_S = 0.5
CANCEL_WAIT_S = 10.0


def _import_ray():
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ImportError(
            "the Ray backend needs the optional dependency ray: pip install 'contact-gym[ray]'"
        ) from e
    return ray


# ----------------------------------------------------------------------------- worker side
class _BatchedProgress:
    """``progress(n)`` of a task: sends the frame count to the driver's counter actor at most
    every :data:`PROGRESS_INTERVAL_S` (one actor call per frame would be wasteful)."""

    def __init__(self, counter) -> None:
        self.counter = counter
        self.pending = 0
        self.last = time.monotonic()

    def __call__(self, n: int) -> None:
        self.pending += int(n)
        if time.monotonic() - self.last >= PROGRESS_INTERVAL_S:
            self.flush()

    def flush(self) -> None:
        if self.counter is not None and self.pending:
            self.counter.add.remote(self.pending)
        self.pending = 0
        self.last = time.monotonic()


def _run_chunk(
    cfg: GenerationConfig, ids: list[int], out_dir: str, transfer: str, counter
) -> tuple[ShardRecord, bytes | None, str]:
    """Body of the Ray task: one chunk -> (record, shard bytes if shipped, host)."""
    for k, v in WORKER_ENV_VARS.items():  # runtime_env sets them; also when run directly
        os.environ.setdefault(k, v)
    import cv2

    cv2.setNumThreads(1)
    progress = _BatchedProgress(counter)
    host = socket.gethostname()
    try:
        if transfer == "shared":
            return generate_chunk(cfg, ids, out_dir, progress=progress), None, host
        with tempfile.TemporaryDirectory(prefix="contact-gym-shard-") as tmp:
            rec = generate_chunk(cfg, ids, tmp, progress=progress)
            with open(os.path.join(tmp, rec.filename), "rb") as f:
                data = f.read()
        return rec, data, host
    finally:
        progress.flush()


class _ProgressCounter:
    """Frames reported by the tasks since the driver last asked (a tiny Ray actor)."""

    def __init__(self) -> None:
        self.n = 0

    def add(self, n: int) -> None:
        self.n += int(n)

    def take(self) -> int:
        n, self.n = self.n, 0
        return n


# ----------------------------------------------------------------------------- driver side
def _write_shipped(out_dir: str, rec: ShardRecord, data: bytes) -> None:
    """Write a shard received through the object store like generate_chunk would."""
    from perception.data import _fsync_dir

    final = os.path.join(out_dir, shard_name(rec.chunk_index))
    tmp = os.path.join(out_dir, tmp_name(rec.chunk_index))
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        sha = sha256_file(tmp)
        if sha != rec.sha256:
            raise OSError(f"shard {rec.filename} arrived corrupted (sha256 {sha} != {rec.sha256})")
        os.replace(tmp, final)
        _fsync_dir(out_dir)
    except BaseException:
        try:
            os.remove(tmp)
        except FileNotFoundError:
            pass
        raise


class RayBackend:
    """Runs the chunks as Ray tasks; see the module docstring.

    Parameters
    ----------
    address : str, optional
        Ray cluster address (``"auto"``: the cluster this node belongs to, ``"HOST:6379"``,
        ``"ray://HOST:10001"`` for Ray Client). None: the cluster of ``RAY_ADDRESS`` if set,
        else a new local Ray instance for the duration of the run. Ignored when Ray is
        already initialized in this process (e.g. by a test or a notebook).
    num_cpus : int, optional
        CPUs of a *new local* instance (default: all cores). Not used with a cluster.
    max_in_flight : int, optional
        At most this many tasks submitted at once (default: twice the cluster's CPUs, so
        that the scheduler always has work and Ctrl-C has little to cancel).
    transfer : ``"shared"`` or ``"object_store"``
        How shards get into ``out_dir``: written there by the task (shared file system) or
        shipped back through the object store and written by the driver.
    max_retries : int
        Ray retries of a task whose worker process or node died.
    """

    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        *,
        max_in_flight: int | None = None,
        transfer: str = "shared",
        max_retries: int = 3,
    ) -> None:
        if num_cpus is not None and num_cpus < 1:
            raise ValueError(f"num_cpus must be >= 1, got {num_cpus}")
        if max_in_flight is not None and max_in_flight < 1:
            raise ValueError(f"max_in_flight must be >= 1, got {max_in_flight}")
        if transfer not in TRANSFERS:
            raise ValueError(f"transfer must be one of {TRANSFERS}, got {transfer!r}")
        self.address = address
        self.num_cpus = num_cpus
        self.max_in_flight = max_in_flight
        self.transfer = transfer
        self.max_retries = int(max_retries)
        #: parallelism, for the summary: CPUs of the cluster once connected
        self.workers = max_in_flight or num_cpus or 1
        #: host name -> chunks it generated, of the last run
        self.hosts: dict[str, int] = {}

    # -- connection
    def _connect(self, ray) -> bool:
        """Initialize Ray unless it already is; True if this call started it."""
        if ray.is_initialized():
            return False
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
        address = self.address or os.environ.get("RAY_ADDRESS") or None
        if address is None and self.num_cpus is not None:
            kwargs["num_cpus"] = self.num_cpus
        ray.init(address=address, **kwargs)
        return True

    def run(
        self,
        cfg: GenerationConfig,
        tasks: Sequence[Task],
        out_dir: str,
        on_progress: Callable[[int], None],
        on_done: Callable[[ShardRecord], None],
    ) -> None:
        from perception.generate import WorkerError, _stopping

        if not tasks:
            return
        ray = _import_ray()
        out_dir = os.path.abspath(os.fspath(out_dir))
        started = self._connect(ray)
        counter = None
        in_flight: dict[Any, int] = {}  # object ref -> chunk index
        self.hosts = {}
        try:
            cpus = int(ray.cluster_resources().get("CPU", 1)) or 1
            limit = self.max_in_flight or 2 * cpus
            self.workers = max(1, min(cpus, limit, len(tasks)))
            counter = ray.remote(num_cpus=0)(_ProgressCounter).remote()
            remote = ray.remote(_run_chunk).options(
                num_cpus=1,
                max_retries=self.max_retries,
                runtime_env={"env_vars": dict(WORKER_ENV_VARS)},
            )
            queue = list(tasks)
            queue.reverse()  # pop() from the end: chunks are submitted in order

            def poll_progress() -> None:
                n = ray.get(counter.take.remote())
                if n:
                    on_progress(n)

            while queue or in_flight:
                while queue and len(in_flight) < limit:
                    c, ids = queue.pop()
                    ref = remote.remote(cfg, list(ids), out_dir, self.transfer, counter)
                    in_flight[ref] = c
                done, _ = ray.wait(list(in_flight), num_returns=1, timeout=PROGRESS_INTERVAL_S)
                if _stopping():
                    raise KeyboardInterrupt
                poll_progress()
                for ref in done:
                    c = in_flight.pop(ref)
                    try:
                        rec, data, host = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:
                        raise WorkerError(f"Ray task failed on chunk {c}:\n{e}") from None
                    except ray.exceptions.RayError as e:  # worker/node died after retries
                        raise WorkerError(f"Ray task of chunk {c} was lost: {e}") from None
                    if data is not None:
                        _write_shipped(out_dir, rec, data)
                    self._check_visible(out_dir, rec, host, WorkerError)
                    self.hosts[host] = self.hosts.get(host, 0) + 1
                    on_done(rec)
            poll_progress()
        finally:
            for ref in in_flight:
                try:
                    ray.cancel(ref)  # KeyboardInterrupt in the task: it removes its tmp file
                except Exception:  # best effort while unwinding
                    pass
            if in_flight:
                try:  # give the cancelled tasks a moment to clean up
                    ray.wait(list(in_flight), num_returns=len(in_flight), timeout=CANCEL_WAIT_S)
                except Exception:
                    pass
            if counter is not None:
                try:
                    ray.kill(counter)
                except Exception:
                    pass
            if started:
                ray.shutdown()

    @staticmethod
    def _check_visible(out_dir: str, rec: ShardRecord, host: str, error) -> None:
        path = os.path.join(out_dir, rec.filename)
        try:
            size = os.path.getsize(path)
        except FileNotFoundError:
            size = None
        if size != rec.bytes:
            raise error(
                f"{rec.filename} was written on {host} but {path} is "
                f"{'missing' if size is None else f'{size} bytes, not {rec.bytes}'} here: "
                "with the Ray backend --out must be a directory shared by all nodes (or use "
                "--ray-transfer object-store)"
            )
