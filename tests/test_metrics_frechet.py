import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from metrics_reference import frechet_full_table

from s2r_cli.errors import S2RError
from s2r_cli.metrics import MetricsError, discrete_frechet


def _curve(rng, n, d=3, repeat=False):
    P = rng.normal(size=(n, d)).cumsum(axis=0)
    if repeat and n > 2:
        idx = rng.choice(n, size=max(1, n // 3), replace=False)
        P = np.insert(P, idx, P[idx], axis=0)  # repeated consecutive points
    return P


@pytest.mark.parametrize("seed", range(20))
def test_matches_full_table_on_random_curves(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(1, 40, size=2)
    d = int(rng.integers(1, 6))
    P = _curve(rng, int(n), d, repeat=bool(seed % 2))
    Q = _curve(rng, int(m), d, repeat=bool(seed % 3 == 0))
    ref = frechet_full_table(P, Q)
    assert discrete_frechet(P, Q) == pytest.approx(ref, rel=1e-12, abs=1e-12)
    assert discrete_frechet(Q, P) == pytest.approx(ref, rel=1e-12, abs=1e-12)


finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=finite),
    arrays(np.float64, st.tuples(st.integers(1, 12), st.just(3)), elements=finite),
)
def test_property_matches_full_table(P, Q):
    # hypothesis shrinks towards repeated / identical points, which is what we want to exercise
    assert discrete_frechet(P, Q) == pytest.approx(frechet_full_table(P, Q), rel=1e-12, abs=1e-12)


def test_one_point_curves():
    rng = np.random.default_rng(1)
    Q = rng.normal(size=(25, 3))
    p = rng.normal(size=(1, 3))
    expected = np.linalg.norm(Q - p, axis=1).max()
    assert discrete_frechet(p, Q) == pytest.approx(expected, rel=1e-14)
    assert discrete_frechet(Q, p) == pytest.approx(expected, rel=1e-14)
    assert discrete_frechet(p, p) == 0.0
    assert discrete_frechet(p, p + np.array([0.0, 3.0, 4.0])) == pytest.approx(5.0)


@pytest.mark.parametrize("d", [0.001, 0.01, 0.25])
def test_shifted_path_has_frechet_equal_to_shift(d):
    rng = np.random.default_rng(7)
    P = _curve(rng, 300) * 0.01
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    assert discrete_frechet(P, P + d * u) == pytest.approx(d, rel=1e-12)


def test_identity_and_endpoint_lower_bound():
    rng = np.random.default_rng(3)
    P, Q = _curve(rng, 80), _curve(rng, 55)
    assert discrete_frechet(P, P) == 0.0
    f = discrete_frechet(P, Q)
    assert f >= np.linalg.norm(P[0] - Q[0]) - 1e-12
    assert f >= np.linalg.norm(P[-1] - Q[-1]) - 1e-12


def test_triangle_inequality():
    rng = np.random.default_rng(4)
    for _ in range(20):
        A, B, C = (_curve(rng, int(rng.integers(1, 30))) for _ in range(3))
        assert discrete_frechet(A, C) <= discrete_frechet(A, B) + discrete_frechet(B, C) + 1e-9


def test_long_unequal_curves_do_not_recurse():
    # frechetdist dies past ~500 points; a one-row loop has no recursion and O(min(n, m)) memory
    rng = np.random.default_rng(5)
    P, Q = _curve(rng, 3000), _curve(rng, 700)
    f = discrete_frechet(P, Q)
    assert np.isfinite(f) and f > 0


@pytest.mark.parametrize(
    ("P", "Q", "match"),
    [
        (np.zeros((0, 3)), np.zeros((2, 3)), "at least 1 point"),
        (np.zeros((2, 3)), np.zeros((2, 2)), "dimension"),
        (np.zeros(3), np.zeros((2, 3)), "shape"),
        (np.array([[0.0, np.nan, 0.0]]), np.zeros((2, 3)), "not finite"),
        ([["a", "b"]], np.zeros((2, 2)), "numeric"),
    ],
)
def test_bad_input_raises_one_line_s2r_error(P, Q, match):
    with pytest.raises(MetricsError, match=match) as exc:
        discrete_frechet(P, Q)
    assert isinstance(exc.value, S2RError)
    assert "\n" not in str(exc.value)


def test_diagonal_step_is_allowed():
    # without the diagonal move the coupling would have to visit (0, 1) or (1, 0) at sqrt(2)
    P = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert discrete_frechet(P, P.copy()) == 0.0
    assert discrete_frechet(P, P + np.array([0.1, 0.0])) == pytest.approx(0.1)
