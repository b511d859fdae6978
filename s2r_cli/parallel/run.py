"""``run_unordered``: the one entry point for embarrassingly parallel work."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from s2r_cli.parallel.local import run_pool, run_serial
from s2r_cli.parallel.spec import ParallelSpec

T = TypeVar("T")
R = TypeVar("R")


def prepare(spec: ParallelSpec) -> None:
    """Check ``spec`` and reach its Ray cluster now (once per process), so that a command can
    fail before it writes anything; nothing to do for the local engines."""
    spec.check()
    if spec.ray_address is not None:
        from s2r_cli.parallel.ray_connect import connect

        connect(spec.ray_address)


def run_unordered(
    spec: ParallelSpec,
    init: Callable[..., None],
    init_args: tuple[Any, ...],
    fn: Callable[[T], R],
    items: Sequence[T],
) -> Iterator[R]:
    """Run ``fn`` on every item and yield the results in completion order.

    ``init`` and ``fn`` are module-level functions (they are imported by name in the workers);
    each worker calls ``init(*init_args)`` once before its first item. ``init_args`` must be
    picklable (a config as a JSON string, say). Without Ray, one worker or a single item runs
    in this process; otherwise a local ``spawn`` pool of ``spec.workers`` processes. With
    ``spec.ray_address`` every item is a Ray task on that cluster (:mod:`.ray_engine`); the
    cluster is reached, or the error raised, when this is called.
    """
    spec.check()
    if spec.ray_address is not None:
        from s2r_cli.parallel.ray_engine import run_ray

        return run_ray(spec.ray_address, init, init_args, fn, items)
    if spec.workers == 1 or len(items) <= 1:
        return run_serial(init, init_args, fn, items)
    return run_pool(min(spec.workers, len(items)), init, init_args, fn, items)
