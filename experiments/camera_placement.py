"""Camera calibration and guided placement on the lab (issue 19): the figures of docs/results.md,
"Camera calibration and guided placement".

1. ``calibrate``: ``s2r calibrate --table-plane`` on the lab (the engine entry point),
   ``--calibrations`` times (other pointer positions, other operator draws) per centring error
   of the lab operator (``--centring-std``, m per axis): every pointer position's held-out
   (leave-one-out) error against the true placement.
2. ``held_out``: with the first calibration, ``--held-out`` fresh placements at random spots of
   the tasks' region with a random yaw (the lab operator's ordinary error; the arm at its ready
   pose): the camera's position through the fitted model and through the configured camera's
   exact model, against the truth.
3. ``guided``: ``--scenes`` sampled task scenes (two cubes each) set with the pointer guide and
   ``--objects camera`` through the fitted model: each cube's true distance to its target after
   the guidance, against its first placement's (the operator unguided), and the corrections.

Everything runs on the lab's own clock (repeatable). Writes ``OUT/summary.json`` and prints the
tables of docs/results.md. Example (the run of docs/results.md)::

    python experiments/camera_placement.py --out runs/camera --calibrations 3 --scenes 12
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from s2r_cli.backends.factory import open_backend
from s2r_cli.config import Config, load_config
from s2r_cli.perception import TablePlane, configured_table_plane, perceive
from s2r_cli.rollout import CameraCalibrationRequest, calibrate_camera
from s2r_cli.rollout.camera_world import with_objects
from s2r_cli.rollout.replay import operator_seed
from s2r_cli.rollout.runner import EpisodeRunner
from s2r_cli.tasks import ALL_TASKS, sample_scene

LOCKSTEP = "lab.clock=lockstep"


def _stats(values: list[float]) -> dict[str, float | int]:
    a = np.asarray(values, dtype=np.float64) * 1000
    return {
        "n": int(a.size),
        "median_mm": round(float(np.median(a)), 2),
        "p95_mm": round(float(np.percentile(a, 95)), 2),
        "max_mm": round(float(np.max(a)), 2),
    }


def calibrate(out: Path, stds: list[float], points: int, seeds: int) -> tuple[dict[str, Any], Path]:
    rows: dict[str, Any] = {}
    first: Path | None = None
    for std in stds:
        held: list[float] = []
        res: list[float] = []
        region: list[float] = []
        for seed in range(seeds):  # other pointer positions and other operator draws
            cfg = load_config(
                None, (LOCKSTEP, f"lab.centring_error_std_m={std}", f"lab.seed={seed}")
            )
            overlay = out / f"camera_std{std * 1000:g}mm_seed{seed}.yaml"
            result = calibrate_camera(
                CameraCalibrationRequest(out=overlay, backend="lab", config=cfg, points=points,
                                         seed=seed, overwrite=True)
            )  # fmt: skip
            held += [p.held_out_true_m for p in result.points if p.held_out_true_m is not None]
            res += [p.residual_m for p in result.points if p.residual_m is not None]
            assert result.vs_configured_region_m is not None
            region.append(result.vs_configured_region_m[1])
            first = first or overlay
        rows[f"{std:g}"] = {
            "centring_error_std_m": std,
            "points": points,
            "calibrations": seeds,
            "held_out_vs_true": _stats(held),
            "residual_vs_pointer": _stats(res),
            "vs_configured_region_max_mm": [round(v * 1000, 2) for v in region],
        }
        print(f"calibration, centring std {std * 1000:g} mm: {rows[f'{std:g}']}")
    assert first is not None
    return rows, first


def _park_all(world: Any, cfg: Config) -> None:
    for j, name in enumerate(world.object_names):
        world.teleport(
            name, np.array([0.30 + 0.08 * j, 0.45, cfg.scene.cube_size_m / 2, 0, 0, 0, 1.0])
        )


def held_out(cfg: Config, n: int, seed: int) -> dict[str, Any]:
    fitted = TablePlane.from_dict(cfg.perception.table_plane)
    configured = configured_table_plane(cfg)
    rng = np.random.default_rng(seed)
    errors: dict[str, list[float]] = {"fitted": [], "configured": []}
    missed = 0
    backend = open_backend("lab", cfg)
    try:
        world = backend.world
        _park_all(world, cfg)
        cube = cfg.scene.cubes[0]
        (x0, x1), (y0, y1) = cfg.tasks.region_x_m, cfg.tasks.region_y_m
        for _ in range(n):
            yaw = rng.uniform(-math.pi / 4, math.pi / 4)
            T = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), cfg.scene.cube_size_m / 2,
                          0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])  # fmt: skip
            true = world.place_object(cube.name, T)
            frame = backend.camera.frame()
            for key, plane in (("fitted", fitted), ("configured", configured)):
                s = perceive(
                    frame, plane, (cube,), cfg.perception, cube_size_m=cfg.scene.cube_size_m
                )
                if s[cube.name].xy_m is None:
                    missed += key == "fitted"
                    continue
                errors[key].append(float(np.linalg.norm(np.asarray(s[cube.name].xy_m) - true[:2])))
    finally:
        backend.close()
    out = {k: _stats(v) for k, v in errors.items()}
    out["missed"] = missed
    print(f"held-out placements: {out}")
    return out


def guided(cfg: Config, scenes: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    backend = with_objects(open_backend("lab", cfg), "camera", cfg)
    after: list[float] = []
    before: list[float] = []
    measured: list[float] = []
    rounds: list[int] = []
    try:
        runner = EpisodeRunner(backend, cfg)
        world = backend.world
        q_ready = np.asarray(cfg.robot.ready_q_rad, dtype=np.float64)
        quat = runner.kin.fk(q_ready)[3:]
        for j in range(scenes):
            task = ALL_TASKS[j % len(ALL_TASKS)]
            poses = sample_scene(task, rng, cfg.tasks, cfg.scene)
            _park_all(world.inner, cfg)
            runner.begin_episode(operator_seed(cfg.lab.seed, j))
            n0 = len(world.inner.placements)
            setup = runner.set_scene(poses, q_ready, True, quat)
            firsts: dict[str, float] = {}
            for p in world.inner.placements[n0:]:
                firsts.setdefault(p.name, p.error_m)  # the operator's first, unguided placement
            for p in setup.placements.placements:
                after.append(float(p.error_m or 0.0))
                before.append(firsts[p.name])
                if p.measured_error_m is not None:
                    measured.append(p.measured_error_m)
                rounds.append(int(p.guide_rounds or 0))
            print(f"scene {j} ({task.name}): true errors after guidance "
                  + ", ".join(f"{p.name} {p.error_m * 1000:.1f} mm ({p.guide_rounds} corrections)"
                              for p in setup.placements.placements))  # fmt: skip
    finally:
        backend.close()
    out = {
        "placements": len(after),
        "true_after_guidance": _stats(after),
        "true_before_guidance": _stats(before),
        "measured_after_guidance": _stats(measured),
        "corrections_mean": round(float(np.mean(rounds)), 2),
        "corrections_max": int(np.max(rounds)),
    }
    print(f"guided placement: {out}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--points", type=int, default=9)
    ap.add_argument("--centring-std", type=float, nargs="+", default=[0.0015, 0.003, 0.012])
    ap.add_argument("--calibrations", type=int, default=3, help="per centring error")
    ap.add_argument("--held-out", type=int, default=20)
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cal, overlay = calibrate(args.out, args.centring_std, args.points, args.calibrations)
    cfg = load_config(overlay, (LOCKSTEP,))
    summary = {
        "calibration": cal,
        "held_out": held_out(cfg, args.held_out, args.seed),
        "guided": guided(cfg, args.scenes, args.seed),
        "overlay": str(overlay),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
