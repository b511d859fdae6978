"""experiments/descent_point.py: where a push came down, against the two cubes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scripts import load_script
from typer.testing import CliRunner

from s2r_cli.cli.app import app

dp = load_script("experiments/descent_point.py")
CUBE_M = 0.05


def _track(x_m: float, z_low_m: float = 0.02) -> np.ndarray:
    """A TCP track: high above the table, then down at ``x_m``, then a slide along y."""
    high = [(0.40, 0.0, 0.30), (x_m, -0.10, 0.15)]
    down = [(x_m, -0.10, z_low_m), (x_m, -0.05, z_low_m), (x_m, 0.0, z_low_m)]
    return np.array(high + down, dtype=float)


def test_the_descent_is_where_the_tcp_first_reaches_the_cubes_top() -> None:
    target, other = (0.50, 0.0, 0.025), (0.40, 0.1, 0.025)
    d = dp.descent(_track(0.45), target, other, CUBE_M)
    assert d.xyz_m == (0.45, -0.10, 0.02)
    assert d.dx_target_m == pytest.approx(-0.05) and d.dx_other_m == pytest.approx(0.05)
    assert d.s == pytest.approx(0.5)  # half-way between the cubes
    assert dp.descent(_track(0.50), target, other, CUBE_M).s == pytest.approx(0.0)
    assert dp.descent(_track(0.40), target, other, CUBE_M).s == pytest.approx(1.0)
    # never below the cube's top + the margin: no descent
    assert dp.descent(_track(0.45, z_low_m=0.06), target, other, CUBE_M) is None
    # at exactly the cube's top + the margin it counts
    top = 0.025 + CUBE_M / 2 + dp.DESCENT_MARGIN_M
    assert dp.descent(_track(0.45, z_low_m=top), target, other, CUBE_M) is not None


def test_the_summary_counts_between_only_clear_of_both_cubes() -> None:
    def row(kind: str, dx_t: float, dx_o: float, span: float) -> dict[str, object]:
        return {"kind": kind, "dx_target_m": dx_t, "dx_other_m": dx_o, "s": dx_t / span}

    rows = [
        row("success", 0.01, -0.09, -0.10),  # at the target: s 0.1, not between
        row("miss", -0.05, 0.05, -0.10),  # half-way: between
        row("miss", -0.08, 0.02, -0.10),  # 2 cm from the other cube: on it, not between
        row("wrong_cube", -0.10, 0.0, -0.10),
        {"kind": "miss", "dx_target_m": None, "dx_other_m": None, "s": None},  # never came down
    ]
    s = dp.summary(rows, CUBE_M)
    assert s["miss"]["trials"] == 3 and s["miss"]["with_descent"] == 2
    assert s["miss"]["between_cubes"] == 0.5 and s["miss"]["nearer_other_cube"] == 0.5
    assert s["success"]["between_cubes"] == 0.0 and s["success"]["median_abs_dx_target_cm"] == 1.0
    assert s["wrong_cube"]["nearer_other_cube"] == 1.0
    assert s["other_failure"] == {
        "trials": 0, "with_descent": 0, "median_abs_dx_target_cm": None,
        "median_abs_dx_other_cm": None, "between_cubes": None, "nearer_other_cube": None,
    }  # fmt: skip


def test_a_folder_that_is_no_session_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        dp.main(["--out", str(tmp_path / "d.json"), "--session", f"a={tmp_path}"])
    assert exc.value.code == 2
    assert "is not an evaluate session (no session.json)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        dp.main(["--out", str(tmp_path / "d.json"), "--session", "no-name"])
    assert "expected NAME=DIR" in capsys.readouterr().err
    assert not (tmp_path / "d.json").exists()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_exact_pusher_comes_down_at_the_cube_it_pushes(tmp_path: Path) -> None:
    """A real ``s2r evaluate`` session on sim (the scripted expert, one trial per task): every
    trial a success, each push down within a centimetre of its cube's x."""
    out = tmp_path / "eval"
    res = CliRunner().invoke(app, ["evaluate", "--policy", "scripted:noise=0", "--backend", "sim",
                                   "--trials", "1", "--seed", "7", "--out", str(out),
                                   "--set", "camera.width=64", "--set", "camera.height=64"])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc_path, png = tmp_path / "d.json", tmp_path / "d.png"
    dp.main(["--out", str(doc_path), "--figure", str(png), "--session", f"expert:7={out}"])
    doc = json.loads(doc_path.read_text())
    assert len(doc["trials"]) == 4 and doc["summary"]["success"]["trials"] == 4
    for trial in doc["trials"]:
        assert trial["kind"] == "success"
        assert abs(trial["dx_target_m"]) < 0.01 and abs(trial["s"]) < 0.15, trial
        assert trial["descent_xyz_m"][2] <= trial["target_xyz_m"][2] + CUBE_M / 2 + 0.005
    assert doc["summary"]["success"]["between_cubes"] == 0.0
    assert png.stat().st_size > 10_000
