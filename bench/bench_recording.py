"""Episode recording cost: 60 s of 100 Hz state + 64 RGB images 256x256 into one MCAP bag.

Baseline, measured in the same run: the *same* CDR serialisation (``CdrEncoder``, the code the
recorder's writer thread runs) of the same messages, without writing anything. Reported:

- throughput: wall and process-CPU time of the whole recording (open -> close, incl. metadata,
  fsync and the atomic rename) vs the baseline; the ratio is the price of the bag file itself.
  CPU time is the robust figure on a shared machine (wall time includes other processes);
- the robot's view: time the *caller* spends in ``on_state`` / ``record_image`` (what the
  driver's sampler thread and the executor pay), mean and worst call;
- paced (the realistic case): a real 100 Hz sampler thread for ``--paced-s`` seconds while the
  main thread records images, reporting sampler tick lateness and the ``on_state`` call time:
  without recording, with ``EpisodeRecorder``, and with serialise+write done inline in
  ``on_state`` (what the writer thread saves the sampler), and the process CPU share.
  Tick lateness is dominated by the OS scheduler when the machine is loaded: compare rows.
- read-back time of ``read_episode_bag`` + all images.

Run: ``.venv/bin/python bench/bench_recording.py [--seconds 60] [--images 64] [--paced-s 5]``
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from s2r_cli.backends.base import RobotState
from s2r_cli.recording import topics as tp
from s2r_cli.recording.cdr import CdrEncoder, stamp_ns, typestore
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.recording.writer import EpisodeRecorder

RATE_HZ = 100.0
METADATA = {
    "episode_id": 0,
    "task": "push_left_red",
    "instruction": "push the red cube to the left",
    "experts": None,
    "calibration": None,
    "backend": "bench",
    "executor": "none",
    "config": {},
}


def make_data(seconds: float, n_images: int, size: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = round(seconds * RATE_HZ)
    t = 1.0 + np.arange(n) / RATE_HZ
    q = rng.uniform(-1, 1, (n, 7))
    dq = rng.uniform(-1, 1, (n, 7))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    tcp = np.hstack([rng.uniform(0.2, 0.6, (n, 3)), quat])
    width = rng.uniform(0, 0.08, n)
    states = [RobotState(float(t[i]), q[i], dq[i], tcp[i], float(width[i])) for i in range(n)]
    images = rng.integers(0, 256, (n_images, size, size, 3), dtype=np.uint8)
    image_at = np.linspace(0, n - 1, n_images).astype(int)  # state index after which a frame comes
    return states, images, image_at


def baseline(states, images, image_at) -> tuple[float, float]:
    """The same serialisation as the recorder, no file. Returns (wall s, process CPU s)."""
    enc = CdrEncoder()
    p0 = time.process_time()
    t0 = time.perf_counter()
    j = 0
    for i, s in enumerate(states):
        ns = stamp_ns(s.t_s)
        enc.joint_states(ns, s.q_rad, s.dq_rad_s, s.gripper_width_m)
        enc.pose_stamped(ns, s.T_base_tcp)
        enc.gripper_width(ns, s.gripper_width_m)
        while j < len(image_at) and image_at[j] == i:
            enc.image(ns, images[j])
            j += 1
    return time.perf_counter() - t0, time.process_time() - p0


def record(path: Path, states, images, image_at) -> dict[str, float]:
    in_calls = 0.0
    worst = 0.0
    p0 = time.process_time()
    t0 = time.perf_counter()
    rec = EpisodeRecorder(path, METADATA, t_start_s=states[0].t_s).open()
    j = 0
    for i, s in enumerate(states):
        c0 = time.perf_counter()
        rec.on_state(s)
        while j < len(image_at) and image_at[j] == i:
            rec.record_image(s.t_s, images[j])
            j += 1
        dt = time.perf_counter() - c0
        in_calls += dt
        worst = max(worst, dt)
    c0 = time.perf_counter()
    rec.close()
    close_s = time.perf_counter() - c0
    return {
        "wall_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - p0,
        "in_calls_s": in_calls,
        "worst_call_s": worst,
        "close_s": close_s,
    }


class InlineRecorder:
    """Comparison only: the same serialisation + rosbags write done synchronously inside
    ``on_state`` (what a recorder without a writer thread would make the sampler pay)."""

    def __init__(self, path: Path) -> None:
        self.enc = CdrEncoder()
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        ts = typestore()
        self.c = {
            t.name: self.writer.add_connection(t.name, t.msgtype, typestore=ts) for t in tp.TOPICS
        }

    def on_state(self, s: RobotState) -> None:
        ns = stamp_ns(s.t_s)
        w, c, enc = self.writer, self.c, self.enc
        w.write(
            c[tp.JOINT_STATES], ns, enc.joint_states(ns, s.q_rad, s.dq_rad_s, s.gripper_width_m)
        )
        w.write(c[tp.TCP_POSE], ns, enc.pose_stamped(ns, s.T_base_tcp))
        w.write(c[tp.GRIPPER_WIDTH], ns, enc.gripper_width(ns, s.gripper_width_m))

    def record_image(self, t_s: float, rgb: np.ndarray) -> None:
        ns = stamp_ns(t_s)
        self.writer.write(self.c[tp.IMAGE], ns, self.enc.image(ns, rgb))

    def close(self) -> None:
        self.writer.close()


def paced(rec: EpisodeRecorder | InlineRecorder | None, seconds: float, images, image_hz: float):
    """A 100 Hz sampler thread (absolute deadlines, like the driver's) calling ``on_state`` + the
    main thread recording frames at ``image_hz``. Returns tick lateness and on_state call time
    percentiles in ms (``rec=None``: the same loops without recording)."""
    period = 1.0 / RATE_HZ
    n = round(seconds * RATE_HZ)
    late = np.zeros(n)
    call = np.zeros(n)
    q = np.zeros(7)
    tcp = np.array([0.4, 0, 0.3, 0, 0, 0, 1.0])
    p0 = time.process_time()
    start = time.perf_counter()

    def sampler() -> None:
        for i in range(n):
            deadline = start + i * period
            now = time.perf_counter()
            if deadline > now:
                time.sleep(deadline - now)
            t1 = time.perf_counter()
            late[i] = t1 - deadline
            if rec is not None:
                rec.on_state(RobotState(1.0 + i * period, q, q, tcp, 0.04))
            call[i] = time.perf_counter() - t1

    th = threading.Thread(target=sampler)
    th.start()
    k = 0
    while th.is_alive():
        if rec is not None:
            rec.record_image(1.0 + k / image_hz, images[k % len(images)])
        k += 1
        time.sleep(1.0 / image_hz)
    th.join()
    if rec is not None:
        rec.close()
    cpu_share = (time.process_time() - p0) / (time.perf_counter() - start)

    def pct(a: np.ndarray) -> str:
        p50, p99, mx = np.percentile(a, 50) * 1e3, np.percentile(a, 99) * 1e3, a.max() * 1e3
        return f"{p50:.3f}/{p99:.3f}/{mx:.2f}"

    return pct(late), pct(call), cpu_share


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--images", type=int, default=64)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--paced-s", type=float, default=5.0)
    args = ap.parse_args()

    states, images, image_at = make_data(args.seconds, args.images, args.size)
    n_msgs = 3 * len(states) + len(images)
    print(
        f"episode: {args.seconds:.0f} s at {RATE_HZ:.0f} Hz = {len(states)} states "
        f"({3 * len(states)} messages) + {len(images)} images {args.size}x{args.size}"
    )
    tmp = Path(tempfile.mkdtemp(prefix="s2r-bench-rec-"))
    try:
        bases = [baseline(states, images, image_at) for _ in range(args.repeat)]
        base, base_cpu = min(b[0] for b in bases), min(b[1] for b in bases)
        runs = [
            record(tmp / f"bags{r}" / "episode_000000", states, images, image_at)
            for r in range(args.repeat)
        ]
        best = min(runs, key=lambda r: r["wall_s"])
        rec_cpu = min(r["cpu_s"] for r in runs)
        bag = tmp / f"bags{runs.index(best)}" / "episode_000000"
        size_mb = sum(f.stat().st_size for f in bag.iterdir()) / 1e6
        t0 = time.perf_counter()
        ep = read_episode_bag(bag, required=())
        read_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        ep.images(range(ep.n_images))
        img_s = time.perf_counter() - t0

        print("unpaced (all samples as fast as possible), best of", args.repeat)
        print(
            f"  baseline  CDR serialisation only     wall {base:7.3f} s  CPU {base_cpu:7.3f} s"
            f"  ({base_cpu / n_msgs * 1e6:.1f} us CPU/msg)"
        )
        print(
            f"  recording open -> close (written)    wall {best['wall_s']:7.3f} s  CPU {rec_cpu:7.3f} s"
            f"  ratio wall {best['wall_s'] / base:.2f}x, CPU {rec_cpu / base_cpu:.2f}x baseline"
            f"  ({size_mb:.1f} MB bag)"
        )
        print(
            f"  caller time in on_state/record_image {best['in_calls_s']:7.3f} s"
            f" = {best['in_calls_s'] / base:.2f}x baseline,"
            f" {best['in_calls_s'] / len(states) * 1e6:.1f} us per sample,"
            f" worst call {best['worst_call_s'] * 1e3:.2f} ms; close {best['close_s'] * 1e3:.0f} ms"
        )
        print(
            f"  recording CPU = {rec_cpu / args.seconds * 100:.1f} % of one core over the"
            f" episode's {args.seconds:.0f} s"
        )
        print(f"read back: read_episode_bag {read_s:.3f} s, all {ep.n_images} images {img_s:.3f} s")
        if args.paced_s > 0:
            image_hz = args.images / args.seconds * 8  # 8x the action rate: a pessimistic load
            print(
                f"paced {args.paced_s:.0f} s: 100 Hz sampler thread + {image_hz:.1f} Hz frames on "
                "the main thread; p50/p99/max in ms"
            )
            rows = [
                ("no recording", None),
                (
                    "EpisodeRecorder (writer thread)",
                    EpisodeRecorder(tmp / "p1" / "e", METADATA, t_start_s=1.0).open(),
                ),
                ("inline serialise+write (comparison)", InlineRecorder(tmp / "p2")),
            ]
            for name, rec in rows:
                late, call, cpu = paced(rec, args.paced_s, images, image_hz)
                print(
                    f"  {name:38s} tick lateness {late:>20s}   on_state call {call:>18s}"
                    f"   process CPU {cpu * 100:5.1f} % of a core"
                )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
