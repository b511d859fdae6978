"""Lab backend timings: the server's compute per 1 ms tick, sim time vs wall time of motions,
render cost and its effect.

Baselines measured in the same run: franky-sim's own tick (``fast_tick=False``) for the lab's
tick (:class:`~s2r_cli.backends.lab.tick.LabTick`); sim time (``sim.data.time``) for every
motion's wall time; the same motion without rendering for the one with a 10 Hz render loop.
Prints the machine load, since the lab's real-time factor depends on it.

    .venv/bin/python bench/bench_lab.py
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np

from s2r_cli.backends.base import RobotState
from s2r_cli.backends.lab.backend import LabBackend
from s2r_cli.backends.lab.render import LabRenderOptions
from s2r_cli.backends.lab.server import LabServerOptions
from s2r_cli.config import Config


class Count:
    def __init__(self) -> None:
        self.t: list[float] = []

    def on_state(self, state: RobotState) -> None:
        self.t.append(state.t_s)


def timed_move(lab: LabBackend, path: np.ndarray) -> tuple[float, float, float, float]:
    """(wall s, sim s, end error mm, median sample interval ms) of one Cartesian waypoint move."""
    rec = Count()
    a = lab.world.stats()
    t0 = time.perf_counter()
    lab.driver.move_cartesian(path, rec)
    wall = time.perf_counter() - t0
    b = lab.world.stats()
    time.sleep(0.3)
    err = float(np.linalg.norm(lab.driver.state().T_base_tcp[:3] - path[-1, :3]))
    return wall, b.sim_time_s - a.sim_time_s, err * 1e3, float(np.median(np.diff(rec.t))) * 1e3


def tick_figures(lab: LabBackend, label: str) -> tuple[float, float]:
    """Idle compute per tick and the worst sim/wall of 1 cm waypoint moves; printed."""
    a = lab.world.stats()
    time.sleep(2.0)
    b = lab.world.stats()
    idle = (b.sim_time_s - a.sim_time_s) / (b.wall_time_s - a.wall_time_s)
    busy = (b.busy_s - a.busy_s) / (b.ticks - a.ticks) * 1e3
    print(
        f"[{label}] idle, client connected: sim/wall {idle:.3f}, server compute {busy:.3f} ms per 1 ms tick"
    )
    home = lab.driver.state().T_base_tcp.copy()
    path = np.array([home + np.r_[0.0, 0.01 * i, 0.0, 0, 0, 0, 0] for i in range(1, 17)])
    back = np.array([home + np.r_[0.0, 0.01 * i, 0.0, 0, 0, 0, 0] for i in range(15, -1, -1)])
    ratios = []
    for df in (0.1, 0.3):
        lab.driver.set_dynamics_factor(df)
        a = lab.world.stats()
        wall, sim, err, dt = timed_move(lab, path)
        b = lab.world.stats()
        moving = (b.busy_s - a.busy_s) / (b.ticks - a.ticks) * 1e3
        ratios.append(sim / wall)
        print(
            f"[{label}] 16 Cartesian waypoints 1 cm apart, dynamics {df}: wall {wall:.2f} s, sim {sim:.2f} s "
            f"(sim/wall {sim / wall:.3f}), server compute {moving:.3f} ms per tick, "
            f"end error {err:.3f} mm, sample interval {dt:.1f} ms"
        )
        timed_move(lab, back)
    return busy, min(ratios)


def main() -> None:
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    cfg = Config()
    figures = {}
    for label, fast in (("franky-sim tick (baseline)", False), ("lab tick", True)):
        with LabBackend(
            cfg, server_options=LabServerOptions(fast_tick=fast, abort_on_violation=False)
        ) as lab:
            figures[fast] = tick_figures(lab, label)
    (b_busy, b_ratio), (f_busy, f_ratio) = figures[False], figures[True]
    print(
        f"server compute {f_busy:.3f} ms per 1 ms tick idle (baseline {b_busy:.3f} ms: "
        f"x{b_busy / f_busy:.2f} less); worst sim/wall during motion {f_ratio:.3f} "
        f"(baseline {b_ratio:.3f})"
    )
    t0 = time.perf_counter()
    with LabBackend(cfg) as lab:
        print(
            f"LabBackend up in {time.perf_counter() - t0:.2f} s (server process {lab.server_start_s:.2f} s)"
        )
        home = lab.driver.state().T_base_tcp.copy()
        path = np.array([home + np.r_[0.0, 0.01 * i, 0.0, 0, 0, 0, 0] for i in range(1, 17)])
        back = np.array([home + np.r_[0.0, 0.01 * i, 0.0, 0, 0, 0, 0] for i in range(15, -1, -1)])
        lab.driver.set_dynamics_factor(0.3)
        # rendering: blocking frames, and the same move with a 10 Hz render loop beside it
        lab.camera.frame()
        ts = []
        for _ in range(10):
            t = time.perf_counter()
            lab.camera.frame()
            ts.append(time.perf_counter() - t)
        print(
            f"frame {cfg.camera.width}x{cfg.camera.height} (no shadows): median {np.median(ts) * 1e3:.0f} ms"
        )
        base = timed_move(lab, path)
        timed_move(lab, back)
        stop = threading.Event()
        frames = [0]

        def render_loop() -> None:
            while not stop.is_set():
                t = time.perf_counter()
                lab.camera.frame()
                frames[0] += 1
                stop.wait(max(0.0, 0.1 - (time.perf_counter() - t)))

        th = threading.Thread(target=render_loop)
        th.start()
        loaded = timed_move(lab, path)
        stop.set()
        th.join()
        timed_move(lab, back)
        print(
            f"same move (dynamics 0.3) with a 10 Hz render loop: wall {loaded[0]:.2f} s vs {base[0]:.2f} s "
            f"without (x{loaded[0] / base[0]:.2f}); sim/wall {loaded[1] / loaded[0]:.2f} vs "
            f"{base[1] / base[0]:.2f}; {frames[0]} frames"
        )
    big = cfg.model_copy(
        update={"camera": cfg.camera.model_copy(update={"width": 1000, "height": 1000})}
    )
    for size_cfg, shadows in ((cfg, True), (big, False), (big, True)):
        with LabBackend(size_cfg, render_options=LabRenderOptions(shadows=shadows)) as lab2:
            lab2.camera.frame()
            ts = []
            for _ in range(5):
                t = time.perf_counter()
                lab2.camera.frame()
                ts.append(time.perf_counter() - t)
            w, h = size_cfg.camera.width, size_cfg.camera.height
            print(f"frame {w}x{h} shadows={shadows}: median {np.median(ts) * 1e3:.0f} ms")
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
