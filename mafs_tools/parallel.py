"""Run independent tasks one after another, on a local process pool, or on a Ray cluster.

Results come back as ``(index, result)`` pairs as the tasks finish, so a caller can store
each one at once (an interrupted job keeps what finished). A task is a picklable value
and the function a module-level one; each task seeds its own generators, so where it runs
does not change what it returns. Ray is optional (``pip install 'mafs[ray]'``) and
imported only when asked for.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from mafs_tools.errors import ConfigError

T = TypeVar("T")
R = TypeVar("R")
LOCAL_RAY = "local"
"""``--ray local``: start a private single-machine Ray instance for this job."""


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n; raises ValueError with what was expected."""
    index, sep, count = text.partition("/")
    try:
        i, n = int(index), int(count)
    except ValueError:
        raise ValueError(f"expected I/N such as 0/4, got {text!r}") from None
    if not sep or n < 1 or not 0 <= i < n:
        raise ValueError(f"expected I/N with 0 <= I < N, got {text!r}")
    return i, n


def worker_threads(jobs: int) -> int:
    """Torch threads per worker: the cores shared out among ``jobs`` workers."""
    return max(1, (os.cpu_count() or 1) // max(jobs, 1))


def _init_worker(threads: int) -> None:
    """Give a fresh worker its share of the cores, for torch and for numba's kernels.

    ``NUMBA_NUM_THREADS`` is read when numba starts its thread pool (later, in the task),
    so the fused SWA kernel does not start one thread per core in every worker; numba's
    OpenMP start would otherwise also reset torch's thread count to the core count."""
    os.environ["NUMBA_NUM_THREADS"] = str(threads)
    os.environ["OMP_NUM_THREADS"] = str(threads)
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a dependency
        return
    torch.set_num_threads(threads)


def thread_counts(_: object = None) -> tuple[int, int]:
    """(torch, numba) threads of this process once numba's thread pool has started; run as
    a task, what a pool worker computes with."""
    import numba
    import torch

    numba_threads = numba.get_num_threads()  # starts numba's threading layer
    return torch.get_num_threads(), numba_threads


def run_tasks(
    fn: Callable[[T], R], tasks: Sequence[T], jobs: int = 1, ray: str | None = None
) -> Iterator[tuple[int, R]]:
    """``fn(task)`` for every task: serially (``jobs`` 1), on ``jobs`` local processes, or
    as one Ray task each on the cluster at ``ray`` (``auto``, an address, or ``local``)."""
    if not tasks:
        return
    if ray is not None:
        yield from _run_on_ray(fn, tasks, ray, jobs)
    elif jobs > 1:
        yield from _run_on_pool(fn, tasks, jobs)
    else:
        for index, task in enumerate(tasks):
            yield index, fn(task)


def _run_on_pool(fn: Callable[[T], R], tasks: Sequence[T], jobs: int) -> Iterator[tuple[int, R]]:
    context = multiprocessing.get_context("spawn")  # no forked torch thread pools
    with ProcessPoolExecutor(
        max_workers=min(jobs, len(tasks)),
        mp_context=context,
        initializer=_init_worker,
        initargs=(worker_threads(jobs),),
    ) as pool:
        pending: dict[Future[R], int] = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    index = pending.pop(future)
                    yield index, future.result()
        finally:
            for future in pending:
                future.cancel()


def _run_on_ray(
    fn: Callable[[T], R], tasks: Sequence[T], address: str, jobs: int
) -> Iterator[tuple[int, R]]:
    try:
        import ray
    except ImportError:
        raise ConfigError(
            "--ray needs Ray, which is not installed: pip install 'mafs[ray]'"
        ) from None
    started = not ray.is_initialized()
    if started:
        kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if address == LOCAL_RAY:
            kwargs["num_cpus"] = max(jobs, 1) if jobs > 1 else None
        else:
            kwargs["address"] = address
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ConfigError(f"--ray {address}: cannot connect to a Ray cluster ({exc})") from None
    try:
        remote = ray.remote(num_cpus=1)(fn)
        pending = {remote.remote(task): index for index, task in enumerate(tasks)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
    finally:
        if started:
            ray.shutdown()
