"""The lab's real-time bookkeeping (pure: no server), and gap-report's use of the figures."""

from __future__ import annotations

import pytest

from s2r_cli.backends.realtime import TICK_S, RealtimeBound, RealtimeFigures, RealtimeMeter
from s2r_cli.errors import BackendError
from s2r_cli.recorded.rule import realtime_problem
from s2r_cli.storage.session import EpisodeEntry


def run(meter: RealtimeMeter, n: int, dt_wall_s: float, *, motion=True, new_command=True, t0=0.0):
    """``n`` ticks, each starting ``dt_wall_s`` after the previous."""
    out = None
    for i in range(n):
        t = t0 + i * dt_wall_s
        v = meter.tick(t, motion, new_command(i) if callable(new_command) else new_command)
        out = out or v  # the first violation; every tick still counts
    return out, t0 + n * dt_wall_s


def test_real_time_loop_has_no_violation_and_ratio_one():
    m = RealtimeMeter(RealtimeBound(window_ticks=100))
    violation, _ = run(m, 1000, TICK_S)
    f = m.figures()
    assert violation is None and f.violation is None
    assert f.ticks == 1000 and f.min_window_sim_wall == pytest.approx(1.0)
    assert f.sim_wall == pytest.approx(1000 / 999)  # wall runs from the first tick to the last
    assert f.late_ticks == 0 and f.motion_ticks == 1000 and f.missed_commands == 0


def test_slow_window_during_motion_is_a_violation_naming_the_ratio():
    m = RealtimeMeter(RealtimeBound(window_ticks=100, min_sim_wall=0.9))
    _, t = run(m, 200, TICK_S)
    violation, _ = run(m, 200, 1.25e-3, t0=t)  # sim/wall 0.8
    assert violation is not None
    assert "the lab lost real time: sim/wall 0." in violation
    assert "over 100 ms (bound 0.9)" in violation
    assert m.figures().min_window_sim_wall == pytest.approx(0.8, abs=0.01)


def test_slow_window_outside_motion_is_recorded_not_a_violation():
    m = RealtimeMeter(RealtimeBound(window_ticks=100, min_sim_wall=0.9))
    violation, _ = run(m, 300, 1.5e-3, motion=False)
    f = m.figures()
    assert violation is None and f.violation is None
    assert f.min_window_sim_wall == pytest.approx(2 / 3, abs=0.01)
    # and gap-report excludes such an episode all the same, saying why
    entry = EpisodeEntry(
        episode_id=0,
        task="push_left_red",
        instruction="push",
        bag="bags/x",
        status="success",
        realtime=f.to_json(),
    )
    problem = realtime_problem(entry, 0.9)
    assert problem is not None and "below real time (sim/wall 0.67" in problem


def test_stalls_in_one_window():
    b = RealtimeBound(window_ticks=100, min_sim_wall=0.5, late_tick_s=0.005, max_late_ticks=5)
    m = RealtimeMeter(b)
    t, out = 0.0, None
    for i in range(300):  # every 20th tick comes 6 ms after the previous one: 5 stalls / window
        t += 0.006 if i % 20 == 19 else TICK_S
        out = out or m.tick(t, True, True)
    assert out is None and m.figures().late_ticks == 15
    assert m.figures().max_late_s == pytest.approx(0.006)
    for i in range(20):  # now every 4th: more than 5 in a window
        t += 0.006 if i % 4 == 3 else TICK_S
        v = m.tick(t, True, True)
        out = out or v
    assert out is not None and "stalls of >= 5 ms within 100 ms (bound 5)" in out


def test_a_loop_behind_its_schedule_at_the_right_rate_is_not_late():
    m = RealtimeMeter(RealtimeBound(window_ticks=100))
    violation, _ = run(m, 1000, TICK_S, t0=0.5)  # whatever offset: 1 ms apart
    assert violation is None and m.figures().late_ticks == 0


def test_missed_commands_is_a_communication_constraints_violation():
    m = RealtimeMeter(RealtimeBound(max_missed_commands=20))
    violation, t = run(m, 200, TICK_S, new_command=lambda i: i < 50 or (i >= 60 and i % 2 == 0))
    assert violation is None  # 10 in a row, then every other: within the bound
    assert m.figures().max_missed_run == 10
    violation, _ = run(m, 30, TICK_S, new_command=False, t0=t)
    assert violation is not None and "no command for 21 consecutive 1 ms cycles" in violation
    m.reset(1.0)
    assert m.figures().violation is None and m.figures().ticks == 0


def test_figures_round_trip_json():
    m = RealtimeMeter()
    run(m, 50, TICK_S)
    f = m.figures()
    assert RealtimeFigures.from_json(f.to_json()) == f


def test_bound_refuses_nonsense():
    with pytest.raises(BackendError, match="min_sim_wall must be in"):
        RealtimeBound(min_sim_wall=0.0)
    with pytest.raises(BackendError, match="window_ticks must be >= 10"):
        RealtimeBound(window_ticks=1)
