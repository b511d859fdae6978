"""Which UDP commands the lab robot takes: what a real FR3 refuses and franky-sim applies.

Two cases (both shown by ``tests/test_lab_tick.py``): a command that answers a state from
before the current motion started (stale: it belongs to the previous motion), and a joint
position command stepping faster than the joint velocity limits (the FR3's reflex).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from s2r_cli.backends.lab.packets import FINISHED_AT, MESSAGE_ID
from s2r_cli.geometry.arrays import F64


class CommandGate:
    """The commands of robot server ``rs``, filtered before franky-sim's handler sees them.

    ``position_mode``: franky-sim's joint position control mode; ``dq_limit``: joint velocity
    limits (rad/s) a command step may not exceed, ``None`` accepts any step, as franky-sim does.
    """

    def __init__(self, rs: Any, position_mode: Any, dq_limit: F64 | None) -> None:
        self.rs = rs
        self._position_mode = position_mode
        self._motion_id = 0
        self._motion_first_state = 0
        #: commands dropped: answering a state from before the current motion / of a wrong size
        self.stale_commands = 0
        self.malformed_commands = 0
        #: joint velocity bound of a command step (FR3 dq_max), ``None``: unchecked
        self._dq_limit = None if dq_limit is None else np.asarray(dq_limit, dtype=np.float64)
        self._last_command: tuple[int, int, F64] | None = None
        #: why the robot would have stopped with a reflex (read and cleared by the server loop)
        self.reflex: str | None = None

    def note_motion_start(self) -> None:
        """Remember the first state message id of a motion that has just started."""
        motion_id = self.rs._FrankaRobotServer__current_motion_id
        if motion_id != self._motion_id:
            self._motion_id = motion_id
            if motion_id:
                self._motion_first_state = self.rs._FrankaServer__message_id

    def take_reflex(self) -> str | None:
        """The reflex of the last tick, if any, cleared (the server loop reads it once)."""
        reflex, self.reflex = self.reflex, None
        return reflex

    def is_stale(self, data: bytes) -> bool:
        """Whether a command (its first 8 bytes suffice) answers a state from before the
        current motion (see :meth:`accept`)."""
        (message_id,) = MESSAGE_ID.unpack_from(data)
        return bool(self._motion_id) and message_id < self._motion_first_state

    def accept(self, data: bytes) -> bool:
        """Hand one UDP command to franky-sim's handler, unless it is stale.

        libfranka stamps each command with the id of the state it answers. A command answering a
        state sent *before* the current motion started belongs to the previous motion: libfranka
        keeps sending ``motion_generation_finished`` commands until it sees the robot idle, and
        under load the last of them reach the server in the same tick as the next Move. franky-sim
        takes them for the new motion: it stops the motion it has just started and reports it
        finished, and the arm skips a whole motion (``tests/test_lab_tick.py`` shows it). A real
        FR3 ignores them; so does the lab. Returns whether the command was taken."""
        self.note_motion_start()
        if self.is_stale(data):
            self.stale_commands += 1
            return False
        (message_id,) = MESSAGE_ID.unpack_from(data)
        if not self._within_velocity_limits(data, message_id):
            return False
        self.rs._handle_udp_command(data)
        return True

    def _within_velocity_limits(self, data: bytes, message_id: int) -> bool:
        """A real FR3 refuses a joint position command whose step from the previous one exceeds
        the joint velocity limits (its ``joint_motion_generator_velocity_limits_violation``
        reflex). franky-sim applies any jump: after the client stalled, one command moved a
        joint at 6 rad/s to its limit (a recorded lab path 88 cm off). The step is measured over
        the states the two commands answer; a violation is kept in :attr:`reflex` (the server
        stops the motion) and the command is dropped."""
        rs, limit = self.rs, self._dq_limit
        if limit is None or rs._FrankaRobotServer__control_mode != self._position_mode:
            self._last_command = None
            return True
        if data[FINISHED_AT]:
            return True
        q_c = np.frombuffer(data, dtype="<f8", count=7, offset=8)
        last = self._last_command
        self._last_command = (self._motion_id, message_id, q_c.copy())
        if last is None or last[0] != self._motion_id or message_id <= last[1]:
            return True
        speed = np.abs(q_c - last[2]) / ((message_id - last[1]) * 0.001)
        j = int(np.argmax(speed / limit))
        if speed[j] <= limit[j]:
            return True
        self.reflex = (
            f"joint motion generator velocity limits violation: a command moved joint {j + 1} at "
            f"{speed[j]:.2f} rad/s (limit {limit[j]:.2f}; the controlling process stalled?)"
        )
        self._last_command = last
        return False
