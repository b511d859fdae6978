"""The lab keeps real time or aborts like a real FR3 (slow: real lab replays).

* every recorded lab episode stores its real-time figures;
* a lab that cannot keep real time stops the motion, the episode is redone at once
  (``lab.realtime_retries``), then ``aborted`` with the reason and redone by the next run, never
  labelled;
* under load (one core kept busy by another process) every episode is either a success with an
  ordinary gap or aborted for real time: never a failure with a bogus path;
* the operator's placement errors come from ``(lab.seed, episode_id)``: a resumed run places the
  cubes as an uninterrupted one.

These are tests of the wall clock (``lab.clock=wall``, marked ``wall_clock``) but for the
placements, which run on the lab's own clock; the lockstep clock under load is
``tests/test_lab_lockstep.py``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from s2r_cli.backends.lab.backend import LabBackend
from s2r_cli.backends.lab.server import LabServerOptions
from s2r_cli.cli.app import app
from s2r_cli.gap import GapConfig, build_gap_report
from s2r_cli.storage.session import Session

pytestmark = pytest.mark.slow
runner = CliRunner()


def replay(experts: Path, out: Path, episodes: str, *extra: str):
    args = ["replay", "--experts", str(experts), "--backend", "lab", "--out", str(out)]
    return runner.invoke(app, [*args, "--episodes", episodes, *extra], catch_exceptions=False)


def test_placements_depend_on_the_episode_not_on_what_ran_before(expert_set, tmp_path):
    # placements are the subject here, not real time: the lab runs on its own clock
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    assert replay(expert_set, whole, "0,1", "--no-guide").exit_code == 0
    # a run that did episode 1 alone (as a resumed run does after 0 finished elsewhere)
    result = replay(expert_set, resumed, "1", "--no-guide")
    assert result.exit_code == 0, result.output
    a, b = Session.open(whole).entries, Session.open(resumed).entries
    assert a[1].placement_error_m is not None and a[1].placement_error_m > 0
    assert a[1].placement_error_m == b[1].placement_error_m
    assert a[0].placement_error_m != a[1].placement_error_m
    for entry in (*a.values(), *b.values()):  # every recorded lab episode keeps its figures
        rt = entry.realtime
        assert rt is not None and rt["motion_ticks"] > 1000 and rt["ticks"] > rt["motion_ticks"]
        assert rt["clock"] == "lockstep" and rt["sim_wall"] > 0.0 and rt["violation"] is None


@pytest.mark.wall_clock
def test_a_lab_below_real_time_aborts_the_episode_and_the_rerun_redoes_it(
    expert_set, tmp_path, monkeypatch
):
    out = tmp_path / "slow_lab"
    slow = LabServerOptions(realtime_factor=0.4)  # the loop runs at 0.4 of real time
    monkeypatch.setitem(LabBackend.__init__.__kwdefaults__, "server_options", slow)
    result = replay(expert_set, out, "0", "--no-guide", "--set", "lab.realtime_retries=1")
    assert result.exit_code == 0, result.output
    output = " ".join(result.output.split())
    assert "redoing it now (retry 1/1)" in output  # redone once at once, stopped again
    assert "1 episode(s) aborted (0): run the same command with --resume to redo them" in output
    entry = Session.open(out).entries[0]
    assert entry.status == "aborted" and entry.bag is None
    assert "stopped: the lab lost real time" in entry.reason, entry.reason
    assert not (out / "bags" / "episode_000000").exists()  # no finished bag: never labelled
    monkeypatch.undo()
    again = replay(expert_set, out, "0", "--no-guide", "--resume")  # with the default retries
    assert again.exit_code == 0, again.output
    entry = Session.open(out).entries[0]
    assert entry.status in ("success", "failure"), (entry.reason, again.output)


@pytest.mark.wall_clock
def test_under_load_every_episode_is_ordinary_or_aborted_for_real_time(expert_set, tmp_path):
    out = tmp_path / "loaded"
    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:  # no retries: the subject is what each attempt records, not getting every one done
        result = replay(expert_set, out, "0-1", "--set", "lab.realtime_retries=0")
    finally:
        busy.kill()
        busy.wait()
    assert result.exit_code == 0, result.output
    entries = Session.open(out).entries
    assert sorted(entries) == [0, 1]
    frechet: dict[int, float | None] = {}
    if any(e.status != "aborted" for e in entries.values()):
        report = build_gap_report(expert_set, out, None, GapConfig(figures=False))
        frechet = {e.episode_id: e.total.full.frechet_m for e in report.episodes}
    print({i: (e.status, e.reason, frechet.get(i)) for i, e in entries.items()})
    for i, entry in entries.items():
        if entry.status == "aborted":
            assert "real time" in entry.reason or "communication constraints" in entry.reason, (
                entry.reason
            )
            continue
        assert entry.status == "success", (i, entry.reason, frechet.get(i))
        assert frechet[i] is not None and frechet[i] < 0.03, (i, frechet[i])
        assert entry.realtime is not None and entry.realtime["violation"] is None
