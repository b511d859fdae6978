"""The execution layer (``s2r_cli.parallel``): in this process, on a local pool, on Ray."""

from __future__ import annotations

import os
import signal
import socket
import sys
import time

import parallel_work as work
import pytest
from ray_head import free_port, ray_head_fixture  # noqa: F401 (the fixture ray_head)

from s2r_cli.errors import ClusterError, InputError
from s2r_cli.parallel import ParallelSpec, ray_connect, run_unordered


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
    with pytest.raises(InputError, match=r"workers 0: expected a positive integer"):
        run_unordered(ParallelSpec(workers=0), work.init, (0,), work.add_offset, [1])


# --- Ray ------------------------------------------------------------------------------------


def test_ray_runs_every_item_as_a_task_with_init_once_per_worker(ray_head):
    spec = ParallelSpec(ray_address=ray_head.address)
    items = list(range(20))
    out = list(run_unordered(spec, work.init, (1000,), work.add_offset, items))
    assert sorted(r[0] for r in out) == [x + 1000 for x in items]
    assert os.getpid() not in {r[1] for r in out}
    assert {r[2] for r in out} == {1}  # each worker process ran init once for all its tasks
    again = list(run_unordered(spec, work.init, (2000,), work.add_offset, [1, 2]))
    assert sorted(r[0] for r in again) == [2001, 2002]  # another init: run anew


def test_ray_raises_the_tasks_own_exception(ray_head):
    spec = ParallelSpec(ray_address=ray_head.address)
    with pytest.raises(ValueError, match="item 3: refused"):
        list(run_unordered(spec, work.init, (0,), work.fail_on_three, range(6)))


def test_leaving_the_cluster_restores_the_sigterm_handler(ray_head):
    ray_connect.disconnect()
    before = signal.getsignal(signal.SIGTERM)
    spec = ParallelSpec(ray_address=ray_head.address)
    assert [r[0] for r in run_unordered(spec, work.init, (1,), work.add_offset, [1])] == [2]
    assert signal.getsignal(signal.SIGTERM) is not before  # ray.init installs its own
    ray_connect.disconnect()
    assert signal.getsignal(signal.SIGTERM) == before


def test_closing_a_ray_run_early_cancels_its_pending_tasks(ray_head):
    spec = ParallelSpec(ray_address=ray_head.address)
    gen = run_unordered(spec, work.init, (0,), work.slow_after_zero, range(8))
    assert next(gen) == 0
    deadline = time.monotonic() + 30.0
    while not ray_head.busy_workers() and time.monotonic() < deadline:
        time.sleep(0.05)  # the 60 s tasks start
    assert ray_head.busy_workers()
    gen.close()
    deadline = time.monotonic() + 10.0
    while ray_head.busy_workers() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert ray_head.busy_workers() == []  # killed now, not in 60 s


def test_unreachable_ray_head_is_one_line_naming_the_address():
    port = free_port()  # nothing listens there
    with pytest.raises(ClusterError) as err:
        run_unordered(
            ParallelSpec(ray_address=f"127.0.0.1:{port}"), work.init, (0,), work.add_offset, [1]
        )
    assert str(err.value) == (
        f"ray 127.0.0.1:{port}: cannot reach the Ray head (connection refused); "
        "start one with `ray start --head` or pass its HOST:PORT"
    )


def test_a_silent_listener_is_not_a_ray_head(monkeypatch):
    monkeypatch.setattr(ray_connect, "PROBE_TIMEOUT_S", 0.5)
    with socket.socket() as silent:  # accepts connections, never says a word
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        address = f"127.0.0.1:{silent.getsockname()[1]}"
        with pytest.raises(ClusterError) as err:
            run_unordered(ParallelSpec(ray_address=address), work.init, (0,), work.add_offset, [1])
    assert str(err.value) == (
        f"ray {address}: cannot reach the Ray head (no answer within 0.5 s); "
        "start one with `ray start --head` or pass its HOST:PORT"
    )


def test_missing_ray_extra_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # ``import ray`` raises ImportError
    with pytest.raises(ClusterError) as err:
        run_unordered(ParallelSpec(ray_address="auto"), work.init, (0,), work.add_offset, [1])
    assert str(err.value) == (
        "ray auto: the Ray engine needs the optional ray extra: pip install 's2r[ray]'"
    )


@pytest.mark.parametrize("address", ["localhost", "host:port", ":6379", "h:0"])
def test_a_malformed_address_is_one_line(address):
    with pytest.raises(InputError, match="expected 'auto' or HOST:PORT of the Ray head"):
        ray_connect.split_address(address)
