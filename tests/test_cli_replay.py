"""``s2r replay`` and ``s2r calibrate``: sim and lab end to end, resume, Ctrl-C, and the errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from sessions import mark_episode
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.recording import topics
from s2r_cli.storage.session import Session

runner = CliRunner()
ALL_TOPICS = {
    "/joint_states", "/tcp_pose", "/target_pose", "/gripper/command", "/gripper/width",
    "/camera/color/image_raw", "/action_chunk", "/s2r/episode", "/s2r/objects",
}  # fmt: skip


def run(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def replay(experts: Path, out: Path | str, backend: str, episodes: str, *extra: str):
    return run(
        "replay",
        "--experts",
        str(experts),
        "--backend",
        backend,
        "--out",
        str(out),
        "--episodes",
        episodes,
        *extra,
    )


def bag_topics(bag: Path) -> dict[str, int]:
    with AnyReader([bag]) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


def test_topic_constants_match_the_documented_set():
    names = {
        v
        for k, v in vars(topics).items()
        if k.isupper() and isinstance(v, str) and v.startswith("/")
    }
    assert ALL_TOPICS <= names


def test_sim_replay_writes_valid_bags_and_resumes(expert_set, tmp_path):
    out = tmp_path / "sim_run"
    result = replay(expert_set, out, "sim", "0-1")
    assert result.exit_code == 0, result.output
    assert "2 success" in result.output
    session = Session.open(out)
    assert sorted(session.entries) == [0, 1]
    for entry in session.entries.values():
        assert entry.status == "success"
        counts = bag_topics(out / entry.bag)
        assert ALL_TOPICS <= set(counts)
        assert counts["/target_pose"] == 64 and counts["/action_chunk"] == 8
        assert counts["/camera/color/image_raw"] >= 64
    refused = replay(expert_set, out, "sim", "0-1")  # without --resume: one line, nothing run
    assert refused.exit_code == 1
    assert (
        f"error: --out {out}: folder is not empty; pass --resume to continue it or --overwrite "
        "to replace it" in " ".join(refused.output.split())
    )
    again = replay(expert_set, out, "sim", "0-1", "--resume")
    assert again.exit_code == 0 and "2 skipped (already done)" in again.output
    (out / "bags" / "stale.txt").write_text("left by something else")
    both = replay(expert_set, out, "sim", "0", "--resume", "--overwrite")
    assert both.exit_code == 1 and "--resume and --overwrite exclude each other" in both.output
    replaced = replay(expert_set, out, "sim", "0", "--overwrite")  # a new session: only episode 0
    assert replaced.exit_code == 0 and "0 skipped" in replaced.output, replaced.output
    assert sorted(Session.open(out).entries) == [0]
    assert sorted(p.name for p in (out / "bags").iterdir()) == ["episode_000000"]


def test_overwrite_refuses_a_folder_that_is_not_a_session(expert_set, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("not a session")
    result = replay(expert_set, out, "sim", "0", "--overwrite")
    assert result.exit_code == 1
    assert (
        f"--out {out}: refusing to --overwrite a folder that is not a session "
        "(no session.json there)" in " ".join(result.output.split())
    )
    assert (out / "notes.txt").read_text() == "not a session"


def test_dry_run_checks_the_envelope_and_moves_nothing(expert_set, tmp_path):
    out = tmp_path / "dry"
    result = run(
        "replay", "--experts", str(expert_set), "--backend", "lab", "--out", str(out), "--dry-run"
    )
    assert result.exit_code == 0, result.output
    assert "64 actions" in result.output and "within the envelope" in result.output
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--episodes", "7-9"], "ids [7, 8, 9] not in the expert set"),
        (["--episodes", "a-b"], "--episodes 'a-b': expected 'all'"),
        (["--backend", "moon"], "--backend 'moon': expected 'sim', 'lab' or 'fr3'"),
        (["--backend", "fr3", "--camera", "0"], "--backend fr3 needs --robot-ip"),
        (["--set", "safety.workspace_max_m=[0.75,0.45,0.3]"], "outside the workspace box"),
        (["--set", "safety.max_step_per_action_m=0.001"], "above safety.max_step_per_action_m"),
    ],
)
def test_bad_input_is_one_line(expert_set, tmp_path, args, message):
    result = run("replay", "--experts", str(expert_set), "--out", str(tmp_path / "o"), *args)
    assert result.exit_code == 1, result.output
    assert message in result.output
    assert "Traceback" not in result.output


def test_missing_or_corrupt_expert_set(tmp_path, expert_set):
    result = run("replay", "--experts", str(tmp_path / "nope"), "--out", str(tmp_path / "o"))
    assert result.exit_code == 1 and "expert set folder not found" in result.output
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text((expert_set / "manifest.json").read_text())
    (broken / "episode_000000.npz").write_bytes(b"PK\x03\x04 truncated")
    result = run(
        "replay", "--experts", str(broken), "--out", str(tmp_path / "o2"), "--episodes", "0"
    )
    assert (
        result.exit_code == 1 and "episode_000000.npz: not a readable episode file" in result.output
    )


def test_output_folder_holding_another_session_is_refused(expert_set, tmp_path):
    out = tmp_path / "taken"
    Session.create(
        out, kind="replay", experts=expert_set, backend="lab", executor="joint", config={}
    )
    result = replay(expert_set, out, "sim", "0")
    assert result.exit_code == 1
    assert "holds another session" in result.output


def test_fr3_connection_refused_names_the_host(expert_set, tmp_path):
    result = run(
        "replay", "--experts", str(expert_set), "--backend", "fr3", "--robot-ip", "127.0.0.77",
        "--camera", "0", "--out", str(tmp_path / "real"), "--episodes", "0",
    )  # fmt: skip
    assert result.exit_code == 1
    assert "127.0.0.77" in result.output


@pytest.mark.slow
def test_calibrate_in_the_lab_shows_every_step(expert_set):
    result = run("calibrate", "--experts", str(expert_set), "--episode", "0", "--backend", "lab")
    assert result.exit_code == 0, result.output
    for step in ("moving above", "descending to pointing height", "placed", "retracting"):
        assert step in result.output
    assert "true placement error" in result.output


@pytest.mark.slow
def test_lab_replay_records_every_topic_and_resumes(expert_set, tmp_path):
    out = tmp_path / "lab_run"
    result = replay(expert_set, out, "lab", "0,2")
    assert result.exit_code == 0, result.output
    session = Session.open(out)
    assert sorted(session.entries) == [0, 2]
    for entry in session.entries.values():
        assert entry.status in ("success", "failure")
        assert entry.placement_error_m is not None and entry.placement_error_m < 0.034 + 1e-9
        counts = bag_topics(out / entry.bag)
        assert ALL_TOPICS <= set(counts)
        with AnyReader([out / entry.bag]) as reader:
            conns = [c for c in reader.connections if c.topic == "/tcp_pose"]
            stamps = [t for _, t, _ in reader.messages(connections=conns)]
        rate_hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-9)
        assert rate_hz >= 100
    assert sum(e.status == "success" for e in session.entries.values()) >= 1
    again = replay(expert_set, out, "lab", "0,2", "--resume")
    assert again.exit_code == 0 and "2 skipped" in again.output


@pytest.mark.slow
def test_sigint_leaves_a_valid_session_that_resumes(expert_set, tmp_path):
    out = tmp_path / "interrupted"
    cmd = [
        sys.executable,
        "-m",
        "s2r_cli",
        "replay",
        "--experts",
        str(expert_set),
        "--backend",
        "lab",
        "--out",
        str(out),
        "--episodes",
        "0-1",
    ]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "COLUMNS": "120"},
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:  # wait until the first episode's bag is being recorded
        if any(out.glob("bags/.episode_000000*")) or any(out.glob("bags/episode_000000*")):
            break
        time.sleep(0.2)
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode != 0, output
    index = json.loads((out / "session.json").read_text())  # valid JSON, not half written
    session = Session.open(out)
    statuses = {i: e.status for i, e in session.entries.items()}
    assert (
        "aborted" in statuses.values()
        or statuses == {0: "success"}
        or statuses.get(0) in ("success", "failure")
    ), (statuses, output)
    assert index["episodes"] is not None
    assert not list(
        (out / "bags").glob(".*partial*")
    )  # no half-written bag left under a final name
    # no child process left behind
    assert (
        "franky_sim"
        not in subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    )
    resumed = replay(expert_set, out, "lab", "0-1", "--resume")
    assert resumed.exit_code == 0, resumed.output
    final = Session.open(out)
    assert sorted(final.entries) == [0, 1]
    assert all(e.status in ("success", "failure") for e in final.entries.values())


def test_relative_out_folder_stores_session_relative_bags(expert_set, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = run(
        "replay",
        "--experts",
        str(expert_set),
        "--backend",
        "sim",
        "--out",
        "runs/rel",
        "--episodes",
        "0",
    )
    assert result.exit_code == 0, result.output
    entry = Session.open(Path("runs/rel")).entries[0]
    assert entry.bag == "bags/episode_000000"
    assert bag_topics(Path("runs/rel") / entry.bag)["/target_pose"] == 64


LONG_REASON = (
    "stopped: the lab lost real time (sim/wall 0.41 over the last 2.0 s, below the bound 0.5); "
    "the next run redoes it"
)


def test_result_table_keeps_every_reason_whole_at_80_columns(expert_set, tmp_path, monkeypatch):
    """At 80 columns the reasons do not fit beside the figures: they are printed whole under
    the table (wrapped at word boundaries), never cut to a few characters."""
    import s2r_cli.cli.commands.replay as command
    from s2r_cli.rollout import ReplayResult

    out = tmp_path / "narrow"
    session = Session.create(
        out, kind="replay", experts=expert_set, backend="lab", executor="joint", config={}
    )
    reasons = {0: "red cube pushed 13.9 cm left", 1: LONG_REASON}
    for i, reason in reasons.items():
        status = "success" if i == 0 else "aborted"
        mark_episode(
            session, i, status, task="push_left_red", instruction="x", bag=None, reason=reason
        )

    def fake_replay(*_args, **_kwargs):
        entries = tuple(session.entries.values())
        return ReplayResult(out, entries, (), entries=entries, counts=session.summary())

    monkeypatch.setattr(command, "replay_session", fake_replay)
    for columns in ("80", "200"):
        result = runner.invoke(
            app,
            ["replay", "--experts", str(expert_set), "--out", str(out)],
            env={"COLUMNS": columns},
            catch_exceptions=False,
        )
        assert result.exit_code == 0, result.output
        assert max(len(line) for line in result.output.splitlines()) <= int(columns)
        text = " ".join(result.output.split())
        for reason in reasons.values():
            assert reason in text, (columns, result.output)
        assert "push_left_red" in result.output  # the task is not abbreviated either
        if columns == "200":  # wide enough: the reasons are a column of the table
            row = next(line for line in result.output.splitlines() if "red cube" in line)
            assert row.startswith("│") and "push_left_red" in row
