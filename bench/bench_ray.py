"""generate-experts on Ray vs the local process pool, same 2 cores (issue 13: <= 1.2x).

200 experts (50 per task, default settings, no images). Baseline: the local ``spawn`` pool with
2 workers, run before and after Ray (their mean; the machine is shared and its load drifts).
Ray: the same set on a Ray head with 2 CPUs started for it (loopback only, no dashboard; its
start is not timed, a cluster is up before a job is submitted). Each time is one whole
``generate_expert_set`` call: engine start (process spawn / ``ray.init`` and worker start),
every episode, the parent writing each file and the manifest. The sets are checked byte for
byte.

Each measurement runs in a process of its own *session*: Linux's autogroup scheduler shares
the CPUs between sessions first, and the Ray head runs in a session of its own, so a local
pool left in a busy shell's session would be measured against a smaller share of the machine.

    python bench/bench_ray.py [--n-per-task 50]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from ray_head import start_head  # (sets Ray's loopback switch before ray is imported)

from s2r_cli.config import Config
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.tasks import ALL_TASKS


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def measure(engine: str, out: Path, n_per_task: int) -> float:
    """One engine's run, here; seconds."""
    head = start_head(num_cpus=2) if engine == "ray" else None
    try:
        ray = None if head is None else head.address
        request = GenerateRequest(out, Config(), ALL_TASKS, n_per_task, 0, workers=2, ray=ray)
        t0 = time.perf_counter()
        generate_expert_set(request)
        return time.perf_counter() - t0
    finally:
        if head is not None:
            head.stop()


def in_own_session(engine: str, out: Path, n_per_task: int) -> float:
    cmd = [sys.executable, __file__, "--measure", engine, "--out", str(out)]
    cmd += ["--n-per-task", str(n_per_task)]
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, start_new_session=True)
    return float(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-per-task", type=int, default=50)
    ap.add_argument("--measure", choices=("local", "ray"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    cli = ap.parse_args()
    if cli.measure:
        print(measure(cli.measure, cli.out, cli.n_per_task))
        return
    n = cli.n_per_task * len(ALL_TASKS)
    load_before = os.getloadavg()[0]  # the machine is shared: say how busy it was
    with tempfile.TemporaryDirectory() as tmp:
        local_1 = in_own_session("local", Path(tmp) / "local", cli.n_per_task)
        ray_s = in_own_session("ray", Path(tmp) / "ray", cli.n_per_task)
        local_2 = in_own_session("local", Path(tmp) / "local_2", cli.n_per_task)
        same = digests(Path(tmp) / "local") == digests(Path(tmp) / "ray")
    local_s = (local_1 + local_2) / 2
    print(f"episodes: {n}, no images, {os.cpu_count()} cores")
    print(f"load average (1 min) before / after: {load_before:.1f} / {os.getloadavg()[0]:.1f}")
    print(
        f"local pool, 2 workers (baseline): {local_s:6.2f} s  ({n / local_s:.2f} episodes/s; "
        f"runs before / after Ray {local_1:.2f} / {local_2:.2f} s)"
    )
    print(f"Ray, 2 CPUs, same machine:        {ray_s:6.2f} s  ({n / ray_s:.2f} episodes/s)")
    print(f"ratio Ray / local: {ray_s / local_s:.2f}x  (target <= 1.2x)")
    print(f"byte-identical sets: {same}")
    if not same:
        raise SystemExit("the Ray set differs from the local one")


if __name__ == "__main__":
    main()
