"""Where a study's samples run: this process, a local process pool, or a Dask cluster.

A study is a module-level function ``function(config, task) -> row`` and a
list of tasks, each a dict with an ``"index"``. Every task carries its own
random draws, so a row depends on its task only: the rows are identical, in
the same order, whichever executor runs them and however they are chunked.

Drake's ``MonteCarloSimulation`` is not used for the batch: its Python binding
(drake 1.51) takes no ``parallelism`` argument, so it runs the samples one
after the other in one thread; ``benchmarks/robustness.py`` measures it
beside the process pool.

Interruption (``partial=True``): SIGINT or SIGTERM during :func:`run_tasks`
stops the study, ends every pool worker (terminated, then killed; workers
also die with their parent: ``PR_SET_PDEATHSIG``), and returns the rows that
finished (a :class:`TaskRows` with ``interrupted`` set), so the caller can
write them. A Dask scheduler lost mid-study does the same with ``error`` set.
A bad scheduler address, or no worker within ``scheduler_timeout``, is one
:class:`InputError` line.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import logging
import multiprocessing
import signal
import sys
import threading
import time

from twabr_drake.errors import InputError

# Chunks per worker: small enough to balance the load, big enough that the
# per-chunk overhead (pickling the config, a round trip) stays small.
CHUNKS_PER_WORKER = 4
# At most this many samples per chunk: an interrupted study loses only the chunks in flight
# (a sample takes 10 ms to a few s; a chunk's overhead is a pickled config and a round trip, ~1 ms).
MAX_CHUNK = 8
# A batched function's chunk (see run_chunk): up to this many samples advanced together
# (the batch simulator costs 1.6x more CPU per sample in chunks of 250 than in one of 1,000:
# benchmarks/robustness.py, 4.1 against 2.6 ms), and at least BATCH_MIN; one chunk per worker
# (a 1,000-sample study takes about 10 s on the batch: an interrupt loses at most that).
BATCH_CHUNK = 1000
BATCH_MIN = 64
DASK_CONNECT_TIMEOUT = 10.0  # s, the default of --scheduler-timeout
POLL_PERIOD = 0.2  # s, how often a wait for results looks at signals and the scheduler
WORKER_TERM_GRACE = 2.0  # s a terminated worker has to exit before it is killed
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class TaskRows(list):
    """The rows of the tasks that finished, in the order of the tasks.

    interrupted : str or None
        The signal that stopped the study (``"SIGINT"``, ``"SIGTERM"``), if any.
    error : str or None
        One line, when the executor failed mid-study (a lost Dask scheduler).
    total : int
        How many tasks were asked for.
    """

    def __init__(self, rows=(), total=0, interrupted=None, error=None):
        super().__init__(rows)
        self.total, self.interrupted, self.error = total, interrupted, error

    @property
    def complete(self) -> bool:
        return self.interrupted is None and self.error is None

    @property
    def signal_number(self) -> int | None:
        return int(getattr(signal, self.interrupted)) if self.interrupted else None


class _Interrupted(BaseException):
    """A signal arrived while the study ran (BaseException: study code cannot swallow it)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def run_chunk(function, config, tasks):
    """Run ``function(config, task)`` for each task of one chunk (in a worker); a
    ``batched`` function (``function.batched`` true, or a callable of the config)
    takes the whole chunk at once: ``function(config, tasks) -> rows``."""
    if _takes_chunks(function):
        return list(function(config, tasks))
    return [function(config, task) for task in tasks]


def _worker_init():
    """In each pool worker: SIGINT is the parent's to handle (a Ctrl-C reaches the
    whole process group), SIGTERM ends the worker, and so does the parent's death."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


def _takes_chunks(function) -> bool:
    """``function(config, tasks)`` (a batched function) rather than ``function(config, task)``."""
    return getattr(function, "batched", False) is not False


def _big_chunks(function, config) -> bool:
    """Whether ``function`` runs a chunk faster the bigger it is, for this config
    (``function.batched``: True, or a callable ``batched(config) -> bool``)."""
    flag = getattr(function, "batched", False)
    return bool(flag(config)) if callable(flag) else bool(flag)


def _chunks(tasks, workers, batched=False):
    per_worker = -(-len(tasks) // (workers * CHUNKS_PER_WORKER))
    if batched:  # one big chunk per worker: the batch simulator is fastest on many samples at once
        size = min(BATCH_CHUNK, max(BATCH_MIN, -(-len(tasks) // workers)))
        return [tasks[i:i + size] for i in range(0, len(tasks), size)]
    size = min(MAX_CHUNK, max(1, per_worker))
    return [tasks[i:i + size] for i in range(0, len(tasks), size)]


def _progress(total, enabled, desc):
    from tqdm import tqdm  # start-up: tqdm loads only when a study runs

    return tqdm(total=total, desc=desc, unit="sample", file=sys.stderr, disable=not enabled, mininterval=0.5)


@contextlib.contextmanager
def _signals_raise(enabled=True):
    """SIGINT and SIGTERM raise :class:`_Interrupted` in the main thread while the block runs."""
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise _Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _ignoring_signals():
    """While cleaning up after a signal: a second Ctrl-C must not cut the cleanup short."""
    if threading.current_thread() is not threading.main_thread():
        return contextlib.nullcontext()

    @contextlib.contextmanager
    def block():
        old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    return block()


def run_tasks(function, config, tasks, workers: int = 1, scheduler: str | None = None, progress: bool = True,
              desc: str = "samples", partial: bool = False, scheduler_timeout: float = DASK_CONNECT_TIMEOUT) -> list:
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
    partial : on SIGINT/SIGTERM (or a lost Dask scheduler), stop and return the
        rows that finished, as a :class:`TaskRows` saying why; without it a
        signal ends the study with ``KeyboardInterrupt`` (SIGINT) or
        ``SystemExit(128 + SIGTERM)``, a lost scheduler with an
        ``InputError``, after every pool worker is ended.
    scheduler_timeout : s to connect to the scheduler and for its first worker.

    Returns
    -------
    TaskRows (a list): every row, or with ``partial`` those that finished.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"workers must be >= 1, got {workers!r}")
    rows = TaskRows(total=len(tasks))
    try:
        with _signals_raise():
            if scheduler is not None:
                _run_dask(function, config, tasks, scheduler, progress, desc, scheduler_timeout, rows)
            elif workers == 1 and _takes_chunks(function):
                with _progress(len(tasks), progress, desc) as bar:
                    for chunk in _chunks(tasks, 1, batched=_big_chunks(function, config)):
                        rows.extend(function(config, chunk))
                        bar.update(len(chunk))
            elif workers == 1:
                with _progress(len(tasks), progress, desc) as bar:
                    for task in tasks:
                        rows.append(function(config, task))
                        bar.update(1)
            else:
                _run_pool(function, config, tasks, workers, progress, desc, rows)
    except _Interrupted as stop:
        rows.interrupted = signal.Signals(stop.signum).name
        if not partial:
            if stop.signum == signal.SIGINT:
                raise KeyboardInterrupt from None
            raise SystemExit(128 + stop.signum) from None
    if rows.error is not None and not partial:
        raise InputError(rows.error)
    return rows


def _run_pool(function, config, tasks, workers, progress, desc, rows):
    # fork: the workers inherit the imported Drake and the cached derivation
    # instead of paying about 2.5 s each to import and derive again.
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    chunks = _chunks(tasks, workers, _big_chunks(function, config))
    results = [None] * len(chunks)
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init)
    try:
        futures = {pool.submit(run_chunk, function, config, chunk): i for i, chunk in enumerate(chunks)}
        pending = set(futures)
        with _progress(len(tasks), progress, desc) as bar:
            while pending:
                done, pending = concurrent.futures.wait(pending, timeout=POLL_PERIOD,
                                                        return_when=concurrent.futures.FIRST_COMPLETED)
                for future in done:
                    results[futures[future]] = future.result()
                    bar.update(len(chunks[futures[future]]))
    except BaseException:
        with _ignoring_signals():
            _end_pool(pool)
        raise
    finally:
        rows.extend(row for chunk in results if chunk is not None for row in chunk)
    pool.shutdown(wait=True)


def _end_pool(pool):
    """Cancel what has not started and end every worker process: SIGTERM, then SIGKILL."""
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        with contextlib.suppress(Exception):
            p.terminate()
    deadline = time.monotonic() + WORKER_TERM_GRACE
    for p in processes:
        with contextlib.suppress(Exception):
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1.0)


def _one_line(err) -> str:
    text = " ".join(str(err).split()) or type(err).__name__
    return text[:200]


@contextlib.contextmanager
def _quiet_dask(rows):
    """Dask's own log lines (a lost scheduler logs tracebacks from its reconnect loop)
    off while the study runs: what went wrong is the study's one line. After a lost
    scheduler they stay off: the client's loop still logs while the process exits."""
    names = ("distributed", "tornado", "asyncio")
    loggers = [logging.getLogger(name) for name in names]  # and their children (distributed.client, ...)
    loggers += [logging.getLogger(name) for name in list(logging.root.manager.loggerDict)
                if name.split(".")[0] in names and "." in name]
    handlers = [h for logger in loggers for h in logger.handlers]
    saved = [(x, x.level) for x in (*loggers, *handlers)]
    for x, _ in saved:
        x.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        if rows.error is None:
            for x, level in saved:
                x.setLevel(level)


def _run_dask(function, config, tasks, scheduler, progress, desc, timeout, rows):
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise InputError("--scheduler needs Dask: pip install 'twabr-drake[cluster]'") from None
    with _quiet_dask(rows):
        _run_dask_quietly(function, config, tasks, scheduler, progress, desc, timeout, rows)


def _run_dask_quietly(function, config, tasks, scheduler, progress, desc, timeout, rows):
    from distributed import Client  # optional dependency (dask distributed), only with --scheduler

    try:
        client = Client(scheduler, timeout=timeout)
    except _Interrupted:
        raise
    except Exception as err:  # a bad address (ValueError), nobody there (OSError, TimeoutError), ...
        raise InputError(f"--scheduler {scheduler!r}: cannot connect to a Dask scheduler within {timeout:g} s: "
                         f"{_one_line(err)}") from None
    results = {}
    chunks = []
    try:
        try:
            client.wait_for_workers(1, timeout=timeout)
        except _Interrupted:
            raise
        except Exception:
            raise InputError(f"--scheduler {scheduler}: no Dask worker joined the scheduler within {timeout:g} s "
                             "(--scheduler-timeout); start one with: dask worker ADDRESS") from None
        workers = max(1, len(client.scheduler_info()["workers"]))
        chunks = _chunks(tasks, workers, _big_chunks(function, config))
        shared = client.scatter(config, broadcast=True)
        futures = [client.submit(run_chunk, function, shared, chunk, pure=False) for chunk in chunks]
        pending = dict(enumerate(futures))
        with _progress(len(tasks), progress, desc) as bar:
            while pending:
                if client.status not in ("running", "connecting"):
                    raise ConnectionError(f"the client is {client.status}")
                for i, future in list(pending.items()):
                    if future.status == "finished":
                        results[i] = future.result()
                        bar.update(len(chunks[i]))
                        del pending[i]
                    elif future.status in ("cancelled", "lost"):
                        raise ConnectionError(f"a chunk of samples was {future.status}")
                    elif future.status == "error":
                        future.result()  # the sample's own exception: a bug, with its traceback
                if pending:
                    time.sleep(POLL_PERIOD)
    except (_Interrupted, InputError):
        with _ignoring_signals():
            _close_client(client)
        raise
    except (ConnectionError, OSError, concurrent.futures.CancelledError, TimeoutError) as err:
        rows.error = (f"--scheduler {scheduler}: lost the Dask scheduler after {sum(len(chunks[i]) for i in results)} "
                      f"of {len(tasks)} samples ({_one_line(err)})")
        _close_client(client)
    else:
        _close_client(client)
    finally:
        rows.extend(row for i in sorted(results) for row in results[i])


def _close_client(client):
    with contextlib.suppress(Exception):
        client.close(timeout=2)
