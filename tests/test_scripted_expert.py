"""The scripted pushing expert (s2r_cli.experts.scripted.ScriptedPusher): the planned episode."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2r_cli.config import Config, ExpertConfig
from s2r_cli.experts.scripted import FINGER_HALF_M, SCHEDULE, ScriptedPusher, segment_counts
from s2r_cli.geometry.chunks import chain_open_loop
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.tasks import ALL_TASKS, Task, sample_scene

CFG = Config()
#: The expert's start pose: the FR3 ready configuration (TCP pointing down).
START = FR3Kinematics(CFG.robot.tcp_offset_m, CFG.robot.tcp_yaw_rad).fk(
    np.array(CFG.robot.ready_q_rad)
)


def _pusher(m: int = CFG.expert.m_chunks, k: int = CFG.expert.k_actions) -> ScriptedPusher:
    expert = CFG.expert.model_copy(update={"m_chunks": m, "k_actions": k})
    return ScriptedPusher(expert, CFG.tasks, CFG.scene)


def _cube(task: Task, seed: int = 0) -> np.ndarray:
    return sample_scene(task, np.random.default_rng(seed), CFG.tasks, CFG.scene)[task.color][:3]


def _segment_ends(n_actions: int) -> dict[str, int]:
    """Index of the last action of each segment."""
    ends, i = {}, -1
    for (name, _, _), n in zip(SCHEDULE, segment_counts(n_actions), strict=True):
        i += n
        ends[name] = i
    return ends


mk_st = st.tuples(st.integers(1, 12), st.integers(1, 12)).filter(lambda mk: mk[0] * mk[1] >= 5)


@settings(max_examples=60, deadline=None)
@given(mk=mk_st, task=st.sampled_from(ALL_TASKS), seed=st.integers(0, 1000))
def test_episode_has_m_by_k_actions_with_unit_quaternions(
    mk: tuple[int, int], task: Task, seed: int
) -> None:
    m, k = mk
    chunks = _pusher(m, k).plan_episode(task, _cube(task, seed), START)
    assert chunks.shape == (m, k, 8)
    assert np.all(np.isfinite(chunks))
    np.testing.assert_allclose(np.linalg.norm(chunks[..., 3:7], axis=-1), 1.0, atol=1e-9)
    assert set(np.unique(chunks[..., 7]).tolist()) <= {0.0, 1.0}
    counts = segment_counts(m * k)
    assert sum(counts) == m * k and min(counts) >= 1


@pytest.mark.parametrize("task", ALL_TASKS, ids=lambda t: t.name)
def test_push_path_reaches_behind_descends_pushes_and_retracts(task: Task) -> None:
    ex, tasks, scene = CFG.expert, CFG.tasks, CFG.scene
    cube = _cube(task, 7)
    pusher = _pusher()
    path = chain_open_loop(START, pusher.plan_episode(task, cube, START))
    pos, grip = path.T_base_tcp[:, :3], path.gripper
    ends = _segment_ends(pusher.n_actions)
    d = task.direction_vec
    side = np.array([-d[1], d[0], 0.0])
    behind_xy = cube[:2] - d[:2] * ex.standoff_m

    # reach: above a point behind the cube, at approach height, fingers open
    np.testing.assert_allclose(pos[ends["reach"]], [*behind_xy, ex.approach_z_m], atol=1e-9)
    assert np.all(grip[: ends["descend"] + 1] == 0.0)
    # descend: straight down to pushing height, below the cube top
    np.testing.assert_allclose(pos[ends["descend"]], [*behind_xy, ex.push_z_m], atol=1e-9)
    assert ex.push_z_m < scene.cube_size_m
    # close: still, fingers closed from here on
    np.testing.assert_allclose(pos[ends["close"]], pos[ends["descend"]], atol=1e-9)
    assert np.all(grip[ends["descend"] + 1 :] == 1.0)
    # push: at pushing height, along the task direction only, through the cube
    push = pos[ends["close"] : ends["push"] + 1]
    np.testing.assert_allclose(push[:, 2], ex.push_z_m, atol=1e-9)
    np.testing.assert_allclose((push - push[0]) @ side, 0.0, atol=1e-9)
    steps = np.diff(push @ d)
    assert np.all(steps > 0)  # monotone in the task direction
    # the closed fingers' front ends where the cube's back face is after the configured push
    finger_front = pos[ends["push"]] + d * FINGER_HALF_M
    back_face_after = cube + d * (tasks.push_distance_m - scene.cube_size_m / 2)
    np.testing.assert_allclose(finger_front[:2], back_face_after[:2], atol=1e-9)
    assert (pos[ends["push"]] - pos[ends["close"]]) @ d == pytest.approx(
        tasks.push_distance_m + ex.standoff_m - scene.cube_size_m / 2 - FINGER_HALF_M
    )
    # retract: straight up to retract height
    np.testing.assert_allclose(pos[-1], [*pos[ends["push"]][:2], ex.retract_z_m], atol=1e-9)
    assert ends["retract"] == len(pos) - 1


def test_orientation_is_the_start_orientation_throughout() -> None:
    task = ALL_TASKS[1]
    path = chain_open_loop(START, _pusher().plan_episode(task, _cube(task), START))
    dots = np.abs(path.T_base_tcp[:, 3:] @ START[3:])
    np.testing.assert_allclose(dots, 1.0, atol=1e-9)


def test_push_length_follows_the_config() -> None:
    task = ALL_TASKS[0]
    cube = _cube(task)
    longer = ScriptedPusher(
        CFG.expert, CFG.tasks.model_copy(update={"push_distance_m": 0.15}), CFG.scene
    )
    a = chain_open_loop(START, _pusher().plan_episode(task, cube, START)).T_base_tcp
    b = chain_open_loop(START, longer.plan_episode(task, cube, START)).T_base_tcp
    ends = _segment_ends(CFG.expert.m_chunks * CFG.expert.k_actions)
    extra = (b[ends["push"], :3] - a[ends["push"], :3]) @ task.direction_vec
    assert extra == pytest.approx(0.15 - CFG.tasks.push_distance_m)


def test_plan_is_deterministic() -> None:
    task = ALL_TASKS[2]
    cube = _cube(task, 3)
    one = _pusher().plan_episode(task, cube, START)
    two = _pusher().plan_episode(task, cube, START)
    again = ScriptedPusher(ExpertConfig(), CFG.tasks, CFG.scene).plan_episode(task, cube, START)
    np.testing.assert_array_equal(one, two)
    np.testing.assert_array_equal(one, again)


def test_closed_loop_chunks_rejoin_the_open_loop_plan() -> None:
    """next_chunk from the pose the plan reached gives that plan's next chunk (same schedule)."""
    task = ALL_TASKS[3]
    cube = _cube(task, 5)
    pusher = _pusher()
    plan = pusher.plan_episode(task, cube, START)
    poses = chain_open_loop(START, plan).T_base_tcp
    k = CFG.expert.k_actions
    for t in range(CFG.expert.m_chunks):
        now = START if t == 0 else poses[t * k - 1]
        np.testing.assert_allclose(pusher.next_chunk(task, cube, now, t), plan[t], atol=1e-9)


def test_too_short_an_episode_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 5 actions"):
        segment_counts(4)
