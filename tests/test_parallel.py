"""The execution layer (``s2r_cli.parallel``): in this process and on a local pool."""

from __future__ import annotations

import os

import parallel_work as work
import pytest

from s2r_cli.errors import InputError
from s2r_cli.parallel import ParallelSpec, run_unordered


def test_one_worker_runs_here_init_once_then_each_item_in_order():
    out = list(run_unordered(ParallelSpec(), work.init, (10,), work.add_offset, [1, 2, 3]))
    assert [r[0] for r in out] == [11, 12, 13]
    assert {r[1] for r in out} == {os.getpid()}
    assert {r[2] for r in out} == {work._INITS}


def test_a_single_item_runs_here_whatever_the_workers():
    (out,) = run_unordered(ParallelSpec(workers=4), work.init, (1,), work.add_offset, [5])
    assert out[:2] == (6, os.getpid())


def test_local_pool_inits_each_worker_once_and_returns_every_result():
    items = list(range(12))
    out = list(run_unordered(ParallelSpec(workers=2), work.init, (100,), work.add_offset, items))
    assert sorted(r[0] for r in out) == [x + 100 for x in items]
    pids = {r[1] for r in out}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert {r[2] for r in out} == {1}  # init ran once per worker process


def test_local_pool_raises_the_workers_exception():
    with pytest.raises(ValueError, match="item 3: refused"):
        list(run_unordered(ParallelSpec(workers=2), work.init, (0,), work.fail_on_three, range(6)))


def test_closing_the_generator_early_stops_the_pool():
    gen = run_unordered(ParallelSpec(workers=2), work.init, (0,), work.add_offset, range(50))
    first = next(gen)
    gen.close()
    with pytest.raises(ProcessLookupError):  # terminate() + join(): gone once close returns
        os.kill(first[1], 0)


def test_bad_worker_count_is_one_line():
    with pytest.raises(InputError, match=r"--workers 0: expected a positive integer"):
        run_unordered(ParallelSpec(workers=0), work.init, (0,), work.add_offset, [1])
