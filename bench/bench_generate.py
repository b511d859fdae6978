"""Expert generation vs bare PyBullet stepping (issue: <= 1.5x), and episodes/s for 1 and 2 workers.

Two baselines, same scene, same process and run:
  * replayed commands: every episode's motor commands replayed with bare ``stepSimulation``
    for the same numbers of steps (the same motion, no Python control or sampling) — the
    like-for-like one the issue asks for;
  * still scene: the same number of steps with the arm holding still (cheaper per step: no
    contacts from pushing).
Generation includes planning (interpolation, IK, envelope), control, state sampling, success
labels and writing the episode files; no images.

    python bench/bench_generate.py [--n-per-task 50]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _sim_bare import CommandLog, replay_bare, step_bare

from s2r_cli import __version__
from s2r_cli.config import Config
from s2r_cli.experts.episodes import episode_filename, save_episode
from s2r_cli.experts.expert_set import episode_specs
from s2r_cli.experts.generate import ExpertGenerator, GenerateRequest, generate_expert_set
from s2r_cli.tasks import ALL_TASKS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-per-task", type=int, default=50)
    cli = ap.parse_args()
    cfg = Config()
    specs = episode_specs(ALL_TASKS, cli.n_per_task)
    gen = ExpertGenerator(cfg, images=False)
    gen.generate(specs[0], 0)  # warm-up (first IK/numpy calls)
    backend = gen.backend
    original_reset = backend.reset
    segments: list[tuple[tuple, CommandLog]] = []

    def end_segment() -> None:
        if segments:
            segments[-1][1].__exit__(None, None, None)

    def logging_reset(*args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        end_segment()  # a reset rewinds the clock: each episode is logged on its own
        original_reset(*args, **kwargs)
        segments.append(((args, kwargs), CommandLog(backend).__enter__()))

    backend.reset = logging_reset  # type: ignore[method-assign]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        kept = 0
        for spec in specs:
            ep, _ = gen.generate(spec, 0)
            if ep is not None:
                save_episode(Path(tmp) / episode_filename(spec.episode_id), ep, __version__)
                kept += 1
        gen_s = time.perf_counter() - t0
    end_segment()
    backend.reset = original_reset  # type: ignore[method-assign]
    steps = sum(log.steps for _, log in segments)
    replay_s = 0.0
    for (args, kwargs), log in segments:
        original_reset(*args, **kwargs)
        t0 = time.perf_counter()
        replay_bare(backend, log.commands)
        replay_s += time.perf_counter() - t0
    t0 = time.perf_counter()
    step_bare(backend, steps)
    bare_s = time.perf_counter() - t0
    gen.close()
    n = len(specs)
    print(f"episodes: {n} ({kept} kept), physics steps: {steps}")
    print(f"baseline, replayed commands:       {replay_s:.2f} s  ({steps / replay_s:,.0f} steps/s)")
    print(f"baseline, still scene:             {bare_s:.2f} s  ({steps / bare_s:,.0f} steps/s)")
    print(f"generation, 1 worker:              {gen_s:.2f} s  ({n / gen_s:.2f} episodes/s)")
    print(f"ratio generation / replayed commands: {gen_s / replay_s:.2f}x  (target <= 1.5x)")
    print(f"ratio generation / still scene:       {gen_s / bare_s:.2f}x")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        generate_expert_set(GenerateRequest(Path(tmp) / "x", cfg, ALL_TASKS, cli.n_per_task, 0, 2))
        two_s = time.perf_counter() - t0
    print(
        f"generate_expert_set, 2 workers:    {two_s:.2f} s  ({n / two_s:.2f} episodes/s, incl. process start)"
    )


if __name__ == "__main__":
    main()
