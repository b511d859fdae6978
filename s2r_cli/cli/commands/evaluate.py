"""``s2r evaluate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from s2r_cli.cli.common import (
    CameraOpt,
    ConfigOpt,
    DeviceOpt,
    ObjectsOpt,
    RobotIpOpt,
    SessionOverwriteOpt,
    SessionResumeOpt,
    SetOpt,
    api_key_option,
    backend_option,
    build_config,
    console,
    experts_option,
    guide_option,
    out_option,
    policy_option,
)
from s2r_cli.cli.progress import progress_bars
from s2r_cli.evaluate.engine import EvaluateRequest, EvaluateResult, evaluate_policy
from s2r_cli.evaluate.report import TaskSummary


def evaluate(
    policy: Annotated[
        str,
        policy_option(
            "expert | scripted[:noise=M,seed=N] | lerobot:DIR | ws://HOST:PORT | "
            "ensemble:SPEC+SPEC (chunks averaged)"
        ),
    ],
    out: Annotated[Path, out_option("Session folder (runs/eval_NAME).")],
    backend: Annotated[str, backend_option()] = "lab",
    tasks: Annotated[
        str, typer.Option(help="'all' or comma-separated task names, e.g. push_left_red.")
    ] = "all",
    trials: Annotated[int, typer.Option("--trials", help="Trials per task.")] = 5,
    seed: Annotated[
        int, typer.Option(help="Scene seed: trial j of a task always gets the same scene.")
    ] = 0,
    experts: Annotated[
        Path | None,
        experts_option(
            "Expert set: run its episodes' scenes instead of sampled ones "
            "(required by --policy expert)."
        ),
    ] = None,
    stop_on_success: Annotated[
        bool | None,
        typer.Option(
            "--stop-on-success/--all-chunks",
            help="End a trial once the world reports success, or run all m chunks "
            "(default: stop, except for --policy expert).",
            show_default=False,
        ),
    ] = None,
    guide: Annotated[bool | None, guide_option("guide on fr3 only")] = None,
    device: DeviceOpt = None,
    api_key: Annotated[
        str | None,
        api_key_option("Key sent to a ws:// policy server as 'Authorization: Api-Key <key>'."),
    ] = None,
    resume: SessionResumeOpt = False,
    overwrite: SessionOverwriteOpt = False,
    robot_ip: RobotIpOpt = None,
    camera: CameraOpt = None,
    objects: ObjectsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Evaluate a chunk policy closed-loop on a robot backend, recorded like a replay.

    Per trial: place the target cube at a random feasible position (sim/lab: automatic; fr3:
    with the pointer guide), go to the ready pose, then observe -> policy chunk -> execute it
    from the measured pose through the shared executor and safety envelope, for up to m chunks
    or until success. A NaN chunk, a policy error or a target outside the envelope stops the
    trial before anything moves and records it as a failure with the reason (--set
    safety.clip_policy_targets=true projects targets into the workspace box and above the table
    instead, as learned policies are often deployed; other bounds still refuse). Writes one bag per
    trial, session.json (kind evaluate) and evaluation.json (success rates, Wilson 95 % CI);
    rerunning with --resume continues the session (finished trials skipped, aborted redone),
    --overwrite replaces it.

    Examples:

      s2r evaluate --policy scripted --backend lab --trials 2 --out runs/eval_scripted

      s2r evaluate --policy lerobot:outputs/act/pretrained_model --backend sim --out runs/eval_act

      s2r serve-policy --policy lerobot:CKPT --port 8000   # in another shell, or on a GPU machine

      s2r evaluate --policy ws://127.0.0.1:8000 --backend lab --out runs/eval_ws

      s2r evaluate --policy expert --experts experts --backend sim --out runs/eval_expert

      s2r evaluate --policy ensemble:lerobot:CKPT_A+lerobot:CKPT_B --backend lab --out runs/eval_ens
    """
    request = EvaluateRequest(
        policy=policy,
        backend=backend,
        config=build_config(config, set_),
        out=out,
        tasks=tasks,
        trials=trials,
        seed=seed,
        experts=experts,
        stop_on_success=stop_on_success,
        guide=guide,
        device=device,
        api_key=api_key or None,  # an empty S2R_API_KEY is no key
        resume=resume,
        overwrite=overwrite,
        robot_ip=robot_ip,
        camera=camera,
        objects=objects,
    )
    with progress_bars() as bars:
        result = evaluate_policy(request, bars)
    console.print(_summary_table(result))
    _print_failures(result)
    console.print(
        f"session: [bold]{result.session}[/] · report: {result.report} ({result.wall_s:.1f} s)",
        highlight=False,
    )
    if result.pending:
        console.print(
            f"[yellow]{len(result.pending)} trial(s) aborted "
            f"({', '.join(map(str, result.pending))}): run the same command with --resume to "
            "redo them[/]"
        )


def _rate(s: TaskSummary) -> tuple[str, str]:
    if s.rate is None or s.ci_low is None or s.ci_high is None:
        return "-", "-"
    return f"{100 * s.rate:.0f}%", f"{100 * s.ci_low:.0f}–{100 * s.ci_high:.0f}%"


def _summary_table(result: EvaluateResult) -> Table:
    table = Table(
        title=f"evaluate {result.policy} on {result.backend} (seed {result.seed}; "
        "95 % CI: Wilson; chunks, motion: mean per trial; infer: median round trip)",
        title_justify="left",
    )
    table.add_column("task", justify="left", no_wrap=True)
    for col in ("ok/n", "rate", "95% CI", "chunks", "motion", "infer"):
        table.add_column(col, justify="right", no_wrap=True)
    for s in (*result.per_task, result.overall):
        rate, ci = _rate(s)
        table.add_row(
            f"[bold]{s.task}[/]" if s.task == "all" else s.task,
            f"{s.successes}/{s.trials}",
            rate,
            ci,
            "-" if s.mean_chunks is None else f"{s.mean_chunks:.1f}",
            "-" if s.mean_motion_s is None else f"{s.mean_motion_s:.1f} s",
            "-" if s.median_infer_ms is None else f"{s.median_infer_ms:.1f} ms",
        )
    table.caption = (
        f"{len(result.results)} trials run now, {len(result.skipped)} skipped (already done)"
        + (f"; {len(result.pending)} still pending" if result.pending else "")
        + (
            f"; {result.clipped_targets} targets clipped into the envelope in "
            f"{result.clipped_trials} trials (safety.clip_policy_targets)"
            if result.clipped_targets
            else ""
        )
    )
    table.caption_justify = "left"
    return table


def _print_failures(result: EvaluateResult, most: int = 5) -> None:
    """The reasons of this run's trials that did not succeed, whole (wrapped, never cut), under
    the table."""
    failures = result.failures
    for r in failures[:most]:
        console.print(
            f"  trial {r.episode_id} ({r.task}) {r.status}: {escape(r.reason)}", highlight=False
        )
    if len(failures) > most:
        console.print(f"  ... {len(failures) - most} more in {result.session}/session.json")
