"""Cost of :func:`s2r_cli.perception.perceive` on one frame, against the frame's capture.

Per round, on the same scene (two cubes at known poses, the arm at its ready pose):

- ``capture sim``: ``SimCamera.frame()`` (PyBullet's TinyRenderer), the sim backend's capture;
- ``capture lab``: ``LabStill.frame()`` (the lab's MuJoCo renderer process, the lab's capture);
- ``perceive sim`` / ``perceive lab``: both cubes located in that frame, OpenCV on one thread
  (``cv2.setNumThreads(1)``), this process pinned to one core where the OS allows (the lab's
  renderer process is not).

- ``hidden sim`` / ``hidden lab``: ``perceive`` of a frame where the lowered hand hides a
  quarter of the red cube, whose position then comes from the silhouette fit
  (``perception.occlusion_fit_below``), the costly case.

Rounds are interleaved and the median per round is reported (a shared 2-core machine swings
single timings by 2x); ratios are against the capture of the same frame. The issue's goal:
<= 5 ms per 256x256 frame on one core.

Run: ``.venv/bin/python bench/bench_perception.py [--rounds 30] [--size 256]
[--json docs/results/perception_cost.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from s2r_cli.backends.lab.still import LabStill
from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.params import sim_params_from_config
from s2r_cli.config import Config
from s2r_cli.geometry.kinematics import READY_Q_RAD, FR3Kinematics
from s2r_cli.perception import configured_table_plane, perceive_scene

CUBES = {
    "red": np.array([0.5, -0.1, 0.025, 0.0, 0.0, 0.19867, 0.98007]),
    "blue": np.array([0.45, 0.12, 0.025, 0.0, 0.0, 0.0, 1.0]),
}
HIDDEN = {
    "red": np.array([0.45, 0.0, 0.025, 0.0, 0.0, 0.0, 1.0]),
    "blue": np.array([0.5, 0.2, 0.025, 0.0, 0.0, 0.0, 1.0]),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--size", type=int, default=256, help="frame width and height (px)")
    ap.add_argument("--json", type=Path, default=None, help="also write the medians here")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cfg = Config()
    cam = cfg.camera.model_copy(update={"width": args.size, "height": args.size})
    cfg = cfg.model_copy(update={"camera": cam})
    names = (
        "capture sim",
        "perceive sim",
        "hidden sim",
        "capture lab",
        "perceive lab",
        "hidden lab",
    )
    t: dict[str, list[float]] = {k: [] for k in names}
    kin = FR3Kinematics()
    goal = kin.fk(READY_Q_RAD)
    goal[:3] = (0.5, 0.0, 0.06)  # the hand in front of the red cube of HIDDEN
    q_hide = kin.ik(goal, np.array(READY_Q_RAD))
    with SimBackend(sim_params_from_config(cfg)) as sim, LabStill(cfg) as lab:
        if hasattr(os, "sched_setaffinity"):  # after the renderer's process started: not it
            os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        sim.reset(object_poses=CUBES)
        planes = {
            "sim": configured_table_plane(cfg, "sim"),
            "lab": configured_table_plane(cfg, "lab"),
        }
        q0, w0 = cfg.robot.ready_q_rad, cfg.robot.gripper_open_width_m
        capture = {"sim": sim.camera.frame, "lab": lambda: lab.frame(q0, w0, CUBES)}
        sim.reset(q_hide, HIDDEN)
        hidden = {"sim": sim.camera.frame(), "lab": lab.frame(q_hide, w0, HIDDEN)}
        sim.reset(object_poses=CUBES)
        for world in ("sim", "lab"):  # warm up: first calls compile, allocate, fill caches
            seen = perceive_scene(capture[world](), planes[world], cfg)
            assert all(s.xy_m is not None for s in seen.values()), seen
            red = perceive_scene(hidden[world], planes[world], cfg)["red"]
            assert red.xy_m is not None and red.visible_fraction < 0.9, red
        for _ in range(args.rounds):
            for world in ("sim", "lab"):
                t0 = time.perf_counter()
                frame = capture[world]()
                t1 = time.perf_counter()
                perceive_scene(frame, planes[world], cfg)
                t2 = time.perf_counter()
                perceive_scene(hidden[world], planes[world], cfg)
                t3 = time.perf_counter()
                t[f"capture {world}"].append(t1 - t0)
                t[f"perceive {world}"].append(t2 - t1)
                t[f"hidden {world}"].append(t3 - t2)
    med = {k: statistics.median(v) for k, v in t.items()}
    print(f"{args.size}x{args.size} px, {args.rounds} rounds, median per frame, 1 core:")
    for k, v in med.items():
        print(f"  {k:<13} {1000 * v:8.2f} ms")
    for world in ("sim", "lab"):
        ratio = med[f"perceive {world}"] / med[f"capture {world}"]
        hid = med[f"hidden {world}"] / med[f"capture {world}"]
        print(f"  perceive / capture {world}: {ratio:.3f} (a cube partly hidden: {hid:.3f})")
    if args.json is not None:
        doc = {
            "size_px": args.size,
            "rounds": args.rounds,
            "median_ms": {k: 1000 * v for k, v in med.items()},
        }
        args.json.write_text(json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    main()
