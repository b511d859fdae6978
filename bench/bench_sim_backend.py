"""Per-step cost of the ``sim`` driver against bare PyBullet stepping of the same scene.

One scripted push (reach behind the red cube, lower, close, sweep 10 cm, lift) is planned once
with Pinocchio IK, so IK is not timed. Each round then times, on one ``SimBackend``:

- ``bare``: ``_sim_bare.step_bare(N)`` — plain ``stepSimulation`` calls, the issue's baseline;
- ``motion-bare``: ``_sim_bare.replay_bare`` of the driver's logged commands — the same motor
  commands with the same step counts, no sampling: the physics of the motion without the
  driver's Python (a robot holding still is cheaper to simulate than one pushing a cube);
- ``driver``: ``move_joints`` / ``set_gripper`` without a listener;
- ``driver+rec``: the same with a listener that keeps every ``RobotState`` (what the recorder does);
- ``reset``: ``SimBackend.reset`` (restore the snapshot, flush contacts, place the cubes).

Rounds are interleaved and the median per round is reported, because on a shared 2-core machine
single timings swing by 2x. Ratios are per physics step against ``bare`` and ``motion-bare``.

Run: ``.venv/bin/python bench/bench_sim_backend.py [--rounds 15]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from _sim_bare import CommandLog, SimCommand, replay_bare, step_bare

from s2r_cli.backends.base import RobotState
from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.geometry.kinematics import READY_Q_RAD, FR3Kinematics
from s2r_cli.geometry.pose import interpolate_path

CUBES = {
    "red": np.array([0.5, 0.0, 0.025, 0.0, 0.0, 0.0, 1.0]),
    "blue": np.array([0.45, -0.25, 0.025, 0.0, 0.0, 0.0, 1.0]),
}


class Keep:
    def __init__(self) -> None:
        self.states: list[RobotState] = []

    def on_state(self, state: RobotState) -> None:
        self.states.append(state)


def plan(kin: FR3Kinematics) -> list[object]:
    """Joint paths of the push, and ``True`` (close gripper) between them."""
    T = kin.fk(READY_Q_RAD)
    q = np.array(READY_Q_RAD)
    steps: list[object] = []
    for xyz in (
        [0.5, -0.08, 0.15],
        [0.5, -0.08, 0.03],
        "close",
        [0.5, 0.02, 0.03],
        [0.5, 0.02, 0.15],
    ):
        if xyz == "close":
            steps.append(True)
            continue
        goal = T.copy()
        goal[:3] = xyz
        path = kin.ik_path(interpolate_path(np.stack([T, goal]), 0.01)[1:], q)
        steps.append(path)
        T, q = goal, path[-1]
    return steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    args = ap.parse_args()

    kin = FR3Kinematics()
    steps = plan(kin)
    with SimBackend() as sim:

        def motions(listener: Keep | None) -> int:
            n = 0
            for item in steps:
                if item is True:
                    sim.driver.set_gripper(True, listener)
                else:
                    sim.driver.move_joints(np.asarray(item), listener)
                n += sim.driver.last_motion.steps  # type: ignore[union-attr]
            return n

        def driver_once(listener: Keep | None) -> int:
            sim.reset(READY_Q_RAD, CUBES)
            return motions(listener)

        sim.reset(READY_Q_RAD, CUBES)
        with CommandLog(sim) as recorder:
            n_steps = motions(None)
        log: list[SimCommand] = recorder.commands
        t: dict[str, list[float]] = {
            k: [] for k in ("bare", "motion-bare", "driver", "driver+rec", "reset")
        }
        samples = 0
        for _ in range(args.rounds):
            sim.reset(READY_Q_RAD, CUBES)
            t0 = time.perf_counter()
            step_bare(sim, n_steps)
            t["bare"].append((time.perf_counter() - t0) / n_steps)

            sim.reset(READY_Q_RAD, CUBES)
            t0 = time.perf_counter()
            replay_bare(sim, log)
            t["motion-bare"].append((time.perf_counter() - t0) / n_steps)

            t0 = time.perf_counter()
            driver_once(None)
            t["driver"].append((time.perf_counter() - t0) / n_steps)

            keep = Keep()
            t0 = time.perf_counter()
            driver_once(keep)
            t["driver+rec"].append((time.perf_counter() - t0) / n_steps)
            samples = len(keep.states)

            t0 = time.perf_counter()
            for _ in range(20):
                sim.reset(READY_Q_RAD, CUBES)
            t["reset"].append((time.perf_counter() - t0) / 20)

    med = {k: statistics.median(v) for k, v in t.items()}
    print(
        f"push episode: {n_steps} physics steps ({n_steps * sim.params.time_step_s:.2f} s simulated), "
        f"{samples} state samples, {args.rounds} interleaved rounds, medians"
    )
    for k in ("bare", "motion-bare", "driver", "driver+rec"):
        print(
            f"  {k:12s} {1 / med[k]:8.0f} steps/s   {med[k] * 1e6:6.1f} us/step   "
            f"x{med[k] / med['bare']:.3f} vs bare   x{med[k] / med['motion-bare']:.3f} vs motion-bare"
        )
    print(f"  reset        {med['reset'] * 1e3:8.3f} ms per episode start")


if __name__ == "__main__":
    main()
