"""generate-experts on Ray vs the local process pool, same 2 cores (issue 13: <= 1.2x).

200 experts (50 per task, default settings, no images). Baseline: the local ``spawn`` pool with
2 workers. Then the same set on a Ray head with 2 CPUs started here (loopback only, no
dashboard; its start is not timed, a cluster is up before a job is submitted). Both times are
whole ``generate_expert_set`` calls: engine start (process spawn / ``ray.init`` and worker
start), every episode, the parent writing each file and the manifest. The two sets are checked
byte for byte.

    python bench/bench_ray.py [--n-per-task 50]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from ray_head import start_head  # (sets Ray's loopback switch before ray is imported)

from s2r_cli.config import Config
from s2r_cli.experts.generate import generate_expert_set
from s2r_cli.tasks import ALL_TASKS


def digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def timed(out: Path, n_per_task: int, **engine: object) -> float:
    t0 = time.perf_counter()
    generate_expert_set(out, Config(), ALL_TASKS, n_per_task, 0, **engine)  # type: ignore[arg-type]
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-per-task", type=int, default=50)
    cli = ap.parse_args()
    n = cli.n_per_task * len(ALL_TASKS)
    load_before = os.getloadavg()[0]  # the machine is shared: say how busy it was
    with tempfile.TemporaryDirectory() as tmp:
        local_s = timed(Path(tmp) / "local", cli.n_per_task, workers=2)
        head = start_head(num_cpus=2)
        try:
            ray_s = timed(Path(tmp) / "ray", cli.n_per_task, ray_address=head.address)
        finally:
            head.stop()
        same = digests(Path(tmp) / "local") == digests(Path(tmp) / "ray")
    print(f"episodes: {n}, no images, {os.cpu_count()} cores")
    print(f"load average (1 min) before / after: {load_before:.1f} / {os.getloadavg()[0]:.1f}")
    print(f"local pool, 2 workers (baseline): {local_s:6.2f} s  ({n / local_s:.2f} episodes/s)")
    print(f"Ray, 2 CPUs, same machine:        {ray_s:6.2f} s  ({n / ray_s:.2f} episodes/s)")
    print(f"ratio Ray / local: {ray_s / local_s:.2f}x  (target <= 1.2x)")
    print(f"byte-identical sets: {same}")
    if not same:
        raise SystemExit("the Ray set differs from the local one")


if __name__ == "__main__":
    main()
