"""The lab on its own clock (``lab.clock=lockstep``): repeatable, load-proof (slow: real lab runs).

* two lockstep replays of the same 8 experts record the same samples at the same simulated
  instants, with the same outcomes; the values agree to :data:`BOUND`;
* with both cores kept busy by other processes, a lockstep replay records what an idle one does
  (to the same bound);
* two lockstep evaluations of ``scripted:noise=0.003`` give the same trials;
* no lockstep episode needs a real-time retry.

Why a bound and not bit for bit (docs/ARCHITECTURE.md, "The lab's clocks"): the one source
left is the start of a franky motion. libfranka's ``startMotion`` takes one or two states of a
new motion before its control loop starts, as the client's thread happens to be scheduled; given
the same state packets and 1 ms periods, franky's command stream then differs from its 4th
command on by ~1e-11 rad. The physics stays below the packet's float32 resolution: measured
here, joints differ by at most one float32 step (1.2e-7 rad), joint velocities by 1e-4 rad/s,
cube poses by 2e-15 m.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.storage.session import Session

pytestmark = pytest.mark.slow
runner = CliRunner()

#: what a recorded lab episode holds, and how far two lockstep runs may differ in it (times
#: from the episode's start and outcomes must be equal)
BOUND = {
    "joint_t": 0.0,
    "gripper_t": 0.0,
    "object_t": 0.0,
    "status": 0.0,
    "q_rad": 1e-6,  # rad; measured <= 1.2e-7 (one float32 step of the state packet)
    "dq_rad_s": 1e-3,  # rad/s; measured <= 1e-4
    "gripper_width_m": 1e-9,  # m
    "objects": 1e-6,  # m and quaternion components; measured <= 2e-15
}


def replay(experts: Path, out: Path, episodes: str) -> str:
    args = ["replay", "--experts", str(experts), "--backend", "lab", "--out", str(out)]
    result = runner.invoke(app, [*args, "--episodes", episodes], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    output = " ".join(result.output.split())
    assert "redoing it now" not in output and " 0 aborted" in output, output
    return output


def recorded(out: Path) -> dict[int, dict[str, np.ndarray]]:
    session = Session.open(out)
    assert session.info.config["lab"]["clock"] == "lockstep"
    episodes = {}
    for i, entry in session.entries.items():
        assert entry.status in ("success", "failure") and entry.bag is not None, entry.reason
        assert entry.realtime is not None and entry.realtime["clock"] == "lockstep"
        bag = read_episode_bag(out / entry.bag)
        t0 = bag.t_start_s
        episodes[i] = {
            "joint_t": bag.joint_t_s - t0,
            "q_rad": bag.q_rad,
            "dq_rad_s": bag.dq_rad_s,
            "gripper_t": bag.gripper_t_s - t0,
            "gripper_width_m": bag.gripper_width_m,
            "object_t": bag.object_t_s - t0,
            "objects": bag.object_poses,
            "status": np.array([entry.status == "success"]),
        }
    return episodes


def assert_alike(a: dict[int, dict[str, np.ndarray]], b: dict[int, dict[str, np.ndarray]]):
    """The same episodes, samples at the same instants, values within :data:`BOUND`."""
    assert sorted(a) == sorted(b)
    for i in a:
        for name, bound in BOUND.items():
            x, y = a[i][name], b[i][name]
            assert x.shape == y.shape, (i, name, x.shape, y.shape)
            worst = float(np.max(np.abs(x.astype(float) - y.astype(float)), initial=0.0))
            assert worst <= bound, (i, name, worst, bound)


def test_two_lockstep_replays_of_eight_experts_record_alike(expert_set_two, tmp_path):
    replay(expert_set_two, tmp_path / "a", "0-7")
    replay(expert_set_two, tmp_path / "b", "0-7")
    a, b = recorded(tmp_path / "a"), recorded(tmp_path / "b")
    assert len(a) == 8
    assert_alike(a, b)
    # and they are real recordings: ~100 Hz joint states over seconds of motion
    for ep in a.values():
        assert len(ep["joint_t"]) > 300 and float(ep["joint_t"][-1]) > 3.0


def test_under_load_a_lockstep_replay_records_what_an_idle_one_does(expert_set, tmp_path):
    replay(expert_set, tmp_path / "idle", "0-1")
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        replay(expert_set, tmp_path / "loaded", "0-1")
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert_alike(recorded(tmp_path / "idle"), recorded(tmp_path / "loaded"))


def test_two_lockstep_evaluations_of_a_noisy_policy_give_the_same_trials(tmp_path):
    def evaluate(out: Path) -> list[dict]:
        args = ["evaluate", "--policy", "scripted:noise=0.003", "--backend", "lab"]
        result = runner.invoke(
            app,
            [*args, "--trials", "1", "--tasks", "push_left_red,push_right_blue", "--out", str(out)],
            catch_exceptions=False,
        )
        assert result.exit_code == 0, result.output
        report = json.loads((out / "evaluation.json").read_text())
        return [
            {k: v for k, v in t.items() if "wall" not in k and "_ms" not in k}
            for t in report["trials"]
        ]

    a, b = evaluate(tmp_path / "a"), evaluate(tmp_path / "b")
    assert len(a) == 2
    assert a == b
