"""The driver's clocks (fast): what a lockstep pacer grants and when it calls a sampling loop
done. The server is a fake here; the real lockstep lab is ``tests/test_lab_lockstep.py``."""

from __future__ import annotations

import pytest

from s2r_cli.backends.clock import TICK_S, HeldStatus, LockstepClock, WallClock


class FakeServer:
    """Steps to every granted tick; the activity runs until ``ends_at`` (a tick)."""

    def __init__(self, ends_at: int, activity: str = "motion") -> None:
        self.t, self.ends_at, self.activity = 5, ends_at, activity
        self.grants: list[tuple[int, str | None]] = []

    def status(self) -> HeldStatus:
        running = self.t < self.ends_at
        return HeldStatus(
            self.t, running and self.activity == "motion", running and self.activity == "gripper"
        )

    def advance(self, until_tick: int, expect: str | None) -> HeldStatus:
        self.grants.append((until_tick, expect))
        self.t = until_tick
        return self.status()

    def held(self) -> HeldStatus:
        return self.status()


@pytest.mark.parametrize("activity", ["motion", "gripper"])
def test_a_lockstep_pacer_grants_one_period_at_a_time_until_the_server_says_done(activity: str):
    server = FakeServer(ends_at=30, activity=activity)
    clock = LockstepClock(server)  # type: ignore[arg-type]
    t0 = clock.now_s()
    pacer = clock.pacer(0.008, activity)  # type: ignore[arg-type]
    timeouts: list[float] = []

    def done(timeout_s: float) -> bool:
        timeouts.append(timeout_s)
        return timeout_s > 0  # franky agrees once asked to wait

    waits = 0
    while not pacer.wait(done):
        waits += 1
    # 8-tick grants from tick 5: 13, 21, 29 still running, 37 done
    assert [g for g, _ in server.grants] == [13, 21, 29, 37]
    assert [e for _, e in server.grants] == [activity, None, None, None]  # only the first waits
    assert waits == 3 and timeouts == [0.0, 0.0, 0.0, 5.0]
    assert clock.now_s() - t0 == pytest.approx(32 * TICK_S, abs=1e-6)  # float64 at 1.8e9 s
    assert clock.epoch0_s == int(clock.epoch0_s)  # whole seconds: two runs stamp alike


def test_a_lockstep_wait_grants_at_least_one_tick_and_nothing_for_zero():
    server = FakeServer(ends_at=0)
    clock = LockstepClock(server)  # type: ignore[arg-type]
    clock.wait_s(0.0)
    clock.wait_s(0.0004)
    clock.wait_s(0.0123)
    assert [g for g, _ in server.grants] == [6, 18]


def test_the_wall_clock_paces_by_wall_time():
    clock = WallClock()
    pacer = clock.pacer(0.01, "motion")
    asked: list[float] = []
    assert pacer.wait(lambda timeout: asked.append(timeout) or True)
    assert 0.0 <= asked[0] <= 0.01
    assert abs(clock.now_s() - WallClock().now_s()) < 1.0
