"""Expert generation vs bare PyBullet stepping (issue: <= 1.5x), and episodes/s for 1 and 2 workers.

Baseline: ``stepSimulation`` called as many times as generation stepped, on the same scene, in
the same process and run. Generation includes planning (interpolation, IK, envelope),
control, state sampling, success labels and writing the episode files; no images.

    python bench/bench_generate.py [--n-per-task 50]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from s2r_cli import __version__
from s2r_cli.config import Config
from s2r_cli.episodes import episode_filename, save_episode
from s2r_cli.expert_set import episode_specs
from s2r_cli.generate import ExpertGenerator, generate_expert_set
from s2r_cli.tasks import ALL_TASKS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-per-task", type=int, default=50)
    args = ap.parse_args()
    cfg = Config()
    specs = episode_specs(ALL_TASKS, args.n_per_task)
    gen = ExpertGenerator(cfg, images=False)
    gen.generate(specs[0], 0)  # warm-up (first IK/numpy calls)
    steps0 = gen.backend.total_steps
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        kept = 0
        for spec in specs:
            ep, _ = gen.generate(spec, 0)
            if ep is not None:
                save_episode(Path(tmp) / episode_filename(spec.episode_id), ep, __version__)
                kept += 1
        gen_s = time.perf_counter() - t0
    steps = gen.backend.total_steps - steps0
    t0 = time.perf_counter()
    gen.backend.step_bare(steps)
    bare_s = time.perf_counter() - t0
    gen.close()
    n = len(specs)
    print(f"episodes: {n} ({kept} kept), physics steps: {steps}")
    print(f"bare PyBullet stepping (baseline): {bare_s:.2f} s  ({steps / bare_s:,.0f} steps/s)")
    print(f"generation, 1 worker:              {gen_s:.2f} s  ({n / gen_s:.2f} episodes/s)")
    print(f"ratio generation / bare stepping:  {gen_s / bare_s:.2f}x  (target <= 1.5x)")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        generate_expert_set(Path(tmp) / "x", cfg, ALL_TASKS, args.n_per_task, 0, workers=2)
        two_s = time.perf_counter() - t0
    print(
        f"generate_expert_set, 2 workers:    {two_s:.2f} s  ({n / two_s:.2f} episodes/s, incl. process start)"
    )


if __name__ == "__main__":
    main()
