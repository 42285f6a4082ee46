"""Where a study's samples run: this process, a local process pool, or a Dask cluster.

A study is a module-level function ``function(config, task) -> row`` and a
list of tasks, each a dict with an ``"index"``. Every task carries its own
random draws, so a row depends on its task only: the rows are identical, in
the same order, whichever executor runs them and however they are chunked.

Drake's ``MonteCarloSimulation`` is not used for the batch: its Python binding
(drake 1.51) takes no ``parallelism`` argument, so it runs the samples one
after the other in one thread; ``benchmarks/robustness.py`` measures it
beside the process pool.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import concurrent.futures
import multiprocessing
import sys

# Chunks per worker: small enough to balance the load, big enough that the
# per-chunk overhead (pickling the config, a round trip) stays small.
CHUNKS_PER_WORKER = 4
DASK_CONNECT_TIMEOUT = 10.0  # s


def run_chunk(function, config, tasks):
    """Run ``function(config, task)`` for each task of one chunk (in a worker)."""
    return [function(config, task) for task in tasks]


def _chunks(tasks, workers):
    size = max(1, -(-len(tasks) // (workers * CHUNKS_PER_WORKER)))
    return [tasks[i:i + size] for i in range(0, len(tasks), size)]


def _progress(total, enabled, desc):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="sample", file=sys.stderr, disable=not enabled, mininterval=0.5)


def run_tasks(function, config, tasks, workers: int = 1, scheduler: str | None = None, progress: bool = True,
              desc: str = "samples") -> list:
    """Run every task and return the rows in the order of ``tasks``.

    Parameters
    ----------
    function : module-level callable ``(config, task) -> row`` (pickled by reference).
    config : picklable object shared by all tasks (sent once per chunk, or
        scattered once to a Dask cluster).
    tasks : list of dicts.
    workers : processes on this machine (1: in this process). Ignored with ``scheduler``.
    scheduler : address of a running Dask scheduler (``tcp://HOST:PORT``).
    progress : show a progress bar on stderr.
    """
    if workers < 1:
        raise InputError(f"workers must be >= 1, got {workers!r}")
    if scheduler is not None:
        return _run_dask(function, config, tasks, scheduler, progress, desc)
    if workers == 1:
        rows = []
        with _progress(len(tasks), progress, desc) as bar:
            for task in tasks:
                rows.append(function(config, task))
                bar.update(1)
        return rows
    # fork: the workers inherit the imported Drake and the cached derivation
    # instead of paying about 2.5 s each to import and derive again.
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    chunks = _chunks(tasks, workers)
    results = [None] * len(chunks)
    with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(run_chunk, function, config, chunk): i for i, chunk in enumerate(chunks)}
        with _progress(len(tasks), progress, desc) as bar:
            for future in concurrent.futures.as_completed(futures):
                results[futures[future]] = future.result()
                bar.update(len(chunks[futures[future]]))
    return [row for chunk in results for row in chunk]


def _run_dask(function, config, tasks, scheduler, progress, desc):
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'twabr-drake[cluster]'") from None
    try:
        client = Client(scheduler, timeout=DASK_CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as err:
        raise InputError(f"cannot connect to the Dask scheduler at {scheduler!r}: {err}") from None
    with client:
        workers = max(1, len(client.scheduler_info()["workers"]))
        chunks = _chunks(tasks, workers)
        shared = client.scatter(config, broadcast=True)
        futures = [client.submit(run_chunk, function, shared, chunk, pure=False) for chunk in chunks]
        index = {future.key: i for i, future in enumerate(futures)}
        results = [None] * len(chunks)
        with _progress(len(tasks), progress, desc) as bar:
            for future in as_completed(futures):
                i = index[future.key]
                results[i] = future.result()
                bar.update(len(chunks[i]))
    return [row for chunk in results for row in chunk]
