"""``--objects truth|camera`` and the fr3 refusal without a camera calibration.

On ``fr3`` the camera is the only source of object poses; without ``perception.table_plane``
everything that reads them is refused in one line, before s2r connects to the robot or opens
the camera. The robot here is a silent listener on a loopback address (127.0.0.x, as in
``test_fr3_connect.py``; no traffic leaves the machine): the test checks that nothing
connected to it.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from sessions import record_session
from typer.testing import CliRunner

from s2r_cli.backends.franky.connect import ROBOT_PORT
from s2r_cli.cli.app import app
from s2r_cli.config import Config, load_config
from s2r_cli.errors import RequestError
from s2r_cli.perception import configured_table_plane
from s2r_cli.policy.base import reads_object_poses
from s2r_cli.rollout.camera_world import object_source

MISSING = (
    "fr3 has no camera calibration (perception.table_plane): run `s2r calibrate --table-plane "
    "--backend fr3 --out camera.yaml` and pass --config camera.yaml"
)


class SilentRobot:
    """A TCP listener on 127.0.0.x at libfranka's port that counts the connections it gets."""

    def __init__(self) -> None:
        self.sock = socket.socket()
        for i in range(120, 160):
            try:
                self.sock.bind((f"127.0.0.{i}", ROBOT_PORT))
                break
            except OSError:
                continue
        else:  # pragma: no cover
            raise RuntimeError("no free 127.0.0.x address")
        self.host = self.sock.getsockname()[0]
        self.accepted = 0
        self.sock.listen(8)
        self.sock.settimeout(0.1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.accepted += 1
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


@pytest.fixture
def robot() -> Iterator[SilentRobot]:
    peer = SilentRobot()
    yield peer
    peer.close()


def _run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(args), catch_exceptions=False)
    return result.exit_code, result.output


def _one_error(code: int, output: str) -> str:
    assert code == 1, output
    assert "Traceback" not in output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), output
    return lines[0]


def test_fr3_replay_with_camera_objects_is_refused_before_connecting(
    robot: SilentRobot, expert_set: Path, tmp_path: Path
) -> None:
    fr3 = ("--backend", "fr3", "--robot-ip", robot.host, "--camera", "0")
    code, out = _run(
        "replay", "--experts", str(expert_set), *fr3, "--out", str(tmp_path / "s"),
        "--objects", "camera",
    )  # fmt: skip
    assert _one_error(code, out) == f"error: --objects camera: {MISSING}"
    assert robot.accepted == 0
    assert not (tmp_path / "s").exists()


def test_fr3_pose_reading_policies_and_truth_are_refused_before_connecting(
    robot: SilentRobot, tmp_path: Path
) -> None:
    fr3 = ("--backend", "fr3", "--robot-ip", robot.host, "--camera", "0")
    out_dir = str(tmp_path / "e")
    code, out = _run("evaluate", "--policy", "scripted", *fr3, "--out", out_dir, "--trials", "1")
    assert _one_error(code, out) == f"error: --policy scripted reads object poses: {MISSING}"
    code, out = _run(
        "evaluate", "--policy", "scripted", *fr3, "--out", out_dir, "--objects", "truth"
    )
    assert _one_error(code, out) == (
        "error: --objects truth: fr3 knows no ground truth of its objects; the camera is the "
        "only source (--objects camera)"
    )
    assert robot.accepted == 0


def test_identify_refuses_an_fr3_session_without_a_camera_calibration(
    expert_set: Path, tmp_path: Path
) -> None:
    session = record_session(tmp_path / "real", expert_set, backend="fr3")
    code, out = _run(
        "identify", "--experts", str(expert_set), "--session", str(session),
        "--out", str(tmp_path / "fit"),
    )  # fmt: skip
    line = " ".join(out.split())
    assert code == 1 and "Traceback" not in out, out
    assert line == (
        f"error: --session {session}: identification reads object poses: {MISSING} when "
        "recording the session"
    )


def test_object_source_defaults_and_choices(tmp_path: Path) -> None:
    cfg = Config()
    assert object_source("lab", None, cfg) == "truth"
    assert object_source("sim", "camera", cfg) == "camera"
    assert object_source("fr3", None, cfg) is None  # uncalibrated: nothing knows them
    with pytest.raises(RequestError) as exc:
        object_source("lab", "oracle", cfg)
    assert str(exc.value) == "objects 'oracle': expected 'truth' or 'camera'"
    overlay = tmp_path / "camera.yaml"
    plane = configured_table_plane(cfg).to_yaml_dict()
    overlay.write_text(yaml.safe_dump({"perception": {"table_plane": plane}}))
    calibrated = load_config(overlay)
    assert object_source("fr3", None, calibrated) == "camera"  # the default on a calibrated fr3
    assert object_source("fr3", "camera", calibrated) == "camera"


@pytest.mark.parametrize(
    ("metadata", "reads"),
    [
        ({"policy": "scripted", "needs": ["object_poses"]}, True),
        ({"policy": "lerobot:act", "env_state": "task,positions"}, True),
        ({"policy": "lerobot:act", "env_state": "task,objects,time"}, True),
        ({"policy": "lerobot:act", "env_state": "task,time"}, False),
        ({"policy": "lerobot:act", "env_state": None}, False),
        ({"policy": "expert"}, False),
    ],
)
def test_which_policies_read_object_poses(metadata: dict[str, object], reads: bool) -> None:
    assert reads_object_poses(metadata) is reads
