"""The lab's two clocks side by side: the same lab replay on ``wall`` (the baseline, real time)
and on ``lockstep`` (the lab's own clock), in the same run, on the same experts.

For each clock: the ``replay`` command's wall time, the simulated seconds its episodes ran
(the lab's 1 ms ticks, from each episode's real-time figures in ``session.json``) and their ratio
(simulated / wall: 1.0 is real time). Then lockstep's speed-up over wall. Prints the machine load:
on a busy machine wall stays near 1.0 (or aborts), lockstep slows down but records the same.

    .venv/bin/python bench/bench_lab_clock.py [N_PER_TASK]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from s2r_cli.storage.session import Session

BIN = Path(sys.executable).with_name("s2r")


def run(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([str(BIN), *args], check=True, capture_output=True, text=True)
    return time.perf_counter() - t0


def replay(experts: Path, out: Path, clock: str) -> tuple[float, float, int]:
    """(command wall s, simulated s of its episodes, episodes)."""
    wall = run(
        "replay",
        "--experts",
        str(experts),
        "--backend",
        "lab",
        "--out",
        str(out),
        "--set",
        f"lab.clock={clock}",
    )
    entries = Session.open(out).entries.values()
    sim = sum(float(e.realtime["sim_s"]) for e in entries if e.realtime)
    return wall, sim, len(entries)


def main() -> None:
    n_per_task = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    print(f"load average at start: {os.getloadavg()[0]:.2f} (2 cores)")
    with tempfile.TemporaryDirectory() as tmp:
        experts = Path(tmp) / "experts"
        run("generate-experts", "--n-per-task", str(n_per_task), "--out", str(experts))
        figures = {}
        for clock in ("wall", "lockstep"):  # wall first: the named baseline
            wall, sim, n = replay(experts, Path(tmp) / clock, clock)
            figures[clock] = wall
            print(
                f"[{clock:8s}] {n} lab replays: {wall:6.1f} s wall for {sim:6.1f} s simulated "
                f"(simulated / wall {sim / wall:.2f})"
            )
        print(
            f"lockstep vs wall (baseline), same replays: {figures['wall'] / figures['lockstep']:.2f}x "
            f"faster (load average now {os.getloadavg()[0]:.2f})"
        )


if __name__ == "__main__":
    main()
