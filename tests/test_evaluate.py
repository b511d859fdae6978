"""``s2r_cli.evaluate``: the closed loop on ``sim``, recorded like a replay, and every bad input.

The policies under test are the real ones (``scripted``, ``expert``), test policies with a fixed
bad answer (in-process and behind the real WebSocket server), and a server that is not there.
"""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from s2r_cli.config import Config, load_config
from s2r_cli.errors import InputError, PolicyConnectionError, PolicyError, SessionError
from s2r_cli.evaluate.engine import EvaluateRequest, evaluate_policy
from s2r_cli.evaluate.report import EVALUATION_FILE
from s2r_cli.evaluate.trials import (
    ScenePlanner,
    plan_trials,
    sample_trial_scene,
    trial_episode_id,
)
from s2r_cli.execution.executor import Executor
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.geometry.chunks import chain_open_loop
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.server import PolicyServer
from s2r_cli.progress import Progress, ProgressFn, no_progress
from s2r_cli.recording import topics as tp
from s2r_cli.recording.reader import asof_index, read_episode_bag
from s2r_cli.rollout import ReplayRequest, replay_session
from s2r_cli.storage.session import Session
from s2r_cli.tasks import task_by_name

LEFT_RED = task_by_name("push_left_red")


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


@pytest.fixture(scope="module")
def experts(tmp_path_factory: pytest.TempPathFactory, cfg: Config) -> Path:
    """One expert episode of push_left_red (episode 0), generated in PyBullet."""
    out = tmp_path_factory.mktemp("experts") / "experts"
    summary = generate_expert_set(GenerateRequest(out, cfg, (LEFT_RED,), 1, seed=0))
    assert [o.success for o in summary.outcomes] == [True]
    return out


def evaluate(
    policy: Any,
    backend: str,
    cfg: Config,
    tasks: str,
    trials: int,
    out: Path,
    seed: int = 0,
    progress: ProgressFn = no_progress,
    **fields: Any,
) -> Any:
    """:func:`evaluate_policy` of the request these fields make."""
    request = EvaluateRequest(
        policy=policy,
        backend=backend,
        config=cfg,
        out=out,
        tasks=tasks,
        trials=trials,
        seed=seed,
        **fields,
    )
    return evaluate_policy(request, progress)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class FixedPolicy:
    """Answers request t with ``chunks[min(t, len - 1)]``; raises ``error`` instead if given."""

    def __init__(
        self, *chunks: np.ndarray, error: Exception | None = None, chunk_size: int = 8
    ) -> None:
        self.chunks = chunks
        self.error = error
        self.chunk_size = chunk_size
        self.t = 0
        self.contexts: list[EpisodeContext | None] = []

    @property
    def metadata(self) -> dict[str, Any]:
        return {"policy": "fixed", "action_dim": 8, "chunk_size": self.chunk_size}

    def reset(self, context: EpisodeContext | None = None) -> None:
        self.t = 0
        self.contexts.append(context)

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        if self.error is not None:
            raise self.error
        chunk = self.chunks[min(self.t, len(self.chunks) - 1)]
        self.t += 1
        return {"actions": chunk}

    def close(self) -> None:
        pass


def moves(dz_m: float, k: int = 8) -> np.ndarray:
    """A chunk of ``k`` identical vertical moves, gripper open."""
    chunk = np.zeros((k, 8))
    chunk[:, 2] = dz_m
    chunk[:, 6] = 1.0
    return chunk


# --- trials, without a backend ----------------------------------------------------------------


def test_trial_ids_are_stable_and_scenes_deterministic_and_feasible(cfg: Config) -> None:
    tasks = (task_by_name("push_right_blue"), LEFT_RED)
    specs = plan_trials(tasks, 3, 7, cfg, None, False, print)
    assert [s.episode_id for s in specs] == [3, 7, 11, 0, 4, 8]  # trial * 4 + task index
    assert trial_episode_id(LEFT_RED, 2) == 8
    assert [s.episode_id for s in plan_trials(tasks, 5, 7, cfg, None, False, print)][:3] == [
        3,
        7,
        11,
    ]
    kin = FR3Kinematics(cfg.robot.tcp_offset_m, cfg.robot.tcp_yaw_rad)
    q = np.asarray(cfg.robot.ready_q_rad)
    scenes = ScenePlanner(cfg, Executor(kin, cfg.executor, cfg.safety), kin.fk(q), q)
    a = [sample_trial_scene(s, 7, scenes) for s in specs[:2]]
    b = [sample_trial_scene(s, 7, scenes) for s in reversed(specs[:2])][::-1]
    for x, y in zip(a, b, strict=True):  # a trial's scene does not depend on the others
        assert x.operator_seed == y.operator_seed
        for name in ("red", "blue"):
            np.testing.assert_array_equal(x.object_poses[name], y.object_poses[name])
    assert not np.allclose(a[0].object_poses["blue"], a[1].object_poses["blue"])
    other = sample_trial_scene(specs[0], 8, scenes)  # another seed, another scene
    assert not np.allclose(other.object_poses["blue"], a[0].object_poses["blue"])
    (x0, x1), (y0, y1) = cfg.tasks.region_x_m, cfg.tasks.region_y_m
    for s in a:
        p = s.object_poses["blue"]
        assert (
            x0 <= p[0] <= x1
            and y0 <= p[1] <= y1
            and p[2] == pytest.approx(cfg.scene.cube_size_m / 2)
        )


def test_expert_trials_are_the_expert_episodes(cfg: Config, experts: Path) -> None:
    es = load_expert_set(experts)
    (spec,) = plan_trials((LEFT_RED,), 3, 0, cfg, es, True, print)  # only one episode there
    ep = es.load(0, with_images=False)
    assert spec.episode_id == 0 and spec.expert_episode_id == 0 and spec.n_chunks == 8
    np.testing.assert_array_equal(spec.q_start_rad, ep.init_q_rad)
    np.testing.assert_array_equal(
        spec.object_poses["red"], ep.init_object_poses[ep.object_index("red")]
    )
    assert spec.context == EpisodeContext(LEFT_RED.name, LEFT_RED.instruction, 0)
    with pytest.raises(InputError, match="holds no episode of task push_right_red"):
        plan_trials((task_by_name("push_right_red"),), 1, 0, cfg, es, True, print)


# --- bad input, before anything opens -------------------------------------------------------


def test_server_that_does_not_answer_is_named_and_nothing_is_created(
    cfg: Config, tmp_path: Path
) -> None:
    port = free_port()
    with pytest.raises(PolicyConnectionError, match=rf"ws://127\.0\.0\.1:{port} does not answer"):
        evaluate(f"ws://127.0.0.1:{port}", "sim", cfg, "push_left_red", 1, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_folder_that_is_not_a_policy(cfg: Config, tmp_path: Path) -> None:
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "config.json").write_text("{}")
    with pytest.raises(PolicyError, match="not a LeRobot policy folder, missing model.safetensors"):
        evaluate(f"lerobot:{tmp_path / 'ckpt'}", "sim", cfg, "all", 1, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_other_bad_arguments(cfg: Config, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="policy expert needs experts DIR"):
        evaluate("expert", "sim", cfg, "all", 1, tmp_path / "a")
    with pytest.raises(InputError, match="at least 1 trial"):
        evaluate("scripted", "sim", cfg, "all", 0, tmp_path / "a")
    with pytest.raises(InputError, match="unknown task 'push_up_red'"):
        evaluate("scripted", "sim", cfg, "push_up_red", 1, tmp_path / "a")
    with pytest.raises(InputError, match="backend 'mujoco': expected 'sim', 'lab' or 'fr3'"):
        evaluate("scripted", "mujoco", cfg, "all", 1, tmp_path / "a")
    short = FixedPolicy(moves(0.0, 4), chunk_size=4)
    with pytest.raises(PolicyError, match="chunks of 4 actions.*expert.k_actions=8"):
        evaluate(short, "sim", cfg, "all", 1, tmp_path / "a")
    assert not (tmp_path / "a").exists()


# --- the closed loop on sim ----------------------------------------------------------------


@pytest.fixture(scope="module")
def scripted_run(
    cfg: Config, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, Any, list[str]]:
    out = tmp_path_factory.mktemp("scripted") / "eval_scripted"
    seen: list[Progress] = []
    summary = evaluate("scripted", "sim", cfg, "push_left_red", 1, out, 3, seen.append)
    return out, summary, [p.outcome for p in seen if p.outcome is not None]


@pytest.mark.slow
def test_scripted_policy_succeeds_on_sim_recorded_like_a_replay(
    cfg: Config, scripted_run: Any
) -> None:
    out, summary, seen = scripted_run
    assert seen == ["success"], seen  # the trial's outcome, reported as it finished
    (r,) = summary.results
    assert (
        r.stop == "success"
        and 1 <= r.chunks <= cfg.expert.m_chunks
        and "red cube pushed" in r.reason
    )
    assert summary.overall.successes == 1 and summary.overall.trials == 1
    assert summary.per_task[0].task == "push_left_red" and summary.per_task[0].ci_high == 1.0
    assert summary.per_task[0].ci_low == pytest.approx(0.2065, abs=1e-3)  # Wilson, n = 1
    session = Session.open(out)
    assert session.info.kind == "evaluate" and session.info.experts is None
    entry = session.entry(0)
    assert entry is not None and entry.status == "success" and entry.bag == "bags/episode_000000"
    assert entry.placement_error_m == 0.0  # sim places exactly
    bag = read_episode_bag(out / entry.bag)  # every topic a replay bag has, readable
    k = cfg.expert.k_actions
    assert bag.chunks.shape == (r.chunks, k, 8) and len(bag.target_t_s) == r.chunks * k
    assert bag.topic_counts[tp.OBJECTS] > 0
    assert {
        "episode_id", "task", "instruction", "experts", "expert_seed", "backend", "executor",
        "config", "init_T_base_tcp", "init_q_rad", "calibration",
    } <= set(bag.metadata)  # fmt: skip
    assert bag.metadata["policy"] == "scripted" and bag.metadata["trial"] == 0
    assert bag.metadata["experts"] is None and bag.metadata["seed"] == 3
    report = json.loads((out / EVALUATION_FILE).read_text())
    assert report["format"] == "s2r-evaluation" and report["policy"] == "scripted"
    assert report["per_task"]["push_left_red"]["successes"] == 1
    # only what session.json does not hold: the entry has the status, reason and times
    assert report["format_version"] == 2 and report["requested_ids"] == [0]
    assert report["trials"] == [
        {"episode_id": 0, "trial": 0, "stop": "success", "chunks": r.chunks,
         "infer_ms_median": r.infer_ms_median, "clipped_targets": 0}
    ]  # fmt: skip
    assert "backend" not in report and "experts" not in report

    # a rerun needs --resume; then nothing is left to do, the backend is not even opened
    refused = r"out .*eval_scripted: folder is not empty; pass resume to continue it"
    with pytest.raises(InputError, match=refused):
        evaluate("scripted", "sim", cfg, "push_left_red", 1, out, 3)
    again = evaluate("scripted", "sim", cfg, "push_left_red", 1, out, 3, resume=True)
    assert again.results == () and again.skipped == (0,) and again.overall.successes == 1
    assert again.trials[0].chunks == r.chunks  # details kept from the first run
    # the same folder refuses another experiment
    with pytest.raises(SessionError, match="another evaluation: field seed is 3, this run 4"):
        evaluate("scripted", "sim", cfg, "push_left_red", 1, out, 4, resume=True)


@pytest.mark.slow
def test_evaluation_session_feeds_export_lerobot(scripted_run: Any, tmp_path: Path) -> None:
    pytest.importorskip("lerobot")
    export = pytest.importorskip("s2r_cli.export.exporter")
    out, summary, _ = scripted_run
    result = export.export_lerobot(
        export.ExportRequest(out, tmp_path / "dataset", "local/eval_scripted")
    )
    (r,) = summary.results
    assert result.episodes == 1 and result.frames == r.chunks * 8  # one frame per action


@pytest.mark.slow
def test_expert_policy_reproduces_the_replay(cfg: Config, experts: Path, tmp_path: Path) -> None:
    replay = replay_session(
        ReplayRequest(experts, tmp_path / "replay", "sim", cfg, "0", guide=False)
    )
    assert [r.status for r in replay.results] == ["success"]
    summary = evaluate(
        "expert", "sim", cfg, "push_left_red", 1, tmp_path / "eval", 0, experts=experts
    )
    (r,) = summary.results
    assert r.episode_id == 0 and r.status == "success"
    assert r.stop == "budget" and r.chunks == 8  # the oracle runs its whole episode
    session = Session.open(tmp_path / "eval")
    assert session.info.experts == str(experts.resolve())
    ev = read_episode_bag(tmp_path / "eval" / "bags" / "episode_000000")
    rp = read_episode_bag(tmp_path / "replay" / "bags" / "episode_000000")
    ep = load_expert_set(experts).load(0, with_images=False)
    # the same chunks were sent, and the same topics and metadata keys were written
    np.testing.assert_array_equal(ev.chunks, ep.chunks)
    np.testing.assert_array_equal(rp.chunks, ep.chunks)
    assert set(rp.metadata) <= set(ev.metadata)
    assert set(ev.topic_counts) == set(rp.topic_counts)
    assert ev.metadata["expert_seed"] == rp.metadata["expert_seed"] == ep.seed
    # closed loop: chunk t starts from the measured pose, so its targets are the open-loop ones
    # shifted by the tracking error at the chunk's start, and nothing else
    open_loop = chain_open_loop(ep.init_T_base_tcp, ep.chunks)
    np.testing.assert_array_equal(ev.target_g, open_loop.gripper)
    k = ep.chunks.shape[1]
    prev_target = ep.init_T_base_tcp
    for t in range(ep.chunks.shape[0]):
        i = asof_index(ev.tcp_t_s, ev.target_t_s[t * k], 1.0)
        tracking = ev.T_base_tcp[i, :3] - prev_target[:3]
        assert np.linalg.norm(tracking) < 0.005, (t, tracking)
        shifted = open_loop.T_base_tcp[t * k : (t + 1) * k, :3] + tracking
        np.testing.assert_allclose(
            ev.target_T_base_tcp[t * k : (t + 1) * k, :3], shifted, atol=1e-9
        )
        prev_target = open_loop.T_base_tcp[(t + 1) * k - 1]
    assert np.abs(ev.target_T_base_tcp[:, :3] - rp.target_T_base_tcp[:, :3]).max() < 0.005


def test_the_expert_stops_on_success_when_asked(cfg: Config, experts: Path, tmp_path: Path) -> None:
    # its default is the whole episode (a closed-loop replay, what gap-report compares); the
    # experiments score every policy with one rule, --stop-on-success
    summary = evaluate(
        "expert", "sim", cfg, "push_left_red", 1, tmp_path / "eval", 0, experts=experts,
        stop_on_success=True,
    )  # fmt: skip
    (r,) = summary.results
    assert r.status == "success" and r.stop == "success"
    assert r.chunks < cfg.expert.m_chunks  # the retract after the push is not run
    report = json.loads((tmp_path / "eval" / EVALUATION_FILE).read_text())
    assert report["stop_on_success"] is True


def _tcp_travel_m(bag: Any) -> float:
    return float(np.linalg.norm(bag.T_base_tcp[:, :3] - bag.T_base_tcp[0, :3], axis=1).max())


@pytest.mark.slow
def test_nan_chunk_and_raising_policy_fail_safely(cfg: Config, tmp_path: Path) -> None:
    bad = moves(0.01)
    bad[3, 1] = np.nan
    nan_policy = FixedPolicy(bad)
    summary = evaluate(nan_policy, "sim", cfg, "push_left_red", 1, tmp_path / "nan")
    (r,) = summary.results
    assert r.status == "failure" and r.stop == "policy" and r.chunks == 0
    assert r.reason == "chunk 0: action 3 field dy is not finite"
    assert nan_policy.contexts == [EpisodeContext(LEFT_RED.name, LEFT_RED.instruction, None)]
    entry = Session.open(tmp_path / "nan").entry(0)
    assert entry is not None and entry.status == "failure" and entry.reason == r.reason
    assert entry.bag == "bags/episode_000000"  # closed cleanly: the observation is kept
    bag = read_episode_bag(
        tmp_path / "nan" / entry.bag, required=(tp.TCP_POSE, tp.IMAGE, tp.EPISODE)
    )
    assert bag.topic_counts[tp.TARGET_POSE] == 0 and bag.topic_counts[tp.ACTION_CHUNK] == 0
    assert _tcp_travel_m(bag) < 1e-4  # nothing moved

    boom = FixedPolicy(error=RuntimeError("CUDA out of memory"))
    summary = evaluate(boom, "sim", cfg, "push_left_red", 1, tmp_path / "boom")
    (r,) = summary.results
    assert (
        r.status == "failure"
        and r.reason == "chunk 0: policy failed: RuntimeError: CUDA out of memory"
    )


@pytest.mark.slow
def test_chunk_outside_the_envelope_through_a_server(cfg: Config, tmp_path: Path) -> None:
    """Chunk 0 (8 x 1 cm up) runs; chunk 1 asks for a 10 cm step: refused before it moves."""
    policy = FixedPolicy(moves(0.01), moves(0.10))
    with PolicyServer(policy, port=0) as server:
        summary = evaluate(server.uri, "sim", cfg, "push_left_red", 1, tmp_path / "env")
    (r,) = summary.results
    assert r.status == "failure" and r.stop == "envelope" and r.chunks == 1
    assert r.reason.startswith("chunk 1: action 0 moves 10.00 cm")
    assert "safety.max_step_per_action_m" in r.reason
    bag = read_episode_bag(tmp_path / "env" / "bags" / "episode_000000")
    assert len(bag.target_t_s) == 8  # chunk 0 only
    top = bag.T_base_tcp[-1, 2] - bag.T_base_tcp[0, 2]
    assert top == pytest.approx(0.08, abs=0.005)  # it went up 8 cm, and no further
    assert Session.open(tmp_path / "env").entry(0).status == "failure"  # type: ignore[union-attr]


@pytest.mark.slow
def test_server_lost_mid_trial_aborts_the_run_for_a_resume(cfg: Config, tmp_path: Path) -> None:
    """A server that stops answering is not the policy's failure: the trial is marked aborted
    (redone by the next run) and the error names the server."""
    from s2r_cli.policy.client import WebsocketPolicy

    class Slow(FixedPolicy):
        def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
            time.sleep(1.0)
            return super().infer(obs)

    out = tmp_path / "lost"
    with PolicyServer(Slow(moves(0.0)), port=0) as server:
        client = WebsocketPolicy(server.uri, infer_timeout_s=0.2)
        with pytest.raises(
            PolicyConnectionError, match=rf"{server.uri} did not reply within 0.2 s"
        ):
            evaluate(client, "sim", cfg, "push_left_red", 1, out)
        client.close()
    entry = Session.open(out).entry(0)
    assert entry is not None and entry.status == "aborted" and "did not reply" in entry.reason
    assert Session.open(out).pending([0]) == [0]
    assert json.loads((out / EVALUATION_FILE).read_text())["trials"] == []


def test_lost_server_is_told_from_a_failing_policy_by_its_type(cfg: Config, tmp_path: Path) -> None:
    """A PolicyConnectionError (what the ws:// client raises for a refused, dropped or timed-out
    server) aborts the run for a resume; any other PolicyError is the policy's failure."""
    lost = FixedPolicy(
        error=PolicyConnectionError("policy server at ws://x:1 closed the connection")
    )
    out = tmp_path / "lost"
    with pytest.raises(PolicyConnectionError, match="ws://x:1 closed the connection"):
        evaluate(lost, "sim", cfg, "push_left_red", 1, out)
    entry = Session.open(out).entry(0)
    assert entry is not None and entry.status == "aborted" and "ws://x:1" in entry.reason
    refused = FixedPolicy(error=PolicyError("policy server at ws://x:1: policy failed: boom"))
    summary = evaluate(refused, "sim", cfg, "push_left_red", 1, tmp_path / "refused")
    (r,) = summary.results
    assert (r.status, r.stop) == ("failure", "policy")
    assert r.reason == "chunk 0: policy server at ws://x:1: policy failed: boom"


def test_a_broken_evaluation_file_is_one_line_naming_every_bad_field(
    cfg: Config, tmp_path: Path
) -> None:
    """``evaluation.json`` is read before the backend opens: every problem in one line."""
    out = tmp_path / "run"
    Session.create(
        out, kind="evaluate", experts=None, backend="sim", executor=cfg.executor.kind,
        config=cfg.model_dump(mode="json"),
    )  # fmt: skip
    doc = {"format": "s2r-evaluation", "format_version": 2, "policy": "scripted", "seed": "0"}
    (out / EVALUATION_FILE).write_text(json.dumps(doc))
    with pytest.raises(SessionError) as exc:
        evaluate("scripted", "sim", cfg, "push_left_red", 1, out, resume=True)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{out / EVALUATION_FILE}: ")
    assert "seed '0'" in msg and "scenes: missing" in msg and "requested_ids: missing" in msg
    doc["format_version"] = 1  # an evaluation written before session.json held the reasons
    (out / EVALUATION_FILE).write_text(json.dumps(doc))
    with pytest.raises(SessionError, match="field 'format_version' is 1 .* reads 2"):
        evaluate("scripted", "sim", cfg, "push_left_red", 1, out, resume=True)
