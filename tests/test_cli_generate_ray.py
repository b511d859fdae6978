"""``s2r generate-experts --ray``: on a real local Ray head (2 CPUs, started by the test),
byte-identical to a local run, through a killed worker, shards and resume; the one-line
errors."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
from ray_head import RayHead, free_port, ray_head_fixture  # noqa: F401 (the fixture ray_head)
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.experts.expert_set import load_expert_set

runner = CliRunner()
N = ("-n", "3")  # 12 episodes


def run(*args: str):
    return runner.invoke(app, ["generate-experts", *N, *args], catch_exceptions=False)


def contents(folder: Path) -> dict[str, str]:
    """Every episode file and the manifest, by digest."""
    files = [*sorted(folder.glob("episode_*.npz")), folder / "manifest.json"]
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}


@pytest.fixture(scope="module")
def local_set(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local") / "experts"
    result = run("--out", str(out), "--workers", "2")
    assert result.exit_code == 0, result.output
    assert len(list(out.glob("episode_*.npz"))) == 12
    return out


@pytest.mark.slow
def test_a_set_through_ray_is_byte_identical_to_the_local_one(ray_head, local_set, tmp_path):
    out = tmp_path / "ray"
    result = run("--out", str(out), "--ray", ray_head.address)
    assert result.exit_code == 0, result.output
    assert "12/12" in result.output and "12 ok" in result.output  # the progress bar
    assert "push_right_blue" in result.output and "sim success rate" in result.output
    assert contents(out) == contents(local_set)


def _kill_one_busy_worker(head: RayHead, out: Path, killed: list[int], stop: threading.Event):
    while not stop.is_set():
        busy = head.busy_workers() if any(out.glob("episode_*.npz")) else []
        if busy:
            os.kill(busy[0], signal.SIGKILL)
            killed.append(busy[0])
            return
        time.sleep(0.005)


@pytest.mark.slow
def test_a_worker_killed_mid_run_is_retried_and_the_set_is_identical(ray_head, local_set, tmp_path):
    out = tmp_path / "killed"
    killed: list[int] = []
    stop = threading.Event()
    killer = threading.Thread(target=_kill_one_busy_worker, args=(ray_head, out, killed, stop))
    killer.start()
    try:
        result = run("--out", str(out), "--ray", ray_head.address)
    finally:
        stop.set()
        killer.join()
    assert killed, "no Ray worker was busy while the set was generated"
    assert result.exit_code == 0, result.output
    assert contents(out) == contents(local_set)


@pytest.mark.slow
def test_shards_on_ray_and_here_make_the_one_machine_set(ray_head, local_set, tmp_path):
    """A SLURM array without SLURM: shard 0/2 on Ray, 1/2 in a local process."""
    for i, engine in enumerate((["--ray", ray_head.address], ["--workers", "1"])):
        r = run("--shard", f"{i}/2", "--out", str(tmp_path / "set" / f"shard_{i}"), *engine)
        assert r.exit_code == 0, r.output
    union = {
        **contents(tmp_path / "set" / "shard_0"),
        **contents(tmp_path / "set" / "shard_1"),
    }
    del union["manifest.json"]  # each shard has its own
    whole = contents(local_set)
    del whole["manifest.json"]
    assert union == whole
    assert load_expert_set(tmp_path / "set").episode_ids == list(range(12))


@pytest.mark.slow
def test_resume_through_ray_regenerates_only_what_is_missing(ray_head, local_set, tmp_path):
    out = tmp_path / "partial"
    shutil.copytree(local_set, out)
    (out / "episode_000004.npz").unlink()
    (out / "episode_000007.npz").write_bytes(b"truncated")
    kept = (out / "episode_000000.npz").stat().st_mtime_ns
    result = run("--out", str(out), "--ray", ray_head.address, "--resume")
    assert result.exit_code == 0, result.output
    assert "10 already done" in result.output or "12/12" in result.output
    assert "10 episodes already present (resumed)" in result.output
    assert (out / "episode_000000.npz").stat().st_mtime_ns == kept
    assert contents(out) == contents(local_set)


def test_an_unreachable_head_is_one_line_naming_the_address(tmp_path):
    address = f"127.0.0.1:{free_port()}"  # nothing listens there
    result = run("--out", str(tmp_path / "x"), "--ray", address)
    assert result.exit_code == 1
    assert f"--ray {address}: cannot reach the Ray head (connection refused)" in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "x").exists()  # it failed before writing anything


def test_a_missing_ray_extra_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # ``import ray`` fails as without the extra
    result = run("--out", str(tmp_path / "x"), "--ray", "127.0.0.1:6379")
    assert result.exit_code == 1
    assert "--ray 127.0.0.1:6379: the Ray engine needs the optional ray extra" in result.output
    assert "pip install 's2r[ray]'" in result.output
    assert "Traceback" not in result.output
