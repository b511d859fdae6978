"""``s2r calibrate``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from s2r_cli.cli.common import (
    CameraOpt,
    ConfigOpt,
    ObjectsOpt,
    RobotIpOpt,
    SetOpt,
    backend_option,
    build_config,
    console,
    experts_option,
    out_option,
    overwrite_option,
)
from s2r_cli.cli.progress import progress_bars
from s2r_cli.rollout import (
    CalibrateRequest,
    CalibrateResult,
    CameraCalibrationRequest,
    CameraCalibrationResult,
    calibrate_camera,
    calibrate_episode,
)


def calibrate(
    experts: Annotated[Path | None, experts_option("Expert set folder.")] = None,
    episode: Annotated[
        int | None, typer.Option("--episode", help="Episode id whose scene to reproduce.")
    ] = None,
    table_plane: Annotated[
        bool,
        typer.Option(
            "--table-plane",
            help="Calibrate the camera instead: fit its table-plane model from cubes placed "
            "under the pointer, written to --out as a --config overlay.",
        ),
    ] = False,
    out: Annotated[Path | None, out_option("The overlay YAML file (--table-plane).")] = None,
    overwrite: Annotated[
        bool, overwrite_option("Replace the --out file if it exists (--table-plane).")
    ] = False,
    points: Annotated[
        int, typer.Option("--points", help="Pointer positions (--table-plane; at least 6).")
    ] = 9,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed of the pointer positions (--table-plane).")
    ] = 0,
    objects: ObjectsOpt = None,
    backend: Annotated[str, backend_option("lab | fr3 (sim works too)")] = "lab",
    robot_ip: RobotIpOpt = None,
    camera: CameraOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Reproduce an expert's initial scene with the robot as a Cartesian pointer, or calibrate
    the camera with it (--table-plane).

    For each object the TCP moves above the simulated position, descends to pointing height,
    the operator places the object under the gripper, and the robot retracts. In the lab the
    operator is simulated (placement error configurable: --set lab.placement_error_std_m=0.01)
    and the true error is printed. With --objects camera each placement is then guided: the
    camera measures the cube and says which way to move it, until it is within
    calibrate.placement_tolerance_m.

    With --table-plane the robot points at --points table positions, the operator centres a
    cube between the lowered fingertips at each, the camera finds it, and a robust fit gives
    the camera's table-plane model; every point's error is printed in mm.

    Examples:

      s2r calibrate --experts experts --episode 0 --backend lab

      s2r calibrate --experts experts --episode 0 --backend lab --objects camera

      s2r calibrate --table-plane --backend lab --out camera.yaml

      s2r calibrate --table-plane --backend fr3 --robot-ip 172.16.0.2 --camera 0 --out camera.yaml
    """
    cfg = build_config(config, set_)
    if table_plane:
        cam_request = CameraCalibrationRequest(
            out=out,
            backend=backend,
            config=cfg,
            points=points,
            seed=seed,
            overwrite=overwrite,
            robot_ip=robot_ip,
            camera=camera,
        )
        with progress_bars() as bars:
            cam_result = calibrate_camera(cam_request, bars)
        _print_camera(cam_result)
        return
    request = CalibrateRequest(
        experts=experts,
        episode=episode,
        backend=backend,
        config=cfg,
        robot_ip=robot_ip,
        camera=camera,
        objects=objects,
    )
    with progress_bars() as bars:
        result = calibrate_episode(request, bars)
    console.print(_placements(result))


def _mm(value: float | None) -> str:
    return "-" if value is None else f"{value * 1000:.1f}"


def _print_camera(result: CameraCalibrationResult) -> None:
    lab = any(p.placed_xy_m is not None for p in result.points)
    table = Table(
        title=f"camera calibration on {result.backend}",
        title_justify="left",
        caption="errors in mm on the table plane: the fit's residual and the model fitted "
        "without the point (held out), against the pointer"
        + (" and against the true placement" if lab else ""),
        caption_justify="left",
    )
    cols: tuple[str, ...] = ("#", "pointer x, y (m)", "pixel u, v", "fit", "held out")
    cols += ("fit vs true", "held out vs true") if lab else ()
    for col in cols:
        table.add_column(col, justify="right")
    for p in result.points:
        uv = "not seen" if p.uv_px is None else f"{p.uv_px[0]:.1f}, {p.uv_px[1]:.1f}"
        row = [
            str(p.index + 1) + ("" if p.inlier or p.uv_px is None else " outlier"),
            f"{p.pointer_xy_m[0]:.3f}, {p.pointer_xy_m[1]:.3f}",
            uv,
            _mm(p.residual_m),
            _mm(p.held_out_m),
        ]
        if lab:
            row += [_mm(p.true_error_m), _mm(p.held_out_true_m)]
        table.add_row(*row)
    console.print(table)
    for attr, what in (
        ("residual_m", "fit residual"),
        ("held_out_m", "held out (leave-one-out), against the pointer"),
        ("held_out_true_m", "held out (leave-one-out), against the true placement"),
    ):
        s = result.summary(attr)
        if s is not None:
            console.print(f"  {what}: median {_mm(s[0])} mm, max {_mm(s[1])} mm", highlight=False)
    for cmp, where in (
        (result.vs_configured_region_m, "the tasks' region"),
        (result.vs_configured_pushed_m, "the region widened by the push distance"),
    ):
        if cmp is not None:
            console.print(
                f"  fitted vs the configured camera over {where}: median {_mm(cmp[0])} mm, "
                f"max {_mm(cmp[1])} mm",
                highlight=False,
            )
    console.print(f"[green]wrote {result.out}[/]: pass it with --config {result.out}")


def _placements(result: CalibrateResult) -> Table:
    table = Table(title="placements", title_justify="left")
    guided = any(p.guide_rounds is not None for p in result.placements)
    cols: tuple[str, ...] = ("object", "simulated x, y", "placed x, y", "error")
    cols += ("measured x, y", "measured error", "corrections") if guided else ()
    for col in cols:
        table.add_column(col, justify="right" if col != "object" else "left")
    for p in result.placements:
        placed = (
            "-"
            if p.T_base_placed is None
            else f"{p.T_base_placed[0]:.3f}, {p.T_base_placed[1]:.3f} m"
        )
        true_err = None if p.T_base_placed is None else p.error_m
        err = "-" if true_err is None else f"{true_err * 100:.1f} cm"
        row = [p.name, f"{p.T_base_sim[0]:.3f}, {p.T_base_sim[1]:.3f} m", placed, err]
        if guided:
            m = p.T_base_measured
            me = p.measured_error_m
            row += [
                "-" if m is None else f"{m[0]:.3f}, {m[1]:.3f} m",
                "-" if me is None else f"{me * 100:.1f} cm",
                "-" if p.guide_rounds is None else str(p.guide_rounds),
            ]
        table.add_row(*row)
    return table
