"""``s2r evaluate``."""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from s2r_cli.backends.factory import BackendOptions
from s2r_cli.cli.common import (
    CameraOpt,
    ConfigOpt,
    EpisodeProgress,
    RobotIpOpt,
    SessionResumeOpt,
    SetOpt,
    build_config,
    console,
    guide_option,
    progress,
)
from s2r_cli.evaluate.engine import EvaluationRequest, EvaluationSummary, evaluate_policy
from s2r_cli.evaluate.report import TaskSummary
from s2r_cli.policy.protocol import API_KEY_ENV


def evaluate(
    policy: Annotated[
        str,
        typer.Option(
            "--policy",
            "-p",
            help="expert | scripted[:noise=M,seed=N] | lerobot:DIR | ws://HOST:PORT",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="Session folder (runs/eval_NAME).", show_default=False),
    ],
    backend: Annotated[str, typer.Option("--backend", "-b", help="sim | lab | fr3")] = "lab",
    tasks: Annotated[
        str, typer.Option(help="'all' or comma-separated task names, e.g. push_left_red.")
    ] = "all",
    trials: Annotated[int, typer.Option("--trials", "-n", help="Trials per task.")] = 5,
    seed: Annotated[
        int, typer.Option(help="Scene seed: trial j of a task always gets the same scene.")
    ] = 0,
    experts: Annotated[
        Path | None,
        typer.Option(
            "--experts",
            "-e",
            help="Expert set: run its episodes' scenes instead of sampled ones "
            "(required by --policy expert).",
            show_default=False,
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
    device: Annotated[
        str | None,
        typer.Option(help="torch device of a lerobot: policy (cpu, cuda).", show_default=False),
    ] = None,
    api_key: Annotated[
        str | None,
        typer.Option(
            "--api-key",
            envvar=API_KEY_ENV,
            help="Key sent to a ws:// policy server as 'Authorization: Api-Key <key>'. Prefer "
            "the environment variable: a command line is visible to other users.",
            show_default=False,
        ),
    ] = None,
    resume: SessionResumeOpt = False,
    robot_ip: RobotIpOpt = None,
    camera: CameraOpt = None,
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
    rerunning with --resume continues the session (finished trials skipped, aborted redone).

    Examples:

      s2r evaluate --policy scripted --backend lab --trials 2 --out runs/eval_scripted

      s2r evaluate --policy lerobot:outputs/act/pretrained_model --backend sim --out runs/eval_act

      s2r serve-policy --policy lerobot:CKPT --port 8000   # in another shell, or on a GPU machine

      s2r evaluate --policy ws://127.0.0.1:8000 --backend lab --out runs/eval_ws

      s2r evaluate --policy expert --experts experts --backend sim --out runs/eval_expert
    """
    request = EvaluationRequest(
        policy=policy,
        backend=backend,
        config=build_config(config, set_),
        out=out,
        tasks=tasks,
        trials=trials,
        seed=seed,
        experts=experts,
        options=BackendOptions(robot_ip, camera),
        stop_on_success=stop_on_success,
        guide=guide,
        device=device,
        api_key=api_key or None,
        resume=resume,
    )
    with progress() as bar:
        shown = EpisodeProgress(bar, "evaluate")
        summary = evaluate_policy(
            request,
            on_event=shown.on_event,
            on_trial=lambda r: shown.on_result(r.episode_id, r.status, f"trial {r.task}"),
            on_start=shown.on_start,
        )
    console.print(_summary_table(summary))
    _print_failures(summary)
    console.print(
        f"session: [bold]{summary.session}[/] · report: {summary.report} ({summary.wall_s:.1f} s)",
        highlight=False,
    )
    if summary.pending:
        console.print(
            f"[yellow]{len(summary.pending)} trial(s) aborted "
            f"({', '.join(map(str, summary.pending))}): run the same command with --resume to "
            "redo them[/]"
        )


def _rate(s: TaskSummary) -> tuple[str, str]:
    if s.rate is None or s.ci_low is None or s.ci_high is None:
        return "-", "-"
    return f"{100 * s.rate:.0f}%", f"{100 * s.ci_low:.0f}–{100 * s.ci_high:.0f}%"


def _summary_table(summary: EvaluationSummary) -> Table:
    table = Table(
        title=f"evaluate {summary.policy} on {summary.backend} (seed {summary.seed}; "
        "95 % CI: Wilson; chunks, motion: mean per trial; infer: median round trip)",
        title_justify="left",
    )
    table.add_column("task", justify="left", no_wrap=True)
    for col in ("ok/n", "rate", "95% CI", "chunks", "motion", "infer"):
        table.add_column(col, justify="right", no_wrap=True)
    for s in (*summary.per_task, summary.overall):
        rows = [r for r in summary.trials if s.task in ("all", r.task)]
        chunks = [r.chunks for r in rows if r.chunks is not None]
        motion = [r.entry.motion_s for r in rows if r.entry.motion_s is not None]
        infer = [r.infer_ms_median for r in rows if r.infer_ms_median is not None]
        rate, ci = _rate(s)
        style = "bold" if s.task == "all" else ""
        table.add_row(
            f"[{style}]{s.task}[/]" if style else s.task,
            f"{s.successes}/{s.trials}",
            rate,
            ci,
            f"{statistics.mean(chunks):.1f}" if chunks else "-",
            f"{statistics.mean(motion):.1f} s" if motion else "-",
            f"{statistics.median(infer):.1f} ms" if infer else "-",
        )
    clipped = [r.record.clipped_targets for r in summary.trials if r.record is not None]
    table.caption = (
        f"{len(summary.results)} trials run now, {len(summary.skipped)} skipped (already done)"
        + (f"; {len(summary.pending)} still pending" if summary.pending else "")
        + (
            f"; {sum(clipped)} targets clipped into the envelope in "
            f"{sum(c > 0 for c in clipped)} trials (safety.clip_policy_targets)"
            if any(clipped)
            else ""
        )
    )
    table.caption_justify = "left"
    return table


def _print_failures(summary: EvaluationSummary, most: int = 5) -> None:
    """The reasons of this run's trials that did not succeed, whole (wrapped, never cut), under
    the table."""
    failures = [r for r in summary.results if r.status != "success"]
    for r in failures[:most]:
        console.print(
            f"  trial {r.episode_id} ({r.task}) {r.status}: {escape(r.reason)}", highlight=False
        )
    if len(failures) > most:
        console.print(f"  ... {len(failures) - most} more in {summary.session}/session.json")
