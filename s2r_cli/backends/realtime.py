"""Real-time accounting of the lab's 1 kHz loop, and the bound that aborts a motion like libfranka.

A real FR3 runs its 1 kHz loop in hardware and stops with a *communication constraints
violation* reflex when the controlling PC misses its cycle. The embedded lab is a simulation on
a shared CPU: two things can go wrong, and both are watched here, per tick, in the server:

* the **server** falls behind real time (its tick takes longer than 1 ms, or the process is
  descheduled): the robot and the cubes advance slower than the wall clock;
* the **client** (franky in the s2r process) misses the robot's cycle: during a motion a tick
  arrives with no new command and the robot holds a stale target.

:class:`RealtimeMeter` is the per-tick bookkeeping (pure, testable without a server).
:class:`RealtimeBound` is what counts as "not real time"; a violation during a robot motion
stops the motion (the server preempts it, franky raises, the episode is aborted with the
violation as its reason), and every episode's :class:`RealtimeFigures` are stored with it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol

from s2r_cli.errors import BackendError

#: Simulation step of the lab's loop (one libfranka cycle).
TICK_S = 0.001


@dataclass(frozen=True)
class RealtimeBound:
    """When the lab counts as having lost real time.

    The defaults catch a loop that is badly starved (at half speed for half a second, or stalled
    5 ms or more 25 times within it) and a client that misses 20 cycles in a row, and
    leave alone what this 2-core machine does under an ordinary test-suite load (measured:
    docs/ARCHITECTURE.md, "The lab"). The lab's physics runs in simulated time, so a slow loop
    alone does not falsify a path; a client that misses cycles degrades the control itself.

    ``window_ticks``: sliding window (ticks, 1 ms each) for the sim/wall ratio;
    ``min_sim_wall``: the ratio below which the window is a violation; ``late_tick_s``: a tick
    that starts this long after the previous one is late (a stall: the client saw no state for
    that long; a loop that runs at the right rate behind its schedule is not late);
    ``max_late_ticks``: late ticks allowed in one window; ``max_missed_commands``: consecutive
    motion ticks without a new client command (libfranka's real robot tolerates only a few lost
    cycles before its reflex).
    """

    window_ticks: int = 500
    min_sim_wall: float = 0.5
    late_tick_s: float = 0.005
    max_late_ticks: int = 25
    max_missed_commands: int = 20

    def __post_init__(self) -> None:
        if self.window_ticks < 10:
            raise BackendError(f"realtime window_ticks must be >= 10, got {self.window_ticks}")
        if not 0.0 < self.min_sim_wall <= 1.0:
            raise BackendError(f"realtime min_sim_wall must be in (0, 1], got {self.min_sim_wall}")


@dataclass(frozen=True)
class RealtimeFigures:
    """The loop's figures over one span (an episode): what is stored with every lab episode.

    ``sim_wall``: simulated / wall seconds over the span; ``min_window_sim_wall``: the worst
    sliding window; ``late_ticks``: ticks that started ``late_tick_s`` or more after the
    previous one; ``max_late_s``: the longest such stall; ``motion_ticks``: ticks inside robot motions;
    ``missed_commands``: motion ticks without a new client command, ``max_missed_run`` the
    longest run of them; ``violation``: the first violation of the bound, or ``None``;
    ``stale_commands``: client commands the lab dropped because they answered a state from
    before the current motion (see ``LabTick.accept_command``); ``clock``: the lab's clock,
    ``wall`` or ``lockstep`` (``lab.clock``; in lockstep ``sim_wall`` is the speed-up over real
    time and only ``violation`` and the missed commands bear on the episode).
    """

    ticks: int
    sim_s: float
    wall_s: float
    sim_wall: float
    min_window_sim_wall: float
    late_ticks: int
    max_late_s: float
    motion_ticks: int
    missed_commands: int
    max_missed_run: int
    violation: str | None
    stale_commands: int = 0
    clock: str = "wall"

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, raw: dict[str, Any]) -> RealtimeFigures:
        return cls(**{k: raw[k] for k in cls.__dataclass_fields__ if k in raw})


class RealtimeMeter:
    """Per-tick bookkeeping of the loop against a :class:`RealtimeBound`.

    Call :meth:`tick` once per tick with the wall time the tick started, whether a robot motion
    is running and whether the client sent a new command. It returns the violation
    (one line) the first time the bound is broken inside a motion, else ``None``.

    ``lockstep``: the loop runs on its own simulated clock (``lab.clock=lockstep``), where a
    slow tick or a stall changes no outcome: the figures are still kept (``sim_wall`` is then
    the speed-up over real time), but only the client's missed commands can break the bound.
    """

    def __init__(self, bound: RealtimeBound = RealtimeBound(), lockstep: bool = False) -> None:
        self.bound = bound
        self.lockstep = lockstep
        self._ring = [0.0] * bound.window_ticks
        self._late_ring = [0] * bound.window_ticks
        self.reset(0.0)

    def reset(self, now_s: float) -> None:
        """Start a new span (an episode) at wall time ``now_s``."""
        self._t0 = now_s
        self._last = now_s
        self._n = 0
        self._late = 0
        self._late_in_window = 0
        self._max_late = 0.0
        self._min_window = float("inf")
        self._motion = 0
        self._missed = 0
        self._run = 0
        self._max_run = 0
        self.violation: str | None = None

    def tick(
        self, start_s: float, in_motion: bool, new_command: bool, reflex: str | None = None
    ) -> str | None:
        """Account one tick. ``reflex``: why the robot refused a command in it (the lab's
        :class:`~s2r_cli.backends.lab.commands.CommandGate`); inside a motion it is recorded as
        the violation if none is yet, and returned, so the caller stops the motion."""
        violation = self._account(start_s, in_motion, new_command)
        if reflex is not None and in_motion:
            self.flag(reflex)
            return violation or reflex
        return violation

    def _account(self, start_s: float, in_motion: bool, new_command: bool) -> str | None:
        b, i = self.bound, self._n % self.bound.window_ticks
        gap = start_s - self._last if self._n else 0.0
        late = 1 if gap >= b.late_tick_s else 0
        self._late += late
        self._late_in_window += late - self._late_ring[i]
        self._late_ring[i] = late
        self._max_late = max(self._max_late, gap)
        window_ratio = float("inf")
        if self._n >= b.window_ticks:
            span = start_s - self._ring[i]
            window_ratio = b.window_ticks * TICK_S / span if span > 0 else float("inf")
            self._min_window = min(self._min_window, window_ratio)
        self._ring[i] = start_s
        self._n += 1
        self._last = start_s
        if in_motion:
            self._motion += 1
            if new_command:
                self._run = 0
            else:
                self._missed += 1
                self._run += 1
                self._max_run = max(self._max_run, self._run)
        else:
            self._run = 0
        if not in_motion or self.violation is not None:
            return None
        if self.lockstep:
            window_ratio, late_in_window = float("inf"), 0
        else:
            late_in_window = self._late_in_window
        if window_ratio < b.min_sim_wall:
            self.violation = (
                f"the lab lost real time: sim/wall {window_ratio:.2f} over "
                f"{b.window_ticks} ms (bound {b.min_sim_wall:g})"
            )
        elif late_in_window > b.max_late_ticks:
            self.violation = (
                f"the lab lost real time: {self._late_in_window} stalls of >= "
                f"{b.late_tick_s * 1e3:g} ms within {b.window_ticks} ms (bound {b.max_late_ticks})"
            )
        elif self._run > b.max_missed_commands:
            self.violation = (
                f"communication constraints violation: the robot got no command for {self._run} "
                f"consecutive 1 ms cycles (bound {b.max_missed_commands}; the controlling "
                "process could not keep real time)"
            )
        return self.violation

    def flag(self, violation: str) -> None:
        """Record a violation found elsewhere (a reflex of the robot), if none is yet."""
        if self.violation is None:
            self.violation = violation

    def figures(self, stale_commands: int = 0) -> RealtimeFigures:
        wall = self._last - self._t0
        sim = self._n * TICK_S
        return RealtimeFigures(
            ticks=self._n,
            sim_s=sim,
            wall_s=wall,
            sim_wall=sim / wall if wall > 0 else 1.0,
            min_window_sim_wall=self._min_window if self._min_window != float("inf") else 1.0,
            late_ticks=self._late,
            max_late_s=max(0.0, self._max_late),
            motion_ticks=self._motion,
            missed_commands=self._missed,
            max_missed_run=self._max_run,
            violation=self.violation,
            stale_commands=stale_commands,
            clock="lockstep" if self.lockstep else "wall",
        )


class RealtimeViolation(BackendError):
    """The lab could not keep real time during a motion; the motion was stopped (aborted)."""


class RealtimeAccount(Protocol):
    """A backend whose loop can lose real time (the lab): per-episode figures against a bound.
    Backends without one (``sim`` steps as fast as it can; a real FR3 enforces its own loop)
    expose ``realtime = None``."""

    @property
    def bound(self) -> RealtimeBound: ...

    def reset(self) -> None:
        """Start the account of a new episode."""
        ...

    def figures(self) -> RealtimeFigures:
        """The figures since :meth:`reset`."""
        ...
