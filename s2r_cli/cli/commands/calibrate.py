"""``s2r calibrate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import (
    CameraOpt,
    ConfigOpt,
    RobotIpOpt,
    SetOpt,
    backend_option,
    build_config,
    console,
    experts_option,
)
from s2r_cli.cli.progress import progress_bars
from s2r_cli.rollout import CalibrateRequest, CalibrateResult, calibrate_episode


def calibrate(
    experts: Annotated[Path, experts_option("Expert set folder.")],
    episode: Annotated[int, typer.Option("--episode", help="Episode id whose scene to reproduce.")],
    backend: Annotated[str, backend_option("lab | fr3 (sim works too)")] = "lab",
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
    request = CalibrateRequest(
        experts=experts,
        episode=episode,
        backend=backend,
        config=build_config(config, set_),
        robot_ip=robot_ip,
        camera=camera,
    )
    with progress_bars() as bars:
        result = calibrate_episode(request, bars)
    console.print(_placements(result))


def _placements(result: CalibrateResult) -> Table:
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
    return table
