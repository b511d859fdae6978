"""The policy-level sim-to-lab experiment (issue 11): data, training, evaluation, ranking.

Stages, each a subprocess of s2r's own CLI or of ``lerobot-train`` (no training loop here):

1. ``experts_train``   generate-experts --images (sim), the training scenes
   ``experts_state``   generate-experts without images, more episodes for the state policy
   ``experts_eval``    generate-experts on another seed: the held-out scenes of ``--policy expert``
   ``experts_extra``   with ``--extra-sim-experts-per-task``: more sim scenes (seed + 5000), for
                       the sim and co-trained vision datasets (replayed on the lab only with
                       ``--replay-extra-experts``)
2. ``replay_lab``      replay the training experts on the lab (the real dataset)
   ``replay_lab_extra`` with ``--replay-extra-experts``: the extra experts on the lab too, for
                       the lab and co-trained datasets (more lab scenes)
3. ``export_*``        export-lerobot: sim state (``--env-state task,objects,time --no-images``), lab
                       vision (``--env-state task,time``), sim vision, co-train (sim, then --resume
                       with the lab session)
4. ``train_*``         lerobot-train, ACT, sizes from the knobs; asked for more steps than a
                       finished row has, the runner resumes it there (``train_ROW_toSTEPS``)
5. ``eval_*``          s2r evaluate on sim and lab, ``--trials`` per task (4 tasks), held-out seed
                       (what needs no lab data first: the state policy, expert, scripted family)
6. ``rank``            s2r rank-agreement over every policy evaluated on both worlds
7. ``table``           the transfer table (Wilson 95 % CIs) as Markdown + JSON

Every stage writes ``OUT/stages/NAME.json`` (command, wall time) when it finishes; a rerun skips
finished stages (and s2r's own ``--resume`` continues an interrupted one). Run outputs stay
under ``OUT`` (git-ignored ``runs/``). Example (CPU-sized, the run of docs/results.md)::

    nice -n 19 python experiments/policy_transfer.py --out runs/transfer
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from s2r_cli.metrics import wilson_interval

PY = sys.executable
LEROBOT_TRAIN = str(Path(sys.executable).parent / "lerobot-train")
ROWS = ("state_sim", "vision_sim", "vision_lab", "vision_cotrain")
REQUIRED_ROWS = ("state_sim", "vision_lab")
CLIP = "safety.clip_policy_targets=true"


#: experiments run the lab on its own clock: repeatable and as fast as the CPU allows
#: (docs/ARCHITECTURE.md, "The lab's clocks"); the sim backend ignores it
LAB_CLOCK = ("--set", "lab.clock=lockstep")


def s2r(*args: str) -> list[str]:
    clock = LAB_CLOCK if args and args[0] in ("replay", "evaluate", "calibrate") else ()
    return [PY, "-m", "s2r_cli", *args, *clock]


class Runner:
    def __init__(self, out: Path, dry: bool, only: tuple[str, ...] = ()) -> None:
        self.out = out
        self.dry = dry
        self.only = only
        (out / "stages").mkdir(parents=True, exist_ok=True)
        self.log = out / "stages" / "log.txt"
        self._renamed: dict[str, bool] = {}  # a dry run's renames: stage -> done as if moved

    def marker(self, name: str) -> Path:
        return self.out / "stages" / f"{name}.json"

    def done(self, name: str) -> bool:
        return self._renamed.get(name, self.marker(name).is_file())

    def rename(self, was: str, now: str, folder: Path, new_folder: Path) -> None:
        """The finished stage ``was`` is called ``now`` from here on: its marker and its output
        ``folder`` move (said on stdout). A dry run moves nothing but plans as if it had."""
        finished = self.done(was) and not self.done(now)
        for old, new in ((folder, new_folder), (self.marker(was), self.marker(now))):
            if old.exists() and not new.exists():  # a folder of an unfinished stage moves too
                print(f"[move] {old} -> {new}", flush=True)
                if not self.dry:
                    old.rename(new)
        if self.dry and finished:
            self._renamed.update({was: False, now: True})

    def wanted(self, name: str) -> bool:
        return not self.only or name.startswith(self.only)

    def skips(self, name: str) -> bool:
        """Whether ``name`` finished before or is not wanted (said on stdout)."""
        if self.done(name) or not self.wanted(name):
            print(f"[skip] {name}" + ("" if self.done(name) else " (--only)"), flush=True)
            return True
        return False

    def finish(
        self, name: str, commands: tuple[list[str], ...] | list[list[str]], t0: float
    ) -> None:
        """Mark ``name`` finished: its commands and wall time in ``OUT/stages/NAME.json``."""
        self.marker(name).write_text(
            json.dumps(
                {"commands": [shlex.join(c) for c in commands], "wall_s": time.time() - t0},
                indent=1,
            )
        )
        print(f"[done] {name} ({time.time() - t0:.0f} s)", flush=True)

    def stage(self, name: str, *commands: list[str], retries: int = 1) -> None:
        """Run ``commands`` in order unless ``name`` finished before; ``retries``: how often the
        last command is rerun while it fails (an evaluation whose lab episodes were aborted)."""
        if self.skips(name):
            return
        t0 = time.time()
        for i, cmd in enumerate(commands):
            attempts = retries if i == len(commands) - 1 else 1
            for attempt in range(attempts):
                print(f"[run ] {name}: {shlex.join(cmd)}", flush=True)
                if self.dry:
                    break
                with self.log.open("a") as log:
                    log.write(f"\n=== {name} ({attempt + 1}/{attempts}): {shlex.join(cmd)}\n")
                    log.flush()
                    rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT)
                if rc == 0 and not _has_aborted(cmd):
                    break
                print(f"[warn] {name}: exit {rc} (attempt {attempt + 1}/{attempts})", flush=True)
            else:
                raise SystemExit(f"{name}: failed; see {self.log}")
        if not self.dry:
            self.finish(name, commands, t0)

    def parallel_stage(self, name: str, commands: list[list[str]], retries: int = 1) -> None:
        """Run independent ``commands`` at once (one process each) unless ``name`` finished
        before; each is rerun while it fails, up to ``retries`` times in all."""
        if len(commands) == 1:
            self.stage(name, commands[0], retries=retries)
            return
        if self.skips(name):
            return
        t0 = time.time()
        pending = list(commands)
        for attempt in range(retries):
            for cmd in pending:
                print(f"[run ] {name}: {shlex.join(cmd)}", flush=True)
            if self.dry:
                return
            with self.log.open("a") as log:
                log.write(f"\n=== {name} ({attempt + 1}/{retries}): {len(pending)} at once\n")
                log.flush()
                procs = [
                    (cmd, subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT))
                    for cmd in pending
                ]
                pending = [cmd for cmd, proc in procs if proc.wait() != 0 or _has_aborted(cmd)]
            if not pending:
                break
            print(f"[warn] {name}: {len(pending)} failed (attempt {attempt + 1})", flush=True)
        else:
            raise SystemExit(f"{name}: failed; see {self.log}")
        self.finish(name, commands, t0)


def replay_sessions(
    out: Path, args: argparse.Namespace, name: str = "replay_lab", per_task: int | None = None
) -> list[tuple[Path, str]]:
    """The lab replay sessions and their ``--episodes``: ``OUT/NAME`` with every episode, or
    with ``--lab-sessions N`` N sessions ``OUT/NAME_I`` of contiguous id ranges, run at once
    (one process per core; the lab's clock makes each the same as alone). ``per_task``: the
    experts' ``generate-experts -n`` (default ``--experts-per-task``)."""
    if args.lab_sessions == 1:
        return [(out / name, args.lab_episodes)]
    if args.lab_episodes != "all":
        raise SystemExit("--lab-sessions > 1 splits every episode: leave --lab-episodes all")
    per_task = args.experts_per_task if per_task is None else per_task
    total = 4 * per_task  # generate-experts -n is per task, ids 0..total-1
    bounds = [round(i * total / args.lab_sessions) for i in range(args.lab_sessions + 1)]
    return [
        (out / f"{name}_{i}", f"{a}-{b - 1}")
        for i, (a, b) in enumerate(itertools.pairwise(bounds))
        if b > a
    ]


def _has_aborted(cmd: list[str]) -> bool:
    """Whether the session a replay/evaluate command wrote still holds aborted episodes."""
    if "--out" not in cmd or not any(c in cmd for c in ("replay", "evaluate")):
        return False
    index = Path(cmd[cmd.index("--out") + 1]) / "session.json"
    if not index.is_file():
        return False
    episodes = json.loads(index.read_text()).get("episodes", [])
    wanted = _ids(cmd[cmd.index("--episodes") + 1]) if "--episodes" in cmd else None
    return any(
        e.get("status") == "aborted" and (wanted is None or e.get("episode_id") in wanted)
        for e in episodes
    )


def _ids(spec: str) -> set[int] | None:
    """The ids of a replay ``--episodes`` spec (``None``: all)."""
    if spec.strip() == "all":
        return None
    out: set[int] = set()
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out.update(range(int(a), int(b or a) + 1))
    return out


def camera_set(args: argparse.Namespace) -> list[str]:
    h, w = (args.camera_size or args.image_size).split("x")
    return ["--set", f"camera.height={h}", "--set", f"camera.width={w}"]


#: the worlds a policy is evaluated in: a backend, and ``lab_camera``, the lab whose object
#: poses come from its camera (``--objects camera``), measured on the default 256x256 frame
#: (a state policy reads no image; the perception is not made for 4-px cubes at 96x96)
WORLDS = ("sim", "lab", "lab_camera")


def world_args(world: str, cam: list[str]) -> list[str]:
    """The ``s2r evaluate`` arguments of ``world`` (``cam``: the runner's camera size)."""
    if world == "lab_camera":
        return ["--backend", "lab", "--objects", "camera"]
    return ["--backend", world, *cam]


def act_args(args: argparse.Namespace, vision: bool) -> list[str]:
    dim = args.vision_dim if vision else args.state_dim
    out = [
        "--policy.type=act",
        f"--policy.device={args.device}",
        "--policy.push_to_hub=false",
        "--policy.chunk_size=8",
        "--policy.n_action_steps=8",
        f"--policy.dim_model={dim}",
        f"--policy.n_heads={max(1, dim // 32)}",
        f"--policy.dim_feedforward={dim * 4}",
        f"--policy.n_encoder_layers={args.layers}",
        "--policy.n_decoder_layers=1",
        f"--policy.optimizer_lr={args.lr if vision else args.state_lr}",
        f"--policy.optimizer_lr_backbone={args.lr if vision else args.state_lr}",
        f"--batch_size={args.vision_batch if vision else args.state_batch}",
        f"--steps={args.vision_steps if vision else args.state_steps}",
        f"--num_workers={args.num_workers}",
        "--log_freq=100",
        "--wandb.enable=false",
        "--dataset.video_backend=pyav",
        f"--seed={args.seed}",
        f"--policy.use_vae={str(args.use_vae).lower()}",
        f"--policy.dropout={args.dropout}",
        # observation.state holds near-constant quaternion components (std ~1e-5 over the
        # pushes): MEAN_STD turns a 1e-4 measurement difference into 5-10 sigma at inference;
        # MIN_MAX maps the measured range to [-1, 1] (docs/results.md).
        "--policy.normalization_mapping="
        + json.dumps(
            {
                "VISUAL": "MEAN_STD",
                "STATE": args.state_norm,
                "ENV": args.env_norm,
                "ACTION": "MEAN_STD",
            }
        ),
    ]
    if args.device == "cpu" or args.offline:
        out.append("--policy.pretrained_backbone_weights=null")
    return out


def checkpoint(out: Path, row: str, step: int | None = None) -> Path:
    """The checkpoint of ``row``: the last, or the one lerobot-train saved at ``step``."""
    name = "last" if step is None else f"{step:06d}"
    return out / "train" / row / "checkpoints" / name / "pretrained_model"


def row_steps(args: argparse.Namespace, row: str) -> int:
    """The training steps of ``row`` (``--vision-steps`` or ``--state-steps``)."""
    return args.vision_steps if row.startswith("vision") else args.state_steps


def earlier_steps(args: argparse.Namespace, row: str) -> list[int]:
    """The steps before the last at which ``--save-every`` has lerobot-train save ``row``."""
    every = args.save_every
    return list(range(every, row_steps(args, row), every)) if every else []


def trained_step(out: Path, row: str) -> int | None:
    """The step of ``row``'s last checkpoint (lerobot-train's ``training_step.json``), if any."""
    f = checkpoint(out, row).parent / "training_state" / "training_step.json"
    return int(json.loads(f.read_text())["step"]) if f.is_file() else None


def train(run: Runner, args: argparse.Namespace, row: str, dataset: str) -> None:
    name = f"train_{row}"
    done_at = trained_step(run.out, row) if run.done(name) else None
    if done_at is not None and done_at < row_steps(args, row):
        train_on(run, args, row, done_at)
        return
    if run.skips(name):
        return
    out_dir = run.out / "train" / row
    shutil.rmtree(out_dir, ignore_errors=True)  # an interrupted run restarts (lerobot-train
    # refuses an existing --output_dir without --resume)
    policy = act_args(args, row.startswith("vision"))
    if row in args.init:  # warm start: the checkpoint's architecture and weights, the new
        # dataset's normalization stats, a fresh optimizer (lerobot-train --policy.path)
        # (lerobot-train refuses --policy.type beside --policy.path)
        policy = [f"--policy.path={args.init[row]}"] + [
            a for a in policy if not a.startswith("--policy.type=")
        ]
    run.stage(
        name,
        [
            LEROBOT_TRAIN,
            *policy,
            f"--dataset.repo_id=local/{dataset}",
            f"--dataset.root={run.out / 'datasets' / dataset}",
            f"--output_dir={out_dir}",
            f"--job_name={row}",
            f"--save_freq={args.save_every or row_steps(args, row)}",
        ],
    )


def train_on(run: Runner, args: argparse.Namespace, row: str, done_at: int) -> None:
    """Resume ``row``'s finished training at its last checkpoint (step ``done_at``) up to the
    steps asked for now (stage ``train_ROW_toSTEPS``): lerobot-train ``--resume`` keeps the
    data, optimizer state and schedule, and writes to the folder it was trained in (a moved run
    folder is not followed). The old last checkpoint is now ``act_ROW_sDONE_AT``:
    its finished evaluations are moved to that name, not rerun and not mistaken for the new
    last checkpoint's."""
    steps = row_steps(args, row)
    name = f"train_{row}_to{steps}"
    if run.skips(name):
        return
    for world in WORLDS:
        was, now = f"act_{row}_{world}", f"act_{row}_s{done_at}_{world}"
        run.rename(f"eval_{was}", f"eval_{now}", run.out / "eval" / was, run.out / "eval" / now)
    run.stage(
        name,
        [
            LEROBOT_TRAIN,
            f"--config_path={checkpoint(run.out, row) / 'train_config.json'}",
            "--resume=true",
            f"--steps={steps}",
            f"--save_freq={args.save_every or steps}",
        ],
    )


def policies(run: Runner, args: argparse.Namespace) -> dict[str, list[str]]:
    """Name -> the ``--policy`` arguments of ``s2r evaluate``."""
    out: dict[str, list[str]] = {
        "expert": ["--policy", "expert", "--experts", str(run.out / "experts_eval")]
    }
    for noise in args.noise:
        out[f"scripted_{noise:g}"] = ["--policy", f"scripted:noise={noise:g}"]
    for row in args.rows:
        for step in earlier_steps(args, row):  # distinct policies: the ranking family
            out[f"act_{row}_s{step}"] = ["--policy", f"lerobot:{checkpoint(run.out, row, step)}"]
        out[f"act_{row}"] = ["--policy", f"lerobot:{checkpoint(run.out, row)}"]
        if args.clip:  # the same checkpoint, deployed with its targets clipped into the envelope
            out[f"act_{row}_clip"] = [*out[f"act_{row}"], "--set", CLIP]
    for name, spec in args.policy:  # e.g. an earlier run's checkpoint, for the ranking family
        if name in out:
            raise SystemExit(f"--policy {name}=...: the runner's own policy {name} has that name")
        out[name] = ["--policy", spec]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("runs/transfer"))
    p.add_argument("--rows", default=",".join(REQUIRED_ROWS), help=f"of {','.join(ROWS)}")
    p.add_argument("--experts-per-task", type=int, default=10, help="with images; replayed on lab")
    p.add_argument("--state-experts-per-task", type=int, default=150, help="no images (state ACT)")
    p.add_argument("--trials", type=int, default=5, help="evaluation trials per task (4 tasks)")
    p.add_argument("--noise", default="0.003,0.006,0.01", help="scripted noise levels (m)")
    p.add_argument(
        "--image-size", default="96x96", help="HxW of the vision datasets' images (and the camera)"
    )
    p.add_argument(
        "--camera-size",
        default=None,
        help="camera HxW everywhere, if not --image-size (with --crop: record 256x256, export "
        "the crop at --image-size, e.g. 48x192 for the default camera's workspace strip)",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--image-storage",
        default="images",
        help="export-lerobot --image-storage of the vision datasets (images: PNG frames, "
        "the same samples/s as video here, 0.99x: bench/bench_image_storage.py; nothing to decode)",
    )
    p.add_argument("--offline", action="store_true", help="no ImageNet backbone weights")
    more = "; more than a finished row's steps: its training is resumed there"
    p.add_argument("--state-steps", type=int, default=10000, help="lerobot-train --steps" + more)
    p.add_argument("--vision-steps", type=int, default=1000, help="lerobot-train --steps" + more)
    p.add_argument("--state-dim", type=int, default=128)
    p.add_argument("--vision-dim", type=int, default=128)
    p.add_argument("--layers", type=int, default=2)
    p.add_argument("--state-batch", type=int, default=64)
    p.add_argument("--vision-batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-4, help="learning rate of the vision ACTs")
    p.add_argument("--state-lr", type=float, default=5e-4, help="learning rate of the state ACT")
    p.add_argument(
        "--state-norm", default="MIN_MAX", help="LeRobot normalisation of observation.state"
    )
    p.add_argument(
        "--env-norm",
        default="MIN_MAX",
        help="LeRobot normalisation of observation.environment_state (ACT's default: none)",
    )
    p.add_argument(
        "--use-vae",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="ACT's CVAE (the experts are deterministic: off)",
    )
    p.add_argument("--dropout", type=float, default=0.1)
    p.add_argument(
        "--state-env",
        default="task,objects,time",
        help="--env-state of the state policy (task,objects or task,positions, either with "
        ",time: the action index, which the time-indexed expert schedule needs)",
    )
    p.add_argument(
        "--vision-env",
        default="task,time",
        help="--env-state of the vision policies (no object poses: task, task,time)",
    )
    p.add_argument(
        "--clip",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=f"also evaluate every trained policy with --set {CLIP}",
    )
    p.add_argument(
        "--state-rollouts-per-task",
        type=int,
        default=25,
        help="noisy closed-loop scripted rollouts (sim) added to the state policy's data",
    )
    p.add_argument(
        "--rollout-noise",
        default="0.002,0.004",
        help="scripted:noise of those rollouts (m per action; comma list: one session each)",
    )
    p.add_argument(
        "--crop",
        default="none",
        help="export-lerobot --crop of the vision datasets (workspace, L,T,R,B or none); "
        "lerobot:DIR applies the same crop when it is evaluated",
    )
    p.add_argument(
        "--colour-swap",
        action="store_true",
        help="export-lerobot --colour-swap for the vision datasets: each episode also with the "
        "cubes' colours and the task's colour swapped",
    )
    p.add_argument(
        "--target-colour",
        choices=("red", "blue"),
        help="export-lerobot --target-colour for the vision datasets: the cube to push shown in "
        "this colour (images and task recoloured where the task names the other); lerobot:DIR "
        "recolours the same way when it is evaluated",
    )
    p.add_argument(
        "--randomize",
        default="",
        help="generate-experts --randomize of the image experts (physics,visual: the sim-only "
        "randomized row); '' = none",
    )
    p.add_argument(
        "--extra-sim-experts-per-task",
        type=int,
        default=0,
        help="more sim experts with images, drawn like the training experts (--randomize) on "
        "seed --seed + 5000, appended to the sim and co-trained vision datasets: more distinct "
        "scenes (not replayed on the lab, unless --replay-extra-experts)",
    )
    p.add_argument(
        "--replay-extra-experts",
        action="store_true",
        help="also replay the --extra-sim-experts-per-task experts on the lab (stage "
        "replay_lab_extra, --lab-sessions at once), appended last to the lab and co-trained "
        "vision datasets: more lab scenes",
    )
    p.add_argument(
        "--vision-rollouts-per-task",
        type=int,
        default=0,
        help="noisy closed-loop scripted rollouts with images (sim, --rollout-noise) appended "
        "to the sim and co-trained vision datasets: recovery data",
    )
    p.add_argument("--num-workers", type=int, default=0, help="lerobot-train data workers")
    p.add_argument(
        "--torch-threads", type=int, default=1, help="OMP/MKL threads (1: robust on a busy CPU)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--eval-seed",
        type=int,
        default=7,
        help="held-out evaluation scenes: 7 is the validation seed every setting was chosen on "
        "(docs/results.md); score a final row once on a test seed (23 for the perceived row)",
    )
    p.add_argument("--worlds", default="sim,lab", help=f"of {','.join(WORLDS)}")
    p.add_argument("--dry-run", action="store_true", help="print the commands only")
    p.add_argument(
        "--only", default="", help="run only stages whose names start so (comma list), e.g. eval_"
    )
    p.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="NAME=SPEC",
        help="another policy to evaluate in every world and rank (repeatable), e.g. "
        "act_state_run4=lerobot:runs/perceived/train/state_sim/checkpoints/last/pretrained_model",
    )
    p.add_argument(
        "--lab-sessions",
        type=int,
        default=1,
        help="lab replay sessions run at once (contiguous episode ranges, one process each; "
        "also generate-experts --workers)",
    )
    p.add_argument(
        "--save-every",
        type=int,
        default=0,
        help="lerobot-train --save_freq (0: only the last step); the earlier checkpoints are "
        "evaluated as policies of their own (act_ROW_sSTEP), members of the ranking family",
    )
    p.add_argument(
        "--init",
        action="append",
        default=[],
        metavar="ROW=CHECKPOINT",
        help="start ROW's training from CHECKPOINT's weights instead of from scratch "
        "(repeatable), e.g. vision_cotrain=runs/vision_big/train/vision_lab/checkpoints/"
        "007500/pretrained_model: the lab ACT trained on with the co-trained data",
    )
    p.add_argument(
        "--lab-episodes",
        default="all",
        help="expert episodes replayed on the lab (replay --episodes)",
    )
    args = p.parse_args(argv)
    args.rows = [r for r in args.rows.split(",") if r]
    args.noise = [float(n) for n in args.noise.split(",") if n]
    named = [spec.partition("=") for spec in args.policy]
    if any(not name or not spec for name, _, spec in named):
        p.error("--policy: expected NAME=SPEC (a new name and an s2r evaluate --policy)")
    args.policy = [(name, spec) for name, _, spec in named]
    args.rollout_noise = [float(n) for n in args.rollout_noise.split(",") if n]
    bad = [r for r in args.rows if r not in ROWS]
    if bad:
        p.error(f"--rows: unknown {bad}; rows are {', '.join(ROWS)}")
    if args.replay_extra_experts and not args.extra_sim_experts_per_task:
        p.error(
            "--replay-extra-experts replays the extra experts: give --extra-sim-experts-per-task"
        )
    inits = [spec.partition("=") for spec in args.init]
    if any(row not in args.rows or not path for row, _, path in inits):  # else never trained
        p.error(f"--init: expected ROW=CHECKPOINT with ROW one of --rows: {', '.join(args.rows)}")
    args.init = {row: path for row, _, path in inits}
    bad = [w for w in args.worlds.split(",") if w and w not in WORLDS]
    if bad:
        p.error(f"--worlds: unknown {bad}; worlds are {', '.join(WORLDS)}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("LP_NUM_THREADS", "1")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(args.torch_threads)
    out: Path = args.out
    run = Runner(out, args.dry_run, tuple(o for o in args.only.split(",") if o))
    cam = camera_set(args)
    if not args.dry_run:  # a dry run writes nothing, not even the arguments it was given
        (out / "args.json").write_text(
            json.dumps({k: str(v) for k, v in vars(args).items()}, indent=1)
        )

    # 1. experts (their images only where a sim vision dataset takes them: a lab replay
    # records the lab's own camera)
    n = str(args.experts_per_task)
    randomize = ["--randomize", args.randomize] if args.randomize else []
    sim_rows = {"vision_sim", "vision_cotrain"} & set(args.rows)  # the datasets they go into
    images = ["--images"] if sim_rows else []
    run.stage(
        "experts_train",
        s2r("generate-experts", "-n", n, *images, "--seed", str(args.seed), "--resume",
            "--out", str(out / "experts_train"), "--workers", str(args.lab_sessions),
            *randomize, *cam),
    )  # fmt: skip
    lab_rows = [r for r in args.rows if r in ("vision_lab", "vision_cotrain")]
    replay_extra = bool(lab_rows) and args.replay_extra_experts
    extra_experts: list[Path] = []  # sim scenes of their own (run 11): the sim datasets, last
    if (sim_rows or replay_extra) and args.extra_sim_experts_per_task:
        extra_experts = [out / "experts_extra"]
        run.stage(
            "experts_extra",
            s2r("generate-experts", "-n", str(args.extra_sim_experts_per_task), *images,
                "--seed", str(args.seed + 5000), "--resume", "--out", str(extra_experts[0]),
                "--workers", str(args.lab_sessions), *randomize, *cam),
        )  # fmt: skip
    if "state_sim" in args.rows:
        run.stage(
            "experts_state",
            s2r("generate-experts", "-n", str(args.state_experts_per_task), "--resume",
                "--seed", str(args.seed + 1), "--out", str(out / "experts_state"), *cam),
        )  # fmt: skip
    run.stage(
        "experts_eval",
        s2r("generate-experts", "-n", str(args.trials), "--seed", str(args.seed + 1000),
            "--resume", "--out", str(out / "experts_eval"), *cam),
    )  # fmt: skip

    # 2-4. datasets and training, required rows first
    ds = out / "datasets"
    if "state_sim" in args.rows:
        # DART-style data: the closed-loop scripted pusher with seeded action noise leaves the
        # experts' state manifold and re-plans back; its successful rollouts teach recovery
        rollouts = noisy_rollouts(run, args, cam, "state", args.state_rollouts_per_task, 2000)
        state_ds = ["--out", str(ds / "sim_state"), "--repo-id", "local/sim_state",
                    "--env-state", args.state_env, "--no-images", "--resume"]  # fmt: skip
        run.stage(
            "export_sim_state",
            s2r("export-lerobot", "--source", str(out / "experts_state"), *state_ds),
            *(s2r("export-lerobot", "--source", str(r), *state_ds) for r in rollouts),
        )
        train(run, args, "state_sim", "sim_state")

    # 5a. evaluation of what needs no lab data: the state policy and the reference family
    pols = policies(run, args)
    worlds = [w for w in args.worlds.split(",") if w]

    def evaluate(name: str) -> None:
        for world in worlds:
            run.stage(
                f"eval_{name}_{world}",
                # one stop rule for every policy, the expert too (its own default: the whole
                # episode, as a replay)
                s2r("evaluate", *pols[name], *world_args(world, cam), "--stop-on-success",
                    "--trials", str(args.trials),
                    "--seed", str(args.eval_seed), "--device", args.device,
                    "--out", str(out / "eval" / f"{name}_{world}"), "--resume"),
                retries=3,
            )  # fmt: skip

    extra = [name for name, _ in args.policy]
    early = [k for k in pols if k.startswith("act_state_sim")] + [
        k for k in pols if not k.startswith("act_") or k in extra
    ]
    for name in early:
        evaluate(name)

    lab_sessions = replay_sessions(out, args)
    extra_sessions: list[tuple[Path, str]] = []  # the extra experts' lab replays (run 12)
    if replay_extra:
        extra_sessions = replay_sessions(
            out, args, "replay_lab_extra", args.extra_sim_experts_per_task
        )
    for stage, experts, sessions in (
        ("replay_lab", out / "experts_train", lab_sessions),
        ("replay_lab_extra", out / "experts_extra", extra_sessions),
    ):
        if lab_rows and sessions:
            run.parallel_stage(
                stage,
                [
                    s2r("replay", "--experts", str(experts), "--backend", "lab",
                        "--episodes", episodes, "--out", str(session), "--resume", *cam)
                    for session, episodes in sessions
                ],
                retries=3,
            )  # fmt: skip
    vision = ["--env-state", args.vision_env, "--image-size", args.image_size,
              "--image-storage", args.image_storage, "--resume"]  # fmt: skip
    if args.crop != "none":
        vision += ["--crop", args.crop]
    if args.colour_swap:
        vision += ["--colour-swap"]
    if args.target_colour:
        vision += ["--target-colour", args.target_colour]
    # recovery data with images: the noisy scripted pusher's rollouts on sim, as for the state row
    per_task = args.vision_rollouts_per_task if sim_rows else 0
    vision_rollouts = noisy_rollouts(run, args, cam, "vision", per_task, 3000)
    if "vision_lab" in args.rows:
        run.stage(
            "export_lab_vision",
            *(s2r("export-lerobot", "--source", str(session), "--out", str(ds / "lab_vision"),
                  "--repo-id", "local/lab_vision", *vision)
              for session, _ in (*lab_sessions, *extra_sessions)),
        )  # fmt: skip
        train(run, args, "vision_lab", "lab_vision")
    if "vision_sim" in args.rows:
        run.stage(
            "export_sim_vision",
            *(s2r("export-lerobot", "--source", str(source), "--out", str(ds / "sim_vision"),
                  "--repo-id", "local/sim_vision", *vision)
              for source in (out / "experts_train", *vision_rollouts, *extra_experts)),
        )  # fmt: skip
        train(run, args, "vision_sim", "sim_vision")
    if "vision_cotrain" in args.rows:
        cot = ["--out", str(ds / "cotrain_vision"), "--repo-id", "local/cotrain_vision"]
        run.stage(
            "export_cotrain_vision",
            s2r("export-lerobot", "--source", str(out / "experts_train"), *cot, *vision),
            *(s2r("export-lerobot", "--source", str(r), *cot, *vision) for r in vision_rollouts),
            *(s2r("export-lerobot", "--source", str(session), *cot, *vision)
              for session, _ in lab_sessions),
            *(s2r("export-lerobot", "--source", str(e), *cot, *vision) for e in extra_experts),
            *(s2r("export-lerobot", "--source", str(session), *cot, *vision)
              for session, _ in extra_sessions),
        )  # fmt: skip
        train(run, args, "vision_cotrain", "cotrain_vision")

    # 5b. evaluation of the vision policies
    for name in pols:
        if name not in early:
            evaluate(name)
    order = [k for k in pols if k.startswith("act_")] + [
        k for k in pols if not k.startswith("act_")
    ]

    # 6-7. ranking and table
    if set(worlds) >= {"sim", "lab"} and not args.dry_run and not run.only:
        pairs = ranking_pairs(out, order)
        write_table(out, order, worlds)
        shutil.rmtree(out / "ranking", ignore_errors=True)
        subprocess.check_call(s2r("rank-agreement", *pairs, "--out", str(out / "ranking")))
    return 0


def noisy_rollouts(
    run: Runner, args: argparse.Namespace, cam: list[str], kind: str, per_task: int, seed0: int
) -> list[Path]:
    """One sim session of ``per_task`` noisy scripted rollouts per ``--rollout-noise`` level
    (stages ``rollouts_KIND_NOISE``, seeds ``--seed + seed0 + j``); none when ``per_task`` is 0."""
    sessions = []
    for j, noise in enumerate(args.rollout_noise if per_task else ()):
        seed = str(args.seed + seed0 + j)
        session = run.out / f"rollouts_{kind}" / f"noise_{noise:g}"
        run.stage(
            f"rollouts_{kind}_{noise:g}",
            s2r("evaluate", "--policy", f"scripted:noise={noise:g},seed={seed}",
                "--backend", "sim", "--trials", str(per_task),
                "--seed", seed, "--out", str(session), "--resume", *cam),
        )  # fmt: skip
        sessions.append(session)
    return sessions


def ranking_pairs(out: Path, order: list[str]) -> list[str]:
    """``rank-agreement --pair`` arguments: every evaluated policy once. A clipped-target
    deployment is the same checkpoint, so it is in the table but not in the ranking family."""
    pairs = []
    for name in (k for k in order if not k.endswith("_clip")):
        pairs += ["--pair", f"{name}={out / 'eval' / f'{name}_sim'}:{out / 'eval' / f'{name}_lab'}"]
    return pairs


def write_table(out: Path, order: list[str], worlds: list[str]) -> None:
    rows: list[dict[str, Any]] = []
    for name in order:
        row: dict[str, Any] = {"policy": name}
        for world in worlds:
            f = out / "eval" / f"{name}_{world}" / "evaluation.json"
            if not f.is_file():
                continue
            overall = json.loads(f.read_text())["overall"]
            k, n = int(overall["successes"]), int(overall["trials"])
            ci = wilson_interval(k, n)  # s2r's one Wilson interval (95 %)
            row[world] = {"successes": k, "trials": n, "ci95": (ci.low, ci.high)}
        row_name = re.sub(r"_s\d+$", "", name.removeprefix("act_").removesuffix("_clip"))
        markers = [out / "stages" / f"train_{row_name}.json"]  # and any resumed trainings
        markers += sorted((out / "stages").glob(f"train_{row_name}_to*.json"))
        if markers[0].is_file():
            row["train_wall_s"] = sum(json.loads(m.read_text())["wall_s"] for m in markers)
        rows.append(row)
    (out / "transfer_table.json").write_text(json.dumps(rows, indent=1))
    lines = ["| policy | " + " | ".join(worlds) + " |", "|---|" + "---|" * len(worlds)]
    for row in rows:
        cells = []
        for world in worlds:
            r = row.get(world)
            cells.append(
                "—"
                if r is None
                else f"{r['successes']}/{r['trials']} [{100 * r['ci95'][0]:.0f}–{100 * r['ci95'][1]:.0f} %]"
            )
        lines.append(f"| {row['policy']} | " + " | ".join(cells) + " |")
    (out / "transfer_table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    times = ["| stage | wall (s) |", "|---|---|"]
    for marker in sorted((out / "stages").glob("*.json"), key=lambda m: m.stat().st_mtime):
        times.append(f"| {marker.stem} | {json.loads(marker.read_text())['wall_s']:.0f} |")
    (out / "stage_times.md").write_text("\n".join(times) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
