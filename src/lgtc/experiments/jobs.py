"""Independent jobs run one way or another: serially, in a pool of processes, or as Ray tasks
(``run_jobs``); what a job computes never depends on which."""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

#: How ``run_jobs`` runs its jobs.
BACKENDS = ("serial", "process", "ray")


def _in_cwd(task: tuple[Callable[[Any], Any], Any, str]) -> Any:
    """``fn(job)`` in the driver's working directory (a job's paths may be relative to it)."""
    fn, job, cwd = task
    if os.path.isdir(cwd):
        os.chdir(cwd)
    return fn(job)


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: list[Any],
    backend: str = "serial",
    workers: int = 1,
    ray_address: str | None = None,
    cpus_per_job: float = 1.0,
    on_done: Callable[[Any, Any], None] | None = None,
) -> list[Any]:
    """``fn(job)`` for every job, in order ('serial'), in ``workers`` spawned processes
    ('process') or as Ray tasks on ``ray_address`` ('local': a Ray started here with
    ``workers`` CPUs; ``cpus_per_job`` each). ``fn`` must be a module-level function for the
    last two. ``on_done(job, result)`` runs here as each job finishes; a job's exception is
    raised here. Returns the results in the order of ``jobs``."""
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r} is invalid: accepted values are {BACKENDS}")
    results: dict[int, Any] = {}

    def finished(i: int, result: Any) -> None:
        results[i] = result
        if on_done is not None:
            on_done(jobs[i], result)

    if backend == "serial":
        for i, job in enumerate(jobs):
            finished(i, fn(job))
    elif backend == "process":
        ctx = multiprocessing.get_context("spawn")  # no forked torch thread pools
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
            for fut in as_completed(futures):
                finished(futures[fut], fut.result())
    else:
        from lgtc.eval.distributed import run_tasks, start_ray, stop_ray

        started = start_ray(ray_address, num_cpus=workers)
        try:
            tasks = [(i, (fn, job, os.getcwd())) for i, job in enumerate(jobs)]
            for (i, _), result in run_tasks(_run_indexed, tasks, cpus_per_job):
                finished(i, result)
        finally:
            stop_ray(started)
    return [results[i] for i in range(len(jobs))]


def _run_indexed(task: tuple[int, tuple[Callable[[Any], Any], Any, str]]) -> Any:
    return _in_cwd(task[1])
