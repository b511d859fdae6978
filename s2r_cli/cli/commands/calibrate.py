"""``s2r calibrate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.backends.factory import BackendOptions, open_backend
from s2r_cli.cli.common import CameraOpt, ConfigOpt, RobotIpOpt, SetOpt, build_config, console
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.rollout.runner import EpisodeRunner


def calibrate(
    experts: Annotated[Path, typer.Option("--experts", "-e", help="Expert set folder.")],
    episode: Annotated[int, typer.Option("--episode", help="Episode id whose scene to reproduce.")],
    backend: Annotated[
        str, typer.Option("--backend", "-b", help="lab | fr3 (sim works too)")
    ] = "lab",
    robot_ip: RobotIpOpt = None,
    camera: CameraOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Reproduce an expert's initial scene with the robot as a Cartesian pointer.

    For each object the TCP moves above the simulated position, descends to pointing height,
    the operator places the object under the gripper, and the robot retracts. In the lab the
    operator is simulated (placement error configurable: --set lab.placement_error_std_m=0.01)
    and the true error is printed.

    Example:

      s2r calibrate --experts experts --episode 0 --backend lab
    """
    cfg = build_config(config, set_)
    ep = load_expert_set(experts).load(episode, with_images=False)
    console.print(
        f"[bold]calibrating episode {episode}[/] ({ep.instruction}) on [bold]{backend}[/]"
    )
    bk = open_backend(backend, cfg, BackendOptions(robot_ip, camera))
    try:
        runner = EpisodeRunner(bk, cfg, lambda m: console.print(f"  {m}"))
        result = runner.prepare(ep, guide=True).placements
    finally:
        bk.close()
    table = Table(title="placements", title_justify="left")
    for col in ("object", "simulated x, y", "placed x, y", "error"):
        table.add_column(col, justify="right" if col != "object" else "left")
    for p in result.placements:
        placed = (
            "-"
            if p.T_base_placed is None
            else f"{p.T_base_placed[0]:.3f}, {p.T_base_placed[1]:.3f} m"
        )
        err = "-" if p.error_m is None else f"{p.error_m * 100:.1f} cm"
        table.add_row(p.name, f"{p.T_base_sim[0]:.3f}, {p.T_base_sim[1]:.3f} m", placed, err)
    console.print(table)
