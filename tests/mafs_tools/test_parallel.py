"""Process-pool workers get their share of the cores, for torch and for numba alike."""

from __future__ import annotations

from mafs_tools.parallel import run_tasks, thread_counts, worker_threads


def test_pool_workers_use_their_share_of_the_cores() -> None:
    share = worker_threads(2)
    results = dict(run_tasks(thread_counts, [0, 1], jobs=2))
    assert results == {0: (share, share), 1: (share, share)}


def test_serial_tasks_run_in_this_process() -> None:
    assert dict(run_tasks(thread_counts, [0], jobs=1)) == {0: thread_counts()}
