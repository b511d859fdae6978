"""Export throughput of ``s2r export-lerobot`` vs LeRobot's own writing of the same frames.

Sources built first (untimed): a replay-like session of ``--episodes`` bags recorded with the
project's ``EpisodeRecorder`` (100 Hz state, one 256x256 RGB image per action, ``--actions``
actions per episode), and an expert set of the same size (``s2r_cli.experts.episodes`` files with images).

Baseline, measured in the same run: ``LeRobotDataset.create`` + ``add_frame`` + ``save_episode``
+ ``finalize`` on the very frames the export produces, already in memory, with the same create
parameters (fps, features, codec, image-writer threads). The export is timed end to end through
``export_lerobot`` (open the source, read every bag/file, as-of alignment, sidecar, summary).
The ratio export/baseline is the overhead of s2r's part; target <= 1.25x.

Run: ``.venv/bin/python bench/bench_export.py [--episodes 8] [--actions 64] [--size 256] [--repeats 2]``
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from sessions import mark_episode  # the tests' way of recording an episode's outcome

from s2r_cli.backends.base import RobotState
from s2r_cli.export import ExportConfig, export_lerobot
from s2r_cli.export.lerobot_writer import (
    ACTION_KEY,
    IMAGE_PREFIX,
    JOINTS_KEY,
    ROBOT_TYPE,
    STATE_KEY,
    _quiet,
    dataset_features,
    require_lerobot,
)
from s2r_cli.export.sources import open_source
from s2r_cli.recording.writer import EpisodeRecorder


def image(e: int, t: int, size: int) -> np.ndarray:
    """A smooth scene-like frame with a moving block (codec cost close to a rendered scene)."""
    yy, xx = np.mgrid[0:size, 0:size]
    img = np.empty((size, size, 3), dtype=np.uint8)
    img[..., 0] = (60 + xx // 2 + 2 * t) % 256
    img[..., 1] = (90 + yy // 2 + 17 * e) % 256
    img[..., 2] = 140
    x0 = (10 + 3 * t) % (size - size // 8)
    img[size // 3 : size // 3 + size // 8, x0 : x0 + size // 8] = (220, 30, 30)
    return img


def make_session(folder: Path, n_episodes: int, n_actions: int, size: int, k: int = 8) -> None:
    from s2r_cli.storage.session import Session

    session = Session.create(
        folder, kind="replay", experts=None, backend="bench", executor="joint", config={}
    )
    for e in range(n_episodes):
        rng = np.random.default_rng(e)
        t0 = 10.0 + 100 * e
        act_t = t0 + 0.05 + 0.3 * np.arange(n_actions)
        chunks = np.zeros((n_actions // k, k, 8))
        chunks[..., :3] = rng.normal(0, 0.01, chunks[..., :3].shape)
        chunks[..., 6] = 1.0
        events = [(float(t), 0, j) for j, t in enumerate(np.arange(t0, act_t[-1] + 0.3, 0.01))]
        events += [(float(t), 1, i) for i, t in enumerate(act_t)]
        events.sort(key=lambda x: (x[0], x[1]))
        meta = {
            "episode_id": e,
            "task": "push_left_red",
            "instruction": "push the red cube to the left",
            "experts": None,
            "calibration": None,
            "backend": "bench",
            "executor": "joint",
            "config": {},
        }
        bag = f"bags/episode_{e:06d}"
        with EpisodeRecorder(folder / bag, meta, t_start_s=t0) as rec:
            for t, kind, i in events:
                if kind == 0:
                    rec.on_state(
                        RobotState(t, np.sin(0.01 * i + np.arange(7)), np.zeros(7),
                                   np.array([0.4 + 1e-4 * i, 0, 0.2, 0, 1.0, 0, 0]), 0.08)
                    )  # fmt: skip
                else:
                    if i % k == 0:
                        rec.record_chunk(t, chunks[i // k])
                    rec.record_target(t, np.array([0.4, 0, 0.2, 0, 1.0, 0, 0]), 0.0)
                    rec.record_image(t, image(e, i, size))
        mark_episode(
            session, e, "success", task=meta["task"], instruction=meta["instruction"], bag=bag
        )


def make_expert_set(folder: Path, n_episodes: int, n_actions: int, size: int, k: int = 8) -> None:
    from s2r_cli.config import Config
    from s2r_cli.experts.episodes import ExpertEpisode, episode_filename, save_episode
    from s2r_cli.experts.expert_set import Manifest, ManifestEntry
    from s2r_cli.geometry.chunks import chain_open_loop

    folder.mkdir(parents=True)
    entries = []
    for e in range(n_episodes):
        rng = np.random.default_rng(e)
        init = np.array([0.45, 0.0, 0.3, 1.0, 0, 0, 0])
        chunks = np.zeros((n_actions // k, k, 8))
        chunks[..., :3] = rng.normal(0, 0.005, chunks[..., :3].shape)
        chunks[..., 6] = 1.0
        tgt = chain_open_loop(init, chunks)
        n = round(n_actions * 0.3 / 0.01) + 10
        t_s = np.arange(n) * 0.01
        ep = ExpertEpisode(
            episode_id=e, task="push_left_red", instruction="push the red cube to the left", seed=0,
            success=True, executor="joint", object_names=("red", "blue"),
            init_object_poses=np.tile([0.5, 0, 0.025, 0, 0, 0, 1.0], (2, 1)), init_q_rad=np.zeros(7),
            init_T_base_tcp=init, chunks=chunks, target_T_base_tcp=tgt.T_base_tcp,
            target_gripper=tgt.gripper, t_s=t_s, T_base_tcp=np.tile(init, (n, 1)),
            q_rad=np.zeros((n, 7)), gripper_width_m=np.full(n, 0.08),
            object_poses=np.tile([0.5, 0, 0.025, 0, 0, 0, 1.0], (n, 2, 1)),
            action_t_s=0.05 + 0.3 * np.arange(n_actions),
            images=np.stack([image(e, i, size) for i in range(n_actions)]),
        )  # fmt: skip
        save_episode(folder / episode_filename(e), ep, "bench")
        entries.append(ManifestEntry(e, ep.task, episode_filename(e), True, 1))
    Manifest("bench", Config().model_dump(mode="json"), 0, ("push_left_red",), n_episodes, True,
             None, True, tuple(entries)).write(folder)  # fmt: skip


def baseline(
    frames: list[list[dict]], out: Path, fps: int, hw: tuple[int, int], cfg: ExportConfig
) -> float:
    """LeRobot alone: create + add_frame + save_episode + finalize on in-memory frames."""
    LeRobotDataset = require_lerobot()
    with _quiet():
        t = time.perf_counter()
        ds = LeRobotDataset.create(
            "local/bench_baseline", fps=fps, features=dataset_features({"front": hw}), root=out,
            robot_type=ROBOT_TYPE, use_videos=True, image_writer_threads=cfg.image_writer_threads,
            video_backend="pyav", vcodec=cfg.vcodec,
        )  # fmt: skip
        for episode in frames:
            for f in episode:
                ds.add_frame(dict(f))
            ds.save_episode()
        ds.stop_image_writer()
        ds.finalize()
        return time.perf_counter() - t


def frames_of(source: Path, cfg: ExportConfig) -> list[list[dict]]:
    src = open_source(source, cfg)
    out = []
    for entry in src.episodes():
        ep = src.load(entry)
        img = ep.images["front"]
        state, joints, action = (a.astype(np.float32) for a in (ep.state, ep.joints, ep.action))
        out.append([
            {IMAGE_PREFIX + "front": img[i], STATE_KEY: state[i], JOINTS_KEY: joints[i],
             ACTION_KEY: action[i], "task": ep.instruction}
            for i in range(ep.n_frames)
        ])  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--actions", type=int, default=64)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    cfg = ExportConfig()
    tmp = Path(tempfile.mkdtemp(prefix="s2r-bench-export-"))
    try:
        t = time.perf_counter()
        make_session(tmp / "session", args.episodes, args.actions, args.size)
        make_expert_set(tmp / "experts", args.episodes, args.actions, args.size)
        print(f"sources: {args.episodes} episodes x {args.actions} actions, {args.size}x{args.size} "
              f"images, built in {time.perf_counter() - t:.1f} s (untimed)")  # fmt: skip
        require_lerobot()
        n_frames = args.episodes * args.actions
        results: dict[str, dict[str, list[float]]] = {}
        for name in ("session", "experts"):
            frames = frames_of(tmp / name, cfg)
            times: dict[str, list[float]] = {"baseline": [], "export": []}
            for r in range(args.repeats):
                times["baseline"].append(
                    baseline(frames, tmp / f"base_{name}_{r}", 3, (args.size, args.size), cfg)
                )
                t = time.perf_counter()
                s = export_lerobot(tmp / name, tmp / f"out_{name}_{r}", "local/bench", config=cfg)
                times["export"].append(time.perf_counter() - t)
                assert s.frames == n_frames and s.fps == 3, (s.frames, s.fps)
            results[name] = times
        print(
            f"{'source':<10}{'baseline s':>12}{'export s':>10}{'base fr/s':>11}{'export fr/s':>13}{'ratio':>8}"
        )
        for name, times in results.items():
            b, x = statistics.median(times["baseline"]), statistics.median(times["export"])
            print(
                f"{name:<10}{b:>12.2f}{x:>10.2f}{n_frames / b:>11.1f}{n_frames / x:>13.1f}{x / b:>7.2f}x"
            )
        print(f"(median of {args.repeats} runs each; {n_frames} frames per run; codec {cfg.vcodec}; "
              f"ratio = export / LeRobot add_frame+save_episode baseline, target <= 1.25x)")  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
