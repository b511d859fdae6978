"""Soak the lab: replay one expert per task on ``lab`` round after round, one line per episode.

How the bogus lab runs were reproduced (docs/ARCHITECTURE.md, "The lab"): run this while other
work loads the machine (e.g. ``make test-fast`` in another shell) and look for episodes that are
labelled but far from their expert path, or for the real-time figures of the aborted ones.

    .venv/bin/python bench/lab_soak.py --rounds 3 --out /tmp/lab_soak
"""

from __future__ import annotations

import argparse
import os
import shutil
from pathlib import Path

from s2r_cli.config import Config
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.gap import GapConfig, build_gap_report
from s2r_cli.rollout import ReplayRequest, replay_session
from s2r_cli.storage.session import Session
from s2r_cli.tasks import ALL_TASKS

FIGURES = ("min_window_sim_wall", "late_ticks", "max_missed_run", "stale_commands")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("/tmp/lab_soak"))
    args = ap.parse_args()
    experts = args.out / "experts"
    if not experts.exists():
        generate_expert_set(GenerateRequest(experts, Config(), ALL_TASKS, 1, seed=11))
    for k in range(args.rounds):
        run = args.out / f"round_{k}"
        shutil.rmtree(run, ignore_errors=True)
        replay_session(ReplayRequest(experts, run, "lab", Config()))
        entries = Session.open(run).entries
        frechet = {}
        if any(e.bag for e in entries.values()):
            report = build_gap_report(experts, run, None, GapConfig(figures=False))
            frechet = {e.episode_id: e.total.full.frechet_m for e in report.episodes}
        for i, e in entries.items():
            rt = dict(e.realtime or {})
            fr = frechet.get(i)
            shown = " ".join(f"{n}={rt[n]:.3g}" for n in FIGURES if n in rt)
            print(
                f"round {k} episode {i} {e.status:<8} "
                f"fréchet {'-' if fr is None else f'{fr * 100:.2f} cm'} {shown} "
                f"load {os.getloadavg()[0]:.2f} | {e.reason}",
                flush=True,
            )


if __name__ == "__main__":
    main()
