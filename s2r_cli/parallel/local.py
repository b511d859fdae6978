"""The local engines: in this process, or a ``spawn`` process pool.

A pool worker calls ``init(*init_args)`` once, when it starts, then ``fn`` on one item at a
time; results come back in completion order. The pool is terminated (its workers killed) when
the consumer stops early: an exception, Ctrl-C, or closing the generator.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def run_serial(
    init: Callable[..., None], init_args: tuple[Any, ...], fn: Callable[[T], R], items: Sequence[T]
) -> Iterator[R]:
    """``init`` then ``fn`` on each item, here, in order."""
    init(*init_args)
    for item in items:
        yield fn(item)


def run_pool(
    workers: int,
    init: Callable[..., None],
    init_args: tuple[Any, ...],
    fn: Callable[[T], R],
    items: Sequence[T],
) -> Iterator[R]:
    """``fn`` on each item in ``workers`` spawned processes, results as they complete."""
    ctx = mp.get_context("spawn")
    pool = ctx.Pool(workers, init, init_args)
    try:
        yield from pool.imap_unordered(fn, items)
        pool.close()
    except BaseException:  # GeneratorExit and KeyboardInterrupt included
        pool.terminate()
        raise
    finally:
        pool.join()
