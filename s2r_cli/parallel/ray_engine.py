"""The Ray engine: one Ray task per item, results in completion order.

No scheduler of ours: every item is a task (``num_cpus=1``) and Ray places them on the
cluster's CPUs. ``init_args`` go to the object store once (``ray.put``); a worker process runs
``init`` when a task's token (a digest of ``init`` and its arguments) differs from the last one
it ran, and keeps that state for every later task of the same token (``init`` sets module
state, so one init at a time per process). A worker that dies mid-task (killed, out of
memory, its node lost) is retried by Ray up to :data:`MAX_RETRIES` times; an exception raised
by ``fn`` is not retried and reaches the caller as itself. Results are collected with
``ray.wait`` as tasks finish, at most :data:`IN_FLIGHT_PER_CPU` tasks per cluster CPU are
pending at a time (finished results never pile up in the object store), and stopping early
(exception, Ctrl-C, closing the generator) cancels what is still pending.
"""

from __future__ import annotations

import hashlib
import pickle
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from s2r_cli.errors import ClusterError
from s2r_cli.parallel.ray_connect import connect

T = TypeVar("T")
R = TypeVar("R")

MAX_RETRIES = 3
IN_FLIGHT_PER_CPU = 2

_token: str | None = None  # in a worker process: the init it last ran


def _call(
    token: str, init_ref: list[Any], init: Callable[..., None], fn: Callable[[T], R], item: T
) -> R:
    """The task body, in a Ray worker. ``init_ref`` is ``[ObjectRef]`` (a list, so that Ray
    does not fetch the arguments for tasks whose worker already ran this init)."""
    global _token
    if _token != token:
        import ray

        init(*ray.get(init_ref[0]))
        _token = token
    return fn(item)


def init_token(init: Callable[..., None], init_args: tuple[Any, ...]) -> str:
    key = (init.__module__, init.__qualname__, init_args)
    return hashlib.sha256(pickle.dumps(key, protocol=5)).hexdigest()


def run_ray(
    address: str,
    init: Callable[..., None],
    init_args: tuple[Any, ...],
    fn: Callable[[T], R],
    items: Sequence[T],
) -> Iterator[R]:
    """Connect (once per process), then yield ``fn(item)`` for every item as tasks finish."""
    ray = connect(address)
    return _results(ray, address, init, init_args, fn, items)


def _results(
    ray: Any,
    address: str,
    init: Callable[..., None],
    init_args: tuple[Any, ...],
    fn: Callable[[T], R],
    items: Sequence[T],
) -> Iterator[R]:
    if not items:
        return
    task = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_call)
    token = init_token(init, init_args)
    init_ref = [ray.put(init_args)]
    cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
    window = IN_FLIGHT_PER_CPU * cpus
    pending: list[Any] = []
    submitted = 0
    try:
        while pending or submitted < len(items):
            while submitted < len(items) and len(pending) < window:
                pending.append(task.remote(token, init_ref, init, fn, items[submitted]))
                submitted += 1
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                yield _get(ray, address, ref)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def _get(ray: Any, address: str, ref: Any) -> Any:
    """One task's result; ``fn``'s own exception re-raised as itself."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.cause
        if isinstance(cause, Exception) and not isinstance(cause, ray.exceptions.RayError):
            raise cause from None
        raise ClusterError(f"{{ray}} {address}: a task failed ({_first_line(exc)})") from None
    except ray.exceptions.WorkerCrashedError:
        raise ClusterError(
            f"{{ray}} {address}: a task's worker died {MAX_RETRIES + 1} times; giving up"
        ) from None
    except ray.exceptions.RayError as exc:
        raise ClusterError(
            f"{{ray}} {address}: the cluster lost a task ({_first_line(exc)})"
        ) from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
