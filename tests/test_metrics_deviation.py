import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from metrics_reference import point_to_polyline_enumerated, point_to_polyline_sampled

from s2r_cli.metrics import (
    MetricsError,
    directed_mean_deviation,
    project_onto_polyline,
    symmetric_mean_deviation,
)


def _walk(rng, n, d=3, scale=1.0):
    return rng.normal(size=(n, d)).cumsum(axis=0) * scale


@pytest.mark.parametrize("seed", range(15))
def test_matches_enumeration(seed):
    rng = np.random.default_rng(seed)
    d = int(rng.integers(1, 6))
    V = _walk(rng, int(rng.integers(1, 400)), d)
    if len(V) > 3:  # zero-length segments
        idx = rng.choice(len(V), size=len(V) // 4, replace=False)
        V = np.insert(V, idx, V[idx], axis=0)
    X = _walk(rng, int(rng.integers(1, 300)), d) + rng.normal(size=d) * 3
    ref_d, _ = point_to_polyline_enumerated(X, V)
    proj = project_onto_polyline(X, V)
    np.testing.assert_allclose(proj.distance, ref_d, rtol=1e-12, atol=1e-12)
    # the reported segment and parameter reproduce the reported distance
    j1 = np.minimum(proj.segment + 1, len(V) - 1)
    closest = V[proj.segment] + proj.t[:, None] * (V[j1] - V[proj.segment])
    np.testing.assert_allclose(
        np.linalg.norm(X - closest, axis=1), proj.distance, rtol=1e-9, atol=1e-12
    )
    assert directed_mean_deviation(X, V) == pytest.approx(ref_d.mean(), rel=1e-12)


finite = st.floats(-5, 5, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(1, 10), st.just(3)), elements=finite),
    arrays(np.float64, st.tuples(st.integers(1, 40), st.just(3)), elements=finite),
)
def test_property_matches_enumeration(X, V):
    ref_d, _ = point_to_polyline_enumerated(X, V)
    np.testing.assert_allclose(project_onto_polyline(X, V).distance, ref_d, rtol=1e-9, atol=1e-12)


def test_exact_against_dense_sampling_in_3d():
    rng = np.random.default_rng(11)
    V = _walk(rng, 12)
    X = _walk(rng, 30) + 1.0
    exact = project_onto_polyline(X, V).distance
    sampled = point_to_polyline_sampled(X, V)
    seglen = np.linalg.norm(np.diff(V, axis=0), axis=1).max()
    assert np.all(sampled >= exact - 1e-12)
    assert np.all(sampled <= exact + seglen / 2000 + 1e-12)


def test_not_vertex_distance():
    # a point over the middle of a long segment is close to it, far from both vertices
    V = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    assert directed_mean_deviation([[0.5, 0.01, 0.0]], V) == pytest.approx(0.01)


def test_zero_length_segments_and_one_point_reference():
    V = np.array([[0.0, 0, 0], [0.0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    proj = project_onto_polyline([[0.5, 0.2, 0.0], [-1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], V)
    np.testing.assert_allclose(proj.distance, [0.2, 1.0, 1.0])
    np.testing.assert_allclose(proj.progress, [0.5, 0.0, 1.0])
    one = project_onto_polyline([[3.0, 4.0, 0.0]], [[0.0, 0.0, 0.0]])
    assert one.distance[0] == pytest.approx(5.0)
    assert one.segment[0] == 0 and one.progress[0] == 0.0
    assert directed_mean_deviation(np.zeros((4, 3)), np.zeros((3, 3))) == 0.0


@pytest.mark.parametrize("d", [0.001, 0.02])
def test_shifted_path_has_mean_deviation_equal_to_shift(d):
    # a curve in the z = 0 plane shifted by d along z: every point is exactly d from its copy and
    # no closer to any other segment
    rng = np.random.default_rng(2)
    P = np.column_stack([_walk(rng, 200, 2, 0.01), np.zeros(200)])
    Q = P + np.array([0.0, 0.0, d])
    assert directed_mean_deviation(Q, P) == pytest.approx(d, rel=1e-12)
    assert directed_mean_deviation(P, Q) == pytest.approx(d, rel=1e-12)
    assert symmetric_mean_deviation(P, Q) == pytest.approx(d, rel=1e-12)


def test_directions_differ_and_symmetric_is_their_mean():
    ref = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    short = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]])  # stops half way
    assert directed_mean_deviation(short, ref) == 0.0
    back = directed_mean_deviation(ref, short)
    assert back == pytest.approx(0.25)
    assert symmetric_mean_deviation(short, ref) == pytest.approx(0.125)


def test_progress_along_straight_line():
    V = np.linspace([0.0, 0, 0], [2.0, 0, 0], 9)
    X = np.array([[0.0, 1, 0], [0.5, -1, 0], [1.9, 0, 1], [3.0, 0, 0]])
    np.testing.assert_allclose(project_onto_polyline(X, V).progress, [0.0, 0.25, 0.95, 1.0])


def test_dimension_mismatch_raises():
    with pytest.raises(MetricsError, match="dimension"):
        directed_mean_deviation(np.zeros((2, 3)), np.zeros((2, 2)))
    with pytest.raises(MetricsError, match="at least 1"):
        project_onto_polyline(np.zeros((0, 3)), np.zeros((2, 3)))


def test_point_segment_distance_matches_the_projection() -> None:
    from s2r_cli.metrics import point_segment_distance

    rng = np.random.default_rng(0)
    for _ in range(50):
        p, a, b = rng.normal(size=(3, 3))
        want = project_onto_polyline(p[None], np.stack([a, b])).distance[0]
        assert point_segment_distance(p, a, b) == pytest.approx(want, abs=1e-12)
    assert point_segment_distance([3.0, 4.0], [0.0, 0.0], [0.0, 0.0]) == pytest.approx(5.0)
    assert point_segment_distance([0.5, 1.0], [0.0, 0.0], [1.0, 0.0]) == pytest.approx(1.0)
    assert point_segment_distance([2.0, 0.0], [0.0, 0.0], [1.0, 0.0]) == pytest.approx(1.0)
