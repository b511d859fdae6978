"""``s2r calibrate --table-plane`` end to end (sim, lab) and guided placement on the lab.

The lab runs on its own clock (``conftest.py`` gives the CLI ``lab.clock=lockstep``; the engine
calls here build their config with ``tests/lab_clock.py``), so these runs are repeatable.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from lab_clock import lockstep
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.config import load_config
from s2r_cli.errors import RequestError
from s2r_cli.perception import TablePlane, configured_table_plane
from s2r_cli.rollout import (
    CalibrateRequest,
    CameraCalibrationRequest,
    calibrate_camera,
    calibrate_episode,
)
from s2r_cli.rollout.camera_calibration import pointer_targets
from s2r_cli.rollout.guided_placement import correction_words


def _run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(args), catch_exceptions=False)
    return result.exit_code, result.output


def test_pointer_targets_spread_over_the_region() -> None:
    cfg = load_config()
    pts = pointer_targets(cfg, 9, seed=0)
    (x0, x1), (y0, y1) = cfg.tasks.region_x_m, cfg.tasks.region_y_m
    assert pts.shape == (9, 2)
    assert np.all((pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1))
    assert len({tuple(p) for p in pts.round(6)}) == 9
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(9)
    assert gaps.min() >= 0.08  # spread: no two within 8 cm over a 20 x 40 cm region
    np.testing.assert_array_equal(pts, pointer_targets(cfg, 9, seed=0))  # seeded


def test_the_words_say_which_way_in_the_base_frame() -> None:
    # measured 1.2 cm further from the robot and 0.7 cm to the right (-y) of its target
    words = correction_words("red", np.array([0.512, -0.007]), np.array([0.5, 0.0]))
    assert words == "red: 1.4 cm off, move it 1.2 cm towards the robot and 0.7 cm left"
    words = correction_words("blue", np.array([0.49, 0.003]), np.array([0.5, 0.0]))
    assert words == "blue: 1.0 cm off, move it 1.0 cm away from the robot and 0.3 cm right"


def test_the_request_refuses_an_existing_file_and_too_few_points(tmp_path: Path) -> None:
    out = tmp_path / "camera.yaml"
    out.write_text("x: 1\n")
    with pytest.raises(RequestError) as exc:
        CameraCalibrationRequest(out=out)
    assert str(exc.value) == f"out {out}: exists; pass overwrite to replace it"
    with pytest.raises(RequestError) as exc:
        CameraCalibrationRequest(out=tmp_path / "new.yaml", points=5)
    assert str(exc.value) == "points 5: expected at least 6 pointer positions"
    code, output = _run("calibrate", "--backend", "lab")
    assert code == 1
    assert " ".join(output.split()) == (
        "error: --experts DIR and --episode ID: the scene to set (or --table-plane to "
        "calibrate the camera)"
    )


def test_calibration_on_sim_matches_the_configured_camera(tmp_path: Path) -> None:
    out = tmp_path / "camera.yaml"
    result = calibrate_camera(CameraCalibrationRequest(out=out, backend="sim"))
    assert [p.index for p in result.points] == list(range(9))
    assert all(p.uv_px is not None and p.inlier for p in result.points)
    # sim places exactly: the fit residual and the held-out error are the detector's alone
    assert result.summary("residual_m")[1] < 0.002  # type: ignore[index]
    assert result.summary("held_out_true_m")[0] < 0.002  # type: ignore[index]
    # the fitted model and the configured camera's exact one agree over the tasks' region
    # (measured: median 0.7 mm, max 1.7 mm)
    median, worst = result.vs_configured_region_m  # type: ignore[misc]
    assert median < 0.002 and worst < 0.004
    # ... and at the detected pixels both are as close to the truth
    configured = configured_table_plane(load_config(), "sim")
    uv = np.array([p.uv_px for p in result.points])
    true = np.array([p.placed_xy_m for p in result.points])
    err_configured = np.linalg.norm(configured.to_table(uv) - true, axis=1)
    err_fitted = np.array([p.true_error_m for p in result.points])
    assert abs(float(np.median(err_fitted) - np.median(err_configured))) < 0.002
    overlay = load_config(out)
    assert overlay.perception.table_plane is not None
    plane = TablePlane.from_dict(overlay.perception.table_plane)
    np.testing.assert_allclose(plane.H_px_to_table, result.plane.H_px_to_table)
    assert plane.z_m == configured_table_plane(overlay).z_m


@pytest.mark.slow
def test_calibrate_table_plane_on_the_lab_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "camera.yaml"
    code, output = _run(
        "calibrate", "--table-plane", "--backend", "lab", "--out", str(out), "--points", "8"
    )
    assert code == 0, output
    text = " ".join(output.split())
    assert "held out (leave-one-out), against the true placement: median" in text
    assert f"wrote {out}" in text
    cfg = load_config(out)
    assert cfg.perception.table_plane is not None
    code, output = _run("calibrate", "--table-plane", "--backend", "lab", "--out", str(out))
    assert code == 1
    assert " ".join(output.split()) == (
        f"error: --out {out}: exists; pass --overwrite to replace it"
    )


@pytest.mark.slow
def test_calibration_on_the_lab_meets_its_goal_on_held_out_points(tmp_path: Path) -> None:
    result = calibrate_camera(
        CameraCalibrationRequest(out=tmp_path / "c.yaml", backend="lab", config=lockstep(load_config()))
    )  # fmt: skip
    held = result.summary("held_out_true_m")
    assert held is not None
    assert held[0] <= 0.003  # the goal: median table-plane error <= 3 mm on held-out points
    assert result.vs_configured_region_m is not None
    assert result.vs_configured_region_m[1] < 0.006


@pytest.mark.slow
def test_guided_placement_on_the_lab(expert_set: Path, tmp_path: Path) -> None:
    cfg = lockstep(load_config())
    result = calibrate_episode(
        CalibrateRequest(experts=expert_set, episode=1, backend="lab", config=cfg, objects="camera")
    )
    tolerance = cfg.calibrate.placement_tolerance_m
    assert len(result.placements) == 2
    for p in result.placements:
        assert p.guide_rounds is not None and p.T_base_measured is not None
        assert p.T_base_placed is not None  # the lab keeps the truth beside the measurement
        assert p.measured_error_m is not None
        assert p.measured_error_m <= tolerance or p.guide_rounds == cfg.calibrate.max_guide_rounds
        assert p.error_m is not None and p.error_m <= 0.01
    # the CLI prints the measured placement and the corrections
    code, output = _run(
        "calibrate", "--experts", str(expert_set), "--episode", "1", "--backend", "lab",
        "--objects", "camera",
    )  # fmt: skip
    assert code == 0, output
    assert "in place" in output and "measured" in output, output


@pytest.mark.slow
def test_evaluate_reads_the_perceived_poses_on_the_lab(tmp_path: Path) -> None:
    """``--objects camera``: the scripted expert plans from the camera's poses (no oracle)."""
    code, output = _run(
        "evaluate", "--policy", "scripted", "--backend", "lab", "--objects", "camera",
        "--trials", "1", "--tasks", "push_left_red", "--out", str(tmp_path / "e"),
    )  # fmt: skip
    assert code == 0, output
    assert "1/1" in output, output
    # the same trial with a camera that finds no cube (its search region off the table): the
    # policy gets no poses, so the ones above were the camera's
    code, output = _run(
        "evaluate", "--policy", "scripted", "--backend", "lab", "--objects", "camera",
        "--trials", "1", "--tasks", "push_left_red", "--out", str(tmp_path / "blind"),
        "--set", "perception.search_x_m=[0.95,1.0]",
    )  # fmt: skip
    assert code == 0, output
    assert "0/1" in output and "the observation has no object poses" in " ".join(output.split())
