"""Every trial of some ``s2r evaluate`` sessions, sorted by what went wrong (docs/results.md,
runs 10-11): the JSON behind the vision rows' per-seed figures.

A trial is one of

- ``success``;
- ``wrong_cube``: the target cube moved less than the success distance and the *other* cube
  moved more than ``tasks.other_cube_max_motion_m`` (1 cm): the policy pushed the wrong one;
- ``miss``: neither cube moved (the target less than 1 cm, the same bound, the other not);
- ``other_failure``: anything else (the target pushed short or sideways, a cube off the table,
  a refused chunk, an aborted trial).

The kind is read from the reason ``judge_success`` wrote into the session index (``"...; the
blue cube moved 11.8 cm instead"`` marks a wrong cube), so no bag is opened. Example::

    python experiments/trial_kinds.py --out docs/results/vision_more.json \\
        --session act_vision_cotrain_s6000:7=runs/vision_more/test/s6000_seed7 \\
        --session act_vision_cotrain_s6000:23=runs/vision_more/test/s6000_seed23
"""

from __future__ import annotations

import argparse
import json
import re
from collections import Counter
from pathlib import Path
from typing import Any

from s2r_cli.config import Config
from s2r_cli.metrics.stats import wilson_interval
from s2r_cli.storage.session import EpisodeEntry, Session

KINDS = ("success", "wrong_cube", "miss", "other_failure")
#: a cube that moved less than this did not move: the success rule's bound for the other cube
STILL_CM = 100 * Config().tasks.other_cube_max_motion_m
#: the target's motion along its direction in judge_success's reason for a short push
_SHORT = re.compile(r"cube moved (-?\d+(?:\.\d+)?) cm \w+, needs ")


def trial_kind(entry: EpisodeEntry) -> str:
    """The kind of one trial (one of :data:`KINDS`) from its index entry."""
    if entry.status == "success":
        return "success"
    if entry.status == "failure" and " cm instead" in entry.reason:
        return "wrong_cube"
    short = _SHORT.search(entry.reason) if entry.status == "failure" else None
    if short is not None and abs(float(short.group(1))) < STILL_CM:
        return "miss"
    return "other_failure"


def session_summary(path: Path) -> dict[str, Any]:
    """Successes, Wilson 95 % interval, kinds and every trial of the session folder ``path``."""
    entries = Session.open(path).entries
    trials = [
        {
            "episode_id": e.episode_id,
            "task": e.task,
            "status": e.status,
            "reason": e.reason,
            "kind": trial_kind(e),
        }
        for e in (entries[i] for i in sorted(entries))
    ]
    kinds = Counter(t["kind"] for t in trials)
    successes = kinds["success"]
    ci = wilson_interval(successes, len(trials))
    return {
        "session": str(path),
        "successes": successes,
        "n": len(trials),
        "ci95": [ci.low, ci.high],
        "kinds": {k: kinds[k] for k in KINDS},
        "trials": trials,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--session",
        action="append",
        required=True,
        metavar="POLICY:SEED=DIR",
        help="an evaluate session folder, named by policy and evaluation seed (repeatable)",
    )
    p.add_argument("--out", type=Path, required=True, help="the JSON file to write")
    p.add_argument("--note", action="append", default=[], metavar="KEY=TEXT", help="top-level")
    args = p.parse_args(argv)
    doc: dict[str, Any] = {}
    for note in args.note:
        key, eq, text = note.partition("=")
        if not key or not eq:
            p.error(f"--note {note!r}: expected KEY=TEXT")
        doc[key] = text
    policies: dict[str, dict[str, Any]] = {}
    for spec in args.session:
        name, _, folder = spec.partition("=")
        policy, _, seed = name.rpartition(":")
        if not folder or not policy or not seed:
            p.error(f"--session {spec!r}: expected POLICY:SEED=DIR")
        policies.setdefault(policy, {})[seed] = session_summary(Path(folder))
    doc["policies"] = policies
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    for policy, seeds in policies.items():
        row = ", ".join(
            f"seed {s}: {v['successes']}/{v['n']} (wrong cube {v['kinds']['wrong_cube']})"
            for s, v in seeds.items()
        )
        print(f"{policy}: {row}")


if __name__ == "__main__":
    main()
