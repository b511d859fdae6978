import math

import numpy as np
import pytest
from scipy import stats as sps

from s2r_cli import errors
from s2r_cli.metrics import MetricsError, bootstrap_distribution, mean_ci, wilson_interval


@pytest.mark.parametrize("n", [2, 3, 5, 20, 200])
@pytest.mark.parametrize("confidence", [0.9, 0.95, 0.99])
def test_t_interval_matches_scipy(n, confidence):
    x = np.random.default_rng(n).normal(1.0, 0.3, size=n)
    ci = mean_ci(x, confidence)
    lo, hi = sps.t.interval(confidence, n - 1, loc=x.mean(), scale=sps.sem(x))
    assert ci.n == n and ci.mean == pytest.approx(x.mean())
    assert ci.low == pytest.approx(lo, rel=1e-12) and ci.high == pytest.approx(hi, rel=1e-12)
    assert ci.half_width == pytest.approx((hi - lo) / 2, rel=1e-12)


def test_n0_and_n1_are_explicit_not_nan():
    empty = mean_ci([])
    assert empty.n == 0 and empty.mean is None and empty.half_width is None
    assert empty.format() == "no samples"
    one = mean_ci([0.0123])
    assert one.n == 1 and one.mean == 0.0123 and one.half_width is None and one.low is None
    assert one.format(100) == "1.23 (n=1)"
    assert mean_ci([2.0, 2.0]).half_width == 0.0


def test_format_and_scale():
    ci = mean_ci([0.0277, 0.0280, 0.0274, 0.0279])
    assert ci.format(100) == f"{100 * ci.mean:.2f} ± {100 * ci.half_width:.2f}"
    cm = ci.scaled(100)
    assert cm.mean == pytest.approx(100 * ci.mean) and cm.low == pytest.approx(100 * ci.low)


def test_metrics_error_is_one_of_the_errors():
    assert MetricsError is errors.MetricsError and issubclass(MetricsError, errors.S2RError)


def test_nan_refused():
    with pytest.raises(MetricsError, match="NaN"):
        mean_ci([1.0, float("nan")])
    with pytest.raises(MetricsError, match="missing"):
        mean_ci([1.0, None])
    with pytest.raises(MetricsError, match="confidence"):
        mean_ci([1.0, 2.0], 1.5)


@pytest.mark.parametrize(("k", "n"), [(0, 5), (1, 5), (3, 5), (5, 5), (6, 20), (200, 200), (1, 1)])
def test_wilson_bounds_solve_the_score_equation(k, n):
    z = sps.norm.ppf(0.975)
    p = wilson_interval(k, n)
    assert p.rate == pytest.approx(k / n)
    assert 0.0 <= p.low <= p.rate <= p.high <= 1.0
    for bound in (p.low, p.high):
        # Wilson's bounds are the roots of (p_hat - p)^2 = z^2 p (1 - p) / n
        if bound in (0.0, 1.0) and k in (0, n):
            continue
        assert (k / n - bound) ** 2 == pytest.approx(
            z * z * bound * (1 - bound) / n, rel=1e-9, abs=1e-15
        )


def test_wilson_known_value_and_edges():
    p = wilson_interval(200, 200)
    z = sps.norm.ppf(0.975)
    assert p.high == 1.0 and p.low == pytest.approx(200 / (200 + z * z), rel=1e-12)
    assert p.format() == f"100% [{100 * p.low:.0f}–100%] (200/200)"
    empty = wilson_interval(0, 0)
    assert empty.rate is None and empty.format() == "no episodes"
    assert math.isclose(wilson_interval(6, 20).rate, 0.3)


@pytest.mark.parametrize(("k", "n"), [(-1, 3), (4, 3), (1.5, 3), (True, 3)])
def test_wilson_bad_counts(k, n):
    with pytest.raises(MetricsError, match="integers"):
        wilson_interval(k, n)


def test_bootstrap_distribution_is_seeded_and_matches_a_hand_resample():
    x = np.array([0.0, 1.0, 1.0, 0.0, 1.0])

    def mean(s, axis=-1):
        return np.mean(s, axis=axis)

    d1 = bootstrap_distribution(
        [x], mean, n_resamples=500, rng=np.random.default_rng(3), paired=False
    )
    d2 = bootstrap_distribution(
        [x], mean, n_resamples=500, rng=np.random.default_rng(3), paired=False
    )
    assert d1.shape == (500,) and np.array_equal(d1, d2)
    # every resampled mean is one of k/5, and their average is near the sample mean
    assert set(np.round(d1 * 5).astype(int)) <= set(range(6))
    assert abs(float(d1.mean()) - 0.6) < 0.05


def test_bootstrap_distribution_single_observation_and_paired():
    def diff(a, b, axis=-1):
        return np.mean(b, axis=axis) - np.mean(a, axis=axis)

    one = bootstrap_distribution(
        [np.array([2.0]), np.array([5.0])],
        diff,
        n_resamples=50,
        rng=np.random.default_rng(0),
        paired=True,
    )
    assert np.all(one == 3.0)  # one episode: every resample is that episode
    a = np.arange(10.0)
    paired = bootstrap_distribution(
        [a, a + 1.0], diff, n_resamples=200, rng=np.random.default_rng(0), paired=True
    )
    assert np.allclose(paired, 1.0)  # the same episodes drawn for both: the shift exactly
    with pytest.raises(MetricsError, match="at least one observation"):
        bootstrap_distribution(
            [np.array([])], diff, n_resamples=5, rng=np.random.default_rng(0), paired=False
        )
