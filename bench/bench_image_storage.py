"""Training throughput of a vision ACT on one export stored two ways: AV1 video (LeRobot's
default, the baseline) and PNG images (``export-lerobot --image-storage images``).

One expert set with images is exported twice, once per storage; ``lerobot-train`` then trains
the experiment runner's vision ACT (``experiments/policy_transfer.py``'s sizes: ``dim_model``
128, batch 8, no pretrained backbone, one torch thread) for ``--steps`` steps on each, in
turn, ``--rounds`` times. From its own log lines (``data_s``: fetching and preprocessing a
batch, ``updt_s``: forward, backward, step; means over ``--log-freq`` steps, the first line
left out as warm-up) the bench reports samples per second and the share of data loading.

Run: ``.venv/bin/python bench/bench_image_storage.py [--experts-per-task 3] [--steps 60]
[--json docs/results/image_storage.json]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
STORAGES = ("video", "images")
LOG_LINE = re.compile(r"updt_s:(?P<updt>[0-9.]+) data_s:(?P<data>[0-9.]+)")


def s2r(*args: str) -> None:
    subprocess.run([str(BIN / "s2r"), *args], check=True, capture_output=True)


def train(dataset: Path, out: Path, steps: int, batch: int, log_freq: int) -> tuple[float, float]:
    """Mean ``(data_s, updt_s)`` per step of one ``lerobot-train`` run (warm-up left out)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.chunk_size=8",
        "--policy.n_action_steps=8",
        "--policy.dim_model=128",
        "--policy.n_heads=4",
        "--policy.dim_feedforward=512",
        "--policy.n_encoder_layers=2",
        "--policy.n_decoder_layers=1",
        "--policy.use_vae=false",
        "--policy.pretrained_backbone_weights=null",
        f"--batch_size={batch}",
        f"--steps={steps}",
        "--num_workers=0",
        f"--log_freq={log_freq}",
        "--save_checkpoint=false",
        "--wandb.enable=false",
        "--dataset.video_backend=pyav",
        f"--dataset.repo_id=local/{dataset.name}",
        f"--dataset.root={dataset}",
        f"--output_dir={out}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    lines = [m for m in LOG_LINE.finditer(done.stdout + done.stderr)][1:]
    if not lines:
        raise SystemExit(f"no training log lines from {' '.join(cmd)}")
    data = statistics.fmean(float(m["data"]) for m in lines)
    updt = statistics.fmean(float(m["updt"]) for m in lines)
    return data, updt


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--experts-per-task", type=int, default=3)
    p.add_argument("--image-size", default="96x96", help="camera HxW (the runner's)")
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--log-freq", type=int, default=10)
    p.add_argument("--rounds", type=int, default=1)
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = p.parse_args()
    h, w = args.image_size.split("x")
    cam = ["--set", f"camera.height={h}", "--set", f"camera.width={w}"]
    with tempfile.TemporaryDirectory(prefix="s2r_bench_storage_") as tmp:
        root = Path(tmp)
        experts = root / "experts"
        t0 = time.perf_counter()
        s2r("generate-experts", "-n", str(args.experts_per_task), "--images", "--out",
            str(experts), *cam)  # fmt: skip
        print(f"experts: {4 * args.experts_per_task} episodes in {time.perf_counter() - t0:.0f} s")
        for storage in STORAGES:
            t0 = time.perf_counter()
            s2r("export-lerobot", "--source", str(experts), "--out", str(root / storage),
                "--repo-id", f"local/{storage}", "--env-state", "task,time",
                "--image-storage", storage)  # fmt: skip
            size = sum(f.stat().st_size for f in (root / storage).rglob("*") if f.is_file())
            print(f"export {storage}: {time.perf_counter() - t0:.0f} s, {size / 1e6:.1f} MB")
        rates: dict[str, list[float]] = {s: [] for s in STORAGES}
        shares: dict[str, list[float]] = {s: [] for s in STORAGES}
        for _ in range(args.rounds):
            for storage in STORAGES:
                data, updt = train(
                    root / storage, root / f"train_{storage}", args.steps, args.batch, args.log_freq
                )
                rates[storage].append(args.batch / (data + updt))
                shares[storage].append(data / (data + updt))
    print(f"\n{args.steps} steps of batch {args.batch}, {args.rounds} round(s), median:")
    print(f"{'storage':<8} {'samples/s':>10} {'data loading':>13}")
    for storage in STORAGES:
        rate, share = statistics.median(rates[storage]), statistics.median(shares[storage])
        print(f"{storage:<8} {rate:>10.1f} {100 * share:>12.0f} %")
    ratio = statistics.median(rates["images"]) / statistics.median(rates["video"])
    print(f"images / video (baseline): {ratio:.2f}x samples per second")
    if args.json is not None:
        doc = {
            "args": {k: str(v) for k, v in vars(args).items() if k != "json"},
            "samples_per_s": rates,
            "data_loading_share": shares,
            "images_over_video": ratio,
        }
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
