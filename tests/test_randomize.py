"""Domain randomization of sim experts (``generate-experts --randomize physics,visual``): the
values are drawn per episode from the ``randomize`` ranges, recorded in the manifest and the
episode file, applied to the PyBullet world, and the same for the same seed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.params import sim_params_from_config
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.cli.app import app
from s2r_cli.config import Config
from s2r_cli.errors import RequestError
from s2r_cli.experts.episodes import load_episode
from s2r_cli.experts.randomize import apply_randomization, draw_randomization, parse_randomize

SMALL = ("--set", "camera.width=48", "--set", "camera.height=48", "--tasks", "push_left_red")


def generate(out: Path, *extra: str) -> str:
    result = CliRunner().invoke(
        app, ["generate-experts", "-n", "2", "--images", "--out", str(out), *SMALL, *extra]
    )
    assert result.exit_code == 0, result.output
    return result.output


def test_parse_randomize_names_the_choices() -> None:
    assert parse_randomize("visual, physics,visual") == ("visual", "physics")
    assert parse_randomize(None) == ()
    with pytest.raises(RequestError, match="randomize 'colour': expected 'physics' or"):
        parse_randomize("physics,colour")
    result = CliRunner().invoke(app, ["generate-experts", "--randomize", "colour", "-n", "1"])
    assert result.exit_code == 1
    assert result.output.strip().splitlines()[-1] == (
        "error: --randomize 'colour': expected 'physics' or 'visual'"
    )


def test_draws_are_per_episode_within_the_ranges_and_repeatable() -> None:
    cfg = Config()
    a = draw_randomization(("physics", "visual"), cfg.randomize, cfg, seed=3, episode_id=5)
    assert a == draw_randomization(("physics", "visual"), cfg.randomize, cfg, 3, 5)
    assert a != draw_randomization(("physics", "visual"), cfg.randomize, cfg, 3, 6)
    assert a != draw_randomization(("physics", "visual"), cfg.randomize, cfg, 4, 5)
    assert a.physics is not None and a.visual is not None
    lo, hi = cfg.randomize.cube_mass_kg
    assert lo <= a.physics["cube_mass_kg"] <= hi
    eye = np.asarray(a.visual["camera_eye_m"]) - np.asarray(cfg.camera.eye_m)
    assert np.all(np.abs(eye) <= cfg.randomize.camera_position_jitter_m)
    # one kind's values do not depend on whether the other is drawn
    only = draw_randomization(("physics",), cfg.randomize, cfg, 3, 5)
    assert only.physics == a.physics and only.visual is None


def test_applied_physics_reach_the_engine() -> None:
    cfg = Config()
    draw = draw_randomization(("physics",), cfg.randomize, cfg, seed=0, episode_id=0)
    assert draw.physics is not None
    with SimBackend(sim_params_from_config(cfg)) as sim:
        apply_randomization(sim, draw, cfg)
        sim.reset()  # survives the reset between episodes
        body = sim.client.ids.cubes["red"]
        mass, friction = p.getDynamicsInfo(body, -1, physicsClientId=sim.client.cid)[:2]
        assert mass == pytest.approx(draw.physics["cube_mass_kg"])
        assert friction == pytest.approx(draw.physics["cube_lateral_friction"])


@pytest.mark.slow
def test_randomized_sets_are_recorded_and_deterministic(tmp_path: Path) -> None:
    generate(tmp_path / "a", "--randomize", "physics,visual", "--seed", "7")
    generate(tmp_path / "b", "--randomize", "physics,visual", "--seed", "7")
    generate(tmp_path / "plain", "--seed", "7")
    manifest = json.loads((tmp_path / "a" / "manifest.json").read_text())
    assert manifest["randomize"] == ["physics", "visual"]
    entries = manifest["episodes"]
    assert len(entries) == 2 and all(e["randomization"]["visual"] for e in entries)
    assert entries[0]["randomization"] != entries[1]["randomization"]
    for entry in entries:  # byte for byte, and the file holds the manifest's values
        name = entry["file"]
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
        ep = load_episode(tmp_path / "a" / name)
        assert (ep.extra or {})["randomization"] == entry["randomization"]
        plain = load_episode(tmp_path / "plain" / name)
        assert ep.images is not None and plain.images is not None
        assert np.abs(ep.images[0].astype(int) - plain.images[0]).mean() > 2  # another look
    plain_manifest = json.loads((tmp_path / "plain" / "manifest.json").read_text())
    assert (
        plain_manifest["randomize"] == [] and plain_manifest["episodes"][0]["randomization"] is None
    )
    # a resume must randomize as the set did
    result = CliRunner().invoke(
        app, ["generate-experts", "-n", "2", "--images", "--out", str(tmp_path / "a"), *SMALL,
              "--seed", "7", "--resume"],
    )  # fmt: skip
    assert result.exit_code == 1 and "randomize" in result.output, result.output
