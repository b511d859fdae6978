"""The read side of sessions (``s2r_cli.recorded``): one rule for which recorded episodes count,
and every reader of a session (gap-report, identify, export-lerobot, rank-agreement) leaving out
the same episodes for the same reason."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from sessions import record_session
from typer.testing import CliRunner

from s2r_cli.backends.realtime import RealtimeFigures
from s2r_cli.cli.app import app
from s2r_cli.errors import SessionError
from s2r_cli.recorded.rule import EpisodeRule
from s2r_cli.storage.session import EpisodeEntry, Session

runner = CliRunner()


def figures(min_window: float, violation: str | None = None, clock: str = "wall") -> dict:
    """The real-time figures of a lab episode whose worst window ran at ``min_window``."""
    return RealtimeFigures(
        ticks=4000,
        sim_s=4.0,
        wall_s=4.4,
        sim_wall=0.91,
        min_window_sim_wall=min_window,
        late_ticks=0,
        max_late_s=0.0,
        motion_ticks=3500,
        missed_commands=0,
        max_missed_run=0,
        violation=violation,
        clock=clock,
    ).to_json()


def entry(status: str = "success", **fields: Any) -> EpisodeEntry:
    return EpisodeEntry(
        episode_id=0,
        status=status,
        task="push_left_red",
        instruction="i",
        bag=None if status == "aborted" else "bags/episode_000000",
        **fields,
    )


# --- the rule ----------------------------------------------------------------------------------


def test_the_rule_names_why_an_episode_does_not_count() -> None:
    rule = EpisodeRule(min_sim_wall=0.5)
    assert rule.entry_problem(entry()) is None
    assert rule.entry_problem(entry("aborted", reason="safety stop")) == "aborted: safety stop"
    assert rule.entry_problem(entry(realtime=figures(0.3))) == (
        "the lab ran below real time (sim/wall 0.30 over a window, bound 0.5)"
    )
    assert rule.entry_problem(entry(realtime=figures(0.9, "stalled 60 ms"))) == (
        "recorded although stalled 60 ms"
    )
    # a lockstep episode ran on the lab's own clock: its sim/wall is not held against it
    assert rule.entry_problem(entry(realtime=figures(0.1, clock="lockstep"))) is None
    # the label counts only where the run kept real time
    assert rule.label(entry()) is True and rule.label(entry("failure")) is False
    assert rule.label(entry(realtime=figures(0.3))) is None
    assert rule.label(entry("aborted")) is None
    # a reader of labels alone needs no bag
    no_bag = EpisodeEntry(episode_id=0, status="success", task="t", instruction="i", bag=None)
    assert rule.entry_problem(no_bag) == "no bag recorded (success: no reason given)"
    assert EpisodeRule(needs_bag=False).entry_problem(no_bag) is None


def _session(path: Path, config: dict[str, Any]) -> Session:
    return Session.create(
        path, kind="replay", experts=None, backend="lab", executor="joint", config=config
    )


def test_the_bound_is_the_one_the_session_was_recorded_under(tmp_path: Path) -> None:
    assert EpisodeRule.of_session(_session(tmp_path / "a", {})).min_sim_wall == 0.5  # default
    stored = {"lab": {"realtime_min_sim_wall": 0.7}}
    assert EpisodeRule.of_session(_session(tmp_path / "b", stored)).min_sim_wall == 0.7
    bad = _session(tmp_path / "c", {"lab": {"realtime_min_sim_wall": "fast"}})
    with pytest.raises(SessionError, match=r"config.lab.realtime_min_sim_wall is 'fast', expected"):
        EpisodeRule.of_session(bad)


# --- every reader, one answer --------------------------------------------------------------------


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


@pytest.fixture(scope="module")
def late_session(expert_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A lab session of the 4 experts recorded under ``lab.realtime_min_sim_wall=0.7``:
    episode 1 ran at 0.30 over a window (outside any bound), episode 2 at 0.60 (outside the
    bound it was recorded under only: a reader with the code's default 0.5 would keep it),
    episode 3 aborted; episode 0 counts."""
    return record_session(
        tmp_path_factory.mktemp("recorded") / "lab",
        expert_set,
        statuses={3: "aborted"},
        realtime={0: figures(0.95), 1: figures(0.30), 2: figures(0.60)},
        config={"lab": {"realtime_min_sim_wall": 0.7}},
    )


LEFT_OUT = {
    1: "the lab ran below real time (sim/wall 0.30 over a window, bound 0.7)",
    2: "the lab ran below real time (sim/wall 0.60 over a window, bound 0.7)",
    3: "aborted: safety stop",
}


@pytest.mark.slow
def test_gap_report_identify_and_export_leave_out_the_same_episodes(
    expert_set: Path, late_session: Path, tmp_path: Path
) -> None:
    gap = run(
        "gap-report",
        "-e",
        str(expert_set),
        "--session",
        str(late_session),
        "--out",
        str(tmp_path / "gap"),
        "--no-figures",
    )
    assert gap.exit_code == 0, gap.output
    report = json.loads((tmp_path / "gap" / "report.json").read_text())
    assert {x["episode_id"]: x["reason"] for x in report["excluded"]} == LEFT_OUT

    fit = run(
        "identify",
        "-e",
        str(expert_set),
        "--session",
        str(late_session),
        "--out",
        str(tmp_path / "fit"),
        "--generations",
        "1",
        "--population",
        "4",
        "-j",
        "1",
        "--held-out-fraction",
        "0",
        "--chaotic-above-m",
        "1",
    )
    assert fit.exit_code == 0, fit.output
    study = json.loads((tmp_path / "fit" / "identify.json").read_text())
    assert {x["episode_id"]: x["reason"] for x in study["skipped"]} == LEFT_OUT

    ds = run(
        "export-lerobot",
        "--source",
        str(late_session),
        "--out",
        str(tmp_path / "ds"),
        "--repo-id",
        "local/late",
        "--no-images",
    )
    assert ds.exit_code == 0, ds.output
    text = " ".join(ds.output.split())
    for eid, reason in LEFT_OUT.items():
        assert f"skipped episode {eid}: {reason}" in text
    sidecar = json.loads((tmp_path / "ds" / "s2r_export.json").read_text())
    assert sorted(e["episode_id"] for e in sidecar["episodes"]) == [0]
