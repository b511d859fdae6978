"""``replay`` and ``evaluate`` record an episode through one path: the same session entries.

A ``sim`` replay of expert episodes and an evaluation of ``--policy expert`` on the same expert
set (its episodes are the trials) must leave entries that only differ where the runs really
differ. What must be equal: the keys of every entry in ``session.json`` (one entry type), the
episode id, task, instruction, the bag's session-relative name, the status, how objects were
placed (``--no-guide`` for the replay: ``sim`` places exactly, as ``evaluate`` does off fr3:
error 0, no calibration) and the real-time figures (none on ``sim``). What may differ: the times
(wall clock, start time, seconds in motion) and the label's measured push distance, since the
closed loop starts every chunk from the *measured* pose (its targets are the replay's shifted by
the tracking error), so the cube ends up a fraction of a millimetre elsewhere.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.storage.session import Session

runner = CliRunner()
SMALL_CAMERA = ("--set", "camera.width=64", "--set", "camera.height=64")  # faster sim rendering
IDS = (0, 1)
#: the fields that must agree (the times and the label's measured distance need not)
EQUAL = (
    "episode_id", "task", "instruction", "bag", "status", "calibration", "placement_error_m",
    "realtime",
)  # fmt: skip


def test_replay_and_evaluate_of_the_same_episodes_write_equal_entries(
    expert_set: Path, tmp_path: Path
) -> None:
    experts = load_expert_set(expert_set)
    tasks = ",".join(experts.entries[i][1].task for i in IDS)
    replay, evaluate = tmp_path / "replay", tmp_path / "evaluate"
    made = runner.invoke(
        app,
        ["replay", "--experts", str(expert_set), "--backend", "sim", "--out", str(replay),
         "--episodes", ",".join(map(str, IDS)), "--no-guide", *SMALL_CAMERA],
        catch_exceptions=False,
    )  # fmt: skip
    assert made.exit_code == 0, made.output
    made = runner.invoke(
        app,
        ["evaluate", "--policy", "expert", "--experts", str(expert_set), "--backend", "sim",
         "--out", str(evaluate), "--tasks", tasks, "--trials", "1", *SMALL_CAMERA],
        catch_exceptions=False,
    )  # fmt: skip
    assert made.exit_code == 0, made.output

    raw = {
        kind: json.loads((folder / "session.json").read_text())["episodes"]
        for kind, folder in (("replay", replay), ("evaluate", evaluate))
    }
    assert [set(e) for e in raw["replay"]] == [set(e) for e in raw["evaluate"]]  # one entry type
    a, b = Session.open(replay).entries, Session.open(evaluate).entries
    assert sorted(a) == sorted(b) == list(IDS)
    for i in IDS:
        ra, rb = a[i], b[i]
        for name in EQUAL:
            assert getattr(ra, name) == getattr(rb, name), (i, name)
        assert ra.status == "success" and ra.bag == f"bags/episode_{i:06d}"
        assert ra.placement_error_m == 0.0 and ra.calibration is None and ra.realtime is None
        # the same label, measured on two slightly different pushes
        pattern = r"(red|blue) cube pushed \d+\.\d cm (left|right)"
        assert re.fullmatch(pattern, ra.reason) and re.fullmatch(pattern, rb.reason)
        assert ra.reason.split(" pushed")[0] == rb.reason.split(" pushed")[0]
        for times in (ra, rb):  # present in both, values their own
            assert times.t_start_unix is not None and times.duration_s is not None
            assert times.motion_s is not None and times.motion_s > 0
