"""``s2r identify --ray``: the study's trials as Ray tasks on a real local head give the study
the local pool gives (trials are told to CMA-ES in trial order, whatever finishes first)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from ray_head import ray_head_fixture  # noqa: F401 (the fixture ray_head)
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.config import Config
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.rollout import ReplayRequest, replay_session
from s2r_cli.tasks import ALL_TASKS

runner = CliRunner()
STUDY = ("--param", "table_lateral_friction", "--param", "cube_lateral_friction",
         "--generations", "2", "--population", "4")  # fmt: skip


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("identify_ray")
    generate_expert_set(GenerateRequest(root / "experts", Config(), ALL_TASKS[:1], 2, seed=0))
    real = Config.model_validate(
        {"sim": {"physics": {"table_lateral_friction": 2.0}}, "camera": {"width": 64, "height": 64}}
    )
    replay_session(ReplayRequest(root / "experts", root / "real", "sim", real, guide=False))
    return root / "experts", root / "real"


def study(out: Path) -> dict[str, object]:
    doc = json.loads((out / "identify.json").read_text())
    trials = [
        json.loads(line) for line in (out / "study" / "trials.jsonl").read_text().splitlines()
    ]
    return {
        "parameters": doc["parameters"],
        "held_out": doc["held_out"],
        "trials": sorted((t["number"], t["u"], t["objective_m"]) for t in trials),
    }


@pytest.mark.slow
def test_identify_on_ray_equals_the_local_pool(ray_head, world, tmp_path):
    experts, real = world
    base = ("identify", "-e", str(experts), "--session", str(real), *STUDY)
    local = runner.invoke(app, [*base, "-o", str(tmp_path / "local"), "-j", "2"])
    assert local.exit_code == 0, local.output
    on_ray = runner.invoke(app, [*base, "-o", str(tmp_path / "ray"), "--ray", ray_head.address])
    assert on_ray.exit_code == 0, on_ray.output
    assert study(tmp_path / "ray") == study(tmp_path / "local")
