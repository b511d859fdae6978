"""Real-to-sim identification, closed on the lab (issue 12): does the identified simulator
predict the lab better, and do experts regenerated with it keep working there?

Stages (each one s2r command; a rerun skips finished stages, s2r's ``--resume`` continues an
interrupted one):

1. ``experts``       generate-experts with the default config (the simulator as shipped)
2. ``replay``        replay them on the lab: the "real" session
3. ``identify``      s2r identify on that session (fit / held-out split inside)
4. ``experts_fit``   generate-experts of the same scenes (same seed) with the identified overlay
5. ``replay_fit``    replay those on the lab (same lab seed: the same operator placements)
6. ``gap`` / ``gap_fit``   gap-report of each expert set against its lab session
7. ``summary``       object gap and success of both loops, all episodes and held-out only:
                     ``OUT/summary.json`` and ``OUT/summary.md``

Example (the run of docs/results.md, about 15 min on 2 cores)::

    python experiments/identify_loop.py --out runs/identify --n-per-task 4
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

PY = sys.executable


#: experiments run the lab on its own clock: repeatable and as fast as the CPU allows
#: (docs/ARCHITECTURE.md, "The lab's clocks"); the sim backend ignores it
LAB_CLOCK = ("--set", "lab.clock=lockstep")


def s2r(*args: str) -> list[str]:
    clock = LAB_CLOCK if args and args[0] in ("replay", "evaluate", "calibrate") else ()
    return [PY, "-m", "s2r_cli", *args, *clock]


def stage(out: Path, name: str, cmd: list[str]) -> None:
    marker = out / "stages" / f"{name}.json"
    if marker.is_file():
        print(f"== {name}: done before, skipped")
        return
    print(f"== {name}: {' '.join(cmd[2:])}", flush=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps({"command": cmd[2:], "wall_s": time.perf_counter() - t0}) + "\n")


def replay_stage(out: Path, name: str, cmd: list[str], session: Path, tries: int = 3) -> None:
    """A lab replay, rerun with ``--resume`` while the lab aborted episodes for real time (a
    loaded machine), at most ``tries`` times."""
    stage(out, name, cmd)
    for _ in range(tries):
        index = json.loads((session / "session.json").read_text())
        aborted = [e["episode_id"] for e in index["episodes"] if e["status"] == "aborted"]
        if not aborted:
            return
        print(f"== {name}: episodes {aborted} aborted, replayed again (--resume)", flush=True)
        subprocess.run(cmd, check=True)


def rows(report: Path) -> dict[int, dict[str, Any]]:
    with (report / "per_episode.csv").open() as f:
        return {int(r["episode_id"]): r for r in csv.DictReader(f)}


def mean_ci(values: list[float], seed: int = 0) -> tuple[float, float, float]:
    """Mean with a seeded bootstrap 95 % CI."""
    v = np.asarray(values, dtype=np.float64)
    idx = np.random.default_rng(seed).integers(0, len(v), size=(2000, len(v)))
    lo, hi = np.percentile(v[idx].mean(axis=1), [2.5, 97.5])
    return float(v.mean()), float(lo), float(hi)


def summarise(out: Path) -> dict[str, Any]:
    default, fitted = rows(out / "reports" / "default"), rows(out / "reports" / "fit")
    ident = json.loads((out / "fit" / "identify.json").read_text())
    held = {e["episode_id"] for e in ident["held_out_episodes"]}
    both = sorted(set(default) & set(fitted))
    result: dict[str, Any] = {
        "identify": {
            "held_out_final_m": ident["held_out"]["final_m"],
            "wall_s": ident["wall_s"],
            "sim_s_per_episode": ident["sim_s_per_episode"],
            "trials_per_min": ident["trials_per_min"],
            "parameters": {k: v["estimate"] for k, v in ident["parameters"].items()},
        },
        "loop": {},
    }
    for subset, ids in (("all", both), ("held_out", [i for i in both if i in held])):
        if not ids:
            continue
        entry: dict[str, Any] = {"n": len(ids)}
        for key in ("cube_error_xy_m", "cube_push_error_xy_m"):
            d = [float(default[i][key]) for i in ids if default[i][key] and fitted[i][key]]
            f = [float(fitted[i][key]) for i in ids if default[i][key] and fitted[i][key]]
            entry[key] = {"default": mean_ci(d), "identified": mean_ci(f)}
        entry["success"] = {
            "default": sum(default[i]["success"] == "True" for i in ids),
            "identified": sum(fitted[i]["success"] == "True" for i in ids),
        }
        result["loop"][subset] = entry
    return result


def markdown(s: dict[str, Any]) -> str:
    def cm(t: tuple[float, float, float]) -> str:
        return f"{t[0] * 100:.2f} [{t[1] * 100:.2f}, {t[2] * 100:.2f}]"

    h = s["identify"]["held_out_final_m"]
    lines = [
        f"Held-out physics replay, pushed-cube final error: {h['before_m'] * 100:.2f} cm -> "
        f"{h['after_m'] * 100:.2f} cm, ratio {h['ratio']:.2f} "
        f"[{h['ratio_ci'][0]:.2f}, {h['ratio_ci'][1]:.2f}] ({h['n']} episodes).",
        "",
        "| episodes | n | object gap xy (cm), default | identified | push displacement error (cm), "
        "default | identified | lab success, default | identified |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for subset, e in s["loop"].items():
        lines.append(
            f"| {subset} | {e['n']} | {cm(e['cube_error_xy_m']['default'])} | "
            f"{cm(e['cube_error_xy_m']['identified'])} | {cm(e['cube_push_error_xy_m']['default'])} | "
            f"{cm(e['cube_push_error_xy_m']['identified'])} | {e['success']['default']}/{e['n']} | "
            f"{e['success']['identified']}/{e['n']} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("runs/identify"))
    ap.add_argument("--n-per-task", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--generations", type=int, default=12)
    args = ap.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    n, seed, j = str(args.n_per_task), str(args.seed), str(args.workers)
    e0, e1 = out / "experts", out / "experts_fit"
    stage(out, "experts", s2r("generate-experts", "-n", n, "--seed", seed, "-j", j,
                              "--out", str(e0), "--resume"))  # fmt: skip
    replay_stage(out, "replay", s2r("replay", "--experts", str(e0), "--backend", "lab",
                                    "--out", str(out / "lab"), "--resume"), out / "lab")  # fmt: skip
    stage(out, "identify", s2r("identify", "-e", str(e0), "--session", str(out / "lab"), "--out",
                               str(out / "fit"), "-j", j, "--seed", seed,
                               "--generations", str(args.generations), "--resume"))  # fmt: skip
    overlay = str(out / "fit" / "identified.yaml")
    stage(out, "experts_fit", s2r("generate-experts", "-n", n, "--seed", seed, "-j", j,
                                  "--config", overlay, "--out", str(e1), "--resume"))  # fmt: skip
    replay_stage(out, "replay_fit", s2r("replay", "--experts", str(e1), "--backend", "lab",
                                        "--config", overlay, "--out", str(out / "lab_fit"),
                                        "--resume"), out / "lab_fit")  # fmt: skip
    stage(out, "gap", s2r("gap-report", "-e", str(e0), "--session", str(out / "lab"),
                          "--out", str(out / "reports" / "default"), "--overwrite"))  # fmt: skip
    stage(out, "gap_fit", s2r("gap-report", "-e", str(e1), "--session", str(out / "lab_fit"),
                              "--out", str(out / "reports" / "fit"), "--overwrite"))  # fmt: skip
    s = summarise(out)
    (out / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
    (out / "summary.md").write_text(markdown(s))
    print(markdown(s))


if __name__ == "__main__":
    main()
