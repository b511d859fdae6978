"""Discrete Fréchet on two 5000-point 3-D curves: s2r vs similaritymeasures and a plain loop.

Baselines, measured in the same run:
- ``similaritymeasures.frechet_dist`` (requirement: s2r at least 100x faster);
- a plain one-row numba loop written here (requirement: s2r within 2x of it).
The first-call compile time of s2r's kernel is reported separately (cold: compiled from scratch,
bypassing the on-disk cache; warm: the first call of this process, which loads the cache).

Run: ``.venv/bin/python bench/bench_frechet.py [--n 5000] [--repeat 5] [--skip-similaritymeasures]``
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np


@numba.njit(cache=False)
def plain_one_row(P, Q):
    """The textbook recursion, one row of the table kept, sqrt at every cell."""
    n, m = P.shape[0], Q.shape[0]
    row = np.empty(m)
    row[0] = np.sqrt(((P[0] - Q[0]) ** 2).sum())
    for j in range(1, m):
        row[j] = max(row[j - 1], np.sqrt(((P[0] - Q[j]) ** 2).sum()))
    for i in range(1, n):
        diag = row[0]
        row[0] = max(row[0], np.sqrt(((P[i] - Q[0]) ** 2).sum()))
        for j in range(1, m):
            up = row[j]
            d = 0.0
            for k in range(P.shape[1]):
                d += (P[i, k] - Q[j, k]) ** 2
            row[j] = max(min(diag, up, row[j - 1]), np.sqrt(d))
            diag = up
    return row[m - 1]


def best_of(fn, repeat):
    times, value = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - t0)
    return min(times), value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-similaritymeasures", action="store_true")
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    P = rng.normal(size=(args.n, 3)).cumsum(axis=0) * 1e-3
    Q = P + rng.normal(scale=2e-3, size=P.shape)

    t0 = time.perf_counter()
    from s2r_cli.metrics import frechet

    import_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    frechet.discrete_frechet(P[:3], Q[:3])
    warm_first_s = time.perf_counter() - t0
    cold = numba.njit(cache=False, nogil=True, boundscheck=False)(frechet._frechet_sq.py_func)
    t0 = time.perf_counter()
    cold(P[:3], Q[:3])
    cold_compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    plain_one_row(P[:3], Q[:3])
    plain_compile_s = time.perf_counter() - t0

    ours_s, ours = best_of(lambda: frechet.discrete_frechet(P, Q), args.repeat)
    plain_s, plain = best_of(lambda: plain_one_row(P, Q), args.repeat)
    assert abs(ours - plain) <= 1e-12 * max(1.0, plain), (ours, plain)

    print(f"two {args.n}-point 3-D curves, best of {args.repeat}")
    print(
        f"  compile: s2r cold {cold_compile_s:.2f} s, first call of this process {warm_first_s:.3f} s "
        f"(import {import_s:.2f} s; on-disk cache), plain loop {plain_compile_s:.2f} s"
    )
    print(f"  s2r discrete_frechet      {ours_s * 1e3:9.1f} ms   value {ours:.6f}")
    print(
        f"  plain one-row numba loop  {plain_s * 1e3:9.1f} ms   ratio s2r/plain = {ours_s / plain_s:.2f} "
        f"(required <= 2)"
    )
    if not args.skip_similaritymeasures:
        import similaritymeasures

        t0 = time.perf_counter()
        sm = similaritymeasures.frechet_dist(P, Q)
        sm_s = time.perf_counter() - t0
        assert abs(sm - ours) <= 1e-9 * max(1.0, sm), (sm, ours)
        print(
            f"  similaritymeasures        {sm_s * 1e3:9.1f} ms   speed-up s2r = {sm_s / ours_s:.0f}x "
            f"(required >= 100)"
        )


if __name__ == "__main__":
    main()
