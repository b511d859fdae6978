"""Pairs from disk: a real expert set (generated in PyBullet) x sessions written with the real
recorder and session index, read back through the real bag reader."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from sessions import mark_episode, record_session

from s2r_cli.config import Config, load_config
from s2r_cli.errors import InputError, S2RError, SessionError
from s2r_cli.evaluate.engine import EvaluateRequest, evaluate_policy
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.gap import GapConfig, build_gap_report
from s2r_cli.gap.pairs import (
    TARGET_TOLERANCE_M,
    load_pairs,
    measured_path,
    sim_target_path,
    target_object,
)
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.storage.session import Session
from s2r_cli.tasks import ALL_TASKS


@pytest.fixture(scope="module")
def experts(expert_set) -> Path:
    """One expert per task (ids 0..3): the session-wide set of tests/conftest.py."""
    return expert_set


@pytest.fixture(scope="module")
def other_experts(tmp_path_factory) -> Path:
    """Another expert set (another seed) whose episode 0 is also push_left_red."""
    out = tmp_path_factory.mktemp("gap_pairs_other") / "experts"
    generate_expert_set(GenerateRequest(out, Config(), ALL_TASKS[:1], 1, seed=3))
    return out


@pytest.fixture(scope="module")
def lab_session(experts, tmp_path_factory) -> Path:
    return record_session(tmp_path_factory.mktemp("lab") / "run", experts, offset_m=0.003)


@pytest.fixture(scope="module")
def sim_session(experts, tmp_path_factory) -> Path:
    return record_session(tmp_path_factory.mktemp("sim") / "run", experts, backend="sim")


def test_pairs_match_experts_and_bags(experts, lab_session):
    loaded = load_pairs(experts, lab_session)
    es = load_expert_set(experts)
    assert [p.episode_id for p in loaded.pairs] == es.episode_ids and loaded.excluded == ()
    for p in loaded.pairs:
        ep = es.load(p.episode_id, with_images=False)
        # the commanded path: start pose, then the chunk2traj targets, chunk of each vertex
        np.testing.assert_array_equal(p.sim_T_base_tcp[0], ep.init_T_base_tcp)
        np.testing.assert_array_equal(p.sim_T_base_tcp[1:], ep.target_T_base_tcp)
        assert list(p.sim_chunk_index[:10]) == [0] * 9 + [1]
        # the real path: /tcp_pose from the first action on, times from the episode start
        bag = read_episode_bag(lab_session / f"bags/episode_{p.episode_id:06d}")
        assert p.real_t_s[0] <= ep.action_t_s[0] + 1e-9 and len(p.real_t_s) >= len(ep.t_s) - 1
        np.testing.assert_allclose(p.real_T_base_tcp[-1], bag.T_base_tcp[-1])
        i = target_object(p.task, ep.object_names)
        np.testing.assert_allclose(p.object_final_sim, ep.object_poses[-1, i, :3])
        np.testing.assert_allclose(
            p.object_final_real,
            ep.object_poses[-10 if len(ep.t_s) % 10 != 1 else -1, i, :3],
            atol=0.02,
        )
        assert p.placement_error_m == pytest.approx(0.004 * (p.episode_id + 1))
        assert p.success and p.baseline_T_base_tcp is None
    assert loaded.sources["backend"] == "lab"


def test_report_with_sim_baseline_decomposes_the_gap(experts, lab_session, sim_session, tmp_path):
    calls = []
    r = build_gap_report(
        experts,
        lab_session,
        sim_session,
        GapConfig(),
        progress=lambda p: calls.append((p.stage, p.done, p.total)),
    )
    loading = [(d, t) for s, d, t in calls if s == "loading episodes"]
    comparing = [(d, t) for s, d, t in calls if s == "comparing episodes"]
    assert loading == [(i, 4) for i in range(1, 5)] and comparing[-1] == (4, 4)
    assert r.n_pairs == 4 and r.decomposition is not None and r.decomposition.n_paired == 4
    # the 3 mm offset below 5 cm shows in the contact phase of the total, not of the baseline
    d = r.decomposition
    assert d.baseline.deviation.contact.mean < 0.001
    assert d.deviation_difference.contact.mean == pytest.approx(0.003, abs=0.0015)
    assert r.table.frechet.contact.mean >= 0.003 - 1e-6
    assert r.objects is not None and r.objects.n == 4 and r.placement is not None
    assert r.table.success.successes == 4
    from s2r_cli.gap import write_report

    files = write_report(r, tmp_path / "report")
    assert files.json.is_file() and "overlays" in files.figures


def test_aborted_failed_and_unknown_episodes(experts, tmp_path):
    run = record_session(
        tmp_path / "run", experts, statuses={1: "aborted", 2: "failure"}, ids=[0, 1, 2]
    )
    # an episode id the expert set does not hold: listed, not compared, not counted
    s = Session.open(run)
    mark_episode(s, 99, "success", task="push_left_red", instruction="x", bag=None)
    loaded = load_pairs(experts, run)
    assert [p.episode_id for p in loaded.pairs] == [0, 2]
    assert [p.success for p in loaded.pairs] == [True, False]
    reasons = {x.episode_id: (x.reason, x.success) for x in loaded.excluded}
    assert reasons[1] == ("aborted: safety stop", None)
    assert reasons[99][0].startswith("no expert episode 99") and reasons[99][1] is None
    assert any("not in the session" in n for n in loaded.notes)
    r = build_gap_report(experts, run)
    assert (r.table.success.successes, r.table.success.n) == (1, 2)


def test_bag_without_pose_topic(experts, tmp_path):
    run = record_session(tmp_path / "none", experts, with_tcp=False)
    with pytest.raises(
        SessionError,
        match=r"no episode could be compared: episode 0: .*/tcp_pose is present but empty",
    ) as exc:
        load_pairs(experts, run)
    assert "\n" not in str(exc.value)
    # one bad bag among good ones is listed, or fails the run with strict
    mixed = record_session(tmp_path / "mixed", experts, ids=[0, 1])
    shutil.rmtree(mixed / "bags/episode_000001")
    record_session(tmp_path / "tmp1", experts, ids=[1], with_tcp=False)
    shutil.copytree(tmp_path / "tmp1/bags/episode_000001", mixed / "bags/episode_000001")
    loaded = load_pairs(experts, mixed)
    assert [p.episode_id for p in loaded.pairs] == [0]
    (x,) = loaded.excluded
    assert x.episode_id == 1 and "/tcp_pose" in x.reason and x.success is True
    with pytest.raises(S2RError, match="/tcp_pose"):
        load_pairs(experts, mixed, strict=True)


def test_corrupt_bag_is_listed(experts, tmp_path):
    run = record_session(tmp_path / "run", experts, ids=[0, 1])
    (mcap,) = (run / "bags/episode_000001").glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:100])
    loaded = load_pairs(experts, run)
    assert [p.episode_id for p in loaded.pairs] == [0]
    assert "episode_000001" in loaded.excluded[0].reason


def test_session_of_another_expert_set(experts, other_experts, tmp_path):
    run = record_session(
        tmp_path / "task", experts, ids=[0, 1], task_override={1: "push_right_blue"}
    )
    with pytest.raises(SessionError, match="episode 1 is 'push_right_blue' but expert episode 1"):
        load_pairs(experts, run)
    run = record_session(tmp_path / "targets", experts, ids=[0], target_shift_m=0.02)
    with pytest.raises(SessionError, match=r"targets differ .* by up to 2.00 cm"):
        load_pairs(experts, run)
    run = record_session(tmp_path / "ids", experts, ids=[2, 3])
    with pytest.raises(
        SessionError, match=r"none of its 2 episode ids \(2..3\) is in the expert set"
    ):
        load_pairs(other_experts, run)  # ids 0 only


def test_sessions_without_bags_and_wrong_kinds(experts, lab_session, tmp_path):
    empty = Session.create(
        tmp_path / "empty",
        kind="replay",
        experts=experts,
        backend="lab",
        executor="joint",
        config={},
    )
    with pytest.raises(SessionError, match="holds no episodes"):
        load_pairs(experts, empty.path)
    aborted = record_session(
        tmp_path / "aborted", experts, statuses=dict.fromkeys(range(4), "aborted")
    )
    with pytest.raises(SessionError, match="session has no bags"):
        load_pairs(experts, aborted)
    ev = record_session(tmp_path / "eval", experts, kind="evaluate", ids=[0], with_expert_set=False)
    with pytest.raises(SessionError, match="evaluation on sampled scenes, without an expert set"):
        load_pairs(experts, ev)
    with pytest.raises(InputError, match="baseline must be a 'sim' replay"):
        load_pairs(experts, lab_session, lab_session)
    with pytest.raises(SessionError, match="does not exist"):
        load_pairs(experts, tmp_path / "missing")
    with pytest.raises(S2RError, match="expert set folder not found"):
        load_pairs(tmp_path / "nope", lab_session)


def test_helpers(experts, lab_session):
    ep = load_expert_set(experts).load(0, with_images=False)
    sim, chunk = sim_target_path(ep)
    assert sim.shape == (65, 7) and chunk.shape == (65,) and chunk[-1] == 7
    assert target_object("push_left_red", ("red", "blue")) == 0
    assert target_object("push_right_blue", ("red_cube", "blue_cube")) == 1
    assert target_object("push_left_green", ("red", "blue")) is None
    bag = read_episode_bag(lab_session / "bags/episode_000000")
    t, T = measured_path(bag)
    first = bag.target_t_s[0] - bag.t_start_s
    assert t[0] <= first + 1e-9 and (len(t) == 1 or t[1] > first)  # from the first action on
    assert len(T) == len(t) and t[-1] == pytest.approx(bag.tcp_t_s[-1] - bag.t_start_s)


# --- evaluation sessions (s2r evaluate) -------------------------------------------------------


@pytest.fixture(scope="module")
def expert_eval(experts, tmp_path_factory) -> Path:
    """A real ``s2r evaluate --policy expert --backend sim`` of expert episode 0 (push_left_red)."""
    out = tmp_path_factory.mktemp("eval") / "eval_expert"
    summary = evaluate_policy(
        EvaluateRequest("expert", "sim", load_config(), out, "push_left_red", 1, 0, experts=experts)
    )
    assert [(r.episode_id, r.status, r.stop) for r in summary.results] == [(0, "success", "budget")]
    return out


def test_evaluation_of_the_expert_policy_pairs_by_its_chunks(experts, expert_eval, sim_session):
    ep = load_expert_set(experts).load(0, with_images=False)
    bag = read_episode_bag(expert_eval / "bags/episode_000000")
    # closed loop: the targets are the expert's shifted by the tracking error (a replay check on
    # them would refuse the session), the chunks are the expert's
    shift = np.abs(bag.target_T_base_tcp[:, :3] - ep.target_T_base_tcp[:, :3]).max()
    assert TARGET_TOLERANCE_M < shift < 0.005
    np.testing.assert_array_equal(bag.chunks, ep.chunks)

    loaded = load_pairs(experts, expert_eval)
    (p,) = loaded.pairs
    assert p.episode_id == 0 and p.task == "push_left_red" and p.success
    np.testing.assert_array_equal(p.sim_T_base_tcp, sim_target_path(ep)[0])
    t, T = measured_path(bag)
    np.testing.assert_array_equal(p.real_t_s, t)
    np.testing.assert_array_equal(p.real_T_base_tcp, T)
    assert p.placement_error_m == 0.0  # sim places exactly
    assert any("closed-loop evaluation of the expert policy" in n for n in loaded.notes)
    assert any("3 expert episode(s) not in the session (not evaluated)" in n for n in loaded.notes)
    assert loaded.sources["session_kind"] == "evaluate" and loaded.sources["backend"] == "sim"

    # the report: the sim executor tracks the expert's path closely; the evaluation can be its
    # own baseline (zero difference) or be decomposed against a replay (with a note)
    r = build_gap_report(experts, expert_eval, expert_eval, GapConfig())
    assert r.n_pairs == 1 and r.table.success.successes == 1
    assert r.table.deviation.full.mean < 0.005 and r.table.frechet.full.mean < 0.02
    assert r.decomposition is not None and r.decomposition.deviation_difference.full.mean == 0.0
    r = build_gap_report(experts, expert_eval, sim_session, GapConfig())
    assert r.decomposition is not None and r.decomposition.n_paired == 1
    assert any("the baseline a replay (open loop)" in n for n in r.notes)


def test_evaluation_checked_against_another_expert_set(other_experts, expert_eval):
    # same id, same task, but the other set's chunks: not an evaluation of these experts
    with pytest.raises(SessionError) as exc:
        load_pairs(other_experts, expert_eval)
    msg = str(exc.value)
    assert "episode_000000: its chunks differ from those of expert episode 0 in" in msg
    assert "the evaluation did not run --policy expert on this expert set" in msg
    assert "evaluation.json says policy: 'expert'" in msg and "\n" not in msg


def test_evaluation_of_another_policy_or_stopped_early(experts, tmp_path):
    other = record_session(
        tmp_path / "other", experts, kind="evaluate", ids=[0], backend="sim", chunk_shift=0.002
    )
    with pytest.raises(SessionError, match=r"chunks differ .* by up to 0\.002: the evaluation did"):
        load_pairs(experts, other)
    # a trial stopped after 3 chunks, one stopped before its first: listed, counted as failures
    run = record_session(
        tmp_path / "early",
        experts,
        kind="evaluate",
        statuses={1: "failure", 2: "failure", 3: "failure"},
        chunks_run={2: 3, 3: 0},
        reason="chunk 3: action 0 field dy is not finite",
    )
    loaded = load_pairs(experts, run)
    assert [p.episode_id for p in loaded.pairs] == [0, 1]
    reasons = {x.episode_id: (x.reason, x.success) for x in loaded.excluded}
    assert "3 of the expert's 8 chunks executed (the trial stopped early: chunk 3" in reasons[2][0]
    assert "no chunk executed (/action_chunk is empty" in reasons[3][0]
    assert reasons[2][1] is False and reasons[3][1] is False
    r = build_gap_report(experts, run)
    assert (r.table.success.successes, r.table.success.n) == (1, 4)
    with pytest.raises(SessionError, match="episode 2: .*3 of the expert's 8 chunks"):
        load_pairs(experts, run, strict=True)


def test_evaluation_without_an_expert_set_has_no_sim_path(experts, lab_session, tmp_path):
    ev = record_session(tmp_path / "eval", experts, kind="evaluate", backend="sim",
                        ids=[0], with_expert_set=False)  # fmt: skip
    (ev / "evaluation.json").write_text(
        json.dumps({"format": "s2r-evaluation", "policy": "scripted"})
    )
    with pytest.raises(SessionError) as exc:
        load_pairs(experts, ev)
    # a library caller reads the request's fields; the CLI shows them as its flags
    assert str(exc.value) == (
        f"{ev}: an evaluation of policy 'scripted' on sampled scenes, without an expert set: it "
        "has no sim path to compare with; session must be a replay (s2r replay) or an "
        "evaluation run with --policy expert, and experts the expert set that evaluation used "
        "(s2r evaluate --policy expert --experts DIR)"
    )
    assert exc.value.fields == ("session", "experts")
    with pytest.raises(SessionError, match="baseline must be a replay"):
        load_pairs(experts, lab_session, ev)
