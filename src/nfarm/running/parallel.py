"""Process pools that stop at once on an error or an interrupt (Ctrl-C, SIGTERM).

``concurrent.futures`` waits for every queued task on its way out of a ``with``
block, so an interrupted command would run on for minutes; this pool terminates
its workers instead. Workers ignore SIGINT and keep the default SIGTERM, so only
the parent reacts to an interrupt, and reports it once.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from multiprocessing.pool import AsyncResult, Pool
from typing import Any


def process_map(fn: Callable[..., Any], *iterables: Iterable[Any], workers: int) -> Iterator[Any]:
    """``map(fn, *iterables)`` over forked worker processes, results in order.

    Fork, not spawn: spawn would re-run a script that lacks a main guard.
    """
    jobs = [(fn, args) for args in zip(*iterables, strict=True)]
    yield from _run(jobs, workers, ordered=True)


def process_map_unordered(fn: Callable[[Any], Any], items: Iterable[Any], workers: int) -> Iterator[tuple[Any, Any]]:
    """``(item, fn(item))`` pairs in the order the workers finish them."""
    items = list(items)
    jobs = [(_indexed, (fn, index, item)) for index, item in enumerate(items)]
    for index, result in _run(jobs, workers, ordered=False):
        yield items[index], result


def _run(jobs: list[tuple[Callable[..., Any], tuple[Any, ...]]], workers: int, ordered: bool) -> Iterator[Any]:
    if not jobs:
        return
    pool = multiprocessing.get_context("fork").Pool(min(workers, len(jobs)), initializer=_worker_start)
    try:
        yield from (pool.imap if ordered else pool.imap_unordered)(_call, jobs)
        pool.close()
    except BaseException:  # an error, Ctrl-C, SIGTERM or an abandoned iterator: stop every worker now
        pool.terminate()
        raise
    finally:
        pool.join()


@contextmanager
def background_pool(workers: int) -> Iterator[Pool]:
    """A forked pool that works while the caller goes on (``submit``); terminated on any error.

    Each task runs in a fresh worker, so what one task leaves in memory does not pile up
    over a long run.
    """
    context = multiprocessing.get_context("fork")
    pool = context.Pool(max(workers, 1), initializer=_worker_start, maxtasksperchild=1)
    try:
        yield pool
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def submit(pool: Pool, fn: Callable[..., Any], *iterables: Iterable[Any]) -> AsyncResult:
    """Start ``map(fn, *iterables)`` on ``pool``; ``.get()`` gives the results in order.

    One job a pool task, so each runs in a fresh worker of :func:`background_pool`. The chunk size is
    given, not left to ``map_async``: its default divides by the pool's live workers, of which
    ``maxtasksperchild=1`` can leave none for an instant (a ZeroDivisionError)."""
    return pool.map_async(_call, [(fn, args) for args in zip(*iterables, strict=True)], chunksize=1)


def _indexed(fn: Callable[[Any], Any], index: int, item: Any) -> tuple[int, Any]:
    return index, fn(item)


def _call(job: tuple[Callable[..., Any], tuple[Any, ...]]) -> Any:
    fn, args = job
    return fn(*args)


def in_worker() -> bool:
    """Whether this process is a worker these pools forked (where numba's threads must not start:
    GNU OpenMP does not survive a fork, nfarm.control.realtime)."""
    return _forked


_forked = False


def _worker_start() -> None:
    """Each worker's start: only the parent reacts to an interrupt; it knows it is a worker."""
    global _forked
    _forked = True
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
