"""The whole gap-report over 200 pairs of ~2000-point paths: required under 5 s here.

Measured in one run: the engine (:func:`compute_gap_report`, numba compile excluded: a warm-up on
two pairs loads or compiles the kernels first, reported separately), the writers
(:func:`write_report`: JSON, CSV, 5 PNG figures, Markdown), and as the named baseline the bare
metric kernels on the same curves (resampling + Fréchet per phase + point-to-segment both ways),
so the ratio engine / kernels is the cost of everything around the metrics.

Run: ``.venv/bin/python bench/bench_gap_report.py [--pairs 200] [--rate-hz 125] [--out DIR]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # gap_synthetic


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=200)
    ap.add_argument(
        "--rate-hz", type=float, default=125.0, help="sample rate of the measured paths"
    )
    ap.add_argument(
        "--out", type=Path, default=None, help="keep the report here (default: a temp dir)"
    )
    args = ap.parse_args()

    t0 = time.perf_counter()
    from gap_synthetic import synthetic_pairs  # the gap-report tests' synthetic pairs

    from s2r_cli.gap import GapConfig, compute_gap_report
    from s2r_cli.gap.writers import write_report
    from s2r_cli.metrics import resample_by_arc_length
    from s2r_cli.metrics.deviation import project_unchecked
    from s2r_cli.metrics.frechet import frechet_unchecked

    import_s = time.perf_counter() - t0
    pairs = synthetic_pairs(args.pairs, seed=0, rate_hz=args.rate_hz)
    n_real = np.mean([len(p.real_t_s) for p in pairs])
    cfg = GapConfig()

    t0 = time.perf_counter()
    compute_gap_report(pairs[:2], cfg)
    warm_s = time.perf_counter() - t0

    def kernels_only() -> None:
        thr = cfg.contact_z_m
        for p in pairs:
            sim = np.ascontiguousarray(p.sim_T_base_tcp[:, :3])
            for meas in (p.real_T_base_tcp, p.baseline_T_base_tcp):
                assert meas is not None
                m = np.ascontiguousarray(meas[:, :3])
                a = resample_by_arc_length(sim, cfg.spacing_m)
                b = resample_by_arc_length(m, cfg.spacing_m)
                frechet_unchecked(a, b)
                frechet_unchecked(a[a[:, 2] > thr], b[b[:, 2] > thr])
                frechet_unchecked(a[a[:, 2] <= thr], b[b[:, 2] <= thr])
                project_unchecked(b, sim)
                project_unchecked(a, m)

    t0 = time.perf_counter()
    kernels_only()
    kernels_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    report = compute_gap_report(pairs, cfg)
    compute_s = time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "report"
        t0 = time.perf_counter()
        files = write_report(report, out)
        write_s = time.perf_counter() - t0
        n_fig = len(files.figures)

    total_s = compute_s + write_s
    print(
        f"{args.pairs} pairs, measured paths of {n_real:.0f} samples on average (+ a sim baseline each)"
    )
    print(
        f"  import {import_s:.2f} s; first calls (numba cache load or compile) {warm_s:.2f} s — excluded"
    )
    print(f"  baseline: bare metric kernels      {kernels_s:6.2f} s")
    print(
        f"  compute_gap_report                 {compute_s:6.2f} s   ratio engine/kernels = {compute_s / kernels_s:.2f}"
    )
    print(f"  write_report (json, csv, md, {n_fig} png) {write_s:6.2f} s")
    print(
        f"  total                              {total_s:6.2f} s   ratio total/budget(5 s) = {total_s / 5.0:.2f}"
    )


if __name__ == "__main__":
    main()
