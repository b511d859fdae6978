"""The co-trained vision row's lab success on the test seeds against passes over its data
(docs/results.md, runs 8 and 11-14): does a larger set only need more passes?

Each point is one checkpoint of one run, scored on the three test seeds (23, 41 with 40 trials,
59: 80 lab trials), read from the committed per-trial JSON; its x is the samples it was trained
on (steps x batch 32) over its dataset's frames. Wilson 95 % intervals. Example::

    python experiments/passes_figure.py --out docs/results/passes.png --json docs/results/passes.json \\
        --protocol "runs 12-13: 1256 (+their 380 lab replays)=docs/results/vision_more_lab_scenes_16000.json:79000" \\
        --protocol "run 14: run 8's 476, training seed 1=docs/results/vision_training_seed.json:29080"
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from matplotlib.figure import Figure

from s2r_cli.metrics import wilson_interval

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
TEST_SEEDS = ("23", "41", "59")
BATCH = 32


class Run(NamedTuple):
    label: str
    json_name: str  # under docs/results
    policy_prefix: str  # the policy keys are PREFIX + step
    frames: int  # the dataset's frames (meta/info.json total_frames)
    steps: tuple[int, ...]


RUNS = (
    Run("run 8: 476 episodes (194 lab replays)", "vision_colour_swap.json",
        "act_vision_cotrain_s", 29_080, (6000, 7000, 8000)),
    Run("run 11: 876 (+400 sim scenes)", "vision_more_scenes.json",
        "act_vision_cotrain_more_s", 54_680, (6000, 8000)),
    Run("runs 12-13: 1256 (+their 380 lab replays)", "vision_more_lab_scenes.json",
        "act_vision_cotrain_morelab_s", 79_000, (6000, 8000)),
)  # fmt: skip


class Point(NamedTuple):
    run: str
    step: int
    passes: float
    successes: int
    n: int
    low: float
    high: float


def seed_counts(policy: Mapping[str, Any]) -> Mapping[str, Any]:
    """``{seed: {"successes", "n", ...}}`` of one policy: trial_kinds' layout (seeds at the top)
    or the earlier one (under ``"seeds"``)."""
    seeds: Mapping[str, Any] = policy.get("seeds", policy)
    return seeds


def run_points(run: Run, results: Path = RESULTS) -> list[Point]:
    policies = json.loads((results / run.json_name).read_text())["policies"]
    points = []
    for step in run.steps:
        seeds = seed_counts(policies[f"{run.policy_prefix}{step}"])
        k = sum(int(seeds[s]["successes"]) for s in TEST_SEEDS)
        n = sum(int(seeds[s]["n"]) for s in TEST_SEEDS)
        ci = wilson_interval(k, n)
        points.append(Point(run.label, step, step * BATCH / run.frames, k, n, ci.low, ci.high))
    return points


def protocol_point(label: str, path: Path, frames: int) -> Point:
    """The chosen checkpoint of an ``experiments/select_and_test.py`` protocol.json whose
    candidates are named ``sSTEP``."""
    doc = json.loads(path.read_text())
    step = int(doc["chosen"].lstrip("s"))
    test = doc["test"]
    low, high = test["ci95"]
    return Point(label, step, step * BATCH / frames, test["successes"], test["n"], low, high)


def draw(points: Sequence[Point], out: Path) -> None:
    fig = Figure(figsize=(7.0, 4.2), dpi=120)
    ax = fig.add_subplot()
    for i, run in enumerate(dict.fromkeys(p.run for p in points)):
        mine = sorted((p for p in points if p.run == run), key=lambda p: p.passes)
        x = [p.passes for p in mine]
        y = [p.successes / p.n for p in mine]
        err = [[v - p.low for v, p in zip(y, mine, strict=True)],
               [p.high - v for v, p in zip(y, mine, strict=True)]]  # fmt: skip
        ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=run, color=f"C{i}")
        for p, v in zip(mine, y, strict=True):
            ax.annotate(f"{p.step // 1000}k", (p.passes, v), textcoords="offset points",
                        xytext=(5, 4), fontsize=8, color=f"C{i}")  # fmt: skip
    ax.axhline(0.6, color="grey", ls="--", lw=1, label="issue 20's goal: 12/20")
    ax.set_xlabel(f"passes over the dataset (steps x {BATCH} / frames)")
    ax.set_ylabel("lab success, test seeds 23 + 41 + 59 (80 trials)")
    ax.set_ylim(0, 1)
    ax.set_title("co-trained vision ACT: camera crop, task, time, TCP + gripper", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)


def main(argv: Sequence[str] | None = None) -> list[Point]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="the PNG")
    p.add_argument("--json", type=Path, help="the points as JSON")
    p.add_argument("--results", type=Path, default=RESULTS, help="the committed JSON's folder")
    p.add_argument(
        "--protocol",
        action="append",
        default=[],
        metavar="LABEL=PROTOCOL_JSON:FRAMES",
        help="a select_and_test.py protocol.json's chosen checkpoint (repeatable)",
    )
    args = p.parse_args(argv)
    points = [pt for run in RUNS for pt in run_points(run, args.results)]
    for spec in args.protocol:
        label, eq, rest = spec.partition("=")
        path, colon, frames = rest.rpartition(":")
        if not eq or not colon or not frames.isdigit():
            p.error(f"--protocol {spec!r}: expected LABEL=PROTOCOL_JSON:FRAMES")
        points.append(protocol_point(label, Path(path), int(frames)))
    draw(points, args.out)
    if args.json is not None:
        args.json.write_text(json.dumps([pt._asdict() for pt in points], indent=1) + "\n")
    for pt in points:
        print(f"{pt.run} @{pt.step}: {pt.passes:.1f} passes, {pt.successes}/{pt.n}")
    return points


if __name__ == "__main__":
    main()
