"""Property tests of the pose math and the chunk rules."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from s2r_cli.errors import PoseError
from s2r_cli.geometry import pose as P
from s2r_cli.geometry.chunks import actions_from_path, chain_open_loop, chunk2traj

seeds = st.integers(0, 2**32 - 1)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.uniform(-1, 1, 3), P.normalize_quat(rng.normal(size=4))])


def same_pose(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return bool(
        np.allclose(a[..., :3], b[..., :3], atol=tol)
        and np.all(P.quat_angle(a[..., 3:], b[..., 3:]) < 1e-6)
    )


@given(seeds)
def test_quat_mul_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    q1, q2 = P.normalize_quat(rng.normal(size=4)), P.normalize_quat(rng.normal(size=4))
    ref = (Rotation.from_quat(q1) * Rotation.from_quat(q2)).as_quat()
    assert P.quat_angle(P.quat_mul(q1, q2), ref) < 1e-6
    v = rng.normal(size=3)
    assert np.allclose(P.quat_rotate(q1, v), Rotation.from_quat(q1).apply(v))
    assert np.allclose(P.quat_to_matrix(q1), Rotation.from_quat(q1).as_matrix())
    assert P.quat_angle(P.matrix_to_quat(Rotation.from_quat(q1).as_matrix()), q1) < 1e-6


@given(seeds)
def test_compose_inverse_is_identity(seed):
    rng = np.random.default_rng(seed)
    T = random_pose(rng)
    ident = P.compose(T, P.inverse(T))
    assert same_pose(ident, np.array([0, 0, 0, 0, 0, 0, 1.0]))


@given(seeds)
def test_delta_then_apply_gives_target(seed):
    rng = np.random.default_rng(seed)
    a, b = random_pose(rng), random_pose(rng)
    assert same_pose(P.apply_delta(a, P.delta(a, b)), b)


@given(seeds, st.floats(0.002, 0.05))
def test_interpolate_respects_step_and_ends_on_target(seed, step_m):
    rng = np.random.default_rng(seed)
    a, b = random_pose(rng), random_pose(rng)
    path = P.interpolate(a, b, step_m, 0.1)
    full = np.vstack([a[None], path])
    assert np.all(np.linalg.norm(np.diff(full[:, :3], axis=0), axis=1) <= step_m + 1e-9)
    assert np.all(P.quat_angle(full[1:, 3:], full[:-1, 3:]) <= 0.1 + 1e-6)
    assert same_pose(path[-1], b)


def test_slerp_midpoint_is_half_angle():
    q0 = np.array([0, 0, 0, 1.0])
    q1 = P.quat_from_axis_angle([0, 0, 1], np.pi / 2)
    mid = P.slerp(q0, q1, 0.5)
    assert np.isclose(P.quat_angle(q0, mid), np.pi / 4)


@given(seeds, st.integers(1, 12))
def test_deltas_from_path_reproduce_path(seed, n):
    rng = np.random.default_rng(seed)
    start = random_pose(rng)
    path = np.stack([random_pose(rng) for _ in range(n)])
    grip = rng.integers(0, 2, n).astype(float)
    actions = actions_from_path(start, path, grip)
    out = chunk2traj(start, actions)
    assert same_pose(out.T_base_tcp, path)
    assert np.array_equal(out.gripper, grip)


@settings(max_examples=30)
@given(seeds, st.integers(1, 5), st.integers(1, 6))
def test_chaining_m_chunks_equals_one_long_chunk(seed, m, k):
    rng = np.random.default_rng(seed)
    start = random_pose(rng)
    path = np.stack([random_pose(rng) for _ in range(m * k)])
    actions = actions_from_path(start, path, np.zeros(m * k))
    chained = chain_open_loop(start, actions.reshape(m, k, 8))
    long = chunk2traj(start, actions)
    assert np.allclose(chained.T_base_tcp, long.T_base_tcp)


@pytest.mark.parametrize(
    "bad",
    [
        [0, 0, 0, np.nan, 0, 0, 1],
        [0, 0, np.inf, 0, 0, 0, 1],
        [0, 0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, 0, 2.0],
    ],
)
def test_bad_poses_are_refused(bad):
    with pytest.raises(PoseError):
        P.check_pose(np.array(bad, dtype=float))


def test_chunk_with_nan_or_bad_gripper_is_refused():
    start = np.array([0.3, 0, 0.5, 1, 0, 0, 0.0])
    chunk = np.tile([0.01, 0, 0, 0, 0, 0, 1, 0], (4, 1)).astype(float)
    chunk[2, 1] = np.nan
    with pytest.raises(PoseError, match="action 2 field dy"):
        chunk2traj(start, chunk)
    chunk[2, 1] = 0.0
    chunk[1, 7] = 0.5
    with pytest.raises(PoseError, match="gripper"):
        chunk2traj(start, chunk)
    chunk[1, 7] = 0.0
    chunk[0, 3:7] = [0, 0, 0, 1.2]
    with pytest.raises(PoseError, match="not a unit quaternion"):
        chunk2traj(start, chunk)
