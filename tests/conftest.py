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
