import json

import pandas as pd
import pytest
from gap_synthetic import synthetic_pairs
from rich.console import Console

from s2r_cli.gap import ExcludedEpisode, GapConfig, compute_gap_report
from s2r_cli.gap.render import render_extra_tables, render_table
from s2r_cli.gap.writers import write_report

PNG = b"\x89PNG\r\n\x1a\n"


def _no_nan(text):
    def refuse(name):
        raise AssertionError(f"{name} in report.json")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def report():
    pairs = synthetic_pairs(8, seed=3)
    excluded = [ExcludedEpisode(99, "push_left_red", "aborted: operator stop", success=False)]
    return compute_gap_report(pairs, GapConfig(overlay_episodes=2), excluded=excluded,
                              sources={"experts": "experts/", "session": "runs/x", "baseline": None})  # fmt: skip


def test_write_report_files(report, tmp_path):
    files = write_report(report, tmp_path / "out")
    doc = _no_nan(files.json.read_text())
    assert doc["format"] == "s2r-gap-report" and doc["config"]["spacing_m"] == 0.002
    assert len(doc["episodes"]) == 8
    assert doc["table"]["frechet"]["full"]["n"] == 8
    assert doc["table"]["success"]["n"] == 9  # the aborted episode counts as a failure
    assert doc["excluded"][0]["reason"] == "aborted: operator stop"
    assert doc["table_cm"]["rows"][0][0] == "Fréchet distance (cm)"
    assert "overlays" not in doc  # raw paths stay out of the JSON
    df = pd.read_csv(files.csv)
    assert list(df["episode_id"]) == list(range(8))
    for col in (
        "frechet_contact_m",
        "dev_full_m",
        "baseline_dev_full_m",
        "cube_error_xy_m",
        "dev_chunk7_m",
        "placement_error_m",
    ):
        assert col in df.columns and df[col].notna().all()
    assert set(files.figures) == {
        "overlays",
        "distributions",
        "deviation_progress",
        "object_gap",
        "placement",
    }
    for p in files.figures.values():
        assert p.read_bytes()[:8] == PNG and p.stat().st_size > 5000
    md = files.markdown.read_text()
    assert (
        "| Fréchet distance (cm) |" in md
        and "## Decomposition" in md
        and "## Excluded episodes" in md
    )
    for p in files.figures.values():
        assert f"]({p.relative_to(files.out_dir).as_posix()})" in md
    # rewriting into the same folder replaces the files
    write_report(report, tmp_path / "out")


def test_render_table_has_table_one_shape(report):
    console = Console(record=True, width=160)
    console.print(render_table(report))
    text = console.export_text()
    for word in (
        "Reaching",
        "Contact",
        "Full",
        "Fréchet distance (cm)",
        "Average eef path deviation (cm)",
        "Task success rate",
        "±",
    ):
        assert word in text
    for t in render_extra_tables(report):
        console.print(t)
    assert "sim replay (tracking only)" in console.export_text()


def test_empty_report_writes_without_nan(tmp_path):
    r = compute_gap_report([], GapConfig(), excluded=[ExcludedEpisode(1, None, "bag unreadable")])
    files = write_report(r, tmp_path)
    doc = _no_nan(files.json.read_text())
    assert doc["table"]["frechet"]["full"]["mean"] is None
    assert "no samples" in files.markdown.read_text()
    assert files.figures == {}
    console = Console(record=True, width=120)
    console.print(render_table(r))
    assert "no samples" in console.export_text()


def test_no_figures_option(tmp_path):
    r = compute_gap_report(synthetic_pairs(2), GapConfig(figures=False))
    files = write_report(r, tmp_path)
    assert files.figures == {} and not (tmp_path / "figures").exists()
