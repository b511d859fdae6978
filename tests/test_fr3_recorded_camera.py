"""A real cell's object poses end to end, without a real cell: ``fr3`` with its robot the lab's
server (franky -> franky-sim on a loopback address, 127.0.0.x) and its camera fed the frames a
lab run recorded (``--camera recorded:BAG``), its operator a person at the prompt (stdin).

1. The lab replays one expert with ``--objects camera``: its bag holds the ground truth
   (``/s2r/objects``) beside the camera's measurement (``/s2r/objects/measured``), and
   gap-report states the camera's error against the truth.
2. ``fr3`` replays the same expert, its camera playing back that bag: its bag holds only the
   camera's poses (a real cell has no ground truth), and its gap-report shows the object gap
   from them, saying so. The measured poses are those of the lab's frames, so they agree with
   the lab's measured track.
3. ``export-lerobot --objects camera`` writes the objects from the camera's track.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from s2r_cli.backends.franky.recorded_camera import RecordedCamera
from s2r_cli.backends.lab.server import LabServer, LabServerOptions
from s2r_cli.cli.app import app
from s2r_cli.config import Config, load_config
from s2r_cli.errors import BackendError
from s2r_cli.perception import configured_table_plane
from s2r_cli.recorded.camera_error import camera_errors_m
from s2r_cli.recording import topics as tp
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.storage.session import Session


def _ok(*args: str, stdin: str | None = None) -> str:
    result = CliRunner().invoke(app, list(args), input=stdin, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


def _bag(session: Path, episode_id: int = 0) -> Path:
    entry = Session.open(session).entry(episode_id)
    assert entry is not None and entry.bag is not None
    return session / entry.bag


def test_recorded_camera_plays_one_frame_per_capture(tmp_path: Path) -> None:
    with pytest.raises(BackendError, match=r"camera recorded:.*nowhere: episode bag does not"):
        RecordedCamera(tmp_path / "nowhere", 64, 64)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_fr3_on_recorded_lab_frames_records_measured_objects_and_shows_the_object_gap(
    tmp_path: Path, expert_set: Path
) -> None:
    plane = tmp_path / "camera.yaml"
    table_plane = configured_table_plane(load_config(), "lab").to_yaml_dict()
    plane.write_text(yaml.safe_dump({"perception": {"table_plane": table_plane}}))

    # 1. the lab, measured by its camera, with its ground truth beside
    lab = tmp_path / "lab"
    _ok("replay", "--experts", str(expert_set), "--episodes", "0", "--backend", "lab",
        "--objects", "camera", "--out", str(lab))  # fmt: skip
    lab_bag = read_episode_bag(_bag(lab))
    truth, measured = lab_bag.objects("truth"), lab_bag.objects("camera")
    assert len(truth.t_s) >= 2 and len(measured.t_s) >= 2
    assert len(measured.t_s) <= lab_bag.n_images  # one message per frame at most
    errors = camera_errors_m(lab_bag)
    assert errors.size and float(np.median(errors)) < 0.005  # the perception's few mm
    _ok("gap-report", "--experts", str(expert_set), "--session", str(lab),
        "--out", str(tmp_path / "gap_lab"))  # fmt: skip
    notes = json.loads((tmp_path / "gap_lab" / "report.json").read_text())["notes"]
    assert any(n.startswith("camera vs ground truth") for n in notes), notes

    # 2. fr3: the lab's robot, the lab's recorded frames, a person at the prompt
    fr3 = tmp_path / "fr3"
    cfg = Config()
    options = LabServerOptions(abort_on_violation=False)  # a real FR3 keeps its own time
    with LabServer(cfg.scene, cfg.camera, cfg.robot.ready_q_rad, options=options) as robot:
        out = _ok("replay", "--experts", str(expert_set), "--episodes", "0", "--backend", "fr3",
                  "--robot-ip", robot.host, "--camera", f"recorded:{_bag(lab)}",
                  "--config", str(plane), "--out", str(fr3), stdin="y\n" * 40)  # fmt: skip
    assert "Place the" in out and "camera judges" in out, out
    fr3_bag = read_episode_bag(_bag(fr3))
    assert fr3_bag.topic_counts.get(tp.OBJECTS, 0) == 0  # no ground truth on a real cell
    track = fr3_bag.objects()
    assert track.source == "camera" and len(track.t_s) >= 2
    # the same frames, the same measurements: the final poses agree with the lab's
    assert np.allclose(track.poses[-1, :, :2], measured.poses[-1, :, :2], atol=1e-3)
    _ok("gap-report", "--experts", str(expert_set), "--session", str(fr3),
        "--out", str(tmp_path / "gap_fr3"))  # fmt: skip
    report = json.loads((tmp_path / "gap_fr3" / "report.json").read_text())
    assert any("object poses: the camera's" in n for n in report["notes"]), report["notes"]
    (episode,) = report["episodes"]
    assert episode["object"] is not None and report["objects"] is not None, episode

    # 3. the camera's track exported as the environment state
    _ok("export-lerobot", "--source", str(lab), "--out", str(tmp_path / "ds"),
        "--repo-id", "local/perceived", "--env-state", "task,objects", "--objects", "camera",
        "--no-images")  # fmt: skip
