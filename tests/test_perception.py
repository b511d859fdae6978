"""Perception: the table-plane model against both renderers' cameras, the robust fit, and cube
poses detected on frames drawn by the real renderers (PyBullet for sim, MuJoCo for the lab)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator

import numpy as np
import pytest

from s2r_cli.backends.lab.scene import CAMERA_NAME, add_lab_scene
from s2r_cli.backends.lab.still import LabStill
from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.params import sim_params_from_config
from s2r_cli.config import Config, PerceptionConfig, load_config
from s2r_cli.errors import PerceptionError
from s2r_cli.geometry.arrays import F64
from s2r_cli.perception import (
    CubeSighting,
    TablePlane,
    configured_table_plane,
    feature_height_m,
    perceive,
    perceive_scene,
    table_plane_of,
    wrap_quarter_turn,
)
from s2r_cli.perception.pinhole import pinhole_of
from s2r_cli.tasks import ALL_TASKS, sample_scene

CFG = Config()
SIZE = CFG.scene.cube_size_m


def yaw_of(T: F64) -> float:
    return 2.0 * math.atan2(float(T[5]), float(T[6]))


def with_yaw(T: F64, yaw: float) -> F64:
    out = np.array(T, dtype=np.float64)
    out[3:] = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    return out


def scenes(n: int, seed: int) -> list[dict[str, F64]]:
    """Task scenes from the sampler, each cube at a random yaw."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        poses = sample_scene(ALL_TASKS[i % len(ALL_TASKS)], rng, CFG.tasks, CFG.scene)
        out.append({k: with_yaw(T, rng.uniform(-math.pi, math.pi)) for k, T in poses.items()})
    return out


@pytest.fixture(scope="module")
def sim() -> Iterator[SimBackend]:
    with SimBackend(sim_params_from_config(CFG)) as backend:
        yield backend


@pytest.fixture(scope="module")
def lab() -> Iterator[LabStill]:
    with LabStill(CFG) as still:
        yield still


def sim_frame(sim: SimBackend, poses: dict[str, F64]) -> np.ndarray:
    sim.reset(object_poses=poses)
    return sim.camera.frame()


def lab_frame(lab: LabStill, poses: dict[str, F64]) -> np.ndarray:
    return lab.frame(CFG.robot.ready_q_rad, CFG.robot.gripper_open_width_m, poses)


# ------------------------------------------------------------------------------------------
# the table plane


def test_from_camera_matches_pybullet_projection_and_round_trips(sim: SimBackend) -> None:
    rng = np.random.default_rng(0)
    for z in (0.0, SIZE / 2, SIZE):
        xy = np.c_[rng.uniform(0.2, 0.8, 50), rng.uniform(-0.3, 0.3, 50)]
        uv = sim.camera.project(np.c_[xy, np.full(50, z)])
        plane = TablePlane.from_camera(CFG.camera, z)
        assert np.abs(plane.to_pixel(xy) - uv).max() < 1e-3  # PyBullet's float32 matrices
        assert np.abs(plane.to_table(plane.to_pixel(xy)) - xy).max() < 1e-9


def test_from_camera_matches_mujoco_camera() -> None:
    """The pinhole of the lab: MuJoCo's camera pose and fovy, projected by hand."""
    import mujoco
    from franky_sim.mujoco_simulator import MujocoSimulator

    s = MujocoSimulator()
    s.init()
    s.add_robot(initial_q=CFG.robot.ready_q_rad)
    add_lab_scene(s.scene, s.worldbody, CFG.scene, CFG.camera)
    model = mujoco.MjModel.from_xml_string(ET.tostring(s.scene, encoding="unicode"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    eye, R = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)  # columns: x, y, -forward
    f_px = CFG.camera.height / 2 / math.tan(math.radians(model.cam_fovy[cam]) / 2)
    xy = np.array([[0.45, 0.0], [0.6, -0.2], [0.35, 0.25]])
    pts = np.c_[xy, np.full(3, SIZE)] - eye
    local = pts @ R  # camera frame coordinates
    u = CFG.camera.width / 2 + f_px * local[:, 0] / -local[:, 2]
    v = CFG.camera.height / 2 - f_px * local[:, 1] / -local[:, 2]
    plane = TablePlane.from_camera(CFG.camera, SIZE)
    assert np.abs(plane.to_pixel(xy) - np.c_[u, v]).max() < 1e-6


def test_pinhole_behind_a_plane_is_the_configured_camera(sim: SimBackend) -> None:
    """Focal length, eye and projection of points off the plane, from the homography alone."""
    f_px = CFG.camera.height / 2 / math.tan(math.radians(CFG.camera.fov_deg) / 2)
    for z in (0.0, SIZE / 2):
        cam = pinhole_of(TablePlane.from_camera(CFG.camera, z))
        assert cam.f_px == pytest.approx(f_px, rel=1e-9)
        assert np.allclose(cam.eye_m, CFG.camera.eye_m, atol=1e-9)
        pts = np.random.default_rng(0).uniform((0.3, -0.3, 0.0), (0.7, 0.3, 0.2), (20, 3))
        assert np.abs(cam.project(pts) - sim.camera.project(pts)).max() < 1e-3
    with pytest.raises(PerceptionError, match="no pinhole camera with square pixels"):
        pinhole_of(TablePlane(np.diag([1.0, 3.0, 1.0]), SIZE, 256, 256))


@pytest.mark.parametrize("seed", range(5))
def test_fit_recovers_a_homography_despite_outliers(seed: int) -> None:
    rng = np.random.default_rng(seed)
    truth = TablePlane.from_camera(CFG.camera, SIZE)
    xy = np.c_[rng.uniform(0.3, 0.7, 30), rng.uniform(-0.25, 0.25, 30)]
    uv = truth.to_pixel(xy) + rng.normal(0, 0.05, (30, 2))  # sub-pixel detection noise
    bad = rng.choice(30, 6, replace=False)
    uv[bad] += rng.uniform(8, 20, (6, 2)) * rng.choice([-1, 1], (6, 2))  # 20 % outliers
    plane, residuals_m, inliers = TablePlane.fit(uv, xy, SIZE, CFG.camera.width, 256)
    assert not inliers[bad].any() and inliers.sum() >= 22
    probe = np.c_[rng.uniform(0.3, 0.7, 100), rng.uniform(-0.25, 0.25, 100)]
    err = np.linalg.norm(plane.to_table(truth.to_pixel(probe)) - probe, axis=1)
    assert err.max() < 0.001  # 1 mm over the workspace
    assert residuals_m[bad].min() > 0.01 and np.median(residuals_m[inliers]) < 0.001


def test_fit_refuses_too_few_or_mismatched_points() -> None:
    with pytest.raises(PerceptionError, match=r"^table plane fit: 3 points, expected at least 4$"):
        TablePlane.fit(np.zeros((3, 2)), np.zeros((3, 2)), SIZE, 256, 256)
    with pytest.raises(PerceptionError, match="5 pixels but 4 table positions"):
        TablePlane.fit(np.zeros((5, 2)), np.zeros((4, 2)), SIZE, 256, 256)
    with pytest.raises(PerceptionError, match=r"expected an \(N, 2\) array, got shape \(4, 3\)"):
        TablePlane.fit(np.zeros((4, 3)), np.zeros((4, 2)), SIZE, 256, 256)


def test_plane_survives_a_config_overlay(tmp_path) -> None:
    plane = TablePlane.from_camera(CFG.camera, SIZE)
    import yaml

    overlay = tmp_path / "camera.yaml"
    overlay.write_text(yaml.safe_dump({"perception": {"table_plane": plane.to_yaml_dict()}}))
    cfg = load_config(overlay)
    back = table_plane_of(cfg)
    assert back is not None and back.z_m == SIZE and (back.width, back.height) == (256, 256)
    assert np.allclose(back.H_px_to_table, plane.H_px_to_table, rtol=1e-12, atol=1e-15)
    assert TablePlane.from_dict(plane.to_yaml_dict()) == plane  # floats survive YAML exactly
    assert TablePlane.from_dict(back.to_yaml_dict()) == back != configured_table_plane(CFG, "sim")
    assert table_plane_of(CFG) is None
    with pytest.raises(PerceptionError, match="missing z_m"):
        TablePlane.from_dict({"H_px_to_table": np.eye(3).tolist(), "width": 2, "height": 2})


# ------------------------------------------------------------------------------------------
# cubes in rendered frames


def check_sightings(out: dict[str, CubeSighting], poses: dict[str, F64]) -> None:
    for name, T in poses.items():
        s = out[name]
        assert s.xy_m is not None and s.uv_px is not None and s.yaw_rad is not None, s.reason
        assert all(math.isfinite(v) for v in (*s.xy_m, *s.uv_px, s.yaw_rad, s.visible_fraction))
        assert np.linalg.norm(np.subtract(s.xy_m, T[:2])) < 0.004, (name, s, T)
        assert abs(float(wrap_quarter_turn(s.yaw_rad - yaw_of(T)))) < math.radians(6), (name, s)
        assert -math.pi / 4 < s.yaw_rad <= math.pi / 4
        assert s.visible_fraction > 0.85 and s.reason is None


def test_cubes_in_sim_frames_match_the_ground_truth(sim: SimBackend) -> None:
    plane = configured_table_plane(CFG, "sim")
    for poses in scenes(6, seed=1):
        check_sightings(
            perceive(sim_frame(sim, poses), plane, CFG.scene.cubes, CFG.perception), poses
        )


def test_the_top_face_feature_maps_at_the_cube_top_height(sim: SimBackend) -> None:
    pc = CFG.perception.model_copy(update={"feature": "top_face"})
    cfg = CFG.model_copy(update={"perception": pc})
    assert feature_height_m(cfg) == SIZE and feature_height_m(CFG) == SIZE / 2
    plane = configured_table_plane(cfg, "sim")
    assert plane.z_m == SIZE
    for poses in scenes(3, seed=3):
        check_sightings(perceive_scene(sim_frame(sim, poses), plane, cfg), poses)


def test_cubes_in_lab_frames_match_the_ground_truth(lab: LabStill) -> None:
    plane = configured_table_plane(CFG, "lab")
    for poses in scenes(6, seed=2):
        check_sightings(
            perceive(lab_frame(lab, poses), plane, CFG.scene.cubes, CFG.perception), poses
        )


def test_a_cube_outside_the_frame_or_mostly_cut_off_is_missing(
    sim: SimBackend, lab: LabStill
) -> None:
    """Outside the image: not found. Cut by the image's edge to a third: below the threshold."""
    for backend, render in (("sim", sim_frame), ("lab", lab_frame)):
        plane = configured_table_plane(CFG, backend)
        edge_xy = plane.to_table(np.array([[0.0, 150.0]]))[0]  # on the left edge of the image
        left = np.array([0.0, -1.0])  # image left is -y at the image's centre
        poses = {
            "red": np.array([0.45, 2.5, SIZE / 2, 0, 0, 0, 1.0]),  # far to the right, outside
            "blue": np.array([*(edge_xy + left * SIZE * 0.2), SIZE / 2, 0, 0, 0, 1.0]),
        }
        frame = render(sim if backend == "sim" else lab, poses)  # type: ignore[arg-type]
        out = perceive(frame, plane, CFG.scene.cubes, CFG.perception)
        assert out["red"].xy_m is None and out["red"].reason == "not found (0 px of its colour)"
        blue = out["blue"]
        assert blue.xy_m is None and blue.yaw_rad is None and blue.uv_px is None
        assert 0.0 < blue.visible_fraction < CFG.perception.min_visible_fraction
        assert (
            blue.reason is not None and "below perception.min_visible_fraction=0.5" in blue.reason
        )
        assert blue.T_base_object(SIZE / 2) is None
        # with the threshold lowered, the same sliver is reported (a guess is asked for)
        low = PerceptionConfig(min_visible_fraction=0.05)
        assert perceive(frame, plane, CFG.scene.cubes, low)["blue"].xy_m is not None


def test_a_cube_behind_the_hand_is_missing(sim: SimBackend, lab: LabStill) -> None:
    """The hand lowered 11 cm in front of the red cube (on the camera's side) hides it."""
    from s2r_cli.geometry.kinematics import READY_Q_RAD, FR3Kinematics

    kin = FR3Kinematics()
    goal = kin.fk(READY_Q_RAD)
    goal[:3] = (0.56, 0.0, 0.03)
    q = kin.ik(goal, np.array(READY_Q_RAD))
    poses = {
        "red": np.array([0.45, 0.0, SIZE / 2, 0, 0, 0, 1.0]),
        "blue": np.array([0.5, 0.2, SIZE / 2, 0, 0, 0, 1.0]),
    }
    sim.reset(q, poses)
    frames = {"sim": sim.camera.frame(), "lab": lab.frame(q, 0.08, poses)}
    for backend, frame in frames.items():
        out = perceive(frame, configured_table_plane(CFG, backend), CFG.scene.cubes, CFG.perception)
        red = out["red"]
        assert red.xy_m is None and red.reason is not None, (backend, red)
        assert red.visible_fraction < CFG.perception.min_visible_fraction
        assert out["blue"].xy_m is not None, (backend, out["blue"])


@pytest.mark.parametrize("tcp_m", [(0.5, 0.0, 0.06), (0.5, 0.03, 0.05)])
def test_a_partly_hidden_cube_is_placed_by_its_silhouette(
    sim: SimBackend, lab: LabStill, tcp_m: tuple[float, float, float]
) -> None:
    """The hand hides a quarter to a half of the red cube: the silhouette fitted to what is left
    finds it within 4 mm, where the centroid of what is left is off by over 8 mm."""
    from s2r_cli.geometry.kinematics import READY_Q_RAD, FR3Kinematics

    kin = FR3Kinematics()
    goal = kin.fk(READY_Q_RAD)
    goal[:3] = tcp_m
    q = kin.ik(goal, np.array(READY_Q_RAD))
    poses = {
        "red": np.array([0.45, 0.0, SIZE / 2, 0, 0, 0, 1.0]),
        "blue": np.array([0.5, 0.2, SIZE / 2, 0, 0, 0, 1.0]),
    }
    sim.reset(q, poses)
    frames = {"sim": sim.camera.frame(), "lab": lab.frame(q, 0.08, poses)}
    centroid_only = PerceptionConfig(occlusion_fit_below=0.0)
    for backend, frame in frames.items():
        plane = configured_table_plane(CFG, backend)
        fitted = perceive(frame, plane, CFG.scene.cubes, CFG.perception)["red"]
        plain = perceive(frame, plane, CFG.scene.cubes, centroid_only)["red"]
        assert fitted.xy_m is not None and plain.xy_m is not None, (backend, fitted)
        assert 0.5 <= fitted.visible_fraction < 0.85, (backend, fitted)
        assert np.linalg.norm(np.subtract(fitted.xy_m, poses["red"][:2])) < 0.004, backend
        assert np.linalg.norm(np.subtract(plain.xy_m, poses["red"][:2])) > 0.008, backend
        assert fitted.uv_px == plain.uv_px  # uv_px stays the blob's centroid


def test_bad_frames_are_one_line_errors() -> None:
    plane = configured_table_plane(CFG)
    cubes, pc = CFG.scene.cubes, CFG.perception
    cases = [
        (np.zeros((256, 256, 3), np.float32), "camera frame: expected dtype uint8, got float32"),
        (np.zeros((256, 256, 4), np.uint8), r"expected shape \(H, W, 3\) RGB, got \(256, 256, 4\)"),
        (np.zeros((96, 128, 3), np.uint8), "128x96 px, but the table-plane model is for 256x256"),
        ([[0, 0, 0]], "camera frame: expected a numpy array, got list"),
    ]
    for frame, message in cases:
        with pytest.raises(PerceptionError, match=message) as exc:
            perceive(frame, plane, cubes, pc)  # type: ignore[arg-type]
        assert "\n" not in str(exc.value)
    empty = perceive(np.zeros((256, 256, 3), np.uint8), plane, cubes, pc)
    assert all(s.xy_m is None and s.visible_fraction == 0.0 for s in empty.values())


def test_sighting_pose_and_yaw_wrap() -> None:
    s = CubeSighting("red", (0.5, 0.1), -0.3, 1.0, (10.0, 20.0))
    T = s.T_base_object(0.025)
    assert T is not None and T[6] >= 0 and np.allclose(T[:3], (0.5, 0.1, 0.025))
    assert yaw_of(T) == pytest.approx(-0.3)
    yaws = np.linspace(-7, 7, 1001)
    w = wrap_quarter_turn(yaws)
    assert np.all((w > -math.pi / 4 - 1e-12) & (w <= math.pi / 4 + 1e-12))
    assert np.allclose(np.cos(4 * w), np.cos(4 * yaws)) and np.allclose(
        np.sin(4 * w), np.sin(4 * yaws)
    )
    assert float(wrap_quarter_turn(-math.pi / 4)) == pytest.approx(math.pi / 4)
