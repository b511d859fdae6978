"""The push tasks' rules (s2r_cli.tasks): feasible sampled scenes and the success verdict."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2r_cli.config import Config
from s2r_cli.tasks import ALL_TASKS, Task, judge_success, sample_scene

CFG = Config()
TASKS, SCENE, SAFETY = CFG.tasks, CFG.scene, CFG.safety
EPS = 1e-4  # margin around the thresholds (float sums of poses)

task_st = st.sampled_from(ALL_TASKS)
seed_st = st.integers(0, 2**32 - 1)


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Independent of the module's helper: sample the segment finely."""
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    return float(np.min(np.linalg.norm(a + s * (b - a) - p, axis=1)))


def _scene(task: Task, seed: int) -> dict[str, np.ndarray]:
    return sample_scene(task, np.random.default_rng(seed), TASKS, SCENE)


def _moved(pose: np.ndarray, dxyz: np.ndarray) -> np.ndarray:
    out = pose.copy()
    out[:3] += dxyz
    return out


def _lateral(task: Task) -> np.ndarray:
    """The horizontal unit vector perpendicular to the task direction."""
    d = task.direction_vec
    return np.array([-d[1], d[0], 0.0])


# --- sample_scene ----------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(task=task_st, seed=seed_st)
def test_sampled_scene_is_feasible(task: Task, seed: int) -> None:
    scene = _scene(task, seed)
    assert set(scene) == {task.color, task.other_color}
    (x0, x1), (y0, y1) = TASKS.region_x_m, TASKS.region_y_m
    lo, hi = np.array(SAFETY.workspace_min_m), np.array(SAFETY.workspace_max_m)
    for pose in scene.values():
        assert pose.shape == (7,)
        assert x0 <= pose[0] <= x1 and y0 <= pose[1] <= y1
        assert SCENE.table_x_m[0] <= pose[0] <= SCENE.table_x_m[1]
        assert SCENE.table_y_m[0] <= pose[1] <= SCENE.table_y_m[1]
        assert np.all(lo[:2] <= pose[:2]) and np.all(pose[:2] <= hi[:2])
        assert pose[2] == pytest.approx(SCENE.cube_size_m / 2)  # resting on the table
        np.testing.assert_allclose(pose[3:], [0.0, 0.0, 0.0, 1.0])
    target, other = scene[task.color], scene[task.other_color]
    d = task.direction_vec
    # the pushed cube ends inside the region
    end = target[:3] + d * TASKS.push_distance_m
    assert x0 <= end[0] <= x1 and y0 - 1e-12 <= end[1] <= y1 + 1e-12
    # the other cube is clear of the push corridor (behind the cube through its end)
    a = target[:2] - d[:2] * 0.08
    b = target[:2] + d[:2] * (TASKS.push_distance_m + 0.03)
    assert _segment_distance(other[:2], a, b) >= TASKS.min_clearance_m - 1e-6
    assert np.linalg.norm(other[:2] - target[:2]) > SCENE.cube_size_m


@settings(max_examples=25, deadline=None)
@given(task=task_st, seed=seed_st)
def test_sample_scene_is_deterministic_per_seed(task: Task, seed: int) -> None:
    one, two = _scene(task, seed), _scene(task, seed)
    assert one.keys() == two.keys()
    for name in one:
        np.testing.assert_array_equal(one[name], two[name])


def test_sample_scene_varies_with_the_seed() -> None:
    task = ALL_TASKS[0]
    firsts = {tuple(_scene(task, s)[task.color][:2]) for s in range(10)}
    assert len(firsts) == 10


# --- judge_success ---------------------------------------------------------------------------


def _one_line(reason: str) -> None:
    assert reason and "\n" not in reason


@settings(max_examples=150, deadline=None)
@given(
    task=task_st,
    seed=seed_st,
    along=st.floats(TASKS.success_distance_m + EPS, 0.2),
    lateral=st.floats(-(TASKS.max_lateral_drift_m - EPS), TASKS.max_lateral_drift_m - EPS),
    other_shift=st.floats(0.0, TASKS.other_cube_max_motion_m - EPS),
)
def test_pushed_far_enough_the_right_way_is_a_success(
    task: Task, seed: int, along: float, lateral: float, other_shift: float
) -> None:
    initial = _scene(task, seed)
    final = dict(initial)
    final[task.color] = _moved(
        initial[task.color], along * task.direction_vec + lateral * _lateral(task)
    )
    final[task.other_color] = _moved(initial[task.other_color], np.array([other_shift, 0.0, 0.0]))
    verdict = judge_success(task, initial, final, TASKS, SCENE)
    assert verdict.success, verdict.reason
    assert verdict.displacement_m == pytest.approx(along)
    _one_line(verdict.reason)
    assert task.color in verdict.reason and task.direction in verdict.reason


@settings(max_examples=150, deadline=None)
@given(task=task_st, seed=seed_st, along=st.floats(-0.2, TASKS.success_distance_m - EPS))
def test_pushed_the_wrong_way_or_not_far_enough_fails(task: Task, seed: int, along: float) -> None:
    initial = _scene(task, seed)
    final = {**initial, task.color: _moved(initial[task.color], along * task.direction_vec)}
    verdict = judge_success(task, initial, final, TASKS, SCENE)
    assert not verdict.success
    assert verdict.displacement_m == pytest.approx(along)
    _one_line(verdict.reason)
    assert task.color in verdict.reason and task.direction in verdict.reason
    assert f"{TASKS.success_distance_m * 100:.1f} cm" in verdict.reason  # what it needed


@pytest.mark.parametrize("task", ALL_TASKS, ids=lambda t: t.name)
def test_pushing_the_opposite_direction_by_the_full_distance_fails(task: Task) -> None:
    initial = _scene(task, 0)
    back = -TASKS.push_distance_m * task.direction_vec
    final = {**initial, task.color: _moved(initial[task.color], back)}
    verdict = judge_success(task, initial, final, TASKS, SCENE)
    assert not verdict.success and verdict.displacement_m < 0


@settings(max_examples=80, deadline=None)
@given(
    task=task_st,
    seed=seed_st,
    lateral=st.floats(TASKS.max_lateral_drift_m + EPS, 0.2),
    sign=st.sampled_from([-1.0, 1.0]),
)
def test_sideways_drift_fails(task: Task, seed: int, lateral: float, sign: float) -> None:
    initial = _scene(task, seed)
    move = TASKS.push_distance_m * task.direction_vec + sign * lateral * _lateral(task)
    final = {**initial, task.color: _moved(initial[task.color], move)}
    verdict = judge_success(task, initial, final, TASKS, SCENE)
    assert not verdict.success
    _one_line(verdict.reason)
    assert task.color in verdict.reason and "sideways" in verdict.reason


@settings(max_examples=100, deadline=None)
@given(
    task=task_st,
    seed=seed_st,
    shift=st.floats(TASKS.other_cube_max_motion_m + EPS, 0.3),
    angle=st.floats(0.0, 2 * np.pi),
)
def test_disturbing_the_other_cube_fails(task: Task, seed: int, shift: float, angle: float) -> None:
    initial = _scene(task, seed)
    final = {
        task.color: _moved(initial[task.color], TASKS.push_distance_m * task.direction_vec),
        task.other_color: _moved(
            initial[task.other_color], shift * np.array([np.cos(angle), np.sin(angle), 0.0])
        ),
    }
    verdict = judge_success(task, initial, final, TASKS, SCENE)
    assert not verdict.success
    _one_line(verdict.reason)
    assert task.other_color in verdict.reason and "disturbed" in verdict.reason


@pytest.mark.parametrize("task", ALL_TASKS, ids=lambda t: t.name)
@pytest.mark.parametrize(
    "where",
    ["beyond +x", "behind -x", "past the direction edge", "fallen below the top"],
)
def test_a_cube_off_the_table_fails(task: Task, where: str) -> None:
    initial = _scene(task, 1)
    final_pose = initial[task.color].copy()
    (tx0, tx1), (ty0, ty1) = SCENE.table_x_m, SCENE.table_y_m
    if where == "beyond +x":
        final_pose[0] = tx1 + 0.05
    elif where == "behind -x":
        final_pose[0] = tx0 - 0.05
    elif where == "past the direction edge":
        # far along the commanded direction: a push "success" by distance, but off the edge
        final_pose[1] = (ty1 if task.direction_vec[1] > 0 else ty0) + 0.1 * task.direction_vec[1]
    else:
        final_pose[2] = -0.3
    final = {**initial, task.color: final_pose}
    verdict = judge_success(task, initial, final, TASKS, SCENE)
    assert not verdict.success
    _one_line(verdict.reason)
    assert task.color in verdict.reason and "left the table" in verdict.reason


def test_success_threshold_follows_the_config() -> None:
    """The rule reads tasks.success_distance_m (not a constant): a 5 cm push passes at 4 cm."""
    task = ALL_TASKS[0]
    initial = _scene(task, 3)
    final = {**initial, task.color: _moved(initial[task.color], 0.05 * task.direction_vec)}
    strict = judge_success(task, initial, final, TASKS, SCENE)
    lenient_cfg = TASKS.model_copy(update={"success_distance_m": 0.04})
    lenient = judge_success(task, initial, final, lenient_cfg, SCENE)
    assert not strict.success and lenient.success


@pytest.mark.parametrize("task", ALL_TASKS, ids=lambda t: t.name)
def test_pushing_the_wrong_cube_is_named_in_the_reason(task: Task) -> None:
    initial = _scene(task, 2)
    shove = TASKS.push_distance_m * task.direction_vec
    final = {**initial, task.other_color: _moved(initial[task.other_color], shove)}
    verdict = judge_success(task, initial, final, TASKS, SCENE)
    assert not verdict.success
    _one_line(verdict.reason)
    expected = f"; the {task.other_color} cube moved {TASKS.push_distance_m * 100:.1f} cm instead"
    assert verdict.reason.endswith(expected)
    untouched = judge_success(task, initial, dict(initial), TASKS, SCENE)
    assert "instead" not in untouched.reason  # missing both cubes says nothing more
