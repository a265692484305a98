"""Shared test settings.

Under pytest-xdist (``pytest -n N``) each worker process gets an equal share of the cores
for torch's intra-op threads, so N workers do not each spin up a thread per core and
oversubscribe the machine.
"""

from __future__ import annotations

import os

import pytest


def pytest_configure(config: pytest.Config) -> None:
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        import torch

        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        torch.set_num_threads(max(1, (cores or 1) // int(workers)))


@pytest.fixture(autouse=True, scope="session")
def _sb3_default_logs_under_pytest_tmp(tmp_path_factory: pytest.TempPathFactory):
    """SB3's ``learn()`` without a ``tensorboard_log`` makes an empty ``/tmp/SB3-<time>``
    folder on each call (its logger's default folder); the tests' go under pytest's own
    temporary folder instead, which pytest cleans up."""
    previous = os.environ.get("SB3_LOGDIR")
    os.environ["SB3_LOGDIR"] = str(tmp_path_factory.mktemp("sb3_logs"))
    yield
    if previous is None:
        os.environ.pop("SB3_LOGDIR", None)
    else:
        os.environ["SB3_LOGDIR"] = previous
