"""The sweep executor: one function over many independent jobs, on this machine or a cluster.

:func:`run_all` is the one place that knows the executor: in this process (``workers = 1``),
over a ProcessPoolExecutor (``workers > 1``), or over a dask.distributed cluster
(``scheduler``; ``pip install -e '.[sweep]'``) whose workers import this checkout. Used by
``testbench montecarlo`` and ``bench/leg_survival.py``; :func:`progress_bar` is the shared
progress display. Jobs and results must pickle; each job carries absolute paths, so a worker
started in another directory runs the same files.

The process pool is made once per process and worker count and kept for later sweeps
(:func:`pool`; the biped's Poincaré sweep runs twice on it). On Linux its workers are forked
after ``prepare`` ran here: the imports (numpy, scipy, control, fmpy, the controllers) and
per-process caches it fills (a built controller, a checked FMU) are paid once, not once per
worker; each task then costs a pickled job and a pickled result.
"""

from __future__ import annotations

import atexit
import multiprocessing
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from .errors import InputError, Problem

#: how long to try to reach a dask scheduler (dask retries a refused connection until then)
CONNECT_TIMEOUT_S = 5.0
#: how long to wait for a scheduler that has no workers yet to get one
WORKER_WAIT_S = 30.0


_POOLS: dict[int, ProcessPoolExecutor] = {}


def pool(workers: int, prepare: Callable[[], None] | None = None) -> ProcessPoolExecutor:
    """This process's pool of ``workers`` processes, made on first use and kept (shut down
    at exit). ``prepare`` runs here first, so forked workers start with what it loaded."""
    p = _POOLS.get(workers)
    if p is None:
        if prepare is not None:
            prepare()
        ctx = (multiprocessing.get_context("fork")
               if "fork" in multiprocessing.get_all_start_methods() else None)
        p = _POOLS[workers] = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
        # start the workers now (the fork happens before a progress bar's thread exists)
        for f in [p.submit(int, 0) for _ in range(workers)]:
            f.result()
    return p


def _drop_pool(workers: int) -> None:
    p = _POOLS.pop(workers, None)
    if p is not None:
        p.shutdown(wait=True, cancel_futures=True)


@atexit.register
def _shutdown_pools() -> None:
    for w in list(_POOLS):
        _drop_pool(w)


def run_all(fn: Callable[[Any], dict], jobs: Sequence[Any], workers: int = 1,
            scheduler: str | None = None,
            on_done: Callable[[dict], None] | None = None,
            prepare: Callable[[], None] | None = None) -> list[dict]:
    """``fn`` over ``jobs``, results in job order; ``on_done`` sees each as it completes.

    ``workers == 1`` runs in this process; more, this process's kept pool (:func:`pool`,
    ``prepare`` run before it forks); ``scheduler``, a dask.distributed Client at that
    address (its workers need this checkout importable; ``prepare`` runs on each of them
    first, in parallel: imports and per-process caches before the first job, not inside
    whichever jobs land first). The only code that knows the executor: another backend drops
    in here.
    """
    results: list[dict | None] = [None] * len(jobs)

    def done(i: int, r: dict) -> None:
        results[i] = r
        if on_done is not None:
            on_done(r)

    if scheduler is not None:
        try:
            from dask.distributed import Client, as_completed
        except ImportError:
            raise InputError(Problem("--scheduler", "", "dask.distributed installed "
                                     "(pip install -e '.[sweep]')",
                                     "no module dask.distributed")) from None
        try:
            client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, ValueError, TimeoutError) as e:
            raise InputError(Problem("--scheduler", "", "a reachable dask scheduler address "
                                     "such as tcp://host:8786", f"{scheduler!r}: {e}")) from None
        try:
            check_workers(client, scheduler, fn.__module__)
            if prepare is not None:  # on every worker at once, as the pool's fork shares it
                client.run(prepare)
            futures = client.map(fn, list(jobs), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for f in as_completed(futures):
                done(index[f.key], f.result())
        finally:
            client.close()
    elif workers <= 1 or len(jobs) <= 1:
        for i, job in enumerate(jobs):
            done(i, fn(job))
    else:
        from concurrent.futures import as_completed as cf_completed
        from concurrent.futures.process import BrokenProcessPool

        executor = pool(workers, prepare)
        futs: dict = {}
        try:
            futs = {executor.submit(fn, job): i for i, job in enumerate(jobs)}
            for f in cf_completed(futs):
                done(futs[f], f.result())
        except BaseException as e:
            # an interrupt or a failed task: nothing more of this sweep runs; a pool whose
            # worker died is replaced next time
            for f in futs:
                f.cancel()
            if not isinstance(e, Exception) or isinstance(e, BrokenProcessPool):
                _drop_pool(workers)
            raise
    return results  # type: ignore[return-value]


def check_workers(client: Any, scheduler: str, module: str) -> None:
    """Raise InputError unless the cluster has a worker and every worker imports ``module``
    (else each task would fail on unpickling ``fn``, with a traceback per run)."""
    import importlib

    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except (OSError, TimeoutError) as e:
        raise InputError(Problem("--scheduler", "", "a scheduler with at least one worker",
                                 f"{scheduler!r}: none after {WORKER_WAIT_S:g} s ({e})")) from None

    def probe(name: str) -> str | None:  # pickled by value: runs before the module imports
        try:
            importlib.import_module(name)
        except Exception as e:  # noqa: BLE001 - reported, not handled
            return f"{type(e).__name__}: {e}"
        return None

    failed = {w: r for w, r in client.run(probe, module).items() if r is not None}
    if failed:
        worker, reason = next(iter(failed.items()))
        raise InputError(Problem("--scheduler", "", f"workers that import {module} (install "
                                 "this checkout on each: pip install -e '.[sweep]')",
                                 f"{len(failed)} that cannot, e.g. {worker}: {reason}"))


class _Bar:
    def __init__(self, n: int, label: str):
        from rich.console import Console
        from rich.progress import Progress

        self._p = Progress(console=Console(stderr=True), transient=True)
        self._task = self._p.add_task(label, total=n)
        self._p.start()

    def __call__(self, _result: dict) -> None:
        self._p.advance(self._task)

    def close(self) -> None:
        self._p.stop()


def progress_bar(n: int, label: str, quiet: bool) -> _Bar | None:
    """A rich progress bar on stderr when it is a terminal and not ``quiet``."""
    return _Bar(n, label) if not quiet and sys.stderr.isatty() else None
