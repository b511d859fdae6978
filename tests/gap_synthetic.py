"""Synthetic push episodes as :class:`~s2r_cli.gap.inputs.PairInput`, for the gap-report's
tests and ``bench/bench_gap_report.py``. Not data.

A sim target path shaped like the scripted expert's (ready pose -> above behind the cube ->
down to pushing height -> push -> retract, 8 chunks of 8 targets) and a "measured" path that
follows it at the robot's speed with tracking lag, an offset in the contact phase and noise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from s2r_cli.gap.inputs import PairInput
from s2r_cli.geometry.arrays import F64
from s2r_cli.tasks import ALL_TASKS

_QUAT = np.array([1.0, 0.0, 0.0, 0.0])  # TCP pointing down


def push_targets(
    cube_xy: F64, direction: float, n_chunks: int = 8, k: int = 8
) -> tuple[F64, NDArray[np.int64]]:
    """Start pose + ``n_chunks * k`` targets ``(1 + m*k, 7)`` and their chunk indices."""
    start = np.array([0.307, 0.0, 0.487])
    behind = np.array([cube_xy[0], cube_xy[1] - direction * 0.08, 0.12])
    down = behind.copy()
    down[2] = 0.025
    pushed = down + np.array([0.0, direction * 0.14, 0.0])
    up = pushed.copy()
    up[2] = 0.15
    legs = [(start, behind), (behind, down), (down, pushed), (pushed, up)]
    n = n_chunks * k
    counts = np.maximum(1, np.round(np.array([0.3, 0.2, 0.35, 0.15]) * n).astype(int))
    counts[-1] = n - counts[:-1].sum()
    pts = [start]
    for (a, b), c in zip(legs, counts, strict=True):
        s = np.linspace(0.0, 1.0, c + 1)[1:]
        pts.extend(a + s[:, None] * (b - a))
    xyz = np.array(pts)
    poses = np.column_stack([xyz, np.tile(_QUAT, (len(xyz), 1))])
    chunk = np.concatenate([[0], np.arange(n) // k]).astype(np.int64)
    return poses, chunk


def follow(
    targets: F64,
    rng: np.random.Generator,
    *,
    rate_hz: float = 100.0,
    speed_m_s: float = 0.05,
    lag_s: float = 0.05,
    contact_offset_m: float = 0.004,
    noise_m: float = 0.00005,
    z_contact_m: float = 0.05,
) -> tuple[F64, F64]:
    """A measured path ``(t_s, T_base_tcp)`` tracking the target polyline."""
    xyz = targets[:, :3]
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, cum[-1] / speed_m_s, 1.0 / rate_hz)
    s = t * speed_m_s
    path = np.column_stack([np.interp(s, cum, xyz[:, i]) for i in range(3)])
    # first-order lag (tracking error: corners are cut)
    alpha = 1.0 - np.exp(-1.0 / (rate_hz * lag_s))
    out = np.empty_like(path)
    out[0] = path[0]
    for i in range(1, len(path)):
        out[i] = out[i - 1] + alpha * (path[i] - out[i - 1])
    contact = path[:, 2] <= z_contact_m
    out[contact] += np.array([0.0, 0.5, 0.8]) * contact_offset_m
    out += rng.normal(scale=noise_m, size=out.shape)
    return t, np.column_stack([out, np.tile(_QUAT, (len(out), 1))])


def synthetic_pairs(
    n: int,
    seed: int = 0,
    *,
    rate_hz: float = 100.0,
    speed_m_s: float = 0.05,
    baseline: bool = True,
    objects: bool = True,
) -> list[PairInput]:
    """``n`` pairs cycling through the four tasks; ~2000 measured samples each at the defaults."""
    rng = np.random.default_rng(seed)
    pairs = []
    for i in range(n):
        task = ALL_TASKS[i % len(ALL_TASKS)]
        direction = float(task.direction_vec[1])  # +y: left
        cube = np.array([rng.uniform(0.4, 0.6), rng.uniform(-0.1, 0.1)])
        targets, chunk = push_targets(cube, direction)
        placement = float(abs(rng.normal(0.0, 0.01)))
        t, real = follow(
            targets, rng, rate_hz=rate_hz, speed_m_s=speed_m_s, contact_offset_m=0.004 + placement
        )
        bt, base = follow(
            targets,
            rng,
            rate_hz=rate_hz,
            speed_m_s=speed_m_s,
            contact_offset_m=0.0,
            noise_m=0.00002,
        )
        init_sim = np.array([cube[0], cube[1], 0.025])
        angle = rng.uniform(0.0, 2 * np.pi)
        init_real = init_sim + placement * np.array([np.cos(angle), np.sin(angle), 0.0])
        final_sim = init_sim + np.array([0.0, direction * 0.11, 0.0])
        push_error = np.array([rng.normal(0, 0.003), -direction * 0.01 + rng.normal(0, 0.004), 0.0])
        final_real = init_real + (final_sim - init_sim) + push_error
        pairs.append(
            PairInput(
                episode_id=i,
                task=task.name,
                instruction=task.instruction,
                sim_T_base_tcp=targets,
                sim_chunk_index=chunk,
                real_t_s=t,
                real_T_base_tcp=real,
                success=bool(rng.random() > 0.05),
                placement_error_m=placement,
                object_final_sim=final_sim if objects else None,
                object_final_real=final_real if objects else None,
                object_init_sim=init_sim if objects else None,
                object_init_real=init_real if objects else None,
                baseline_t_s=bt if baseline else None,
                baseline_T_base_tcp=base if baseline else None,
                baseline_success=True if baseline else None,
            )
        )
    return pairs
