"""Independent jobs (one scene each: writing the synthetic world) spread over worker processes.

Each job writes its own files atomically, so the processes never share a file and an interrupted run leaves
only whole files behind; the results come back in the jobs' order whatever the number of workers, so the
output does not depend on it.  Workers are started with ``spawn`` (no fork of a process whose torch or OpenCV
threads are running) and keep OpenCV and torch to one thread each: the processes are the parallelism.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterator, Optional, Sequence, TypeVar

from tqdm import tqdm

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    """One worker per CPU core this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def check_workers(workers: int) -> None:
    """A ValueError unless ``workers`` is an integer >= 1."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (1: in this process), got {workers!r}")


_FN: Optional[Callable] = None  # a worker's job function, sent once by the initialiser


def _start_worker(fn: Callable) -> None:
    """Worker initialiser: keep the job function (and what its partial carries) and run OpenCV and torch on one
    thread each (the workers are the parallelism)."""
    import cv2
    import torch

    global _FN
    _FN = fn
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def _run_job(job):
    return _FN(job)


def ordered_map(
    fn: Callable[[T], R],
    jobs: Sequence[T],
    workers: int = 1,
    desc: str = "",
    unit: str = "it",
    progress: bool = True,
) -> Iterator[R]:
    """``fn(job)`` for every job, yielded in the jobs' order, with a progress bar.  ``workers`` = 1 runs in this
    process; more start that many spawned processes (at most one per job), each receiving ``fn`` once, so ``fn``
    (a module-level function, or a ``functools.partial`` of one with what it needs) and the jobs must pickle.
    A worker costs a few seconds to start (it imports torch), so it pays for jobs that take more in all."""
    check_workers(workers)
    jobs = list(jobs)
    with tqdm(total=len(jobs), desc=desc, unit=unit, disable=not progress) as bar:
        if workers == 1 or len(jobs) < 2:
            for job in jobs:
                result = fn(job)
                bar.update(1)
                yield result
            return
        n = min(workers, len(jobs))
        # small chunks: the bar moves and the last chunks do not leave a worker idle for long
        chunksize = max(1, min(8, len(jobs) // (4 * n)))
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(n, mp_context=context, initializer=_start_worker, initargs=(fn,)) as pool:
            for result in pool.map(_run_job, jobs, chunksize=chunksize):
                bar.update(1)
                yield result
