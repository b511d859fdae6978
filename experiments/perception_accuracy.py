"""Perception accuracy (issue 19): cube poses from frames of both renderers against the truth.

1. **Unoccluded**: ``--scenes`` random task scenes (``s2r_cli.tasks.sample_scene``, each cube at
   a uniform random yaw), the arm at its ready pose, rendered by PyBullet (sim) and by the lab's
   MuJoCo renderer; :func:`s2r_cli.perception.perceive` with the configured camera's model.
   Reported: detection rate, xy error (median, p95, max, mean bias; mm), yaw error (deg), and
   the alternative feature (the whole blob's centroid at the cube-centre height) beside the
   chosen one (the top face's centroid at the cube-top height).
2. **During pushes**: states (arm joints, finger width, cube poses) of scripted sim experts
   (``s2r generate-experts``) while the TCP is low near the pushed cube, rendered by both
   renderers. The hidden fraction of each cube is the renderer's own: the cube's pixels are where
   a frame with the arm parked (ready pose, behind the cubes) differs from one without cubes,
   and a pixel is hidden where the push frame differs from the parked one. Detection and error
   by hidden fraction.

Seeded; a few minutes on 2 cores. The run of docs/results.md ("Perception")::

    python experiments/perception_accuracy.py --out docs/results/perception_accuracy.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from s2r_cli.backends.lab.still import LabStill
from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.params import sim_params_from_config
from s2r_cli.config import Config
from s2r_cli.experts.episodes import load_episode
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.pose import quat_to_matrix
from s2r_cli.perception import TablePlane, configured_table_plane, perceive_scene, wrap_quarter_turn
from s2r_cli.tasks import ALL_TASKS, sample_scene

Frame = np.ndarray
#: render(q_rad, gripper_width_m, poses) -> RGB frame
Render = Callable[[Any, float, dict[str, F64]], Frame]
HIDDEN_BINS = (0.0, 0.05, 0.25, 0.5, 0.75, 1.0001)
#: a pixel differs between two frames when a channel moves more than this (0-255)
DIFF_LEVEL = 12


def yaw_of(T: F64) -> float:
    R = quat_to_matrix(T[3:7])
    return math.atan2(float(R[1, 0]), float(R[0, 0]))


def with_yaw(T: F64, yaw: float) -> F64:
    out = np.array(T, dtype=np.float64)
    out[3:] = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return out


def random_scenes(cfg: Config, n: int, seed: int) -> list[dict[str, F64]]:
    rng = np.random.default_rng(seed)
    scenes = []
    for i in range(n):
        poses = sample_scene(ALL_TASKS[i % len(ALL_TASKS)], rng, cfg.tasks, cfg.scene)
        scenes.append({k: with_yaw(T, rng.uniform(-math.pi, math.pi)) for k, T in poses.items()})
    return scenes


def stats_mm(errors_m: list[float]) -> dict[str, float | None]:
    if not errors_m:
        return {"median": None, "p95": None, "max": None}
    e = np.asarray(errors_m) * 1000.0
    return {
        "median": round(float(np.median(e)), 3),
        "p95": round(float(np.percentile(e, 95)), 3),
        "max": round(float(e.max()), 3),
    }


def stats_deg(errors_rad: list[float]) -> dict[str, float | None]:
    if not errors_rad:
        return {"median": None, "p95": None}
    e = np.degrees(np.abs(errors_rad))
    return {"median": round(float(np.median(e)), 3), "p95": round(float(np.percentile(e, 95)), 3)}


def configs(cfg: Config) -> dict[str, Config]:
    """The configuration of each feature (``perception.feature``), the default first."""
    out = {cfg.perception.feature: cfg}
    for feature in ("blob", "top_face"):
        if feature not in out:
            pc = cfg.perception.model_copy(update={"feature": feature})
            out[feature] = cfg.model_copy(update={"perception": pc})
    return out


def unoccluded(
    cfg: Config, backend: str, render: Render, scenes: list[dict[str, F64]]
) -> dict[str, Any]:
    """Per feature: detection, xy and yaw errors, on the same frames."""
    q0, w0 = cfg.robot.ready_q_rad, cfg.robot.gripper_open_width_m
    frames = [render(q0, w0, poses) for poses in scenes]
    out: dict[str, Any] = {}
    for feature, fcfg in configs(cfg).items():
        plane = configured_table_plane(fcfg, backend)
        ideal = TablePlane.from_camera(cfg.camera, plane.z_m)
        xy_err, yaw_err, bias, uv_off, fractions = [], [], [], [], []
        found = total = 0
        t0 = time.perf_counter()
        sightings = [perceive_scene(frame, plane, fcfg) for frame in frames]
        t_perceive = time.perf_counter() - t0
        for poses, seen in zip(scenes, sightings, strict=True):
            for cube in cfg.scene.cubes:
                T, s = poses[cube.name], seen[cube.name]
                total += 1
                if s.xy_m is None or s.yaw_rad is None or s.uv_px is None:
                    continue
                found += 1
                d = np.subtract(s.xy_m, T[:2])
                xy_err.append(float(np.linalg.norm(d)))
                bias.append(d)
                yaw_err.append(float(wrap_quarter_turn(s.yaw_rad - yaw_of(T))))
                uv_off.append(np.subtract(s.uv_px, ideal.to_pixel(T[:2])[0]))
                fractions.append(s.visible_fraction)
        out[feature] = {
            "table_plane_z_m": plane.z_m,
            "cubes": total,
            "detection_rate": round(found / total, 4),
            "xy_error_mm": stats_mm(xy_err),
            "xy_bias_mm": [round(float(v) * 1000, 3) for v in np.mean(bias, axis=0)],
            "yaw_error_deg": stats_deg(yaw_err),
            "visible_fraction": {
                "min": round(float(np.min(fractions)), 3),
                "median": round(float(np.median(fractions)), 3),
            },
            "uv_offset_from_ideal_pinhole_px": [round(float(v), 3) for v in np.mean(uv_off, 0)],
            "perceive_ms_per_frame": round(1000 * t_perceive / len(frames), 3),
        }
    return out


def push_states(
    experts: Path, every: int, cfg: Config
) -> list[tuple[Any, float, dict[str, F64], str]]:
    """(q, width, poses, pushed cube) at every ``every``-th state sample while the TCP is below
    the approach height and within 10 cm (xy) of the pushed cube."""
    states = []
    for path in sorted(experts.glob("episode_*.npz")):
        ep = load_episode(path, with_images=False)
        pushed = next(t.color for t in ALL_TASKS if t.name == ep.task)
        i_cube = ep.object_index(pushed)
        near = np.linalg.norm(ep.T_base_tcp[:, :2] - ep.object_poses[:, i_cube, :2], axis=1)
        low = (ep.T_base_tcp[:, 2] < cfg.expert.approach_z_m - 0.01) & (near < 0.10)
        for i in np.flatnonzero(low)[::every]:
            poses = {n: ep.object_poses[i, k] for k, n in enumerate(ep.object_names)}
            states.append((ep.q_rad[i], float(ep.gripper_width_m[i]), poses, pushed))
    return states


def pushes(cfg: Config, backend: str, render: Render, states: list[Any]) -> dict[str, Any]:
    plane = configured_table_plane(cfg, backend)
    q0, w0 = cfg.robot.ready_q_rad, cfg.robot.gripper_open_width_m
    away = {
        c.name: np.array([3.0, 3.0 + i, 0.025, 0, 0, 0, 1.0]) for i, c in enumerate(cfg.scene.cubes)
    }
    empty = render(q0, w0, away).astype(np.int16)
    ideal = TablePlane.from_camera(cfg.camera, cfg.scene.cube_size_m)
    rows: list[tuple[float, bool, float | None, float | None]] = []
    for q, width, poses, _ in states:
        frame = render(q, width, poses)
        parked = render(q0, w0, poses).astype(np.int16)
        cube_px = np.abs(parked - empty).max(axis=2) > DIFF_LEVEL
        shown = np.abs(frame.astype(np.int16) - parked).max(axis=2) <= DIFF_LEVEL
        out = perceive_scene(frame, plane, cfg)
        _, labels = cv2.connectedComponents(cube_px.astype(np.uint8), connectivity=8)
        for cube in cfg.scene.cubes:
            T = poses[cube.name]
            uv = ideal.to_pixel(T[:2])[0]  # assign the cube's pixels: the blob at its centre
            j, i = (
                int(np.clip(uv[1], 0, cfg.camera.height - 1)),
                int(np.clip(uv[0], 0, cfg.camera.width - 1)),
            )
            lab_id = labels[j, i]
            if lab_id == 0:
                continue  # the cube's centre is off its own pixels (off-image): not counted
            own = labels == lab_id
            hidden = 1.0 - float((own & shown).sum()) / float(own.sum())
            s = out[cube.name]
            if s.xy_m is None or s.yaw_rad is None:
                rows.append((hidden, False, None, None))
            else:
                err = float(np.linalg.norm(np.subtract(s.xy_m, T[:2])))
                rows.append((hidden, True, err, float(wrap_quarter_turn(s.yaw_rad - yaw_of(T)))))
    bins = []
    for lo, hi in itertools.pairwise(HIDDEN_BINS):
        sel = [r for r in rows if lo <= r[0] < hi]
        det = [r for r in sel if r[1]]
        bins.append(
            {
                "hidden_fraction": [lo, min(hi, 1.0)],
                "cubes": len(sel),
                "detection_rate": round(len(det) / len(sel), 4) if sel else None,
                "xy_error_mm": stats_mm([r[2] for r in det if r[2] is not None]),
                "yaw_error_deg": stats_deg([r[3] for r in det if r[3] is not None]),
            }
        )
    return {"states": len(states), "cube_sightings": len(rows), "by_hidden_fraction": bins}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/results/perception_accuracy.json"))
    ap.add_argument("--scenes", type=int, default=200, help="random scenes per renderer")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--experts-per-task", type=int, default=5, help="scripted pushes per task")
    ap.add_argument("--every", type=int, default=6, help="every n-th state sample of a push")
    args = ap.parse_args(argv)
    cfg = Config()
    scenes = random_scenes(cfg, args.scenes, args.seed)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        experts = Path(tmp) / "experts"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "s2r_cli",
                "generate-experts",
                "-n",
                str(args.experts_per_task),
                "--seed",
                str(args.seed),
                "--out",
                str(experts),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        states = push_states(experts, args.every, cfg)
    result: dict[str, Any] = {
        "command": "python experiments/perception_accuracy.py " + " ".join(argv or sys.argv[1:]),
        "camera": cfg.camera.model_dump(mode="json"),
        "perception": cfg.perception.model_dump(mode="json"),
        "scenes": args.scenes,
        "seed": args.seed,
        "unoccluded": {},
        "pushes": {},
    }
    with SimBackend(sim_params_from_config(cfg)) as sim:

        def sim_render(q: Any, width: float, poses: dict[str, F64]) -> Frame:
            sim.reset(
                np.asarray(q), poses, gripper_closed=width < 0.5 * cfg.robot.gripper_open_width_m
            )
            return sim.camera.frame()

        result["unoccluded"]["sim"] = unoccluded(cfg, "sim", sim_render, scenes)
        result["pushes"]["sim"] = pushes(cfg, "sim", sim_render, states)
        print("sim", json.dumps(result["unoccluded"]["sim"]), flush=True)
    with LabStill(cfg) as lab:
        result["unoccluded"]["lab"] = unoccluded(cfg, "lab", lab.frame, scenes)
        result["pushes"]["lab"] = pushes(cfg, "lab", lab.frame, states)
        print("lab", json.dumps(result["unoccluded"]["lab"]), flush=True)
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out} ({result['wall_s']} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
