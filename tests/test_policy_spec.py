"""SPEC parsing, the registry, and the expert and scripted policies."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from s2r_cli.errors import EpisodeFileError, InputError, PolicyError
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.geometry.chunks import check_chunk
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext, Policy
from s2r_cli.policy.expert_policy import ExpertPolicy
from s2r_cli.policy.scripted_policy import PushPlanRequest, ScriptedPolicy
from s2r_cli.policy.spec import (
    REGISTRY,
    VALID_FORMS,
    PolicyResources,
    PolicySpec,
    make_policy,
    parse_spec,
)

CTX = EpisodeContext("push_left_red", "push the red cube to the left", episode_id=7)


def _obs(**poses: np.ndarray) -> dict[str, object]:
    return protocol.make_observation(
        np.zeros((8, 8, 3), np.uint8),
        [0.5, 0.0, 0.3, 1, 0, 0, 0],
        0.0,
        np.zeros(7),
        CTX.instruction,
        object_poses=poses,
    )


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("expert", PolicySpec("expert")),
        ("scripted", PolicySpec("scripted")),
        ("lerobot:runs/ckpt", PolicySpec("lerobot", "runs/ckpt")),
        ("lerobot:/abs/path:with:colons", PolicySpec("lerobot", "/abs/path:with:colons")),
        ("ws://127.0.0.1:8000", PolicySpec("ws", "ws://127.0.0.1:8000")),
        ("wss://gpu-box:443", PolicySpec("ws", "wss://gpu-box:443")),
        (
            "ensemble:lerobot:a+scripted:noise=0.01,seed=2",
            PolicySpec("ensemble", "lerobot:a+scripted:noise=0.01,seed=2"),
        ),
    ],
)
def test_parse_spec(text: str, expected: PolicySpec) -> None:
    assert parse_spec(text) == expected
    assert str(parse_spec(text)) == text


@pytest.mark.parametrize("text", ["act", "http://host:8000", "lerobot", "Expert", ""])
def test_unknown_spec_lists_the_valid_forms(text: str) -> None:
    with pytest.raises(
        InputError,
        match=re.escape(
            "unknown policy; valid forms are 'expert', 'scripted[:noise=M,seed=N]', "
            "'lerobot:DIR', 'ws://HOST:PORT' or 'ensemble:SPEC+SPEC[+...]'"
        ),
    ):
        parse_spec(text)


@pytest.mark.parametrize("text", ["lerobot:", "ws://", "ws://:8000"])
def test_incomplete_specs(text: str) -> None:
    with pytest.raises(InputError, match=repr(text)):
        parse_spec(text)


def test_registry_is_explicit_and_covers_every_form() -> None:
    assert set(REGISTRY) == {"expert", "scripted", "lerobot", "ws", "ensemble"}
    assert len(VALID_FORMS) == len(REGISTRY)


def test_importing_policy_modules_builds_nothing_and_loads_no_torch() -> None:
    code = (
        "import sys\n"
        "import s2r_cli.policy, s2r_cli.policy.spec, s2r_cli.policy.server, s2r_cli.policy.client\n"
        "import s2r_cli.policy.lerobot_policy, s2r_cli.policy.expert_policy, s2r_cli.policy.scripted_policy\n"
        "bad = [m for m in ('torch', 'lerobot') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# --- expert ---------------------------------------------------------------------------------


def _episode_chunks(m: int = 3, k: int = 4) -> np.ndarray:
    chunks = np.zeros((m, k, 8))
    chunks[..., 6] = 1.0
    chunks[..., 0] = np.arange(m)[:, None] * 0.01
    return chunks


def test_expert_returns_the_episode_chunks_in_order() -> None:
    chunks = _episode_chunks()
    policy = ExpertPolicy({7: chunks}.__getitem__, tasks={7: "push_left_red"})
    assert isinstance(policy, Policy)
    policy.reset(CTX)
    assert policy.metadata["chunk_size"] == 4
    for t in range(3):
        out = policy.infer(_obs())["actions"]
        np.testing.assert_array_equal(out, chunks[t])
        check_chunk(out)
    with pytest.raises(PolicyError, match="episode 7 has only 3 chunks"):
        policy.infer(_obs())
    policy.reset(CTX)  # a new trial starts again at chunk 0
    np.testing.assert_array_equal(policy.infer(_obs())["actions"], chunks[0])


def test_expert_needs_a_matching_episode() -> None:
    policy = ExpertPolicy({7: _episode_chunks()}.__getitem__, tasks={7: "push_left_red"})
    with pytest.raises(PolicyError, match="no episode selected"):
        policy.infer(_obs())
    with pytest.raises(PolicyError, match="names no episode_id"):
        policy.reset(EpisodeContext("push_left_red", "push", None))
    with pytest.raises(PolicyError, match="has no episode 8"):
        policy.reset(EpisodeContext("push_left_red", "push", 8))
    with pytest.raises(
        PolicyError, match="episode 7 .* is task 'push_left_red', the trial is 'push_right_blue'"
    ):
        policy.reset(EpisodeContext("push_right_blue", "push", 7))


def test_expert_refuses_badly_shaped_chunks() -> None:
    policy = ExpertPolicy(lambda eid: np.zeros((3, 4, 7)))
    with pytest.raises(PolicyError, match=r"shape \(3, 4, 7\), expected \(m, k, 8\)"):
        policy.reset(CTX)


def test_expert_spec_needs_an_expert_set(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="needs an expert set"):
        make_policy("expert")
    with pytest.raises(EpisodeFileError, match=str(tmp_path)):
        make_policy("expert", PolicyResources(expert_set=tmp_path))


# --- scripted -------------------------------------------------------------------------------


def test_scripted_passes_the_measured_state_and_poses_to_its_planner() -> None:
    seen: list[PushPlanRequest] = []

    def planner(request: PushPlanRequest) -> np.ndarray:
        seen.append(request)
        chunk = np.zeros((request.chunk_size, 8))
        chunk[:, 6] = 1.0
        return chunk

    policy = ScriptedPolicy(planner, chunk_size=5)
    cube = np.array([0.55, 0.05, 0.025, 0, 0, 0, 1.0])
    with pytest.raises(PolicyError, match="no task"):
        policy.infer(_obs(red_cube=cube))
    policy.reset(CTX)
    with pytest.raises(PolicyError, match="no object poses"):
        policy.infer(_obs())
    assert policy.infer(_obs(red_cube=cube))["actions"].shape == (5, 8)
    policy.infer(_obs(red_cube=cube))
    assert [r.chunk_index for r in seen] == [0, 1]
    assert seen[0].task == "push_left_red"
    np.testing.assert_array_equal(seen[0].T_base_tcp, [0.5, 0.0, 0.3, 1, 0, 0, 0])
    np.testing.assert_array_equal(seen[0].object_poses["red_cube"], cube)


def test_scripted_refuses_a_planner_chunk_of_the_wrong_form() -> None:
    policy = ScriptedPolicy(lambda request: np.zeros((8, 7)))
    policy.reset(CTX)
    with pytest.raises(PolicyError, match="scripted planner"):
        policy.infer(_obs(red_cube=np.zeros(7)))


def test_scripted_policy_refuses_unknown_tasks_and_missing_cubes() -> None:
    policy = make_policy("scripted")
    assert policy.metadata["chunk_size"] == 8 and policy.metadata["policy"] == "scripted"
    policy.reset(EpisodeContext("push_up_green", "push", None))
    with pytest.raises(PolicyError, match="unknown task 'push_up_green'"):
        policy.infer(_obs(red=np.array([0.5, 0, 0.025, 0, 0, 0, 1.0])))
    policy.reset(CTX)
    with pytest.raises(
        PolicyError,
        match=r"push_left_red needs the pose of object 'red'; the observation has \['blue'\]",
    ):
        policy.infer(_obs(blue=np.array([0.5, 0, 0.025, 0, 0, 0, 1.0])))


def test_scripted_noise_spec_parses_and_refuses_bad_options() -> None:
    assert parse_spec("scripted:noise=0.010") == PolicySpec("scripted", "noise=0.01")
    assert str(parse_spec("scripted:noise=0.02,seed=3")) == "scripted:noise=0.02,seed=3"
    for bad, item in (
        ("scripted:noise=-1", "noise=-1"),
        ("scripted:noise=x", "noise=x"),
        ("scripted:sigma=0.1", "sigma=0.1"),
        ("scripted:seed=1.5", "seed=1.5"),
    ):
        with pytest.raises(InputError, match=rf"bad option '{item}'; expected scripted:noise=M"):
            parse_spec(bad)


def _noisy_chunks(policy: ScriptedPolicy, episodes: int) -> list[np.ndarray]:
    cube = np.array([0.55, 0.05, 0.025, 0, 0, 0, 1.0])
    out = []
    for _ in range(episodes):
        policy.reset(CTX)
        out.append(policy.infer(_obs(red_cube=cube))["actions"])
    return out


def test_scripted_noise_is_seeded_per_episode_and_only_moves_translations() -> None:
    def planner(request: PushPlanRequest) -> np.ndarray:
        chunk = np.zeros((request.chunk_size, 8))
        chunk[:, 6] = 1.0
        return chunk

    a = _noisy_chunks(ScriptedPolicy(planner, 8, noise_m=0.01, seed=1), 2)
    b = _noisy_chunks(ScriptedPolicy(planner, 8, noise_m=0.01, seed=1), 2)
    c = _noisy_chunks(ScriptedPolicy(planner, 8, noise_m=0.01, seed=2), 1)
    np.testing.assert_array_equal(a[0], b[0])  # same seed, same episode: same noise
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], a[1]) and not np.array_equal(a[0], c[0])
    np.testing.assert_array_equal(a[0][:, 3:], np.tile([0, 0, 0, 1.0, 0], (8, 1)))
    assert 0.003 < float(np.std(np.concatenate([x[:, :3] for x in a]))) < 0.02
    quiet = _noisy_chunks(ScriptedPolicy(planner, 8), 1)[0]
    np.testing.assert_array_equal(quiet[:, :3], 0.0)
    noisy = make_policy("scripted:noise=0.005,seed=4")
    assert noisy.metadata["noise_m"] == 0.005 and noisy.metadata["seed"] == 4


# --- against a real expert set --------------------------------------------------------------


@pytest.fixture(scope="module")
def expert_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from s2r_cli.config import Config
    from s2r_cli.experts.generate import GenerateRequest, generate_expert_set

    out = tmp_path_factory.mktemp("experts") / "set"
    generate_expert_set(GenerateRequest(out, Config(), "push_left_red,push_right_blue", 1, seed=5))
    return out


def _episode_obs(
    ep: ExpertEpisode, T_base_tcp: np.ndarray, gripper_width_m: float
) -> dict[str, object]:
    poses = {name: ep.init_object_poses[i] for i, name in enumerate(ep.object_names)}
    return protocol.make_observation(
        np.zeros((8, 8, 3), np.uint8),
        T_base_tcp,
        gripper_width_m,
        ep.init_q_rad,
        ep.instruction,
        object_poses=poses,
    )


@pytest.mark.slow
def test_expert_policy_serves_the_chunks_of_each_episode(expert_set: Path) -> None:
    from s2r_cli.experts.expert_set import load_expert_set

    episodes = load_expert_set(expert_set)
    policy = make_policy("expert", PolicyResources(expert_set=expert_set))
    assert policy.metadata["chunk_size"] == 8
    for eid in episodes.episode_ids:
        ep = episodes.load(eid, with_images=False)
        policy.reset(EpisodeContext(ep.task, ep.instruction, eid))
        got = np.stack(
            [policy.infer(_episode_obs(ep, ep.init_T_base_tcp, 0.08))["actions"] for _ in ep.chunks]
        )
        np.testing.assert_array_equal(got, ep.chunks)
    with pytest.raises(PolicyError, match="has no episode 99"):
        policy.reset(EpisodeContext("push_left_red", "push the red cube to the left", 99))
    other = "push_right_blue" if episodes.load(0).task == "push_left_red" else "push_left_red"
    with pytest.raises(PolicyError, match=f"the trial is '{other}'"):
        policy.reset(EpisodeContext(other, "x", 0))


@pytest.mark.slow
def test_scripted_policy_with_perfect_tracking_reproduces_the_expert(expert_set: Path) -> None:
    """Closed loop from the expert's target poses with the cubes unmoved = the open-loop expert."""
    from s2r_cli.experts.expert_set import load_expert_set

    episodes = load_expert_set(expert_set)
    policy = make_policy("scripted")
    for eid in episodes.episode_ids:
        ep = episodes.load(eid, with_images=False)
        policy.reset(EpisodeContext(ep.task, ep.instruction, eid))
        T_now = ep.init_T_base_tcp
        for t, expected in enumerate(ep.chunks):
            chunk = policy.infer(_episode_obs(ep, T_now, 0.08))["actions"]
            check_chunk(chunk)
            np.testing.assert_allclose(
                chunk, expected, atol=1e-9, err_msg=f"episode {eid} chunk {t}"
            )
            T_now = ep.target_T_base_tcp[(t + 1) * len(expected) - 1]
