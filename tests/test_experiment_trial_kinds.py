"""experiments/trial_kinds.py: the failure kinds read from the reasons judge_success writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scripts import load_script
from sessions import mark_episode

from s2r_cli.config import Config
from s2r_cli.storage.session import Session
from s2r_cli.tasks import ALL_TASKS, SuccessResult, Task, judge_success, sample_scene

CFG = Config()


tk = load_script("experiments/trial_kinds.py")


def _verdict(i: int, target_m: float, other_m: float) -> tuple[Task, SuccessResult]:
    """A judged push of task ``i % 4``: the target cube moved ``target_m`` along its direction,
    the other cube ``other_m`` along x."""
    task = ALL_TASKS[i % 4]
    initial = sample_scene(task, np.random.default_rng(i), CFG.tasks, CFG.scene)
    final = dict(initial)
    final[task.color] = initial[task.color].copy()
    final[task.color][:3] += target_m * task.direction_vec
    final[task.other_color] = initial[task.other_color].copy()
    final[task.other_color][0] += other_m
    return task, judge_success(task, initial, final, CFG.tasks, CFG.scene)


# (target cube's push, other cube's motion) -> kind, with the thresholds of configs/tasks.yaml
CASES = [
    (0.08, 0.0, "success"),
    (0.0, 0.05, "wrong_cube"),
    (0.03, 0.02, "wrong_cube"),
    (0.0, 0.0, "miss"),
    (0.005, 0.005, "miss"),
    (0.03, 0.005, "other_failure"),
]


@pytest.fixture
def session(tmp_path: Path) -> Path:
    folder = tmp_path / "eval"
    s = Session.create(
        folder, kind="evaluate", experts=None, backend="lab", executor="joint", config={}
    )
    for i, (target_m, other_m, _) in enumerate(CASES):
        task, verdict = _verdict(i, target_m, other_m)
        status = "success" if verdict.success else "failure"
        mark_episode(s, i, status, task=task.name, instruction=task.instruction, bag=None,
                     reason=verdict.reason)  # fmt: skip
    first = ALL_TASKS[0]
    mark_episode(s, len(CASES), "aborted", task=first.name, instruction=first.instruction,
                 bag=None, reason="policy server stopped answering")  # fmt: skip
    return folder


def test_each_trial_gets_the_kind_of_its_judged_outcome(session: Path) -> None:
    summary = tk.session_summary(session)
    kinds = [t["kind"] for t in summary["trials"]]
    assert kinds == [k for *_, k in CASES] + ["other_failure"]
    assert summary["kinds"] == {"success": 1, "wrong_cube": 2, "miss": 2, "other_failure": 2}
    assert summary["successes"] == 1 and summary["n"] == 7
    low, high = summary["ci95"]
    assert 0.0 < low < 1 / 7 < high < 1.0


def test_the_command_writes_every_session_under_its_policy_and_seed(
    session: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "kinds.json"
    tk.main(["--session", f"pol:7={session}", "--session", f"pol:23={session}", "--out",
             str(out), "--note", "world=lab"])  # fmt: skip
    doc = json.loads(out.read_text())
    assert doc["world"] == "lab"
    assert set(doc["policies"]["pol"]) == {"7", "23"}
    assert doc["policies"]["pol"]["23"]["kinds"]["wrong_cube"] == 2
    assert "seed 7: 1/7 (wrong cube 2)" in capsys.readouterr().out


def test_a_session_without_its_seed_or_a_note_without_its_key_is_refused(
    session: Path, tmp_path: Path
) -> None:
    with pytest.raises(SystemExit):
        tk.main(["--session", f"pol={session}", "--out", str(tmp_path / "x.json")])
    with pytest.raises(SystemExit):
        tk.main(["--session", f"pol:7={session}", "--out", str(tmp_path / "x.json"),
                 "--note", "no equals sign"])  # fmt: skip
    assert not (tmp_path / "x.json").exists()
