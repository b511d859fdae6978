"""``s2r rank-agreement`` and its math (Pearson, MMRV as SIMPLER defines it, bootstrap)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.errors import InputError
from s2r_cli.evaluate.ranking import PolicyOutcomes, mmrv, pearson, ranking_agreement
from s2r_cli.evaluate.report import EvaluationIndex, EvaluationReport
from s2r_cli.storage.session import EpisodeEntry, Session
from s2r_cli.tasks import ALL_TASKS

runner = CliRunner()


# --- math -------------------------------------------------------------------------------------


def test_mmrv_of_identical_or_same_order_rankings_is_zero() -> None:
    assert mmrv([0.1, 0.5, 0.9], [0.1, 0.5, 0.9]) == 0.0
    assert mmrv([0.1, 0.5, 0.9], [0.0, 0.2, 1.0]) == 0.0  # same order, other values


def test_mmrv_weighs_each_violation_by_the_real_gap() -> None:
    # sim orders a > b, real b > a by 0.3: both policies have a violation of 0.3; c agrees
    assert mmrv([0.9, 0.5, 0.0], [0.4, 0.7, 0.0]) == pytest.approx((0.3 + 0.3 + 0.0) / 3)
    # fully reversed: each policy's worst violation is its largest real gap
    assert mmrv([0.0, 0.5, 1.0], [1.0, 0.5, 0.0]) == pytest.approx((1.0 + 0.5 + 1.0) / 3)
    # a sim tie against a real difference counts (SIMPLER's strict comparisons)
    # (only the better real policy sees it: the mean over the two is 0.4 / 2)
    assert mmrv([0.5, 0.5], [0.2, 0.6]) == pytest.approx(0.2)


def test_pearson_matches_numpy_and_simpler_conventions() -> None:
    s, r = [0.1, 0.4, 0.8, 0.9], [0.2, 0.3, 0.9, 0.7]
    assert pearson(s, r) == pytest.approx(np.corrcoef(s, r)[0, 1])
    assert pearson([0.0, 1.0], [1.0, 0.0]) == pytest.approx(-1.0)
    assert pearson([0.5, 0.5], [0.5, 0.5]) == 1.0  # equal after centring
    assert np.isnan(pearson([0.5, 0.5], [0.1, 0.9]))
    with pytest.raises(InputError, match="length >= 2"):
        pearson([1.0], [1.0])


def test_bootstrap_is_seeded_and_brackets_the_estimate() -> None:
    pols = [
        PolicyOutcomes("a", (1,) * 18 + (0,) * 2, (1,) * 16 + (0,) * 4),
        PolicyOutcomes("b", (1,) * 6 + (0,) * 14, (1,) * 5 + (0,) * 15),
        PolicyOutcomes("c", (1,) * 4 + (0,) * 16, (1,) * 3 + (0,) * 17),
    ]
    a = ranking_agreement(pols, n_boot=300, seed=3)
    b = ranking_agreement(pols, n_boot=300, seed=3)
    assert a == b
    assert a.pearson.value == pytest.approx(pearson([0.9, 0.3, 0.2], [0.8, 0.25, 0.15]))
    assert a.mmrv.value == 0.0
    assert a.pearson.lo <= a.pearson.value <= a.pearson.hi
    assert a.mmrv.lo <= a.mmrv.value <= a.mmrv.hi and a.mmrv.hi > 0.0  # resamples swap b, c
    assert ranking_agreement(pols, n_boot=300, seed=4) != a
    with pytest.raises(InputError, match="at least 2 policies"):
        ranking_agreement(pols[:1])
    with pytest.raises(InputError, match="policy 'e': no finished real trial"):
        ranking_agreement([*pols, PolicyOutcomes("e", (1,), ())])


# --- command ----------------------------------------------------------------------------------


def _evaluation(folder: Path, backend: str, policy: str, outcomes: list[int]) -> Path:
    """An evaluation session written through the storage API, as s2r evaluate writes it."""
    session = Session.create(
        folder, kind="evaluate", experts=None, backend=backend, executor="joint", config={}
    )
    ids = []
    for i, ok in enumerate(outcomes):
        task = ALL_TASKS[i % 4]
        ids.append(i)
        session.put(
            EpisodeEntry(
                episode_id=i,
                task=task.name,
                instruction=task.instruction,
                bag=None,
                status="success" if ok else "failure",
            )
        )
    session.put(
        EpisodeEntry(
            episode_id=len(outcomes),
            task=ALL_TASKS[0].name,
            instruction=ALL_TASKS[0].instruction,
            bag=None,
            status="aborted",
            reason="real-time bound broken",
        )
    )
    plan = EvaluationIndex(
        policy=policy,
        policy_metadata={},
        seed=0,
        scenes="sampled",
        stop_on_success=True,
        guide=False,
        tasks=tuple(t.name for t in ALL_TASKS),
        trials_per_task=len(outcomes) // 4 + 1,
        requested_ids=(*ids, len(outcomes)),
    )
    EvaluationReport(folder, plan).write(Session.open(folder))
    return folder


def test_rank_agreement_writes_table_json_and_figure(tmp_path: Path) -> None:
    pairs = []
    for name, s, r in (("good", 8, 7), ("mid", 5, 4), ("bad", 1, 2)):
        sim = _evaluation(tmp_path / f"{name}_sim", "sim", name, [1] * s + [0] * (8 - s))
        lab = _evaluation(tmp_path / f"{name}_lab", "lab", name, [1] * r + [0] * (8 - r))
        pairs += ["--pair", f"{name}={sim}:{lab}"]
    out = tmp_path / "ranking"
    res = runner.invoke(app, ["rank-agreement", *pairs, "--out", str(out), "--n-boot", "200"])
    assert res.exit_code == 0, res.output
    assert "Pearson r" in res.output and "MMRV 0.000" in res.output
    assert "88% (7/8)" in res.output  # the aborted trial is left out
    doc = json.loads((out / "ranking.json").read_text())
    assert [p["name"] for p in doc["policies"]] == ["good", "mid", "bad"]
    assert doc["policies"][0]["real"] == {"successes": 7, "trials": 8, "rate": 0.875}
    assert doc["pearson"]["value"] == pytest.approx(
        pearson([8 / 8, 5 / 8, 1 / 8], [7 / 8, 4 / 8, 2 / 8])
    )
    assert (out / "ranking.png").read_bytes()[:4] == b"\x89PNG"
    again = runner.invoke(app, ["rank-agreement", *pairs, "--out", str(out)])
    assert again.exit_code == 1
    assert f"error: --out {out}: folder is not empty; pass --overwrite to replace it" in " ".join(
        again.output.split()
    )
    # --overwrite replaces the ranking whole: nothing of the old folder is left beside it
    (out / "stale.txt").write_text("old")
    replaced = runner.invoke(app, ["rank-agreement", *pairs, "--out", str(out), "--overwrite"])
    assert replaced.exit_code == 0, replaced.output
    assert sorted(p.name for p in out.iterdir()) == ["ranking.json", "ranking.png"]
    # and a folder that is not a ranking is never replaced
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("mine")
    refused = runner.invoke(app, ["rank-agreement", *pairs, "--out", str(other), "--overwrite"])
    assert refused.exit_code == 1 and "refusing to --overwrite a folder that is not a ranking" in (
        " ".join(refused.output.split())
    )
    assert [p.name for p in other.iterdir()] == ["mine.txt"]


def test_rank_agreement_refuses_mismatched_pairs(tmp_path: Path) -> None:
    a_sim = _evaluation(tmp_path / "a_sim", "sim", "scripted", [1, 0, 1, 1])
    a_lab = _evaluation(tmp_path / "a_lab", "lab", "scripted", [1, 0, 0, 1])
    b_lab = _evaluation(tmp_path / "b_lab", "lab", "expert", [1, 1, 1, 1])
    out = str(tmp_path / "r")
    cases = [
        (["--pair", f"x={a_sim}:{b_lab}", "--pair", f"y={a_sim}:{a_lab}"],
         "--pair x: " + f"{a_sim} evaluates 'scripted', {b_lab} 'expert'"),
        (["--pair", f"x={a_lab}:{a_sim}", "--pair", f"y={a_sim}:{a_lab}"],
         "expected a sim session then a lab/fr3 one, got lab"),
        (["--pair", f"x={a_sim}"], "expected NAME=SIM_SESSION:LAB_SESSION"),
        (["--pair", f"x={a_sim}:{tmp_path / 'nope'}", "--pair", f"y={a_sim}:{a_lab}"],
         "no evaluation.json; expected a folder written by s2r evaluate"),
        (["--pair", f"x={a_sim}:{a_lab}"], "needs at least 2 policies, got 1"),
        (["--pair", f"x={a_sim}:{a_lab}", "--pair", f"x={a_sim}:{a_lab}"], "given twice"),
    ]  # fmt: skip
    for args, message in cases:
        res = runner.invoke(app, ["rank-agreement", *args, "--out", out])
        assert res.exit_code == 1, res.output
        assert message in " ".join(res.output.split()), res.output


def test_policies_at_one_point_share_one_label(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from matplotlib.axes import Axes

    from s2r_cli.evaluate.ranking_report import scatter

    pols = [
        PolicyOutcomes("expert", (1,) * 4, (1,) * 4),
        PolicyOutcomes("act", (1,) * 4, (1,) * 4),
        PolicyOutcomes("noisy", (1, 0, 0, 0), (0,) * 4),
    ]
    labels: list[str] = []
    original = Axes.annotate

    def spy(self, text, *args, **kwargs):  # type: ignore[no-untyped-def]
        labels.append(text)
        return original(self, text, *args, **kwargs)

    monkeypatch.setattr(Axes, "annotate", spy)
    path = scatter(ranking_agreement(pols, n_boot=50, seed=0), tmp_path / "r.png")
    assert path.stat().st_size > 0
    assert labels == ["expert\nact", "noisy"]  # the two at (100 %, 100 %): one label
