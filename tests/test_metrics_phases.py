import numpy as np
import pytest

from s2r_cli.metrics import PHASES, MetricsError, Phase, split_by_z


def test_split_reach_contact_retract():
    z = np.array([0.4, 0.2, 0.05, 0.02, 0.02, 0.05, 0.3])
    P = np.column_stack([np.arange(7.0), np.zeros(7), z])
    s = split_by_z(P, 0.05)
    np.testing.assert_array_equal(s.reaching, [1, 1, 0, 0, 0, 0, 1])  # at the threshold = contact
    assert s.count("contact") == 4 and s.count(Phase.FULL) == 7
    assert s.runs("reaching") == [(0, 2), (6, 7)]
    np.testing.assert_array_equal(s.select(P, "contact")[:, 0], [2, 3, 4, 5])
    assert [p.value for p in PHASES] == ["reaching", "contact", "full"]


def test_empty_phase_is_none_not_nan():
    P = np.column_stack([np.zeros(3), np.zeros(3), [0.3, 0.4, 0.5]])
    s = split_by_z(P, 0.05)
    assert s.is_empty("contact") and s.select(P, "contact") is None
    assert s.runs("contact") == []
    assert not s.is_empty("full")


def test_bad_input():
    P = np.zeros((3, 3))
    with pytest.raises(MetricsError, match="unknown phase 'grasp'"):
        split_by_z(P, 0.05).mask("grasp")
    with pytest.raises(MetricsError, match="finite"):
        split_by_z(P, float("nan"))
    with pytest.raises(MetricsError, match="axis"):
        split_by_z(np.zeros((3, 2)), 0.05)
    with pytest.raises(MetricsError, match="has 2 points"):
        split_by_z(P, 0.05).select(P[:2], "full")
