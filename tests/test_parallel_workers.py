"""``Workers``: the execution layer's engine kept across batches (in this process, local pool)."""

from __future__ import annotations

import os

import pytest

from s2r_cli.errors import InputError
from s2r_cli.parallel import ParallelSpec
from s2r_cli.parallel.workers import Workers

_STATE: dict[str, int] = {}


def _init(offset: int) -> None:
    _STATE["offset"] = offset
    _STATE["inits"] = _STATE.get("inits", 0) + 1


def _work(x: int) -> tuple[int, int, int]:
    if x < 0:
        raise ValueError(f"negative item {x}")
    return x + _STATE["offset"], os.getpid(), _STATE["inits"]


def test_in_this_process_init_runs_once_for_every_batch():
    _STATE.clear()
    with Workers(ParallelSpec(workers=1), _init, (10,)) as w:
        first = list(w.map_unordered(_work, [1, 2]))
        second = list(w.map_unordered(_work, [3]))
    assert [r[0] for r in first + second] == [11, 12, 13]
    assert {r[2] for r in first + second} == {1} and {r[1] for r in second} == {os.getpid()}


def test_a_local_pool_lives_across_batches():
    with Workers(ParallelSpec(workers=2), _init, (100,)) as w:
        a = list(w.map_unordered(_work, list(range(6))))
        b = list(w.map_unordered(_work, list(range(6, 12))))
    assert sorted(r[0] for r in a + b) == list(range(100, 112))
    pids = {r[1] for r in a + b}
    assert os.getpid() not in pids and len(pids) <= 2
    assert {r[2] for r in a + b} == {1}  # every worker ran init once, not once per batch


def test_an_error_in_a_worker_reaches_the_caller_and_stops_the_pool():
    w = Workers(ParallelSpec(workers=2), _init, (0,))
    with pytest.raises(ValueError, match="negative item -1"):
        list(w.map_unordered(_work, [1, -1, 2]))
    assert w._pool is None
    w.close()


def test_bad_spec_is_one_line():
    with pytest.raises(InputError, match="workers 0: expected a positive integer"):
        Workers(ParallelSpec(workers=0), _init, (0,))
