"""Replay on the lab: recording and rendering must not slow the robot (issue: <= 1.3x).

Per episode of a freshly generated expert set, in the same run:
  * baseline: the same planned motion with no recording, no camera (``Executor.run`` bare);
  * replay:   the open-loop replay as ``s2r replay`` runs it (rosbag2 recorder at >= 100 Hz,
              a camera frame at every action, object poses, chunks).
Prints per-episode seconds, the ratio replay / baseline, and the lab's sim time for the replay
(the duration of the motion on the robot's own clock).

    .venv/bin/python bench/bench_replay.py [--episodes 4]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from s2r_cli.backends.factory import open_backend
from s2r_cli.config import Config
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.runner import EpisodeRunner, episode_metadata
from s2r_cli.tasks import ALL_TASKS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=4)
    n = ap.parse_args().episodes
    cfg = Config()
    with tempfile.TemporaryDirectory() as tmp:
        experts = Path(tmp) / "experts"
        generate_expert_set(GenerateRequest(experts, cfg, ALL_TASKS, max(1, (n + 3) // 4), seed=0))
        es = load_expert_set(experts)
        backend = open_backend("lab", cfg)
        rows = []
        try:
            runner = EpisodeRunner(backend, cfg)
            for i in es.episode_ids[:n]:
                ep = es.load(i, with_images=False)
                plan = runner.plan(ep)
                runner.prepare(ep, calibrate=False)
                t0 = time.perf_counter()
                runner.executor.run(backend.driver, plan)
                bare_s = time.perf_counter() - t0
                runner.prepare(ep, calibrate=False)
                meta = episode_metadata(
                    episode_id=i, task=ep.task, instruction=ep.instruction, experts=experts, expert_seed=ep.seed,
                    backend="lab", config=cfg, init_T_base_tcp=ep.init_T_base_tcp, init_q_rad=ep.init_q_rad,
                    calibration=None,
                )  # fmt: skip
                sim0 = backend.world.stats().sim_time_s  # type: ignore[attr-defined]
                rec = EpisodeRecorder(
                    Path(tmp) / f"bag_{i}",
                    meta,
                    t_start_s=backend.driver.now_s(),
                    object_names=backend.world.object_names,
                )
                t0 = time.perf_counter()
                with rec:
                    runner.execute(ep, plan, rec)
                replay_s = time.perf_counter() - t0
                sim_s = backend.world.stats().sim_time_s - sim0  # type: ignore[attr-defined]
                rows.append((i, bare_s, replay_s, sim_s))
        finally:
            backend.close()
    print(f"load average: {os.getloadavg()[0]:.1f} (2 cores)")
    print(f"{'episode':>7} {'baseline s':>11} {'replay s':>9} {'ratio':>6} {'sim s':>6}")
    for i, bare_s, replay_s, sim_s in rows:
        print(f"{i:>7} {bare_s:>11.2f} {replay_s:>9.2f} {replay_s / bare_s:>6.2f} {sim_s:>6.2f}")
    tb = sum(r[1] for r in rows)
    tr = sum(r[2] for r in rows)
    print(
        f"total: baseline {tb:.1f} s, replay {tr:.1f} s, ratio replay / baseline {tr / tb:.2f}x (target <= 1.3x)"
    )


if __name__ == "__main__":
    main()
