"""The PyBullet ``sim`` backend: scene, driver, gripper, world, camera, clock, determinism."""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from scripts import load_script

from s2r_cli.backends.base import RobotState
from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.scene import SimSceneParams
from s2r_cli.errors import BackendError, ConfigError, SafetyError, UnreachableError
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.kinematics import (
    DQ_MAX_RAD_S,
    Q_MAX_RAD,
    Q_MIN_RAD,
    READY_Q_RAD,
    FR3Kinematics,
)
from s2r_cli.geometry.pose import interpolate_path, quat_angle, quat_rotate

CUBE_Z = 0.025


class Recorder:
    """A listener that keeps every sample."""

    def __init__(self) -> None:
        self.states: list[RobotState] = []

    def on_state(self, state: RobotState) -> None:
        self.states.append(state)

    def matrix(self) -> np.ndarray:
        return np.array(
            [
                np.r_[s.t_s, s.q_rad, s.dq_rad_s, s.T_base_tcp, s.gripper_width_m]
                for s in self.states
            ]
        )


@pytest.fixture(scope="module")
def kin() -> FR3Kinematics:
    return FR3Kinematics()


@pytest.fixture(scope="module")
def backend() -> Iterator[SimBackend]:
    with SimBackend() as sim:
        yield sim


@pytest.fixture()
def sim(backend: SimBackend) -> SimBackend:
    backend.reset()
    return backend


def lin(a: object, b: object, n: int) -> F64:
    """``n`` joint waypoints from ``a`` to ``b``, both included."""
    return np.linspace(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64), n).astype(
        np.float64
    )


def cube(x: float, y: float, yaw_rad: float = 0.0) -> np.ndarray:
    return np.array([x, y, CUBE_Z, 0.0, 0.0, math.sin(yaw_rad / 2), math.cos(yaw_rad / 2)])


def go_to(
    sim: SimBackend, kin: FR3Kinematics, xyz: list[float], listener: Recorder | None = None
) -> None:
    """A Cartesian straight line at 1 cm steps, keeping the orientation, by IK + move_joints."""
    state = sim.driver.state()
    goal = state.T_base_tcp.copy()
    goal[:3] = xyz
    path = interpolate_path(np.stack([state.T_base_tcp, goal]), 0.01)[1:]
    sim.driver.move_joints(kin.ik_path(path, state.q_rad), listener)


# --- scene and TCP -----------------------------------------------------------------------------


def test_ready_pose_tcp_points_down_at_the_paper_position(sim: SimBackend) -> None:
    state = sim.driver.state()
    np.testing.assert_allclose(state.q_rad, READY_Q_RAD, atol=1e-9)
    np.testing.assert_allclose(state.T_base_tcp[:3], [0.3069, 0.0, 0.4869], atol=5e-4)
    z_axis = quat_rotate(state.T_base_tcp[3:], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(z_axis, [0.0, 0.0, -1.0], atol=1e-6)
    assert state.gripper_width_m == pytest.approx(sim.params.gripper_open_width_m, abs=1e-9)
    assert sim.driver.now_s() == 0.0


def test_tcp_agrees_with_pinocchio_fk_for_random_joints(
    sim: SimBackend, kin: FR3Kinematics
) -> None:
    rng = np.random.default_rng(7)
    for _ in range(100):
        q = rng.uniform(Q_MIN_RAD, Q_MAX_RAD)
        sim.reset(q)
        T_sim = sim.driver.state().T_base_tcp
        T_pin = kin.fk(q)
        assert np.linalg.norm(T_sim[:3] - T_pin[:3]) < 5e-4, q  # 2 mm asked; 0.105 m TCP would fail
        assert float(quat_angle(T_sim[3:], T_pin[3:])) < 5e-3, q


def test_tcp_yaw_parameter_matches_pinocchio() -> None:
    yaw = 0.3
    kin = FR3Kinematics(tcp_yaw_rad=yaw)
    with SimBackend(SimSceneParams(tcp_yaw_rad=yaw)) as sim:
        q = np.array(READY_Q_RAD) + 0.2
        sim.reset(q)
        T_sim = sim.driver.state().T_base_tcp
        T_pin = kin.fk(q)
    assert np.linalg.norm(T_sim[:3] - T_pin[:3]) < 5e-4
    assert float(quat_angle(T_sim[3:], T_pin[3:])) < 5e-3


def test_cubes_rest_on_the_table(sim: SimBackend) -> None:
    sim.reset(READY_Q_RAD, {"red": cube(0.5, 0.1), "blue": cube(0.45, -0.15)})
    sim.driver.move_joints(np.array(READY_Q_RAD)[None])  # hold; steps the physics a little
    sim.driver.set_gripper(False)
    poses = sim.world.object_poses()
    assert set(poses) == {"red", "blue"}
    np.testing.assert_allclose(poses["red"][:3], [0.5, 0.1, CUBE_Z], atol=5e-4)
    np.testing.assert_allclose(poses["blue"][:3], [0.45, -0.15, CUBE_Z], atol=5e-4)


def test_scene_params_are_validated() -> None:
    with pytest.raises(ConfigError, match="time_step_s"):
        SimSceneParams(time_step_s=-0.01)
    with pytest.raises(ConfigError, match="cube_rgba"):
        SimSceneParams(cube_names=("red", "blue", "green"))
    with pytest.raises(ConfigError, match="gripper_closed_width_m"):
        SimSceneParams(gripper_closed_width_m=0.08, gripper_open_width_m=0.05)


def test_control_period_is_a_whole_number_of_steps_not_slower_than_asked() -> None:
    assert SimSceneParams().steps_per_tick == 2  # 1/240 s and 100 Hz -> every 2 steps = 120 Hz
    assert SimSceneParams(time_step_s=0.001, control_rate_hz=100).steps_per_tick == 10
    assert SimSceneParams(time_step_s=1 / 240, control_rate_hz=240).steps_per_tick == 1
    prm = SimSceneParams(time_step_s=1 / 300, control_rate_hz=100)
    assert 1 / prm.tick_s >= 100


# --- joint motion ------------------------------------------------------------------------------


def test_move_joints_reaches_the_goal(sim: SimBackend, kin: FR3Kinematics) -> None:
    goal = np.array(READY_Q_RAD) + np.array([0.4, 0.25, -0.3, 0.35, 0.3, -0.3, 0.5])
    sim.driver.move_joints(lin(READY_Q_RAD, goal, 25)[1:])
    state = sim.driver.state()
    assert np.abs(state.q_rad - goal).max() <= sim.params.goal_tolerance_rad
    assert np.linalg.norm(state.T_base_tcp[:3] - kin.fk(goal)[:3]) < 2e-3
    report = sim.driver.last_motion
    assert report is not None and report.timeouts == 0 and not report.stopped
    assert sim.driver.now_s() == pytest.approx(report.steps * sim.params.time_step_s)


def test_joint_speed_stays_under_the_speed_factor_cap(sim: SimBackend) -> None:
    rec = Recorder()
    goal = np.array(READY_Q_RAD) + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    sim.driver.move_joints(goal[None], rec)
    dq = np.array([s.dq_rad_s for s in rec.states])
    cap = np.asarray(DQ_MAX_RAD_S) * sim.params.speed_factor
    assert np.abs(dq[:, 0]).max() == pytest.approx(cap[0], rel=0.02)  # long move: runs at the cap
    assert np.all(np.abs(dq) <= cap * 1.01)


def test_fr3_limits_not_panda_limits_bound_the_joints(sim: SimBackend) -> None:
    # Panda joint 6 stops at 3.8223 rad; the FR3 goes to 4.5169.
    goal = np.array(READY_Q_RAD)
    goal[5] = 4.3
    sim.driver.move_joints(lin(READY_Q_RAD, goal, 10)[1:])
    assert sim.driver.state().q_rad[5] == pytest.approx(4.3, abs=2e-3)


def test_move_joints_refuses_a_path_outside_the_limits_before_moving(sim: SimBackend) -> None:
    q_bad = np.array(READY_Q_RAD)
    q_bad[3] = -0.05  # FR3 q4 max is -0.1518
    path = np.stack([np.array(READY_Q_RAD) + 0.05, q_bad])
    with pytest.raises(
        SafetyError, match=r"^sim move_joints: waypoint 1: fr3_joint4 = -0.0500 rad outside"
    ):
        sim.driver.move_joints(path)
    assert sim.driver.now_s() == 0.0
    np.testing.assert_allclose(sim.driver.state().q_rad, READY_Q_RAD, atol=1e-9)
    with pytest.raises(SafetyError, match="shape"):
        sim.driver.move_joints(np.zeros((3, 6)))
    with pytest.raises(SafetyError, match="NaN"):
        sim.driver.move_joints(np.full(7, np.nan))


def test_listener_samples_at_the_control_rate_with_increasing_stamps(sim: SimBackend) -> None:
    rec = Recorder()
    goal = np.array(READY_Q_RAD) + 0.2
    sim.driver.move_joints(lin(READY_Q_RAD, goal, 8)[1:], rec)
    sim.driver.set_gripper(True, rec)
    t = np.array([s.t_s for s in rec.states])
    tick = sim.params.tick_s
    assert tick <= 1 / 100
    assert len(t) == sim.driver.now_s() / tick
    np.testing.assert_allclose(np.diff(t), tick, rtol=0, atol=1e-9)
    assert t[0] == pytest.approx(tick) and t[-1] == pytest.approx(sim.driver.now_s())
    last = rec.states[-1]
    np.testing.assert_array_equal(last.q_rad, sim.driver.state().q_rad)
    assert (
        last.q_rad.shape == (7,) and last.dq_rad_s.shape == (7,) and last.T_base_tcp.shape == (7,)
    )


def test_stop_ends_the_motion_at_the_next_tick(sim: SimBackend) -> None:
    driver = sim.driver

    class StopAfter(Recorder):
        def on_state(self, state: RobotState) -> None:
            super().on_state(state)
            if len(self.states) == 5:
                driver.stop()

    rec = StopAfter()
    goal = np.array(READY_Q_RAD) + 0.5
    driver.move_joints(lin(READY_Q_RAD, goal, 30)[1:], rec)
    assert len(rec.states) == 5
    assert driver.last_motion is not None and driver.last_motion.stopped
    driver.move_joints(np.array(READY_Q_RAD)[None])  # the next motion runs normally
    assert driver.last_motion is not None and not driver.last_motion.stopped


# --- Cartesian motion --------------------------------------------------------------------------


def test_move_cartesian_follows_a_straight_line(sim: SimBackend) -> None:
    start = sim.driver.state().T_base_tcp
    goal = start.copy()
    goal[:3] += [0.15, 0.1, -0.2]
    rec = Recorder()
    sim.driver.move_cartesian(goal[None], rec)
    end = sim.driver.state().T_base_tcp
    assert np.linalg.norm(end[:3] - goal[:3]) < 2e-3
    pts = np.array([s.T_base_tcp[:3] for s in rec.states])
    d = (goal[:3] - start[:3]) / np.linalg.norm(goal[:3] - start[:3])
    rel = pts - start[:3]
    off_line = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)
    assert off_line.max() < 5e-3


def test_move_cartesian_refuses_an_unreachable_target_before_moving(sim: SimBackend) -> None:
    goal = sim.driver.state().T_base_tcp.copy()
    goal[:3] = [1.5, 0.0, 0.3]
    with pytest.raises(UnreachableError):
        sim.driver.move_cartesian(goal[None])
    assert sim.driver.now_s() == 0.0


# --- gripper -----------------------------------------------------------------------------------


def test_gripper_closes_and_opens_to_the_configured_widths(sim: SimBackend) -> None:
    prm = sim.params
    rec = Recorder()
    sim.driver.set_gripper(True, rec)
    assert sim.driver.state().gripper_width_m == pytest.approx(
        prm.gripper_closed_width_m, abs=prm.gripper_tolerance_m
    )
    assert sim.driver.gripper_closed
    widths = np.array([s.gripper_width_m for s in rec.states])
    assert np.all(np.diff(widths) <= 1e-6)  # closes monotonically
    speed = -np.diff(widths) / prm.tick_s
    assert speed.max() <= prm.gripper_speed_m_s * 1.05
    q_before = sim.driver.state().q_rad
    sim.driver.set_gripper(False)
    assert sim.driver.state().gripper_width_m == pytest.approx(
        prm.gripper_open_width_m, abs=prm.gripper_tolerance_m
    )
    np.testing.assert_allclose(sim.driver.state().q_rad, q_before, atol=1e-3)  # the arm holds


def test_gripper_stops_on_a_cube_it_closes_on(sim: SimBackend, kin: FR3Kinematics) -> None:
    tcp = sim.driver.state().T_base_tcp
    sim.reset(READY_Q_RAD, {"red": cube(0.45, 0.0)})
    go_to(sim, kin, [0.45, 0.0, 0.15])
    go_to(sim, kin, [0.45, 0.0, CUBE_Z + 0.005])
    sim.driver.set_gripper(True)
    width = sim.driver.state().gripper_width_m
    assert width == pytest.approx(0.05, abs=3e-3)  # the cube's size, not the closed width
    assert sim.driver.last_motion is not None
    assert sim.driver.now_s() < 100  # returned (blocked fingers detected), the test did not hang
    assert tcp.shape == (7,)


# --- world -------------------------------------------------------------------------------------


def test_place_object_round_trip(sim: SimBackend) -> None:
    pose = cube(0.52, -0.12, yaw_rad=0.4)
    placed = sim.world.place_object("red", pose)
    np.testing.assert_allclose(placed, pose, atol=1e-9)
    np.testing.assert_allclose(sim.world.object_poses()["red"], pose, atol=1e-9)
    sim.driver.set_gripper(True)  # lets time pass
    after = sim.world.object_poses()["red"]
    np.testing.assert_allclose(after[:3], pose[:3], atol=5e-4)
    assert float(quat_angle(after[3:], pose[3:])) < 1e-2


def test_place_object_rejects_unknown_names_and_bad_poses(sim: SimBackend) -> None:
    with pytest.raises(BackendError, match=r"unknown object 'green'.*'red' or 'blue'"):
        sim.world.place_object("green", cube(0.5, 0.0))
    with pytest.raises(Exception, match="NaN"):
        sim.world.place_object("red", np.full(7, np.nan))
    with pytest.raises(BackendError, match="unknown object"):
        sim.reset(READY_Q_RAD, {"green": cube(0.5, 0.0)})


def test_reset_restores_joints_objects_gripper_and_clock(
    sim: SimBackend, kin: FR3Kinematics
) -> None:
    go_to(sim, kin, [0.45, 0.1, 0.2])
    sim.driver.set_gripper(True)
    q0 = np.array(READY_Q_RAD) + 0.1
    sim.reset(q0, {"blue": cube(0.4, 0.2)})
    state = sim.driver.state()
    assert sim.driver.now_s() == 0.0
    np.testing.assert_array_equal(state.q_rad, q0)
    np.testing.assert_array_equal(state.dq_rad_s, np.zeros(7))
    assert state.gripper_width_m == pytest.approx(sim.params.gripper_open_width_m)
    poses = sim.world.object_poses()
    np.testing.assert_allclose(poses["blue"], cube(0.4, 0.2), atol=1e-12)
    red_park = sim.params.cube_park_xy_m[0]
    np.testing.assert_allclose(poses["red"][:2], red_park, atol=1e-12)
    sim.driver.move_joints(q0[None])  # holds where it was reset
    assert np.abs(sim.driver.state().q_rad - q0).max() < 1e-3


def test_label_success_delegates_to_the_success_rule() -> None:
    seen: dict[str, Any] = {}

    def rule(
        task: str, initial: dict[str, np.ndarray], final: dict[str, np.ndarray]
    ) -> tuple[bool, str]:
        seen.update(task=task, initial=initial, final=final)
        return final["red"][1] > initial["red"][1], "moved left"

    with SimBackend(success_fn=rule) as sim:
        sim.reset(READY_Q_RAD, {"red": cube(0.5, 0.0)})
        initial = sim.world.object_poses()
        sim.world.place_object("red", cube(0.5, 0.1))
        assert sim.world.label_success("push_left_red", initial) == (True, "moved left")
        assert seen["task"] == "push_left_red"
        np.testing.assert_allclose(seen["final"]["red"], cube(0.5, 0.1), atol=1e-12)
    with SimBackend() as sim, pytest.raises(BackendError, match="success rule"):
        sim.world.label_success("push_left_red", initial)


def test_close_is_idempotent_and_later_calls_fail_clearly() -> None:
    sim = SimBackend()
    sim.close()
    sim.close()
    with pytest.raises(BackendError, match="closed"):
        sim.driver.state()
    with pytest.raises(BackendError, match="closed"):
        sim.camera.frame()


# --- camera ------------------------------------------------------------------------------------


def _is_red(px: np.ndarray) -> bool:
    r, g, b = (int(v) for v in px)
    return r > 90 and r > 2 * g and r > 2 * b


def _is_blue(px: np.ndarray) -> bool:
    r, g, b = (int(v) for v in px)
    return b > 90 and b > 2 * r and b > 1.5 * g


def test_camera_frame_shows_the_red_cube_where_it_is(sim: SimBackend) -> None:
    sim.reset(READY_Q_RAD, {"red": cube(0.55, 0.1), "blue": cube(0.45, -0.15)})
    img = sim.camera.frame()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8 and img.flags.c_contiguous
    (u, v), (ub, vb) = sim.camera.project(np.array([[0.55, 0.1, CUBE_Z], [0.45, -0.15, CUBE_Z]]))
    assert _is_red(img[int(v), int(u)])
    assert _is_blue(img[int(vb), int(ub)])
    red_mask = (
        (img[..., 0] > 90)
        & (img[..., 0] > 2 * img[..., 1].astype(int))
        & (img[..., 0] > 2 * img[..., 2].astype(int))
    )
    rows, cols = np.nonzero(red_mask)
    assert abs(cols.mean() - u) < 4 and abs(rows.mean() - v) < 4
    sim.world.place_object("red", cube(0.45, -0.3))  # moved away: the pixel is no longer red
    assert not _is_red(sim.camera.frame()[int(v), int(u)])


def test_camera_resolution_is_configurable() -> None:
    with SimBackend(SimSceneParams(camera_width=64, camera_height=48)) as sim:
        img = sim.camera.frame()
        assert (sim.camera.width, sim.camera.height) == (64, 48)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8


# --- contact and determinism ---------------------------------------------------------------------


def push_motions(sim: SimBackend, kin: FR3Kinematics, y_cube: float, rec: Recorder) -> None:
    """The motions of :func:`push_episode`, from wherever the arm is."""
    go_to(sim, kin, [0.5, y_cube - 0.08, 0.15], rec)
    go_to(sim, kin, [0.5, y_cube - 0.08, 0.03], rec)
    sim.driver.set_gripper(True, rec)
    go_to(sim, kin, [0.5, y_cube + 0.02, 0.03], rec)
    go_to(sim, kin, [0.5, y_cube + 0.02, 0.15], rec)


def push_episode(
    sim: SimBackend, kin: FR3Kinematics, y_cube: float
) -> tuple[np.ndarray, np.ndarray]:
    """Reach behind the red cube, lower, close the gripper, sweep 10 cm in +y, lift."""
    sim.reset(READY_Q_RAD, {"red": cube(0.5, y_cube), "blue": cube(0.45, -0.25)})
    rec = Recorder()
    push_motions(sim, kin, y_cube, rec)
    poses = sim.world.object_poses()
    return rec.matrix(), np.concatenate([poses["red"], poses["blue"]])


def test_a_joint_space_push_moves_the_cube_and_only_that_cube(
    sim: SimBackend, kin: FR3Kinematics
) -> None:
    _, cubes = push_episode(sim, kin, 0.0)
    red, blue = cubes[:7], cubes[7:]
    assert 0.04 < red[1] < 0.09  # pushed +y (the closed fingers reach ~2.6 cm from the TCP)
    assert abs(red[0] - 0.5) < 0.01 and red[2] == pytest.approx(CUBE_Z, abs=1e-3)
    np.testing.assert_allclose(blue[:3], [0.45, -0.25, CUBE_Z], atol=5e-4)


def test_same_inputs_give_identical_traces_whatever_ran_before(kin: FR3Kinematics) -> None:
    with SimBackend() as fresh:
        trace_a, cubes_a = push_episode(fresh, kin, 0.0)
    with SimBackend() as used:
        push_episode(used, kin, 0.04)  # another episode first, with contact
        trace_b, cubes_b = push_episode(used, kin, 0.0)
        trace_c, cubes_c = push_episode(used, kin, 0.0)
    assert trace_a.shape == trace_b.shape
    np.testing.assert_array_equal(trace_a, trace_b)
    np.testing.assert_array_equal(cubes_a, cubes_b)
    np.testing.assert_array_equal(trace_a, trace_c)
    np.testing.assert_array_equal(cubes_a, cubes_c)


@functools.cache
def _sim_bare() -> Any:
    """``bench/_sim_bare.py`` (the benchmarks' bare-PyBullet baselines; bench is no package)."""
    return load_script("bench/_sim_bare.py")


def test_replay_bare_reproduces_the_logged_motion_bit_for_bit(
    sim: SimBackend, kin: FR3Kinematics
) -> None:
    bare = _sim_bare()
    start = {"red": cube(0.5, 0.0), "blue": cube(0.45, -0.25)}
    sim.reset(READY_Q_RAD, start)
    rec = Recorder()
    with bare.CommandLog(sim) as recorder:
        push_motions(sim, kin, 0.0, rec)  # sampled by a listener every tick
    trace = rec.matrix()
    poses = sim.world.object_poses()
    cubes = np.concatenate([poses["red"], poses["blue"]])
    log = recorder.commands
    assert sum(c.steps for c in log) == round(trace[-1, 0] / sim.params.time_step_s)
    sim.reset(READY_Q_RAD, start)
    n = bare.replay_bare(sim, log)  # no sampling at all
    assert n * sim.params.time_step_s == pytest.approx(trace[-1, 0])
    end = sim.driver.state()
    np.testing.assert_array_equal(
        np.r_[end.t_s, end.q_rad, end.dq_rad_s, end.T_base_tcp, end.gripper_width_m], trace[-1]
    )
    poses = sim.world.object_poses()
    np.testing.assert_array_equal(np.concatenate([poses["red"], poses["blue"]]), cubes)
