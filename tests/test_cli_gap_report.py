"""``s2r gap-report`` through the CLI: a report on sessions made here with ``s2r replay`` /
``s2r evaluate`` on ``sim``, and each bad input as one red line with exit code 1."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from sessions import mark_episode
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.storage.session import Session

runner = CliRunner()
SMALL_CAMERA = ("--set", "camera.width=64", "--set", "camera.height=64")  # faster sim rendering


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


def error_line(result) -> str:  # type: ignore[no-untyped-def]
    """The last line of the output: where the one-line error is printed."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    return result.output.rstrip("\n").splitlines()[-1]


def replay_sim(experts: Path, out: Path, episodes: str) -> Path:
    result = run(
        "replay", "--experts", str(experts), "--backend", "sim", "--out", str(out),
        "--episodes", episodes, *SMALL_CAMERA,
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture(scope="module")
def sim_session(expert_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``s2r replay --backend sim`` of experts 0 and 1."""
    return replay_sim(expert_set, tmp_path_factory.mktemp("gap_cli") / "runs" / "sim", "0-1")


def gap_report(experts: Path, session: Path, out: Path, *extra: str):  # type: ignore[no-untyped-def]
    return run(
        "gap-report", "--experts", str(experts), "--session", str(session), "--out", str(out),
        *extra,
    )  # fmt: skip


def test_report_on_a_sim_replay_with_a_sim_baseline(
    expert_set: Path, sim_session: Path, tmp_path: Path
) -> None:
    baseline = replay_sim(expert_set, tmp_path / "runs" / "sim_baseline", "0")
    out = tmp_path / "reports" / "sim"
    result = gap_report(expert_set, sim_session, out, "--baseline", str(baseline))
    assert result.exit_code == 0, result.output
    # the paper's Table I: rows Fréchet / deviation / success, columns reaching / contact / full,
    # mean ± 95 % CI in cm, the values of report.json
    lines = result.output.splitlines()
    header = next(line for line in lines if "Metric" in line and "Reaching" in line)
    assert "Contact" in header and "Full" in header
    report = json.loads((out / "report.json").read_text())
    frechet = next(line for line in lines if line.startswith("│ Fréchet distance (cm)"))
    cells = [c.strip() for c in frechet.strip("│").split("│")[1:]]
    table = report["table"]["frechet"]
    assert cells == [
        f"{100 * table[p]['mean']:.2f} ± {100 * table[p]['half_width']:.2f}"
        for p in ("reaching", "contact", "full")
    ]
    assert any(line.startswith("│ Average eef path") for line in lines)
    assert any("100% [34–100%] (2/2)" in line for line in lines)  # success, Wilson interval
    assert "Decomposition: controller tracking vs total gap" in result.output
    assert report["decomposition"]["n_paired"] == 1  # the baseline replayed episode 0 only
    assert "report: " in result.output and "figures: 5" in result.output
    for name in ("report.json", "per_episode.csv", "report.md"):
        assert (out / name).is_file(), name
    assert report["sources"]["session"] == str(sim_session)
    assert report["sources"]["baseline"] == str(baseline)
    with (out / "per_episode.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted(int(r["episode_id"]) for r in rows) == [0, 1]
    figures = sorted((out / "figures").glob("*.png"))
    assert {"overlays.png", "distributions.png", "deviation_progress.png"} <= {
        f.name for f in figures
    }
    assert all(f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in figures)
    markdown = (out / "report.md").read_text()
    assert all(f"figures/{f.name}" in markdown for f in figures)  # the report embeds them


def test_session_with_no_bags(expert_set: Path, tmp_path: Path) -> None:
    path = tmp_path / "runs" / "aborted"
    session = Session.create(
        path, kind="replay", experts=expert_set, backend="sim", executor="joint", config={}
    )
    mark_episode(
        session, 0, "aborted", task="push_left_red", instruction="x", bag=None, reason="Ctrl-C"
    )
    result = gap_report(expert_set, path, tmp_path / "report")
    assert error_line(result) == (
        f"error: {path}: session has no bags (1 episode(s), all aborted before recording)"
    )
    assert not (tmp_path / "report").exists()


def test_experts_that_do_not_match_the_session(
    expert_set: Path, sim_session: Path, tmp_path: Path
) -> None:
    other = tmp_path / "experts_seed1"
    made = run("generate-experts", "--out", str(other), "-n", "1", "--tasks", "push_left_red",
               "--seed", "1")  # fmt: skip
    assert made.exit_code == 0, made.output
    # episode 0 is push_left_red in both sets, from another scene: its targets differ
    bag = read_episode_bag(sim_session / "bags" / "episode_000000")
    theirs = load_expert_set(other).load(0, with_images=False)
    err = np.linalg.norm(bag.target_T_base_tcp[:, :3] - theirs.target_T_base_tcp[:, :3], axis=1)
    result = gap_report(other, sim_session, tmp_path / "report")
    assert error_line(result) == (
        f"error: {bag.path}: its targets differ from expert episode 0 in {other} by up to "
        f"{100 * err.max():.2f} cm: the session was not replayed from this expert set "
        f"(session.json says experts: {expert_set.resolve()})"
    )


def test_missing_session_folder(expert_set: Path, tmp_path: Path) -> None:
    missing = tmp_path / "runs" / "nope"
    result = gap_report(expert_set, missing, tmp_path / "report")
    assert error_line(result) == f"error: {missing}: session folder does not exist"


def test_evaluation_without_an_expert_set(expert_set: Path, tmp_path: Path) -> None:
    ev = tmp_path / "runs" / "eval_scripted"
    made = run(
        "evaluate", "--policy", "scripted", "--backend", "sim", "--tasks", "push_left_red",
        "--trials", "1", "--out", str(ev), *SMALL_CAMERA,
    )  # fmt: skip
    assert made.exit_code == 0, made.output
    result = gap_report(expert_set, ev, tmp_path / "report")
    assert error_line(result) == (
        f"error: {ev}: an evaluation of policy 'scripted' on sampled scenes, without an expert "
        "set: it has no sim path to compare with; --session must be a replay (s2r replay) or an "
        "evaluation run with --policy expert, and --experts the expert set that evaluation used "
        "(s2r evaluate --policy expert --experts DIR)"
    )


def test_report_on_an_evaluation_of_the_expert_policy(expert_set: Path, tmp_path: Path) -> None:
    ev = tmp_path / "runs" / "eval_expert"
    made = run(
        "evaluate", "--policy", "expert", "--experts", str(expert_set), "--backend", "sim",
        "--tasks", "push_left_red", "--trials", "1", "--out", str(ev), *SMALL_CAMERA,
    )  # fmt: skip
    assert made.exit_code == 0, made.output
    out = tmp_path / "reports" / "eval"
    result = gap_report(expert_set, ev, out, "--no-figures")
    assert result.exit_code == 0, result.output
    assert any(line.startswith("│ Fréchet distance (cm)") for line in result.output.splitlines())
    report = json.loads((out / "report.json").read_text())
    assert report["sources"]["session_kind"] == "evaluate"
    assert [e["episode_id"] for e in report["episodes"]] == [0] and not report["excluded"]
    assert any("closed-loop evaluation of the expert policy" in n for n in report["notes"])
