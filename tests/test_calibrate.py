"""The pointer guide (s2r_cli.rollout.calibrate.calibrate_scene) on the real ``sim`` backend."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from s2r_cli.backends.factory import Backend, open_backend
from s2r_cli.config import Config
from s2r_cli.errors import S2RError, SafetyError
from s2r_cli.execution.executor import Executor
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.rollout.calibrate import PlacementTargets, calibrate_scene
from s2r_cli.tasks import ALL_TASKS, sample_scene

CFG = Config()


@pytest.fixture(scope="module")
def sim() -> Iterator[Backend]:
    backend = open_backend("sim", CFG)
    try:
        yield backend
    finally:
        backend.close()


@pytest.fixture
def executor(sim: Backend) -> Executor:
    sim.reset()  # type: ignore[attr-defined]  # the sim backend's episode reset
    kin = FR3Kinematics(CFG.robot.tcp_offset_m, CFG.robot.tcp_yaw_rad)
    return Executor(kin, CFG.executor, CFG.safety)


def _targets(sim: Backend, seed: int) -> PlacementTargets:
    task = ALL_TASKS[seed % len(ALL_TASKS)]
    poses = sample_scene(task, np.random.default_rng(seed), CFG.tasks, CFG.scene)
    return PlacementTargets.from_poses(poses, sim.driver.state().T_base_tcp[3:])


@pytest.mark.parametrize("seed", [0, 1])
def test_every_object_is_placed_at_its_target(sim: Backend, executor: Executor, seed: int) -> None:
    targets = _targets(sim, seed)
    steps: list[str] = []
    result = calibrate_scene(sim, executor, targets, CFG, on_step=steps.append)

    assert [p.name for p in result.placements] == list(targets.object_names)
    poses = sim.world.object_poses()
    assert poses is not None
    for placement, T_target in zip(result.placements, targets.T_base_objects, strict=True):
        np.testing.assert_allclose(placement.T_base_sim, T_target)
        assert placement.T_base_placed is not None  # the sim knows where it put it
        np.testing.assert_allclose(placement.T_base_placed, T_target, atol=1e-6)
        # still there once the robot has left (the physics settles it by well under a mm)
        np.testing.assert_allclose(poses[placement.name][:3], T_target[:3], atol=1e-3)
        assert placement.error_m == pytest.approx(0.0, abs=1e-6)
    assert result.max_error_m == pytest.approx(0.0, abs=1e-6)
    as_json = result.to_json()
    assert set(as_json["objects"]) == set(targets.object_names)

    # the robot ends above the last object, at the retract height, the orientation kept
    last = targets.T_base_objects[-1]
    tcp = sim.driver.state().T_base_tcp
    np.testing.assert_allclose(tcp[:2], last[:2], atol=2e-3)
    assert tcp[2] == pytest.approx(CFG.expert.retract_z_m, abs=2e-3)
    assert abs(float(tcp[3:] @ targets.quat_xyzw)) == pytest.approx(1.0, abs=1e-4)

    # four steps per object, in order, one line each, naming the object
    assert len(steps) == 4 * len(targets.object_names)
    for i, name in enumerate(targets.object_names):
        above, descend, placed, retract = steps[4 * i : 4 * i + 4]
        x, y = targets.T_base_objects[i][:2]
        assert above == f"{name}: moving above its target position ({x:.3f}, {y:.3f}) m"
        assert descend.startswith(f"{name}: descending to pointing height")
        assert f"{CFG.lab.pointing_height_m:.3f} m" in descend
        assert placed.startswith(f"{name}: placed") and "error 0.0 cm" in placed
        assert retract == f"{name}: retracting"
    assert all("\n" not in s for s in steps)


def test_without_a_callback_it_is_silent(sim: Backend, executor: Executor) -> None:
    result = calibrate_scene(sim, executor, _targets(sim, 2), CFG)
    assert len(result.placements) == 2


@pytest.mark.parametrize(
    "xy",
    [(0.95, 0.0), (0.45, 0.6), (0.05, -0.1)],
    ids=["beyond-x-max", "beyond-y-max", "below-x-min"],
)
def test_a_target_outside_the_workspace_is_refused_in_one_line(
    sim: Backend, executor: Executor, xy: tuple[float, float]
) -> None:
    quat = sim.driver.state().T_base_tcp[3:]
    ok = np.array([0.5, 0.1, CFG.scene.cube_size_m / 2, 0.0, 0.0, 0.0, 1.0])
    bad = np.array([xy[0], xy[1], CFG.scene.cube_size_m / 2, 0.0, 0.0, 0.0, 1.0])
    targets = PlacementTargets.from_poses({"red": ok, "blue": bad}, quat)
    steps: list[str] = []
    before = sim.world.object_poses()
    with pytest.raises(SafetyError) as info:
        calibrate_scene(sim, executor, targets, CFG, on_step=steps.append)
    message = str(info.value)
    assert message and "\n" not in message
    assert "blue" in message and "outside the workspace" in message
    # the first object was placed; the bad one was never reached, so not placed
    assert steps[-1].startswith("blue: moving above")
    after = sim.world.object_poses()
    assert before is not None and after is not None
    np.testing.assert_allclose(after["blue"][:3], before["blue"][:3], atol=1e-3)
    assert np.linalg.norm(after["blue"][:2] - bad[:2]) > 0.1


def test_a_bad_quaternion_is_refused_in_one_line(sim: Backend, executor: Executor) -> None:
    ok = np.array([0.5, 0.1, CFG.scene.cube_size_m / 2, 0.0, 0.0, 0.0, 1.0])
    targets = PlacementTargets.from_poses({"red": ok}, np.array([0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(S2RError) as info:
        calibrate_scene(sim, executor, targets, CFG)
    assert "\n" not in str(info.value)
