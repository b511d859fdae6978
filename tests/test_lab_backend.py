"""The ``lab`` backend (franky -> franky-sim/MuJoCo in helper processes) and the ``fr3`` backend's
construction and failure modes. No timing is asserted (the lab's speed depends on CPU load);
waits are bounded polls."""

from __future__ import annotations

import dataclasses
import io
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from collections.abc import Iterator

import numpy as np
import pytest
from lab_clock import lockstep

from s2r_cli.backends.base import RobotState
from s2r_cli.backends.franky.config import FrankyDriverConfig
from s2r_cli.backends.franky.driver import FrankyDriver
from s2r_cli.backends.franky.fr3 import FR3Backend, HumanOperator, OpenCVCamera, fit_frame
from s2r_cli.backends.lab.backend import LabBackend, draw_placement_error
from s2r_cli.backends.lab.render import LabRenderOptions, render_xml
from s2r_cli.backends.lab.scene import CAMERA_NAME, add_lab_scene, camera_xyaxes, joint_name
from s2r_cli.backends.lab.server import LabServer, LabServerOptions, loopback_candidates
from s2r_cli.config import Config
from s2r_cli.errors import BackendError
from s2r_cli.geometry.pose import quat_angle

READY_TCP_XYZ = np.array([0.3069, 0.0, 0.4869])
CUBE_Z = 0.025
#: the lab under test renders a non-square image, to check the configured size is honoured
CAM_W, CAM_H = 200, 150


class Recorder:
    def __init__(self) -> None:
        self.states: list[RobotState] = []

    def on_state(self, state: RobotState) -> None:
        self.states.append(state)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its parent) counts as gone
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _wait_gone(pids: tuple[int, ...], timeout_s: float = 15.0) -> list[int]:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        left = [p for p in pids if _alive(p)]
        if not left:
            return []
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _unused_loopback() -> str:
    """A 127.0.0.x address nobody listens on at the robot port."""
    for i in range(250, 100, -1):
        host = f"127.0.0.{i}"
        with socket.socket() as s:
            s.settimeout(0.5)
            if s.connect_ex((host, 1337)) != 0:
                return host
    raise RuntimeError("no unused loopback address")  # pragma: no cover


def _settle(driver: FrankyDriver, n: int = 2000) -> RobotState:
    """Read states until the arm is still (bounded number of reads, 1 ms apart on the driver's
    clock: a lockstep lab advances only when asked)."""
    s = driver.state()
    for _ in range(n):
        driver.clock.wait_s(0.001)
        s = driver.state()
        if float(np.abs(s.dq_rad_s).max()) < 1e-3:
            break
    return s


def lab_config() -> Config:
    """The lab on its own clock (none of these tests is about real time)."""
    cfg = lockstep(Config())
    return cfg.model_copy(
        update={"camera": cfg.camera.model_copy(update={"width": CAM_W, "height": CAM_H})}
    )


# ------------------------------------------------------------------------------------------
# fast: scene, placement error, fr3 failure modes
# ------------------------------------------------------------------------------------------


def test_camera_axes_look_at_target() -> None:
    eye, target = (1.25, 0.0, 0.65), (0.45, 0.0, 0.0)
    ax = np.array(camera_xyaxes(eye, target, (0.0, 0.0, 1.0)))
    x, y = ax[:3], ax[3:]
    z = np.cross(x, y)  # MuJoCo cameras look along -z
    forward = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    assert np.allclose([x @ x, y @ y, x @ y], [1, 1, 0], atol=1e-12)
    assert np.allclose(-z, forward, atol=1e-12)
    assert y[2] > 0  # image up is world up-ish
    with pytest.raises(ValueError, match="parallel"):
        camera_xyaxes((0, 0, 1), (0, 0, 0), (0, 0, 1))


def test_lab_scene_compiles_with_cubes_table_camera() -> None:
    import mujoco
    from franky_sim.mujoco_simulator import MujocoSimulator

    cfg = lab_config()
    sim = MujocoSimulator()
    sim.init()
    sim.add_robot(initial_q=cfg.robot.ready_q_rad)
    add_lab_scene(sim.scene, sim.worldbody, cfg.scene, cfg.camera)
    model = mujoco.MjModel.from_xml_string(ET.tostring(sim.scene, encoding="unicode"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for cube in cfg.scene.cubes:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint_name(cube.name))
        assert model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_FREE
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, cube.name)
        assert data.xpos[bid][2] == pytest.approx(CUBE_Z)
        assert model.body_mass[bid] == pytest.approx(cfg.lab.physics.cube_mass_kg)
    table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table")
    assert data.geom_xpos[table][2] + model.geom_size[table][2] == pytest.approx(0.0)  # top at z=0
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    assert np.allclose(data.cam_xpos[cam], cfg.camera.eye_m)
    assert model.cam_fovy[cam] == pytest.approx(cfg.camera.fov_deg)
    # render quality edits keep the scene valid
    xml = render_xml(ET.tostring(sim.scene, encoding="unicode"), LabRenderOptions(shadows=False))
    assert ET.fromstring(xml).find("visual/quality").get("shadowsize") == "0"  # type: ignore[union-attr]


def test_placement_error_is_seeded_and_bounded() -> None:
    a = [draw_placement_error(np.random.default_rng(3), 0.012, 0.034) for _ in range(3)]
    b = [draw_placement_error(np.random.default_rng(3), 0.012, 0.034) for _ in range(3)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    rng = np.random.default_rng(0)
    errs = np.array([draw_placement_error(rng, 0.012, 0.034) for _ in range(2000)])
    r = np.linalg.norm(errs, axis=1)
    assert r.max() <= 0.034
    assert 0.010 < float(np.std(errs[:, 0])) < 0.013  # truncation shrinks the spread a little
    assert np.all(draw_placement_error(rng, 0.0, 0.034) == 0.0)
    # a tiny bound still yields a bounded error (scaled fallback)
    assert np.linalg.norm(draw_placement_error(rng, 1.0, 1e-4)) <= 1e-4 + 1e-12


def test_loopback_candidates() -> None:
    c = loopback_candidates("127.0.0.7")
    assert c[0] == "127.0.0.7" and len(set(c)) == len(c) and "127.0.0.1" in c


@pytest.mark.timeout(60)
def test_fr3_unused_ip_fails_naming_host() -> None:
    host = _unused_loopback()
    with pytest.raises(BackendError, match=host.replace(".", r"\.")) as exc:
        FR3Backend(Config(), host, 0)
    assert "refused" in str(exc.value)
    with pytest.raises(BackendError, match=host.replace(".", r"\.")):
        FrankyDriver(FrankyDriverConfig(host=host, connect_timeout_s=1.0))


@pytest.mark.timeout(60)
def test_driver_unresolvable_host_fails_naming_it() -> None:
    with pytest.raises(BackendError, match="no-such-robot.invalid"):
        FrankyDriver(FrankyDriverConfig(host="no-such-robot.invalid", connect_timeout_s=1.0))


def test_missing_camera_device_names_it() -> None:
    with pytest.raises(BackendError, match="/dev/video97"):
        OpenCVCamera("/dev/video97", 64, 48)
    with pytest.raises(BackendError, match="camera 97"):
        OpenCVCamera("97", 64, 48)
    with pytest.raises(BackendError, match="empty"):
        OpenCVCamera(" ", 64, 48)


def test_fit_frame_crops_to_aspect_then_resizes() -> None:
    img = np.zeros((100, 300, 3), dtype=np.uint8)
    img[:, 100:200] = 255  # the centre third
    out = fit_frame(img, 50, 50)
    assert out.shape == (50, 50, 3)
    assert out.min() == 255  # only the centre square survived the crop


@pytest.mark.timeout(60)
def test_human_operator_prompts() -> None:
    from rich.console import Console

    console = Console(file=io.StringIO(), force_terminal=False)
    op = HumanOperator(Config(), console=console, stream=io.StringIO("n\ny\ny\nn\n"))
    assert op.object_poses() is None
    assert op.place_object("red", np.array([0.5, 0.1, CUBE_Z, 0, 0, 0, 1.0])) is None
    text = console.file.getvalue()  # type: ignore[attr-defined]
    assert "red" in text and "0.500" in text and "0.100" in text
    assert op.label_success("push_left_red", {}) == (True, "operator answered yes")
    assert op.label_success("push_right_blue", {})[0] is False
    with pytest.raises(BackendError, match="no input"):
        op.label_success("push_left_red", {})


# ------------------------------------------------------------------------------------------
# slow: the running lab
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lab() -> Iterator[LabBackend]:
    backend = LabBackend(lab_config())
    try:
        yield backend
    finally:
        pids = backend.pids
        backend.close()
        assert _wait_gone(pids) == [], "lab helper processes left after close()"


@pytest.mark.slow
def test_ready_state(lab: LabBackend) -> None:
    s = lab.driver.state()
    assert np.allclose(s.q_rad, lab.config.robot.ready_q_rad, atol=2e-3)
    assert np.allclose(s.T_base_tcp[:3], READY_TCP_XYZ, atol=1e-3)
    # hand pointing down: TCP z axis = -base z
    down = np.array([1.0, 0.0, 0.0, 0.0])  # 180 deg about x, the ready orientation up to yaw
    assert float(quat_angle(s.T_base_tcp[3:], down)) < 0.02
    assert s.gripper_width_m == pytest.approx(lab.config.robot.gripper_open_width_m, abs=3e-3)
    assert abs(s.t_s - lab.driver.now_s()) < 60.0  # same clock
    assert np.allclose(
        lab.driver.EE_T_tcp, [0, 0, 0, 0, 0, 0, 1], atol=1e-9
    )  # franky-sim EE = hand TCP


@pytest.mark.slow
def test_tcp_matches_kinematics(lab: LabBackend) -> None:
    kinematics = pytest.importorskip("s2r_cli.geometry.kinematics")
    kin = kinematics.FR3Kinematics(lab.config.robot.tcp_offset_m, lab.config.robot.tcp_yaw_rad)
    s = _settle(lab.driver)
    T = np.asarray(kin.fk(s.q_rad))
    assert np.linalg.norm(T[:3] - s.T_base_tcp[:3]) < 1e-4
    assert float(quat_angle(T[3:], s.T_base_tcp[3:])) < 1e-3


@pytest.mark.slow
def test_move_joints_arrives_and_samples_at_100hz(lab: LabBackend) -> None:
    d = lab.driver
    q0 = _settle(d).q_rad
    goal = q0 + np.array([0.15, -0.05, 0.0, 0.08, 0.0, -0.05, 0.1])
    path = q0 + np.linspace(0, 1, 11)[1:, None] * (goal - q0)
    rec = Recorder()
    d.move_joints(path, rec)
    s = _settle(d)
    assert np.abs(s.q_rad - goal).max() < 2e-3
    t = np.array([x.t_s for x in rec.states])
    assert len(t) > 10 and np.all(np.diff(t) > 0)
    assert float(np.median(np.diff(t))) <= 0.01  # >= 100 Hz
    assert float(np.abs(np.array([x.q_rad for x in rec.states]) - q0).max()) > 0.1  # saw motion
    d.move_joints(q0[None], None)
    assert np.abs(_settle(d).q_rad - q0).max() < 2e-3


def _line_deviation(P: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    s = np.clip((P - a) @ ab / (ab @ ab), 0, 1)
    return float(np.linalg.norm(P - (a + s[:, None] * ab), axis=1).max())


class HookLog:
    """on_waypoint calls, each with the number of state samples seen so far."""

    def __init__(self, rec: Recorder) -> None:
        self.rec = rec
        self.calls: list[tuple[int, int]] = []

    def __call__(self, j: int) -> None:
        self.calls.append((j, len(self.rec.states)))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["joint", "cartesian"])
def test_dense_path_is_one_continuous_motion_with_waypoint_hooks(
    lab: LabBackend, kind: str
) -> None:
    from s2r_cli.geometry.kinematics import FR3Kinematics
    from s2r_cli.geometry.pose import interpolate_path

    d = lab.driver
    kin = FR3Kinematics(lab.config.robot.tcp_offset_m, lab.config.robot.tcp_yaw_rad)
    s0 = _settle(d)
    start = s0.T_base_tcp
    goal = start + np.array([0.08, 0.06, -0.1, 0, 0, 0, 0])
    cart = interpolate_path(np.vstack([start, goal]), 0.01)[1:]
    rec = Recorder()
    hooks = HookLog(rec)
    if kind == "joint":
        q_path = kin.ik_path(cart, s0.q_rad)
        d.move_joints(q_path, rec, hooks)
        n = len(q_path)
    else:
        d.move_cartesian(cart, rec, hooks)
        n = len(cart)
    assert [j for j, _ in hooks.calls] == list(range(n))
    assert hooks.calls[0][1] == 0  # waypoint 0's hook runs before the arm moves
    fired_at = np.array([k for _, k in hooks.calls])
    assert fired_at[n // 2] < 0.8 * len(rec.states)  # hooks follow the motion, not all at the end
    P = np.array([x.T_base_tcp[:3] for x in rec.states])
    # within the 1 cm interpolation step of the paper (5.2 mm seen once on a loaded machine:
    # the lab's loop then runs slower than real time and blends waypoints more widely)
    assert _line_deviation(P, start[:3], goal[:3]) < 0.01
    # continuous: the TCP never comes to rest between the first and the last centimetre
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.diff([x.t_s for x in rec.states])
    along = (P[1:] - start[:3]) @ (goal[:3] - start[:3]) / np.linalg.norm(goal[:3] - start[:3]) ** 2
    inner = (along > 0.15) & (along < 0.85)
    assert inner.any() and float(speed[inner].min()) > 0.01
    end = _settle(d).T_base_tcp
    assert np.linalg.norm(end[:3] - goal[:3]) < 1e-3
    d.move_joints(s0.q_rad[None])


@pytest.mark.slow
def test_unblended_waypoints_still_arrive(lab: LabBackend) -> None:
    d = lab.driver
    s0 = _settle(d)
    plain = d.config
    d.config = dataclasses.replace(plain, blend=False)
    try:
        d.move_joints(s0.q_rad + np.linspace(0, 1, 4)[1:, None] * np.array([0.1, 0, 0, 0, 0, 0, 0]))
    finally:
        d.config = plain
    assert abs(_settle(d).q_rad[0] - (s0.q_rad[0] + 0.1)) < 2e-3
    d.move_joints(s0.q_rad[None])


@pytest.mark.slow
def test_move_cartesian_end_error_below_1mm(lab: LabBackend) -> None:
    d = lab.driver
    start = _settle(d).T_base_tcp
    path = np.array(
        [start + np.array([0.01 * i, 0.005 * i, -0.01 * i, 0, 0, 0, 0]) for i in range(1, 4)]
    )
    rec = Recorder()
    d.move_cartesian(path, rec)
    end = _settle(d).T_base_tcp
    assert np.linalg.norm(end[:3] - path[-1, :3]) < 1e-3
    assert float(quat_angle(end[3:], path[-1, 3:])) < 5e-3
    d.move_cartesian(start[None], None)
    assert np.linalg.norm(_settle(d).T_base_tcp[:3] - start[:3]) < 1e-3


@pytest.mark.slow
def test_gripper_close_open(lab: LabBackend) -> None:
    d = lab.driver
    rec = Recorder()
    d.set_gripper(True, rec)
    assert d.state().gripper_width_m < 0.005
    assert len(rec.states) > 2 and rec.states[0].gripper_width_m > rec.states[-1].gripper_width_m
    d.set_gripper(False, None)
    assert d.state().gripper_width_m > 0.075


@pytest.mark.slow
def test_teleport_cube_and_read_back(lab: LabBackend) -> None:
    T = np.array([0.55, -0.2, CUBE_Z, 0.0, 0.0, 0.0, 1.0])
    placed = lab.world.teleport("blue", T)
    assert np.allclose(placed, T, atol=1e-9)
    poses = lab.world.object_poses()
    assert np.linalg.norm(poses["blue"][:3] - T[:3]) < 1e-3
    assert set(poses) == set(lab.world.object_names) == {"red", "blue"}
    with pytest.raises(BackendError, match="green"):
        lab.world.place_object("green", T)


@pytest.mark.slow
def test_operator_placement_error_recorded(lab: LabBackend) -> None:
    lab.world.reseed(11)
    want = np.array([0.5, 0.15, 0.03, 0.0, 0.0, 0.0, 1.0])
    placed = lab.world.place_object("blue", want)
    p = lab.world.placements[-1]
    assert np.array_equal(p.placed, placed)
    assert placed[2] == pytest.approx(CUBE_Z)  # put down on the table
    assert 0.0 < p.error_m <= lab.config.lab.placement_error_max_m + 1e-6
    lab.world.reseed(11)
    again = lab.world.place_object("blue", want)
    assert np.allclose(again, placed, atol=1e-9)


@pytest.mark.slow
def test_render_frame_of_configured_size(lab: LabBackend) -> None:
    lab.world.teleport("red", np.array([0.45, -0.1, CUBE_Z, 0, 0, 0, 1.0]))
    img = lab.camera.frame()
    assert img.shape == (CAM_H, CAM_W, 3) and img.dtype == np.uint8
    assert img.mean() > 20 and img.std() > 10  # not black, not flat
    r, g, b = (img[..., i].astype(int) for i in range(3))
    assert int(((r > 120) & (g < 70) & (b < 70)).sum()) > 20  # the red cube is visible
    # capture freezes the scene now; the image comes later and shows that instant
    render = lab.camera.capture()
    lab.world.teleport("red", np.array([0.45, 0.25, CUBE_Z, 0, 0, 0, 1.0]))
    later = render()
    assert later.shape == (CAM_H, CAM_W, 3)
    assert np.abs(later.astype(int) - img.astype(int)).mean() < 1.0  # still the old scene
    moved = lab.camera.frame_async().result(timeout=60)
    assert np.abs(moved.astype(int) - img.astype(int)).mean() > 0.1  # the cube moved


@pytest.mark.slow
def test_push_moves_cube_and_labels_success(lab: LabBackend) -> None:
    d, w = lab.driver, lab.world
    w.teleport("blue", np.array([0.35, -0.3, CUBE_Z, 0, 0, 0, 1.0]))
    w.teleport("red", np.array([0.5, 0.0, CUBE_Z, 0, 0, 0, 1.0]))
    initial = w.object_poses()
    quat = _settle(d).T_base_tcp[3:]
    d.set_gripper(True)
    z_push = 0.025
    waypoints = [
        (0.5, -0.09, 0.15),
        (0.5, -0.09, z_push),
        (0.5, 0.09, z_push),
        (0.5, 0.09, 0.15),
    ]
    d.move_cartesian(np.array([[*p, *quat] for p in waypoints]), None)
    d.set_gripper(False)
    final = w.object_poses()
    moved = final["red"][:3] - initial["red"][:3]
    assert moved[1] > 0.05, f"red cube moved {moved}"
    ok, reason = w.label_success("push_left_red", initial)
    assert ok, reason
    ok, reason = w.label_success("push_right_red", initial)
    assert not ok and "red" in reason
    stats = w.stats()
    assert stats.sim_time_s > 0 and stats.wall_time_s > 0


@pytest.mark.slow
def test_server_refuses_when_no_address_is_free(lab: LabBackend) -> None:
    cfg = lab.config
    with pytest.raises(BackendError, match="failed to start"):
        LabServer(
            cfg.scene,
            cfg.camera,
            cfg.robot.ready_q_rad,
            options=LabServerOptions(hosts=(lab.host,)),
        )


@pytest.mark.slow
def test_no_process_left_after_exception() -> None:
    pids: tuple[int, ...] = ()
    with pytest.raises(RuntimeError, match="boom"), LabBackend(lab_config()) as backend:
        pids = backend.pids
        assert len(pids) == 2 and all(_alive(p) for p in pids)
        raise RuntimeError("boom")
    assert _wait_gone(pids) == []


_PARENT_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys, time
    from s2r_cli.backends.lab.backend import LabBackend
    from s2r_cli.config import Config
    lab = LabBackend(Config())
    print(" ".join(map(str, lab.pids)), flush=True)
    mode = sys.argv[1]
    if mode == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    try:
        with lab:
            lab.driver.move_joints(lab.driver.state().q_rad[None])
            print("waiting", flush=True)
            time.sleep(120)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        raise SystemExit(130)
    """
)


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("mode", ["kill", "sigint"])
def test_children_die_with_parent(mode: str, tmp_path: object) -> None:
    """Parent crash (SIGKILL: the children's watchdog) and Ctrl-C (SIGINT to the parent only)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", _PARENT_SCRIPT, mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        pids = tuple(int(p) for p in line.split())
        assert len(pids) == 2, (
            f"no pids from parent: {line!r} {proc.stderr.read() if proc.stderr else ''}"
        )
        if mode == "sigint":
            assert proc.stdout.readline().strip() == "waiting"
            proc.send_signal(signal.SIGINT)
            assert proc.wait(60) == 130
        else:
            proc.wait(60)
        assert _wait_gone(pids) == []
    finally:
        if proc.poll() is None:
            proc.kill()
