"""The clock a robot driver stamps and paces its samples by: the wall's, or the lab's own.

A driver samples the robot state while a motion or a gripper action runs (``>= 100 Hz``). How
it waits between two samples is the clock's business:

* :class:`WallClock` — a real FR3, and the lab on ``lab.clock=wall``: the robot moves in real
  time, the driver sleeps one period of wall time, stamps are a monotonic host clock anchored
  to the Unix epoch.
* :class:`LockstepClock` — the lab on ``lab.clock=lockstep``: the lab's simulation is *held*
  between samples, and each wait grants it exactly one period of simulated time (it steps one
  1 ms tick per libfranka exchange and is held again, see ``backends/lab/lockstep.py``). Every
  sample, hook and stamp then falls on a simulated instant that does not depend on the load.

A :class:`Pacer` is one sampling loop's view of its clock: ``wait(done)`` blocks until the
next sample is due and returns whether the motion (``done(timeout_s)``) has finished.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Literal, NamedTuple, Protocol

#: What a sampling loop waits on: the robot's motion or the gripper's action.
Activity = Literal["motion", "gripper"]

#: ``done(timeout_s) -> finished``: waits up to ``timeout_s`` of wall time for the activity.
Done = Callable[[float], bool]

#: One lab tick: 1 ms of simulated time.
TICK_S = 0.001
#: How long a lockstep grant that expects an activity waits, held, for it to start (wall s).
EXPECT_TIMEOUT_S = 10.0


class Pacer(Protocol):
    def wait(self, done: Done) -> bool:
        """Block until the next sample is due; True once the activity has finished."""
        ...


class Clock(Protocol):
    """Stamps (:meth:`now_s`) and pacing (:meth:`pacer`) of one driver."""

    #: ``"wall"`` or ``"lockstep"`` (stored with every recorded episode)
    kind: str

    def now_s(self) -> float:
        """Seconds since the Unix epoch on this clock."""
        ...

    def pacer(self, period_s: float, activity: Activity) -> Pacer:
        """A pacer for one sampling loop of ``activity``, one sample every ``period_s``."""
        ...

    def wait_s(self, duration_s: float) -> None:
        """Let ``duration_s`` pass on this clock (the robot holding still)."""
        ...


class WallClock:
    """Real time: a monotonic host clock anchored to the Unix epoch at construction."""

    kind = "wall"

    def __init__(self) -> None:
        self._mono0 = time.monotonic()
        self._epoch0 = time.time()

    def now_s(self) -> float:
        return self._epoch0 + (time.monotonic() - self._mono0)

    def pacer(self, period_s: float, activity: Activity) -> Pacer:
        return _WallPacer(period_s)

    def wait_s(self, duration_s: float) -> None:
        time.sleep(max(0.0, duration_s))


class _WallPacer:
    def __init__(self, period_s: float) -> None:
        self._period_s = period_s
        self._next_t = time.monotonic()

    def wait(self, done: Done) -> bool:
        self._next_t += self._period_s
        now = time.monotonic()
        if self._next_t < now - self._period_s:  # fell behind (slow listener): do not burst
            self._next_t = now
        return done(max(0.0, self._next_t - now))


class HeldStatus(NamedTuple):
    """Where a lockstep lab is held: its tick count and what is still running there."""

    ticks: int
    in_motion: bool
    gripper_busy: bool


class LockstepServer(Protocol):
    """The side of a lockstep lab server a :class:`LockstepClock` drives."""

    def advance(self, until_tick: int, expect: Activity | None) -> HeldStatus:
        """Step to ``until_tick`` (after ``expect`` has started) and hold there."""
        ...

    def held(self) -> HeldStatus: ...


class LockstepClock:
    """The lab's simulated clock, advanced only by this process (``lab.clock=lockstep``).

    ``now_s`` is the held instant: ``epoch0_s`` (whole seconds of the wall clock at connect,
    so that stamps look like the wall clock's and their differences are exact) plus the ticks
    the server has run. ``settle_timeout_s``: wall seconds for franky to see that an activity
    the server has finished is over (its reply is already on the socket).
    """

    kind = "lockstep"

    def __init__(self, server: LockstepServer, settle_timeout_s: float = 5.0) -> None:
        self._server = server
        self._settle_timeout_s = settle_timeout_s
        self.epoch0_s = float(math.floor(time.time()))
        self._ticks = server.held().ticks

    def now_s(self) -> float:
        return self.epoch0_s + self._ticks * TICK_S

    def advance(self, duration_s: float, expect: Activity | None = None) -> HeldStatus:
        """Grant the lab ``duration_s`` (rounded to whole ticks, at least one)."""
        n = max(1, round(duration_s / TICK_S))
        status = self._server.advance(self._ticks + n, expect)
        self._ticks = status.ticks
        return status

    def pacer(self, period_s: float, activity: Activity) -> Pacer:
        return _LockstepPacer(self, period_s, activity, self._settle_timeout_s)

    def wait_s(self, duration_s: float) -> None:
        if duration_s > 0:
            self.advance(duration_s)


class _LockstepPacer:
    """Each wait grants one period; the activity is over when the *server* says so (franky's own
    view follows within wall milliseconds), so the number of samples is load-independent."""

    def __init__(
        self, clock: LockstepClock, period_s: float, activity: Activity, settle_timeout_s: float
    ) -> None:
        self._clock = clock
        self._period_s = period_s
        self._activity = activity
        self._expect: Activity | None = activity  # the first grant waits for it to start
        self._settle_timeout_s = settle_timeout_s

    def wait(self, done: Done) -> bool:
        status = self._clock.advance(self._period_s, self._expect)
        self._expect = None
        running = status.in_motion if self._activity == "motion" else status.gripper_busy
        if running:
            done(0.0)  # lets the driver read what it reads while waiting (the gripper width)
            return False
        return done(self._settle_timeout_s)
