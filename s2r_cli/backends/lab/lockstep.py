"""The lab server's ``lockstep`` loop: simulated time advances only when the s2r process asks.

In ``wall`` (``server_loop``) the server steps every 1 ms of wall time, as a real FR3 does, and
the outcome of an episode depends on how the CPU keeps up. In ``lockstep`` the server is *held*
at a simulated instant until the s2r process grants it time (``("advance", until_tick,
expect)`` on the control pipe), then steps to that instant and is held again. The s2r side
grants time in the driver's sampling loop (one sample period at a time, see
``backends/clock.py``), so every sample, camera capture and object pose is taken at a
simulated instant that does not depend on the machine's load.

While it steps inside a robot motion, the server advances one 1 ms tick per libfranka exchange:
it sends the state of tick ``n``, waits for the client's command answering it (the UDP socket
turns readable), then steps tick ``n + 1`` with that command. It is held only after the client
has answered the last state, so franky's ``robot.state`` is the state of the held instant.

franky and libfranka are unchanged and unaware. What they need while the server is held
(measured on franky 2.0's libfranka; ``docs/ARCHITECTURE.md``, "The lab's clocks"):

* libfranka's UDP receive gives up after 1 s without a packet. Held inside a motion, the server
  re-sends the last state unchanged (same message id) every ``KEEPALIVE_S``: libfranka ignores a
  state that is not newer than the last one and keeps waiting, and its timeout starts anew.
* ``robot.state`` outside a motion (libfranka's ``readOnce``) waits for a *new* state. Held
  outside a motion, the server sends the held state under a fresh message id every
  ``IDLE_STATE_S``: the physics does not move; libfranka's message-id clock does, which nothing
  in s2r reads (s2r's stamps are the server's simulated time).
* TCP commands (Move, gripper actions) are served while held, without a step: a motion starts at
  the held instant however late its Move arrives in wall time.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from s2r_cli.backends.clock import EXPECT_TIMEOUT_S
from s2r_cli.backends.lab.child_process import ParentWatch
from s2r_cli.backends.lab.tick import LabTick
from s2r_cli.backends.realtime import RealtimeMeter

#: Held inside a motion: re-send the last state this often (libfranka's UDP timeout is 1 s).
KEEPALIVE_S = 0.05
#: Held outside a motion: a fresh-id copy of the held state this often (for ``readOnce``).
IDLE_STATE_S = 0.002
#: A motion's start: the second fresh-id state this long after the first, then retries.
START_GAP_S = 0.02
START_RETRY_S = 0.5

#: ``answer(cmd, args) -> reply`` for the control requests both loops share (``server_loop``).
Answer = Callable[[str, tuple[Any, ...]], Any]


@dataclass
class _Grant:
    """An ``advance`` request being served: step to ``until_tick``, reply when held there."""

    until_tick: int
    expect: str | None  # None, "motion" or "gripper": wait, held, until it has started
    t_wall: float


class LockstepLoop:
    """The loop of a lockstep server (one :class:`LabTick`); :meth:`run` returns on ``stop``.

    ``command_timeout_s``: wall seconds to wait for the client's answer to a motion state
    before the tick goes ahead without it (a missed command, as on a real FR3; a client that
    silent is stopped with the communication-constraints reflex, see :meth:`_wait_command`).
    """

    def __init__(
        self,
        tick: LabTick,
        conn: Connection,
        watch: ParentWatch,
        answer: Answer,
        meter: RealtimeMeter,
        *,
        abort_on_violation: bool,
        command_timeout_s: float,
    ) -> None:
        self.tick = tick
        self.rs, self.gs = tick.rs, tick.gs
        self.conn = conn
        self.watch = watch
        self.answer = answer
        self.meter = meter
        self.abort_on_violation = abort_on_violation
        self.command_timeout_s = command_timeout_s
        self._grant: _Grant | None = None
        self._answered_motion = 0  # the motion id a command was last taken for
        self._last_send = 0.0
        self._last_watch = time.monotonic()

    # -- what the server knows ------------------------------------------------------------------

    def in_motion(self) -> bool:
        return bool(self.rs.current_motion_id > 0)

    def gripper_busy(self) -> bool:
        gs = self.gs
        return gs is not None and gs._motion_state.name != "IDLE"

    def status(self) -> tuple[int, bool, bool]:
        """(ticks since the server started: the held instant in ms of simulated time, robot
        motion running, gripper action running)."""
        return self.tick.ticks, self.in_motion(), self.gripper_busy()

    # -- the loop -------------------------------------------------------------------------------

    def run(self) -> None:
        self._step()  # the first state (before it the published state is all zeros)
        while True:
            grant = self._grant
            if grant is None or not self._expectation_met(grant):
                if not self._held_once():
                    return
                continue
            if self.tick.ticks >= grant.until_tick:
                if self._answered_motion == self.rs.current_motion_id > 0:
                    self._wait_command()  # franky has taken the held instant's state
                self._grant = None
                self.conn.send(("ok", self.status()))
                continue
            self._step()

    def _expectation_met(self, grant: _Grant) -> bool:
        if grant.expect is None:
            return True
        started = self.in_motion() if grant.expect == "motion" else self.gripper_busy()
        if started:
            grant.expect = None
            return True
        if time.monotonic() - grant.t_wall > EXPECT_TIMEOUT_S:
            grant.expect = None  # it never started (franky refused it): run the time anyway
            return True
        return False

    def _step(self) -> None:
        """One simulated tick; inside a motion only with the client's command for it."""
        tick, rs = self.tick, self.rs
        if self.in_motion():
            self._wait_command()
        t_tick = time.perf_counter()
        ready = tick.poll()
        tick.step({id(x) for x in ready})
        in_motion = self.in_motion()
        new_command = bool(rs._FrankaRobotServer__has_new_command)
        if in_motion and new_command:
            self._answered_motion = rs.current_motion_id
        violation = self.meter.tick(t_tick, in_motion, new_command, tick.gate.take_reflex())
        if violation and self.abort_on_violation and in_motion:
            rs.stop_motion()
        self._last_send = time.monotonic()

    def _wait_command(self) -> None:
        """Block until a command of the running motion is on the UDP socket.

        Two phases (libfranka's ``startMotion`` and control loop, unchanged):

        * **start**: no command of this motion has come yet. libfranka takes the first state of
          a motion without answering it (``startMotion`` waits for the motion's mode), then its
          control loop reads one more *newer* state before its first command. So the server
          sends the held state under a fresh id at once and again after ``START_GAP_S``, then
          only every ``START_RETRY_S`` (in case ``startMotion`` took both). Its first callback
          sees a period of 0 whichever state it answers. What must not happen is a newer copy
          reaching the client while it computes its first command (franky plans the whole
          trajectory then): it would answer that copy with a period of 1 ms while the physics
          has not stepped, and the arm would run 1 ms ahead (seen: 1e-9 rad differences between
          two runs). ``START_RETRY_S`` is far above any first callback.
        * **steady**: one command per state. The server waits for the answer to the last state
          and meanwhile only re-sends that state (same id, keep-alive): a fresh id would give
          franky's trajectory a period longer than the 1 ms the physics steps.

        A client silent ``command_timeout_s`` of wall time is stopped with the
        communication-constraints reflex, as a real FR3 stops a controller that misses cycles.
        """
        tick, rs = self.tick, self.rs
        start_phase = self._answered_motion != rs.current_motion_id
        now = time.monotonic()
        t_end = now + max(self.command_timeout_s, START_RETRY_S * 2 if start_phase else 0.0)
        next_send = now if start_phase else now + KEEPALIVE_S
        gap = START_GAP_S
        while True:
            udp = rs._FrankaServer__udp_socket
            now = time.monotonic()
            if udp is None or now >= t_end:
                break
            if now >= next_send:
                if start_phase:
                    tick.send_held_state()
                    next_send, gap = now + gap, START_RETRY_S
                else:
                    tick.resend_last()
                    next_send = now + KEEPALIVE_S
                if not self._parent_alive():
                    raise EOFError("parent process is gone")
            wait_s = max(0.0, min(next_send, t_end) - now)
            if select.select([udp], [], [], wait_s)[0] and tick.drop_stale_commands():
                return
        why = (
            "communication constraints violation: the controlling process sent no command for "
            f"{self.command_timeout_s:g} s of wall time (lockstep lab)"
        )
        self.meter.flag(why)
        if self.abort_on_violation:
            rs.stop_motion()

    def _held_once(self) -> bool:
        """One pass of the held server: TCP commands, keep-alive states, the control pipe.
        Returns False when the server is to stop."""
        tick = self.tick
        in_motion = self.in_motion()
        ready = tick.poll(timeout_s=KEEPALIVE_S / 5 if in_motion else IDLE_STATE_S)
        tick.serve_tcp_held({id(x) for x in ready})
        now = time.monotonic()
        if in_motion:  # libfranka waits for a newer state: keep it waiting, do not advance it
            if now - self._last_send >= KEEPALIVE_S:
                tick.resend_last()
                self._last_send = now
        elif now - self._last_send >= IDLE_STATE_S:  # readOnce() waits for a fresh id
            tick.send_held_state()
            self._last_send = now
        if any(x is self.conn for x in ready) and not self._serve_pipe():
            return False
        return self._parent_alive()

    def _parent_alive(self) -> bool:
        now = time.monotonic()
        if now - self._last_watch < 0.1:
            return True
        self._last_watch = now
        return self.watch.alive()

    def _serve_pipe(self) -> bool:
        while self.conn.poll():
            try:
                msg = self.conn.recv()
            except EOFError:
                return False
            cmd, args = msg[0], tuple(msg[1:])
            if cmd == "stop":
                self.conn.send(("ok", None))
                return False
            if cmd == "advance":
                until_tick, expect = int(args[0]), args[1]
                self._grant = _Grant(max(until_tick, self.tick.ticks), expect, time.monotonic())
                return True  # its reply comes when the server is held at until_tick
            try:
                reply = self.status() if cmd == "clock" else self.answer(cmd, args)
                self.conn.send(("ok", reply))
            except (EOFError, BrokenPipeError):
                return False
            except Exception as exc:
                self.conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return True
