"""``s2r generate-experts``: success, determinism, shards, resume, and every error."""

import hashlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.experts.episodes import load_episode
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.geometry.chunks import chain_open_loop

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def digests(folder: Path) -> dict[str, str]:
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.glob("episode_*.npz"))
    }


@pytest.fixture(scope="module")
def small_set(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "experts"
    result = run("generate-experts", "-n", "1", "--out", str(out), "--images")
    assert result.exit_code == 0, result.output
    assert "push_left_red" in result.output and "sim success rate" in result.output
    return out


def test_every_saved_expert_succeeded_and_is_consistent(small_set):
    es = load_expert_set(small_set)
    assert es.episode_ids == [0, 1, 2, 3]
    for i in es.episode_ids:
        ep = es.load(i)
        assert ep.success
        assert ep.chunks.shape == (8, 8, 8)
        targets = chain_open_loop(ep.init_T_base_tcp, ep.chunks)
        assert np.allclose(targets.T_base_tcp, ep.target_T_base_tcp)
        assert ep.images is not None and ep.images.shape == (64, 256, 256, 3)
        # the measured sim path ends near the last target (tracking works)
        assert np.linalg.norm(ep.T_base_tcp[-1, :3] - ep.target_T_base_tcp[-1, :3]) < 0.01
        # the target cube moved the commanded way
        c = ep.object_index(ep.task.split("_")[2])
        direction = 1.0 if "left" in ep.task else -1.0
        assert direction * (ep.object_poses[-1, c, 1] - ep.object_poses[0, c, 1]) > 0.06


def test_same_seed_is_byte_identical_whatever_the_workers(small_set, tmp_path):
    out = tmp_path / "again"
    assert (
        run(
            "generate-experts", "-n", "1", "--out", str(out), "--images", "--workers", "2"
        ).exit_code
        == 0
    )
    assert digests(out) == digests(small_set)
    assert (out / "manifest.json").read_bytes() == (small_set / "manifest.json").read_bytes()


def test_shards_union_equals_the_full_set(small_set, tmp_path):
    for i in range(2):
        r = run(
            "generate-experts",
            "-n",
            "1",
            "--images",
            "--shard",
            f"{i}/2",
            "--out",
            str(tmp_path / "sharded" / f"shard_{i}"),
        )
        assert r.exit_code == 0, r.output
    union = {
        **digests(tmp_path / "sharded" / "shard_0"),
        **digests(tmp_path / "sharded" / "shard_1"),
    }
    assert union == digests(small_set)
    assert load_expert_set(tmp_path / "sharded").episode_ids == [0, 1, 2, 3]


def test_resume_and_overwrite(small_set, tmp_path):
    out = tmp_path / "partial"

    def one_task(*extra: str):
        return run(
            "generate-experts", "-n", "1", "--tasks", "push_left_red", "--out", str(out), *extra
        )

    assert one_task().exit_code == 0
    refused = one_task()
    assert refused.exit_code == 1
    assert "is not empty; pass --resume" in refused.output
    (out / "episode_000000.npz").write_bytes(b"truncated")  # a corrupt file is regenerated
    resumed = one_task("--resume")
    assert resumed.exit_code == 0, resumed.output
    assert load_episode(out / "episode_000000.npz").success
    other = one_task("--seed", "1", "--resume")
    assert other.exit_code == 1 and "field seed is 0, this run 1" in other.output
    assert one_task("--seed", "1", "--overwrite").exit_code == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--tasks", "push_up_red"], "unknown task 'push_up_red'; valid tasks: 'push_left_red'"),
        (["-n", "0"], "--n-per-task 0: expected a positive integer"),
        (["--shard", "3/2"], "--shard '3/2': expected 0 <= I < N"),
        (["--shard", "x"], "--shard 'x': expected I/N"),
        (["--workers", "0"], "--workers 0: expected a positive integer"),
        (["--set", "expert.m_chunks=-1"], "expert.m_chunks"),
        (["--set", "expert.nope=1"], "unknown key 'expert.nope'"),
    ],
)
def test_bad_input_is_one_line_and_exit_1(tmp_path, args, message):
    result = run("generate-experts", "--out", str(tmp_path / "x"), *args)
    assert result.exit_code == 1
    assert message in result.output
    assert "Traceback" not in result.output


def test_corrupt_episode_file_is_named(tmp_path):
    bad = tmp_path / "episode_000000.npz"
    bad.write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(Exception, match="episode_000000.npz: not a readable episode file"):
        load_episode(bad)


def test_ray_auto_without_a_cluster_is_one_line_and_writes_nothing(tmp_path, monkeypatch):
    """``auto`` finds a cluster by RAY_ADDRESS or a Ray head running on this machine: none here
    (the Ray tests' heads live in their own modules)."""
    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    result = run("generate-experts", "-n", "1", "--out", str(tmp_path / "x"), "--ray", "auto")
    assert result.exit_code == 1
    assert "--ray auto: no Ray cluster found from this node" in result.output
    assert "pass the head's HOST:PORT" in result.output
    assert not (tmp_path / "x").exists()
