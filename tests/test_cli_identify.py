"""``s2r identify`` through the CLI on a small lab session: its files, its resume, its errors."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from lab_clock import lockstep
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.config import Config, load_config
from s2r_cli.recording import topics as tp
from s2r_cli.recording.cdr import typestore
from s2r_cli.rollout import ReplayRequest, replay_session
from s2r_cli.storage.session import Session

runner = CliRunner()
#: a small study; --chaotic-above-m 1 keeps both episodes in whatever the lab's run made of them
FAST = ("--generations", "1", "--population", "4", "-j", "1", "--chaotic-above-m", "1.0")


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


def error_line(result) -> str:  # type: ignore[no-untyped-def]
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    return " ".join(result.output.split())


@pytest.fixture(scope="module")
def lab_session(expert_set_two, tmp_path_factory) -> Path:
    """Two push_left_red episodes (ids 0, 1) replayed on the embedded lab, on its own clock
    (the engine is called directly, so conftest's CLI lockstep does not reach it: on the wall
    clock a loaded machine aborted both for real time); an episode still aborted is redone
    (--resume), as a user would."""
    out = tmp_path_factory.mktemp("identify_lab") / "lab"
    cfg = lockstep(Config.model_validate({"camera": {"width": 64, "height": 64}}))
    for attempt in range(3):
        replay_session(
            ReplayRequest(expert_set_two, out, "lab", cfg, episodes="0,1", resume=attempt > 0)
        )
        if all(e.status == "success" for e in Session.open(out).entries.values()):
            break
    return out


def strip_objects(session: Path, dest: Path) -> Path:
    """A copy of ``session`` whose bags have no object poses (a real cell without the camera's)."""
    shutil.copytree(session, dest)
    for bag in (dest / "bags").iterdir():
        tmp = bag.with_name(bag.name + ".new")
        with AnyReader([bag], default_typestore=typestore()) as reader:
            writer = Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP)
            writer.open()
            conns = {
                c.topic: writer.add_connection(c.topic, c.msgtype, typestore=typestore())
                for c in reader.connections
                if c.topic not in tp.OBJECT_TOPICS.values()
            }
            keep = [c for c in reader.connections if c.topic in conns]
            for conn, t, raw in reader.messages(connections=keep):
                writer.write(conns[conn.topic], t, raw)
            writer.close()
        shutil.rmtree(bag)
        tmp.rename(bag)
    return dest


@pytest.mark.slow
def test_identify_writes_its_files_and_resumes(expert_set_two, lab_session, tmp_path):
    out = tmp_path / "fit"
    args = ("identify", "-e", str(expert_set_two), "--session", str(lab_session), "--out", str(out))
    result = run(*args, *FAST)
    assert result.exit_code == 0, result.output
    assert "held-out pushed-cube final error" in result.output
    assert "4 trials" in result.output
    for name in ("identified.yaml", "identify.json", "report.md", "figures/objective.png",
                 "figures/cube_paths.png", "study/trials.jsonl", "study/state.pkl"):  # fmt: skip
        assert (out / name).is_file(), name
    doc = json.loads((out / "identify.json").read_text())
    assert doc["trials"] == 4 and doc["fit_episodes"] and len(doc["held_out_episodes"]) == 1
    assert set(doc["parameters"]) == {
        "cube_lateral_friction", "table_lateral_friction", "finger_lateral_friction",
        "cube_spinning_friction", "cube_mass_kg",
    }  # fmt: skip
    # the overlay is a --config file; the lab's physics is not in it
    cfg = load_config(out / "identified.yaml")
    assert cfg.sim.physics.cube_mass_kg == pytest.approx(
        doc["parameters"]["cube_mass_kg"]["estimate"], rel=1e-5
    )
    assert cfg.lab.physics == Config().lab.physics
    assert "# s2r identify" in (out / "report.md").read_text()

    assert "folder is not empty; pass --resume to continue it or --overwrite to replace it" in (
        error_line(run(*args, *FAST))
    )
    again = run(*args, *FAST, "--resume")
    assert again.exit_code == 0, again.output
    assert json.loads((out / "identify.json").read_text())["parameters"] == doc["parameters"]
    changed = run(*args, *FAST[2:], "--generations", "2", "--resume")
    assert "the study was started with other generations" in error_line(changed)


@pytest.mark.slow
def test_identify_refuses_a_session_without_object_poses(expert_set_two, lab_session, tmp_path):
    bare = strip_objects(lab_session, tmp_path / "bare")
    line = error_line(
        run(
            "identify",
            "-e",
            str(expert_set_two),
            "--session",
            str(bare),
            "--out",
            str(tmp_path / "f"),
        )
    )
    assert "no episode can be used: episode 0: " in line
    assert f"no object poses ({tp.OBJECTS} or {tp.OBJECTS_MEASURED})" in line
    assert "identification compares simulated with measured cube motion" in line
    assert not (tmp_path / "f").exists()


@pytest.mark.slow
def test_identify_refuses_a_session_of_another_expert_set(expert_set, lab_session, tmp_path):
    line = error_line(
        run(
            "identify",
            "-e",
            str(expert_set),
            "--session",
            str(lab_session),
            "--out",
            str(tmp_path / "f"),
        )
    )
    assert "was not replayed from this expert set" in line


def test_identify_bad_input_is_one_line(expert_set, tmp_path):
    line = error_line(
        run(
            "identify",
            "-e",
            str(expert_set),
            "--session",
            str(tmp_path / "nowhere"),
            "-o",
            str(tmp_path / "f"),
        )
    )
    assert "nowhere" in line
    bounds = run(
        "identify", "-e", str(expert_set), "--session", str(tmp_path), "--param", "cube_mass_kg=0:1"
    )
    assert "outside the physical bounds of cube_mass_kg [0.001, 10] kg" in error_line(bounds)
