"""Where each trial's push came down, measured against the two cubes: the JSON and the figure
behind docs/results.md's "which cube" analysis (run 15).

A push descends behind the cube it pushes (the scripted expert stands off along the push
direction, y) and then slides along y, so whether it can hit the cube is settled by the x at
which the TCP comes down. For each trial of the sessions given, the **descent point** is the
first measured TCP position at or below the target cube's top face plus
:data:`DESCENT_MARGIN_M` (the cubes' initial poses: the world's ground truth, ``/s2r/objects``).
Along x it is reported as

- ``dx_target_m``, ``dx_other_m``: the descent's x minus each cube's x;
- ``s = dx_target / (x_other - x_target)``: 0 at the cube to push, 1 at the other cube; between
  0 and 1, and more than half a cube from each, the push came down *between* the two cubes and
  meets neither (the average of two answers, as an L1 or L2 regression gives when it cannot
  tell which cube is meant).

Each trial keeps its kind (``experiments/trial_kinds.py``: success, wrong_cube, miss,
other_failure); the summary gives, per kind, the median distances and the share of descents
between the cubes or nearer the other cube. A trial whose TCP never came down that low has no
descent point (``s`` null). Example::

    python experiments/descent_point.py --out docs/results/descent_point_run14.json \\
        --figure docs/results/descent_point_run14.png \\
        --session run14:7=runs/vision_seed1/protocol/s6000_seed7 ...
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from s2r_cli.config import Config
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.storage.session import Session
from s2r_cli.tasks import find_task

# experiments/ is no package: trial_kinds.py is imported from beside this file
sys.path.insert(0, str(Path(__file__).resolve().parent))
from trial_kinds import KINDS, trial_kind

#: the descent: the TCP this far above the cube's top face, or lower
DESCENT_MARGIN_M = 0.005


class Descent(NamedTuple):
    """A trial's descent point (base frame, m) and its x against the cubes (see the module doc)."""

    xyz_m: tuple[float, float, float]
    dx_target_m: float
    dx_other_m: float
    s: float


def descent(
    tcp_xyz_m: NDArray[np.float64],
    target_xyz_m: Sequence[float],
    other_xyz_m: Sequence[float],
    cube_size_m: float,
) -> Descent | None:
    """The descent of a ``(N, 3)`` TCP track over a scene; ``None`` if it never came down."""
    target, other = np.asarray(target_xyz_m, float), np.asarray(other_xyz_m, float)
    low = tcp_xyz_m[:, 2] <= target[2] + cube_size_m / 2 + DESCENT_MARGIN_M
    if not low.any():
        return None
    p = tcp_xyz_m[int(np.argmax(low))]
    dx_t, dx_o = float(p[0] - target[0]), float(p[0] - other[0])
    span = float(other[0] - target[0])
    s = dx_t / span if abs(span) > 1e-9 else float("nan")
    return Descent((float(p[0]), float(p[1]), float(p[2])), dx_t, dx_o, s)


def session_descents(name: str, path: Path, cube_size_m: float) -> list[dict[str, Any]]:
    """One row per trial of the session folder ``path`` with a bag (``name``: its label)."""
    session = Session.open(path)
    rows = []
    for eid in sorted(session.entries):
        entry = session.entries[eid]
        task = find_task(entry.task)
        if entry.bag is None or task is None:
            continue
        bag = read_episode_bag(path / entry.bag)
        first = bag.object_poses[0]
        names = list(bag.object_names)
        target = first[names.index(task.color), :3]
        other = first[names.index(task.other_color), :3]
        d = descent(bag.T_base_tcp[:, :3], target, other, cube_size_m)
        rows.append(
            {
                "session": name,
                "episode_id": eid,
                "task": task.name,
                "kind": trial_kind(entry),
                "target_xyz_m": target.round(4).tolist(),
                "other_xyz_m": other.round(4).tolist(),
                "descent_xyz_m": None if d is None else [round(v, 4) for v in d.xyz_m],
                "dx_target_m": None if d is None else round(d.dx_target_m, 4),
                "dx_other_m": None if d is None else round(d.dx_other_m, 4),
                "s": None if d is None or not np.isfinite(d.s) else round(d.s, 3),
            }
        )
    return rows


def between(row: dict[str, Any], cube_size_m: float) -> bool:
    """Whether a trial came down between the two cubes (0 < s < 1), clear of both: more than
    half a cube from each in x, so that its push meets neither."""
    return (
        0.0 < row["s"] < 1.0
        and abs(row["dx_target_m"]) > cube_size_m / 2
        and abs(row["dx_other_m"]) > cube_size_m / 2
    )


def summary(rows: list[dict[str, Any]], cube_size_m: float) -> dict[str, dict[str, Any]]:
    """Per kind: trials, trials with a descent, median |dx| to each cube (cm), the share of
    descents between the cubes and clear of both (:func:`between`) and nearer the other cube
    than the target."""
    out: dict[str, dict[str, Any]] = {}
    for kind in KINDS:
        mine = [r for r in rows if r["kind"] == kind]
        down = [r for r in mine if r["s"] is not None]
        out[kind] = {
            "trials": len(mine),
            "with_descent": len(down),
            "median_abs_dx_target_cm": _median([100 * abs(r["dx_target_m"]) for r in down]),
            "median_abs_dx_other_cm": _median([100 * abs(r["dx_other_m"]) for r in down]),
            "between_cubes": _share([between(r, cube_size_m) for r in down]),
            "nearer_other_cube": _share(
                [abs(r["dx_other_m"]) < abs(r["dx_target_m"]) for r in down]
            ),
        }
    return out


def figure(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Histogram of ``s`` by kind (clipped to -1..2): where the pushes came down."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"success": "tab:green", "wrong_cube": "tab:red", "miss": "tab:orange",
               "other_failure": "tab:gray"}  # fmt: skip
    bins = np.linspace(-1.0, 2.0, 31)
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    data = [[float(np.clip(r["s"], -1, 2)) for r in rows if r["kind"] == k and r["s"] is not None]
            for k in KINDS]  # fmt: skip
    counts = Counter(r["kind"] for r in rows)
    ax.hist(data, bins=bins, stacked=True, color=[colours[k] for k in KINDS],
            label=[f"{k.replace('_', ' ')} ({counts[k]})" for k in KINDS])  # fmt: skip
    for x, text in ((0.0, "cube to push"), (1.0, "other cube")):
        ax.axvline(x, color="k", lw=0.8, ls="--")
        ax.text(x, ax.get_ylim()[1] * 0.97, f" {text}", va="top", fontsize=8)
    ax.set_xlabel("descent x, from the cube to push (0) to the other cube (1)")
    ax.set_ylabel("trials")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _median(values: list[float]) -> float | None:
    return round(statistics.median(values), 2) if values else None


def _share(flags: list[bool]) -> float | None:
    return round(sum(flags) / len(flags), 3) if flags else None


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--session", action="append", required=True, metavar="NAME=DIR",
                   help="an evaluate session folder with its bags (repeatable)")  # fmt: skip
    p.add_argument("--out", type=Path, required=True, help="the JSON file to write")
    p.add_argument("--figure", type=Path, help="the histogram to write (PNG)")
    p.add_argument("--title", default="where the pushes came down")
    args = p.parse_args(argv)
    sessions = []
    for spec in args.session:
        name, eq, folder = spec.partition("=")
        if not name or not eq or not folder:
            p.error(f"--session {spec!r}: expected NAME=DIR")
        if not (Path(folder) / "session.json").is_file():
            p.error(f"--session {spec!r}: {folder} is not an evaluate session (no session.json)")
        sessions.append((name, Path(folder)))
    cube = Config().scene.cube_size_m
    rows = [row for name, folder in sessions for row in session_descents(name, folder, cube)]
    doc = {
        "rule": f"first TCP sample at or below the target cube's top + {DESCENT_MARGIN_M} m; "
        "s = (x_descent - x_target) / (x_other - x_target)",
        "sessions": {name: str(folder) for name, folder in sessions},
        "summary": summary(rows, cube),
        "trials": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    if args.figure is not None:
        figure(rows, args.figure, args.title)
    for kind, v in doc["summary"].items():
        print(f"{kind:14s} {v['trials']:3d} trials; |dx| to the cube to push "
              f"{v['median_abs_dx_target_cm']} cm, to the other {v['median_abs_dx_other_cm']} cm; "
              f"between the cubes {v['between_cubes']}, nearer the other {v['nearer_other_cube']}")  # fmt: skip


if __name__ == "__main__":
    main()
