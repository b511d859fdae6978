"""Choose a policy on a validation seed, then score the chosen one once on test seeds.

The protocol of docs/results.md (runs 7-13), as one resumable command instead of a shell
script per run:

1. every ``--candidate`` is evaluated on the validation seed (``--validation SEED:TRIALS``);
2. the one with the most successes wins; a tie goes to the candidate named *later* (list
   checkpoints in training order: of two equal ones the longer-trained is kept);
3. only the chosen candidate is evaluated on each ``--test SEED:TRIALS``.

The rule is fixed by the command line before any score exists, and no test session of another
candidate is ever started. Every evaluation is ``s2r evaluate ... --resume`` into
``OUT/NAME_seedSEED`` (its log beside it), ``--jobs`` at once, so an interrupted run continues
where it stopped and a finished one only rewrites ``OUT/protocol.json``: the validation scores,
the choice and the test scores, each session summarised by ``trial_kinds.session_summary``
(successes, Wilson 95 % interval, failure kinds, every trial). ``TRIALS`` is per task (4 tasks).
Arguments after ``--`` go to every ``s2r evaluate``. Example (run 13)::

    C=runs/vision_morelab/train/vision_cotrain/checkpoints
    python experiments/select_and_test.py --out runs/vision_morelab/protocol16 \\
        --candidate s10000=lerobot:$C/010000/pretrained_model \\
        --candidate s12000=lerobot:$C/012000/pretrained_model \\
        --validation 7:5 --test 23:5 --test 41:10 --test 59:5 --backend lab --jobs 2 \\
        -- --set camera.height=256 --set camera.width=256 --set lab.clock=lockstep \\
           --stop-on-success
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

# experiments/ is no package: trial_kinds.py is imported from beside this file
sys.path.insert(0, str(Path(__file__).resolve().parent))
from trial_kinds import session_summary

from s2r_cli.metrics import wilson_interval
from s2r_cli.storage.session import FINISHED


class Candidate(NamedTuple):
    name: str
    policy: str  # an ``s2r evaluate --policy`` spec


class SeedTrials(NamedTuple):
    seed: int
    trials: int  # per task


class Evaluation(NamedTuple):
    candidate: Candidate
    seed: SeedTrials

    def folder(self, out: Path) -> Path:
        return out / f"{self.candidate.name}_seed{self.seed.seed}"


def choose(successes: Sequence[int]) -> int:
    """The index of the winner: the most successes, a tie to the later one."""
    if not successes:
        raise ValueError("choose: no candidates")
    best = max(successes)
    return max(i for i, k in enumerate(successes) if k == best)


def evaluate_command(ev: Evaluation, out: Path, backend: str, extra: Sequence[str]) -> list[str]:
    return [
        sys.executable, "-m", "s2r_cli", "evaluate",
        "--policy", ev.candidate.policy, "--backend", backend,
        "--trials", str(ev.seed.trials), "--seed", str(ev.seed.seed),
        "--out", str(ev.folder(out)), "--resume", *extra,
    ]  # fmt: skip


def finished_summary(folder: Path) -> dict[str, Any]:
    """``trial_kinds.session_summary`` of a session ``s2r evaluate`` finished (refuses one with
    trials still to redo: aborted, e.g. by the lab's real-time bound)."""
    summary = session_summary(folder)
    unfinished = sum(t["status"] not in FINISHED for t in summary["trials"])
    if unfinished or not summary["trials"]:
        raise SystemExit(
            f"{folder}: {unfinished} of {summary['n']} trials unfinished; rerun to resume it"
        )
    return summary


def run_all(
    evals: Sequence[Evaluation], out: Path, backend: str, extra: Sequence[str], jobs: int
) -> None:
    """``s2r evaluate`` for each of ``evals``, ``jobs`` at once; exits on the first failure."""

    def one(ev: Evaluation) -> tuple[Evaluation, int]:
        log = ev.folder(out).with_suffix(".log")
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as f:
            cmd = evaluate_command(ev, out, backend, extra)
            f.write("$ " + " ".join(cmd) + "\n")
            f.flush()
            return ev, subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT)

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        for ev, rc in pool.map(one, evals):
            if rc != 0:
                folder = ev.folder(out)
                raise SystemExit(
                    f"s2r evaluate exited {rc} for {folder}: see {folder.with_suffix('.log')}"
                )
            print(f"done: {ev.folder(out)}", flush=True)


def _candidate(spec: str) -> Candidate:
    name, eq, policy = spec.partition("=")
    if not eq or not name or not policy or "/" in name:
        raise argparse.ArgumentTypeError(f"{spec!r}: expected NAME=POLICY (NAME without '/')")
    return Candidate(name, policy)


def _seed_trials(spec: str) -> SeedTrials:
    seed, colon, trials = spec.partition(":")
    try:
        parsed = SeedTrials(int(seed), int(trials))
    except ValueError:
        parsed = None
    if not colon or parsed is None or parsed.trials < 1 or parsed.seed < 0:
        raise argparse.ArgumentTypeError(f"{spec!r}: expected SEED:TRIALS, e.g. 7:5")
    return parsed


def parse(argv: Sequence[str]) -> tuple[argparse.Namespace, list[str]]:
    argv = list(argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="the sessions and protocol.json")
    p.add_argument("--candidate", type=_candidate, action="append", required=True,
                   metavar="NAME=POLICY", help="in training order (repeatable)")  # fmt: skip
    p.add_argument("--validation", type=_seed_trials, required=True, metavar="SEED:TRIALS")
    p.add_argument("--test", type=_seed_trials, action="append", required=True,
                   metavar="SEED:TRIALS", help="repeatable")  # fmt: skip
    p.add_argument("--backend", default="lab", help="s2r evaluate --backend (default: lab)")
    p.add_argument("--jobs", type=int, default=2, help="evaluations at once (default: 2)")
    p.add_argument("--json", type=Path, help="also copy protocol.json here (docs/results/)")
    args = p.parse_args(own)
    names = [c.name for c in args.candidate]
    if len(set(names)) != len(names):
        p.error(f"--candidate names must differ: {names}")
    seeds = [args.validation.seed, *(t.seed for t in args.test)]
    if len(set(seeds)) != len(seeds):
        p.error(f"the validation and test seeds must all differ: {seeds}")
    return args, extra


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args, extra = parse(sys.argv[1:] if argv is None else argv)
    out: Path = args.out
    val = [Evaluation(c, args.validation) for c in args.candidate]
    run_all(val, out, args.backend, extra, args.jobs)
    val_summaries = {ev.candidate.name: finished_summary(ev.folder(out)) for ev in val}
    chosen = args.candidate[choose([s["successes"] for s in val_summaries.values()])]
    for name, s in val_summaries.items():
        mark = "  <- chosen" if name == chosen.name else ""
        print(f"validation seed {args.validation.seed}: {name} {s['successes']}/{s['n']}{mark}")
    tests = [Evaluation(chosen, t) for t in args.test]
    run_all(tests, out, args.backend, extra, args.jobs)
    test_summaries = {str(ev.seed.seed): finished_summary(ev.folder(out)) for ev in tests}
    k = sum(s["successes"] for s in test_summaries.values())
    n = sum(s["n"] for s in test_summaries.values())
    pooled = wilson_interval(k, n)
    doc = {
        "rule": "most validation successes; a tie to the later candidate; test seeds scored "
        "once, on the chosen candidate only",
        "backend": args.backend,
        "evaluate_args": extra,
        "candidates": [c._asdict() for c in args.candidate],
        "validation": {
            "seed": args.validation.seed,
            "sessions": val_summaries,
        },
        "chosen": chosen.name,
        "test": {
            "sessions": test_summaries,
            "successes": k,
            "n": n,
            "ci95": [pooled.low, pooled.high],
        },
    }
    text = json.dumps(doc, indent=1) + "\n"
    (out / "protocol.json").write_text(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text)
    seeds = ", ".join(test_summaries)
    print(f"test: {chosen.name} {k}/{n} [{pooled.low:.0%}-{pooled.high:.0%}] on seeds {seeds}")
    return doc


if __name__ == "__main__":
    main()
