"""gap-report on sessions produced by the replay engine itself (``s2r replay``): slow."""

from __future__ import annotations

from pathlib import Path

import pytest

from s2r_cli.config import Config
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.gap import GapConfig, build_gap_report, write_report
from s2r_cli.rollout import ReplayRequest, replay_session
from s2r_cli.tasks import ALL_TASKS

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def experts(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("e2e") / "experts"
    generate_expert_set(GenerateRequest(out, Config(), ALL_TASKS[:2], 1, seed=11))
    return out


@pytest.fixture(scope="module")
def sim_run(experts, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("e2e_sim") / "run"
    replay_session(ReplayRequest(experts, out, "sim", Config(), guide=False))
    return out


def test_gap_report_on_a_sim_replay(experts, sim_run, tmp_path):
    r = build_gap_report(experts, sim_run, sim_run, GapConfig())
    assert r.n_pairs == 2 and not r.excluded
    # the executor tracks the commanded path closely in its own simulator
    assert r.table.deviation.full.mean < 0.005
    assert r.table.frechet.full.mean < 0.02
    assert r.objects is not None and r.objects.error_xy.mean < 0.01
    # the same session as baseline: the paired difference is exactly zero
    d = r.decomposition
    assert d is not None and d.deviation_difference.full.mean == 0.0
    files = write_report(r, tmp_path / "report")
    assert files.json.is_file() and files.csv.is_file() and len(files.figures) >= 3


def test_gap_report_on_a_lab_replay_with_sim_baseline(experts, sim_run, tmp_path):
    lab = tmp_path / "lab"
    # on the lab's own clock: this test is about the report, not real time (a loaded machine
    # made the wall-clock replay abort for real time, leaving nothing to compare)
    cfg = Config.model_validate({"lab": {"clock": "lockstep"}})
    replayed = replay_session(ReplayRequest(experts, lab, "lab", cfg, episodes="0"))
    assert [e.status for e in replayed.results] == ["success"], replayed.results
    r = build_gap_report(experts, lab, sim_run, GapConfig())
    assert r.n_pairs == 1 and r.decomposition is not None and r.decomposition.n_paired == 1
    assert r.table.frechet.full.mean is not None and r.table.frechet.full.mean < 0.1
    assert r.placement is not None and r.placement.n == 1
    write_report(r, tmp_path / "report")
