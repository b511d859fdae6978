"""``s2r evaluate`` and ``s2r serve-policy`` through the CLI: output, errors, and the two end-to-end
paths of the issue (a LeRobot ACT checkpoint served by ``serve-policy`` in a subprocess and
evaluated on ``sim`` through ``ws://``; the ``scripted`` policy succeeding on ``lab``)."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.storage.session import Session

runner = CliRunner()


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_help_shows_the_options_and_examples() -> None:
    result = run("evaluate", "--help")
    assert result.exit_code == 0
    for text in (
        "--policy",
        "--backend",
        "--trials",
        "--experts",
        "--seed",
        "s2r evaluate --policy scripted",
    ):
        assert text in result.output
    result = run("serve-policy", "--help")
    assert result.exit_code == 0
    assert "--host" in result.output and "--port" in result.output and "msgpack" in result.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--policy", "gpt"],
            "--policy 'gpt': unknown policy; valid forms are 'expert', 'scripted[:noise=M,seed=N]'",
        ),
        (["--policy", "expert"], "--policy expert needs --experts DIR"),
        (
            ["--policy", "scripted", "--trials", "0"],
            "--trials 0: expected at least 1 trial per task",
        ),
        (["--policy", "scripted", "--tasks", "push_up"], "unknown task 'push_up'"),
        (
            ["--policy", "scripted", "--backend", "gazebo"],
            "--backend 'gazebo': expected 'sim', 'lab' or 'fr3'",
        ),
        (["--policy", "lerobot:"], "lerobot:DIR needs a checkpoint folder"),
    ],
)
def test_bad_arguments_are_one_red_line(args: list[str], message: str, tmp_path: Path) -> None:
    backend = [] if "--backend" in args else ["--backend", "sim"]
    result = run("evaluate", *args, *backend, "--out", str(tmp_path / "run"))
    assert result.exit_code == 1, result.output
    assert "error:" in result.output and message in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "run").exists()


def test_checkpoint_folder_that_is_not_a_policy(tmp_path: Path) -> None:
    ckpt = tmp_path / "outputs" / "last"
    ckpt.mkdir(parents=True)
    (ckpt / "model.safetensors").write_bytes(b"")
    result = run(
        "evaluate",
        "--policy",
        f"lerobot:{ckpt}",
        "--backend",
        "sim",
        "--out",
        str(tmp_path / "run"),
    )
    assert result.exit_code == 1
    assert f"lerobot:{ckpt}: not a LeRobot policy folder, missing config.json" in result.output
    result = run("serve-policy", "--policy", f"lerobot:{ckpt}", "--port", "0")
    assert result.exit_code == 1 and "not a LeRobot policy folder" in result.output


def test_server_that_does_not_answer_names_the_address(tmp_path: Path) -> None:
    uri = f"ws://127.0.0.1:{free_port()}"
    result = run("evaluate", "--policy", uri, "--backend", "sim", "--out", str(tmp_path / "run"))
    assert result.exit_code == 1
    assert f"error: policy server at {uri} does not answer" in result.output
    assert not (tmp_path / "run").exists()


def test_output_folder_holding_a_replay_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "replay_run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    result = run("evaluate", "--policy", "scripted", "--backend", "sim", "--out", str(out))
    assert result.exit_code == 1 and "folder is not empty; pass --resume" in result.output
    args = ("evaluate", "--policy", "scripted", "--backend", "sim", "--out", str(out))
    for flag in ("--resume", "--overwrite"):  # neither takes a folder that is not a session
        result = run(*args, flag)
        assert result.exit_code == 1 and "(no session.json there)" in result.output, flag
    assert (out / "notes.txt").read_text() == "mine"


# --- serve-policy in a subprocess --------------------------------------------------------------


class Served:
    """``s2r serve-policy`` in a child process; :attr:`uri` read from its first line."""

    def __init__(self, *args: str, timeout_s: float = 180.0) -> None:
        env = {**os.environ, "COLUMNS": "200"}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "s2r_cli", "serve-policy", *args, "--port", "0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.lines.get(timeout=max(0.1, deadline - time.monotonic()))
            except queue.Empty:
                self.stop()
                raise AssertionError(f"serve-policy did not start: {self.log}") from None
            m = re.search(r"on (ws://127\.0\.0\.1:\d+)", line)
            if m:
                self.uri = m.group(1)
                return
            if self.proc.poll() is not None and self.lines.empty():
                raise AssertionError(f"serve-policy exited: {self.log}")

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.log.append(line)
            self.lines.put(line)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return int(self.proc.returncode)


@pytest.fixture
def served_scripted() -> Iterator[Served]:
    server = Served("--policy", "scripted")
    yield server
    server.stop()


def test_serve_policy_answers_and_stops_cleanly_on_ctrl_c(served_scripted: Served) -> None:
    from s2r_cli.policy.spec import make_policy

    client = make_policy(served_scripted.uri)
    assert client.metadata["policy"] == "scripted" and client.metadata["protocol"] == "s2r-policy"
    client.close()
    assert served_scripted.stop() == 0
    assert any("stopped" in line for line in served_scripted.log), served_scripted.log


@pytest.mark.slow
def test_lerobot_act_served_and_evaluated_on_sim_through_ws(tmp_path: Path) -> None:
    pytest.importorskip("lerobot")
    from test_policy_lerobot import make_tiny_act

    ckpt = make_tiny_act(tmp_path / "act")
    server = Served("--policy", f"lerobot:{ckpt}")
    try:
        out = tmp_path / "eval_act"
        result = run(
            "evaluate", "--policy", server.uri, "--backend", "sim", "--tasks", "push_left_red",
            "--trials", "1", "--out", str(out),
        )  # fmt: skip
    finally:
        assert server.stop() == 0
    assert result.exit_code == 0, result.output
    assert f"evaluate {server.uri} on sim" in result.output and "push_left_red" in result.output
    assert "1 trials run now" in result.output
    # loading and the chunk path, not success: the random ACT's chunks reached the executor
    report = json.loads((out / "evaluation.json").read_text())
    (trial,) = report["trials"]  # what the loop did; the status and reason are the entry's
    assert trial["infer_ms_median"] is not None and trial["infer_ms_median"] > 0
    assert report["policy_metadata"]["policy"] == "lerobot:act"
    entry = Session.open(out).entry(0)
    assert entry is not None and entry.finished and entry.bag is not None and entry.reason
    if trial["chunks"] > 0:
        bag = read_episode_bag(out / entry.bag)
        assert bag.chunks.shape == (trial["chunks"], 8, 8)
    else:  # refused at once (its reason says why): still a clean, recorded failure
        assert trial["stop"] in ("policy", "envelope"), trial


@pytest.mark.slow
def test_scripted_policy_succeeds_on_the_lab(tmp_path: Path) -> None:
    pytest.importorskip("franky")
    pytest.importorskip("s2r_cli.backends.lab.backend")
    out = tmp_path / "eval_lab"
    result = run(
        "evaluate", "--policy", "scripted", "--backend", "lab", "--trials", "1",
        "--tasks", "push_left_red", "--out", str(out),
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "evaluate scripted on lab" in result.output
    row = next(line for line in result.output.splitlines() if line.startswith("│ push_left_red"))
    assert "1/1" in row and "100%" in row
    session = Session.open(out)
    entry = session.entry(0)
    assert session.info.kind == "evaluate" and session.info.backend == "lab"
    assert entry is not None and entry.status == "success"
    assert (
        entry.placement_error_m is not None and entry.placement_error_m <= 0.034
    )  # the lab operator
    bag = read_episode_bag(out / str(entry.bag))
    assert bag.metadata["backend"] == "lab" and len(bag.target_t_s) == bag.chunks.shape[0] * 8
    # the lab runs in real time while the policy thinks: the state at every action start stays
    # as fresh as export-lerobot requires
    pytest.importorskip("lerobot")
    pytest.importorskip("s2r_cli.export.exporter")
    ds = tmp_path / "dataset"
    exported = run(
        "export-lerobot", "--source", str(out), "--out", str(ds), "--repo-id", "local/eval_lab"
    )
    assert exported.exit_code == 0, exported.output


def test_failure_reasons_are_whole_at_80_columns(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The reasons of failed trials are printed whole under the table (wrapped, never cut)."""
    import s2r_cli.cli.commands.evaluate as command
    from s2r_cli.evaluate.engine import EvaluateResult
    from s2r_cli.evaluate.report import EvaluatedTrial, TaskSummary, TrialRecord
    from s2r_cli.storage.session import EpisodeEntry

    reason = (
        "chunk 3: action 0 moves 10.00 cm from the previous target, above "
        "safety.max_step_per_action_m=0.02 (the policy's chunk leaves the envelope)"
    )
    entry = EpisodeEntry(
        episode_id=0, task="push_left_red", instruction="x", bag="bags/episode_000000",
        status="failure", reason=reason,
    )  # fmt: skip
    trial = EvaluatedTrial(entry, TrialRecord(episode_id=0, trial=0, stop="envelope", chunks=3,
                                              infer_ms_median=12.5))  # fmt: skip
    per_task = TaskSummary.of("push_left_red", [trial])
    summary = EvaluateResult(
        session=tmp_path, report=tmp_path / "evaluation.json", policy="ws://gpu-box:8000",
        backend="lab", seed=0, per_task=(per_task,), overall=TaskSummary.of("all", [trial]),
        results=(trial,), trials=(trial,), skipped=(), pending=(), wall_s=1.0,
    )  # fmt: skip
    monkeypatch.setattr(command, "evaluate_policy", lambda *_a, **_k: summary)
    result = runner.invoke(
        app,
        ["evaluate", "--policy", "scripted", "--out", str(tmp_path)],
        env={"COLUMNS": "80"},
        catch_exceptions=False,
    )
    assert result.exit_code == 0, result.output
    assert max(len(line) for line in result.output.splitlines()) <= 80
    text = " ".join(result.output.split())
    assert f"trial 0 (push_left_red) failure: {reason}" in text, result.output
    row = next(line for line in result.output.splitlines() if line.startswith("│ push_left_red"))
    assert "0/1" in row and "3.0" in row and "12.5 ms" in row
