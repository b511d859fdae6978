"""An episode the lab stops for real time is redone at once, up to ``lab.realtime_retries``
times, then left ``aborted`` for ``--resume`` (fast: the sim backend, with the lab's stop
raised from inside the motion as the lab's driver raises it)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from s2r_cli.backends.realtime import RealtimeViolation
from s2r_cli.config import Config
from s2r_cli.config.loading import config_from_dict
from s2r_cli.errors import ConfigError
from s2r_cli.progress import ProgressFn
from s2r_cli.rollout import ReplayRequest, replay_session
from s2r_cli.rollout.runner import EpisodeRunner
from s2r_cli.storage.session import Session

pytestmark = pytest.mark.wall_clock  # retries exist for the wall clock only

STOP = "the lab lost real time: sim/wall 0.41 over 500 ms (bound 0.5)"


def stop_first_motions(monkeypatch: pytest.MonkeyPatch, n: int) -> list[int]:
    """The first ``n`` episode motions raise the lab's real-time stop; returns the call log."""
    calls: list[int] = []
    execute = EpisodeRunner.execute

    def flaky(self, ep, plan, recorder):  # type: ignore[no-untyped-def]
        calls.append(len(calls))
        if len(calls) <= n:
            raise RealtimeViolation(STOP)
        return execute(self, ep, plan, recorder)

    monkeypatch.setattr(EpisodeRunner, "execute", flaky)
    return calls


def messages_to(say: Callable[[str], None]) -> ProgressFn:
    """The progress callback that hands each message to ``say``."""
    return lambda p: say(p.message) if p.message else None


def config(retries: int) -> Config:
    return Config.model_validate({"lab": {"realtime_retries": retries}})


def test_a_stopped_episode_is_redone_at_once_and_recorded_once(expert_set, tmp_path, monkeypatch):
    calls = stop_first_motions(monkeypatch, 2)
    said: list[str] = []
    out = tmp_path / "run"
    replay_session(
        ReplayRequest(expert_set, out, "sim", config(2), "0", guide=False), messages_to(said.append)
    )
    assert len(calls) == 3
    entry = Session.open(out).entries[0]
    assert entry.status == "success" and entry.bag == "bags/episode_000000", entry
    assert [m for m in said if "redoing it now" in m] == [
        f"episode 0: aborted ({STOP}); redoing it now (retry 1/2)",
        f"episode 0: aborted ({STOP}); redoing it now (retry 2/2)",
    ]
    bags = sorted(p.name for p in (out / "bags").iterdir())
    assert bags == ["episode_000000"], bags  # the stopped attempts leave no bag behind


def test_after_the_last_retry_the_episode_stays_aborted_and_resume_redoes_it(
    expert_set, tmp_path, monkeypatch
):
    calls = stop_first_motions(monkeypatch, 2)
    said: list[str] = []
    out = tmp_path / "run"
    summary = replay_session(
        ReplayRequest(expert_set, out, "sim", config(1), "0,1", guide=False),
        messages_to(said.append),
    )
    assert len(calls) == 3  # episode 0 twice (stopped both times), then episode 1
    entries = Session.open(out).entries
    assert entries[0].status == "aborted" and entries[0].bag is None
    assert entries[0].reason == STOP
    assert entries[1].status == "success"
    assert f"episode 0: aborted ({STOP}); the next run redoes it" in said
    assert [e.status for e in summary.results] == ["aborted", "success"]
    monkeypatch.undo()
    replay_session(
        ReplayRequest(expert_set, out, "sim", config(1), "0,1", guide=False, resume=True)
    )
    assert Session.open(out).entries[0].status == "success"


def test_no_retries_leaves_the_first_stop_to_resume(expert_set, tmp_path: Path, monkeypatch):
    calls = stop_first_motions(monkeypatch, 1)
    out = tmp_path / "run"
    replay_session(ReplayRequest(expert_set, out, "sim", config(0), "0", guide=False))
    assert len(calls) == 1 and Session.open(out).entries[0].status == "aborted"


def test_retries_must_not_be_negative():
    with pytest.raises(ConfigError, match="lab.realtime_retries"):
        config_from_dict({"lab": {"realtime_retries": -1}}, "test.yaml")
