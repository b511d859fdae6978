"""Bare-PyBullet baselines of the ``sim`` benchmarks (``bench_sim_backend``, ``bench_generate``).

:class:`CommandLog` records the motor commands a :class:`SimBackend`'s driver issues, with the
physics steps run after each; :func:`replay_bare` re-issues them with bare ``stepSimulation``
calls and no sampling: the physics of the logged motion minus the driver's per-tick work. After
the same ``reset``, the end state equals the logged run's bit for bit
(``tests/test_sim_backend.py``). :func:`step_bare` steps the scene as it stands.

These reach into the backend's private parts on purpose: the production classes carry no hooks
for benchmarks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType

from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.quiet_pybullet import p


@dataclass(frozen=True)
class SimCommand:
    """One motor command and the physics steps the driver ran after it."""

    arm_q_rad: tuple[float, ...] | None  # new arm target, or None (unchanged)
    gripper_width_m: float | None  # new gripper target, or None (unchanged)
    steps: int


class CommandLog:
    """``with CommandLog(backend) as log: <driver motions>``; then ``log.commands``.

    Wraps the driver's two motor-command methods on the instance while open. The step count of
    each command runs to the next command (the last one's to the end of the ``with``). Do not
    ``reset`` the backend inside: it rewinds the clock the counts are taken from.
    """

    def __init__(self, backend: SimBackend) -> None:
        self._backend = backend
        self._marks: list[tuple[tuple[float, ...] | None, float | None, int]] = []
        self._start = 0
        self.commands: list[SimCommand] = []

    def __enter__(self) -> CommandLog:
        drv, sim = self._backend.driver, self._backend._sim
        arm, gripper, marks = drv._command_arm, drv._command_gripper, self._marks

        def command_arm(q: list[float]) -> None:
            marks.append((tuple(q), None, sim.steps))
            arm(q)

        def command_gripper(width_m: float) -> None:
            marks.append((None, width_m, sim.steps))
            gripper(width_m)

        drv._command_arm = command_arm  # type: ignore[method-assign]
        drv._command_gripper = command_gripper  # type: ignore[method-assign]
        self._start = sim.steps
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        drv = self._backend.driver
        del drv._command_arm, drv._command_gripper  # the class's methods again
        end = self._backend._sim.steps
        marks = self._marks
        first = marks[0][2] if marks else end
        if first > self._start:  # steps before the first command (none from the driver)
            self.commands.append(SimCommand(None, None, first - self._start))
        for k, (arm_q, width, at) in enumerate(marks):
            until = marks[k + 1][2] if k + 1 < len(marks) else end
            self.commands.append(SimCommand(arm_q, width, until - at))

    @property
    def steps(self) -> int:
        return sum(c.steps for c in self.commands)


def replay_bare(backend: SimBackend, log: Sequence[SimCommand]) -> int:
    """Re-issue logged commands with their step counts and no sampling at all; returns the
    number of physics steps (the simulated clock advances by them)."""
    sim, drv = backend._sim, backend.driver
    sim.require()
    step, cid = p.stepSimulation, sim.cid
    total = 0
    for cmd in log:
        if cmd.arm_q_rad is not None:
            drv._command_arm(list(cmd.arm_q_rad))
        if cmd.gripper_width_m is not None:
            drv._command_gripper(cmd.gripper_width_m)
        for _ in range(cmd.steps):
            step(physicsClientId=cid)
        total += cmd.steps
    sim.steps += total
    return total


def step_bare(backend: SimBackend, n_steps: int) -> None:
    """``n_steps`` plain ``stepSimulation`` calls of the scene as it stands."""
    sim = backend._sim
    sim.require()
    step, cid = p.stepSimulation, sim.cid
    for _ in range(n_steps):
        step(physicsClientId=cid)
    sim.steps += n_steps
