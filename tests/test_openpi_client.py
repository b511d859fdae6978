"""openpi compatibility, checked with openpi's own client (``openpi-client`` 0.1.2 from PyPI).

The client lives in its own venv (it pins numpy<2): ``make install`` builds it at
``.venv/openpi``; ``S2R_OPENPI_PYTHON`` names another interpreter. Each test starts a
:class:`PolicyServer` in this process on 127.0.0.1 (port 0) and runs tests/openpi_probe.py in that
venv against it. Under CI a missing venv fails the test instead of skipping it.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext, Policy
from s2r_cli.policy.server import PolicyServer
from s2r_cli.policy.spec import make_policy
from s2r_cli.tasks import ALL_TASKS

ROOT = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).with_name("openpi_probe.py")
KEY = "s2r-test-key-0123456789"

LEFT_RED = "push the red cube to the left"
RIGHT_BLUE = "push the blue cube to the right"
STATE = [0.45, 0.0, 0.30, 1.0, 0.0, 0.0, 0.0, 0.08]  # TCP pointing down, gripper open
JOINTS = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.8]
SCENE = {"red": [0.50, 0.02, 0.025, 0, 0, 0, 1.0], "blue": [0.45, -0.15, 0.025, 0, 0, 0, 1.0]}
MOVED = {**SCENE, "red": [0.42, -0.06, 0.025, 0, 0, 0, 1.0]}  # 11 cm away from the red cube


@pytest.fixture(scope="module")
def openpi_python() -> Path:
    python = Path(os.environ.get("S2R_OPENPI_PYTHON", ROOT / ".venv" / "openpi" / "bin" / "python"))
    if not python.is_file():
        message = f"openpi client venv missing: no {python}; run `make install`"
        if os.environ.get("CI") == "true":
            pytest.fail(message)
        pytest.skip(message)
    return python


def probe(python: Path, port: int, steps: list[dict[str, Any]]) -> list[dict[str, Any]]:
    plan = {"host": "127.0.0.1", "port": port, "steps": steps}
    env = {**os.environ, "NO_PROXY": "127.0.0.1,localhost", "no_proxy": "127.0.0.1,localhost"}
    env.pop("PYTHONPATH", None)
    done = subprocess.run(
        [str(python), str(PROBE)],
        input=json.dumps(plan),
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout.strip().splitlines()[-1])
    assert len(results) == len(steps), results
    return list(results)


def connect(api_key: str | None = None) -> dict[str, Any]:
    return {"op": "connect", "api_key": api_key}


def infer(prompt: str = LEFT_RED, poses: dict[str, list[float]] | None = SCENE) -> dict[str, Any]:
    obs: dict[str, Any] = {"prompt": prompt, "state": STATE, "joints": JOINTS}
    if poses is not None:
        obs["object_poses"] = poses
    return {"op": "infer", "obs": obs}


def expected_chunks(prompt: str, poses: dict[str, list[float]], n: int) -> list[np.ndarray]:
    """The first ``n`` chunks of an in-process ``scripted`` policy reset for ``prompt``."""
    policy = make_policy("scripted")
    policy.reset(EpisodeContext.from_prompt(prompt))
    obs = protocol.make_observation(
        np.zeros((16, 16, 3), np.uint8),
        STATE[:7],
        STATE[7],
        JOINTS,
        prompt,
        object_poses={k: np.asarray(v) for k, v in poses.items()},
    )
    return [policy.infer(obs)["actions"] for _ in range(n)]


@pytest.fixture(scope="module")
def scripted() -> Iterator[Policy]:
    policy = make_policy("scripted")
    yield policy
    policy.close()


def test_openpi_client_runs_the_scripted_policy_without_reset_and_gets_errors_as_runtime_errors(
    openpi_python: Path, scripted: Policy
) -> None:
    with PolicyServer(scripted, host="127.0.0.1", port=0) as server:
        results = probe(
            openpi_python,
            server.port,
            [
                connect(),
                infer(),  # 1: chunk 0 of push_left_red: the task from the prompt
                infer(),  # 2: chunk 1, same episode
                infer(prompt="fold the towel"),  # 3: unknown prompt
                infer(),  # 4: the connection still serves, the episode goes on: chunk 2
                infer(prompt=RIGHT_BLUE),  # 5: a new prompt, a new episode: chunk 0
                infer(prompt=RIGHT_BLUE, poses=MOVED),  # 6: the red cube jumped: new episode
                connect(),
                infer(),  # 8: a new connection, a new episode: chunk 0
                infer(poses=None),  # 9: the scripted policy needs object poses
            ],
        )
    meta = results[0]["metadata"]
    assert meta["policy"] == "scripted" and meta["action_dim"] == 8
    assert meta["protocol"] == protocol.PROTOCOL_NAME
    for i in (1, 2, 4, 5, 6, 8):
        assert results[i]["ok"], results[i]
        assert results[i]["shape"] == [8, 8] and results[i]["dtype"] == "float64"
        assert "server_timing" in results[i]["keys"]
    left = expected_chunks(LEFT_RED, SCENE, 3)
    for i, chunk in ((1, left[0]), (2, left[1]), (4, left[2]), (8, left[0])):
        np.testing.assert_allclose(results[i]["actions"], chunk, err_msg=f"step {i}")
    np.testing.assert_allclose(results[5]["actions"], expected_chunks(RIGHT_BLUE, SCENE, 1)[0])
    np.testing.assert_allclose(results[6]["actions"], expected_chunks(RIGHT_BLUE, MOVED, 1)[0])
    assert not np.allclose(left[0], left[1])  # the steps above tell the chunk index apart

    unknown, no_poses = results[3], results[9]
    assert unknown["type"] == "RuntimeError" and not unknown["ok"]
    assert "Error in inference server" in unknown["message"]
    assert "prompt 'fold the towel' names no task" in unknown["message"]
    for task in ALL_TASKS:
        assert task.instruction in unknown["message"]
    assert no_poses["type"] == "RuntimeError" and "no object poses" in no_poses["message"]


def test_openpi_client_sends_the_api_key_and_a_wrong_or_missing_one_is_refused(
    openpi_python: Path, scripted: Policy
) -> None:
    with PolicyServer(scripted, host="127.0.0.1", port=0, api_key=KEY) as server:
        results = probe(
            openpi_python,
            server.port,
            [
                connect(KEY),
                infer(),
                connect("not-the-key"),
                connect(None),
                connect(KEY),  # the server still serves after refusing
                infer(),
            ],
        )
    assert results[0]["ok"] and results[0]["metadata"]["policy"] == "scripted"
    assert results[1]["ok"] and results[1]["shape"] == [8, 8]
    wrong, missing = results[2], results[3]
    assert not wrong["ok"] and wrong["status"] == 403, wrong
    assert not missing["ok"] and missing["status"] == 401, missing
    assert KEY not in json.dumps(results[2:4])
    assert results[4]["ok"] and results[5]["ok"]
