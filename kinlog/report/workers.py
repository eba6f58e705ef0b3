"""The chunked report's windows measured in worker processes (``kinlog.report.chunked_build``).

``ordered_map(fn, n, workers)`` yields ``fn(0) .. fn(n - 1)`` in that order; with ``workers`` >
1 the calls run in that many forked processes: ``fn`` and everything it refers to are the
parent's, copied by the fork (nothing of them is pickled), only the results come back pickled.
A worker only computes (it reads the session's files and writes nothing), so stopping it at
any point loses nothing. ``report_workers`` chooses how many.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator
from typing import Any

from kinlog.errors import ParameterError

WORKERS_ENV = "KINLOG_REPORT_WORKERS"
MAX_AUTO_WORKERS = 2  # the report's windows are few (a 1-hour session: 30); two cores is the target machine

_FN: Callable[[int], Any] | None = None  # the forked workers' function (set in the parent just before the fork)


def report_workers(workers: int | None = None) -> int:
    """How many processes measure the chunks: ``workers`` when given, else the
    ``KINLOG_REPORT_WORKERS`` environment variable, else ``min(2, os.cpu_count())`` in a
    top-level process and 1 inside a worker process (a batch's workers already share out the
    cores; a daemonic pool worker cannot have children).

    Raises:
        ParameterError: ``workers`` or the variable is not an integer >= 1.
    """
    if workers is None:
        env = os.environ.get(WORKERS_ENV)
        if env is not None:
            try:
                workers = int(env)
            except ValueError:
                workers = 0
            if workers < 1:
                raise ParameterError(f"{WORKERS_ENV} must be an integer >= 1, got {env!r}")
        elif multiprocessing.parent_process() is not None:
            workers = 1
        else:
            workers = min(MAX_AUTO_WORKERS, os.cpu_count() or 1)
    if workers < 1:
        raise ParameterError(f"report workers must be >= 1, got {workers}")
    return 1 if multiprocessing.current_process().daemon else workers


def _call(i: int) -> Any:
    assert _FN is not None
    return _FN(i)


def _ignore_sigint() -> None:
    # Ctrl-C goes to the whole process group: the parent stops the pool, workers do not raise
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _return_free_heap() -> None:
    """Give the parent's freed heap back to the system before forking (glibc's ``malloc_trim``;
    nothing elsewhere): what earlier steps of a run freed would otherwise stay in the parent's
    pages while each worker builds its own, and the run's memory would be the sum."""
    import gc

    gc.collect()
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc
        pass


def ordered_map(fn: Callable[[int], Any], n: int, workers: int) -> Iterator[Any]:
    """``fn(i)`` for i in 0 .. n - 1, yielded in order; in ``min(workers, n)`` forked processes
    when that is more than one (an exception of ``fn`` is raised here)."""
    global _FN
    if workers <= 1 or n <= 1:
        for i in range(n):
            yield fn(i)
        return
    _FN = fn
    _return_free_heap()
    try:
        with multiprocessing.get_context("fork").Pool(min(workers, n), initializer=_ignore_sigint) as pool:
            yield from pool.imap(_call, range(n))
    finally:
        _FN = None
