import numpy as np
import pytest

from s2r_cli.metrics import (
    MetricsError,
    arc_length,
    directed_mean_deviation,
    discrete_frechet,
    project_onto_polyline,
    resample_by_arc_length,
)


def test_straight_line_equal_steps_and_endpoints():
    P = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.1001, 0, 0], [0.301, 0, 0]])
    R = resample_by_arc_length(P, 0.002)
    steps = np.linalg.norm(np.diff(R, axis=0), axis=1)
    assert np.all(steps <= 0.002 + 1e-12)
    np.testing.assert_allclose(steps, steps[0], rtol=1e-9)
    np.testing.assert_array_equal(R[0], P[0])
    np.testing.assert_array_equal(R[-1], P[-1])
    assert len(R) == int(np.ceil(0.301 / 0.002)) + 1


def test_points_lie_on_the_polyline():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(40, 3)).cumsum(axis=0) * 0.01
    R = resample_by_arc_length(P, 0.002)
    assert project_onto_polyline(R, P).distance.max() < 1e-12
    assert arc_length(R)[-1] <= arc_length(P)[-1] + 1e-12  # chords never longer than the path
    # each corner is cut by a chord no longer than one spacing: at most one spacing lost per corner
    assert arc_length(P)[-1] - arc_length(R)[-1] <= (len(P) - 2) * 0.002


def test_repeated_points_and_degenerate_curves():
    P = np.array(
        [[0.0, 0, 0], [0.0, 0, 0], [0.01, 0, 0], [0.01, 0, 0], [0.01, 0, 0], [0.01, 0.01, 0]]
    )
    R = resample_by_arc_length(P, 0.002)
    assert len(R) == 11 and np.all(np.linalg.norm(np.diff(R, axis=0), axis=1) > 0)
    np.testing.assert_array_equal(resample_by_arc_length(np.ones((5, 3)), 0.002), np.ones((1, 3)))
    np.testing.assert_array_equal(resample_by_arc_length([[1.0, 2.0]], 0.002), [[1.0, 2.0]])
    # shorter than one spacing: the two endpoints
    np.testing.assert_allclose(resample_by_arc_length([[0.0], [0.001]], 0.002), [[0.0], [0.001]])


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_spacing_raises(bad):
    with pytest.raises(MetricsError, match="spacing"):
        resample_by_arc_length(np.zeros((3, 3)), bad)


def _path(t):
    """A push-like smooth 3-D path (metres) as a function of progress s in [0, 1]."""
    return np.column_stack([0.4 + 0.1 * np.sin(3 * t), 0.2 * t - 0.1, 0.3 * (1 - t) ** 2 + 0.02])


def _sampled(rate_hz, duration_s=6.0):
    # non-uniform speed (smoothstep velocity profile) and a 1 s pause in the middle, as a robot does
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    u = np.clip(
        np.where(t < 3.0, t / 3.0 * 0.5, np.where(t < 4.0, 0.5, 0.5 + (t - 4.0) / 2.0 * 0.5)), 0, 1
    )
    s = u * u * (3 - 2 * u)
    return _path(s)


def test_resampling_invariance_50_vs_500_hz():
    spacing = 0.002
    targets = _path(np.linspace(0.0, 1.0, 65)) + np.array(
        [0.0, 0.004, -0.003]
    )  # a sparse, shifted reference
    ref = resample_by_arc_length(targets, spacing)
    r50, r500 = (resample_by_arc_length(_sampled(hz), spacing) for hz in (50, 500))
    f50, f500 = discrete_frechet(ref, r50), discrete_frechet(ref, r500)
    d50, d500 = directed_mean_deviation(r50, targets), directed_mean_deviation(r500, targets)
    assert abs(f50 - f500) <= spacing
    assert abs(d50 - d500) <= spacing
    # without resampling the point mean depends on where the robot dwelt: different weights
    raw50, raw500 = (directed_mean_deviation(_sampled(hz), targets) for hz in (50, 500))
    assert raw50 == pytest.approx(raw500, abs=spacing)  # same dwell profile, so still close


def test_resampling_removes_sparse_curve_inflation():
    spacing = 0.002
    dense = _sampled(500)
    targets = _path(np.linspace(0.0, 1.0, 17))  # the same path, only 17 vertices
    raw = discrete_frechet(targets, dense)
    fixed = discrete_frechet(
        resample_by_arc_length(targets, spacing), resample_by_arc_length(dense, spacing)
    )
    longest = np.linalg.norm(np.diff(targets, axis=0), axis=1).max()
    assert raw > longest / 3  # inflated by a good part of a segment
    assert fixed < 2 * spacing  # chord error + one spacing
