"""``safety.clip_policy_targets``: a policy's targets projected into the envelope.

Property tests of the projection (inside stays put, outside lands on the boundary, steps never
grow, the clipped poses pass the envelope's own check), then a closed-loop trial on sim whose
policy drives into the table: refused without the option, held at the minimum height with it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from s2r_cli.config import Config
from s2r_cli.errors import SafetyError
from s2r_cli.evaluate.engine import EvaluateRequest, evaluate_policy
from s2r_cli.evaluate.report import EVALUATION_FILE
from s2r_cli.execution.safety import check_poses_in_workspace, clip_to_workspace
from s2r_cli.recording.reader import read_episode_bag

SAFETY = Config().safety
coord = st.floats(-2.0, 2.0, allow_nan=False)
points = st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=12)


def poses_of(xyz: list[tuple[float, float, float]]) -> np.ndarray:
    p = np.zeros((len(xyz), 7))
    p[:, :3] = xyz
    p[:, 3] = 1.0  # qx = 1: the TCP pointing down
    return p


@settings(max_examples=200, deadline=None)
@given(points)
def test_clipped_poses_pass_the_envelope_and_steps_never_grow(xyz):
    poses = poses_of(xyz)
    clipped, moved = clip_to_workspace(poses, SAFETY)
    check_poses_in_workspace(clipped, SAFETY, "clipped")  # raises if outside
    assert np.array_equal(clipped[:, 3:], poses[:, 3:])  # orientation untouched
    assert moved == int(np.sum(np.any(clipped[:, :3] != poses[:, :3], axis=1)))
    steps_before = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
    steps_after = np.linalg.norm(np.diff(clipped[:, :3], axis=0), axis=1)
    assert np.all(steps_after <= steps_before + 1e-12)
    again, moved_again = clip_to_workspace(clipped, SAFETY)
    assert moved_again == 0 and np.array_equal(again, clipped)  # a projection


def test_a_pose_below_the_table_goes_to_the_minimum_height_and_inside_ones_stay():
    poses = poses_of([(0.5, 0.0, 0.2), (0.5, 0.0, -0.03), (0.9, 0.6, 0.3)])
    with pytest.raises(SafetyError, match="outside the workspace box"):
        check_poses_in_workspace(poses, SAFETY, "raw")
    clipped, moved = clip_to_workspace(poses, SAFETY)
    assert moved == 2
    assert clipped[0, :3].tolist() == [0.5, 0.0, 0.2]
    assert clipped[1, :3].tolist() == [0.5, 0.0, SAFETY.min_height_above_table_m]
    assert clipped[2, :3].tolist() == [SAFETY.workspace_max_m[0], SAFETY.workspace_max_m[1], 0.3]


class Descend:
    """Every chunk: eight 3 cm steps down, gripper open (into the table after two chunks)."""

    chunk_size = 8

    def reset(self, context=None):  # type: ignore[no-untyped-def]
        pass

    def infer(self, obs):  # type: ignore[no-untyped-def]
        chunk = np.zeros((8, 8))
        chunk[:, 2] = -0.03
        chunk[:, 6] = 1.0
        return {"actions": chunk}

    @property
    def metadata(self):  # type: ignore[no-untyped-def]
        return {"name": "descend"}


def run(tmp_path: Path, clip: bool):  # type: ignore[no-untyped-def]
    cfg = Config.model_validate({"safety": {"clip_policy_targets": clip}})
    request = EvaluateRequest(
        policy=Descend(), backend="sim", config=cfg, out=tmp_path, tasks="push_left_red",
        trials=1, seed=0,
    )  # fmt: skip
    (trial,) = evaluate_policy(request).results
    return trial


def test_without_clipping_the_chunk_into_the_table_is_refused(tmp_path):
    trial = run(tmp_path / "refuse", clip=False)
    assert trial.status == "failure" and trial.stop == "envelope"
    assert "below the minimum height above the table" in trial.reason
    assert trial.record.clipped_targets == 0


def test_with_clipping_the_arm_stops_at_the_minimum_height(tmp_path):
    out = tmp_path / "clip"
    trial = run(out, clip=True)
    assert trial.stop == "budget", trial.reason  # every chunk ran
    assert trial.record.clipped_targets > 0
    record = json.loads((out / EVALUATION_FILE).read_text())["trials"][0]
    assert record["clipped_targets"] == trial.record.clipped_targets
    bag = read_episode_bag(out / str(trial.entry.bag))
    target_z = bag.target_T_base_tcp[:, 2]
    assert target_z.min() == pytest.approx(SAFETY.min_height_above_table_m)
    assert bag.T_base_tcp[:, 2].min() > SAFETY.min_height_above_table_m - 0.005
