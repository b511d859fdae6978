"""Workers kept across batches, for work that comes in rounds (an optimiser's generations).

:func:`~s2r_cli.parallel.run_unordered` starts its engine for one batch: a local pool is
spawned, and its workers import and ``init``, every call. An optimiser asks for a few dozen
batches of a handful of items, so :class:`Workers` starts the engine once and feeds it batch
after batch: the local pool lives as long as the ``with`` block; in this process ``init`` runs
once; with Ray every batch is :func:`run_unordered` (Ray's workers already keep their ``init``
across calls, by token).
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.pool import Pool
from types import TracebackType
from typing import Any, TypeVar

from s2r_cli.parallel.run import run_unordered
from s2r_cli.parallel.spec import ParallelSpec

T = TypeVar("T")
R = TypeVar("R")


class Workers:
    """``with Workers(spec, init, init_args) as w: for r in w.map_unordered(fn, items): ...``"""

    def __init__(
        self, spec: ParallelSpec, init: Callable[..., None], init_args: tuple[Any, ...]
    ) -> None:
        spec.check()
        self.spec = spec
        self._init, self._init_args = init, init_args
        self._pool: Pool | None = None
        self._ready_here = False

    def map_unordered(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterator[R]:
        """``fn`` on every item, results in completion order (as :func:`run_unordered`)."""
        if self.spec.ray_address is not None:
            yield from run_unordered(self.spec, self._init, self._init_args, fn, items)
            return
        if self.spec.workers == 1:
            if not self._ready_here:
                self._init(*self._init_args)
                self._ready_here = True
            for item in items:
                yield fn(item)
            return
        if self._pool is None:
            ctx = mp.get_context("spawn")
            self._pool = ctx.Pool(self.spec.workers, self._init, self._init_args)
        try:
            yield from self._pool.imap_unordered(fn, items)
        except BaseException:  # Ctrl-C, an exception in fn, the consumer stopping early
            self.close(terminate=True)
            raise

    def close(self, terminate: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            if terminate:
                pool.terminate()
            else:
                pool.close()
            pool.join()

    def __enter__(self) -> Workers:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(terminate=exc_type is not None)
