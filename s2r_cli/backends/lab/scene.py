"""The lab's MuJoCo scene additions: table, free cubes and the fixed camera (MJCF elements).

franky-sim builds the robot part of the MJCF scene; :func:`add_lab_scene` appends what the lab
cell holds, before the simulation is started. Frames follow the project convention: the world
origin is the robot base and the table top is ``z = 0`` (the base stands on the table, as in the
PyBullet ``sim`` world), so a cube resting on the table has its centre at ``z = size / 2``.

Only geometry and appearance live here; no MuJoCo import, so both the server and the renderer
process (and tests) can build the same scene text.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from s2r_cli.config import CameraConfig, LabPhysicsConfig, SceneConfig

Vec3 = tuple[float, float, float]

#: MJCF name of the lab camera.
CAMERA_NAME = "lab_camera"


@dataclass(frozen=True)
class LabSceneExtras:
    """Scene parameters the shared config does not carry (lab only).

    ``table_height_m``: table top above the floor (the floor plane is moved down to it).
    ``cube_park_xy_m``: where the cubes rest at start, in ``scene.cubes`` order (the lab's
    operator places them for each episode). ``cube_*``: MuJoCo contact details of the cubes.
    """

    table_height_m: float = 0.75
    cube_park_xy_m: tuple[tuple[float, float], ...] = ((0.45, -0.15), (0.45, 0.15))
    cube_condim: int = 4
    table_rgba: tuple[float, float, float, float] = (0.62, 0.52, 0.40, 1.0)


def joint_name(cube: str) -> str:
    """Name of a cube's free joint."""
    return f"{cube}_freejoint"


def camera_xyaxes(eye: Vec3, target: Vec3, up: Vec3) -> tuple[float, ...]:
    """MuJoCo ``xyaxes`` of a camera at ``eye`` looking at ``target`` (it looks along its -z)."""
    e = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - e
    f /= np.linalg.norm(f)
    x = np.cross(f, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError(f"camera up {up} is parallel to the viewing direction {tuple(f)}")
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return (*x.tolist(), *y.tolist())


def _fmt(values: object) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)  # type: ignore[attr-defined]


def add_lab_scene(
    scene: ET.Element,
    worldbody: ET.Element,
    scene_cfg: SceneConfig,
    camera_cfg: CameraConfig,
    extras: LabSceneExtras = LabSceneExtras(),
    physics: LabPhysicsConfig = LabPhysicsConfig(),
) -> None:
    """Append the table, the cubes and the camera to a franky-sim MJCF scene (before start);
    their contact physics is ``physics`` (the config's ``lab.physics``)."""
    if len(extras.cube_park_xy_m) < len(scene_cfg.cubes):
        raise ValueError(
            f"cube_park_xy_m has {len(extras.cube_park_xy_m)} entries for "
            f"{len(scene_cfg.cubes)} cubes"
        )
    # The floor plane franky-sim puts at z = 0 would coincide with the table top: lower it.
    for geom in worldbody.findall("geom"):
        if geom.get("name") == "ground":
            geom.set("pos", f"0 0 {-extras.table_height_m:.9g}")

    (x0, x1), (y0, y1) = scene_cfg.table_x_m, scene_cfg.table_y_m
    h = extras.table_height_m
    ET.SubElement(
        worldbody,
        "geom",
        name="table",
        type="box",
        pos=_fmt(((x0 + x1) / 2, (y0 + y1) / 2, -h / 2)),
        size=_fmt(((x1 - x0) / 2, (y1 - y0) / 2, h / 2)),
        rgba=_fmt(extras.table_rgba),
        friction=_fmt(physics.table_friction),
    )

    half = scene_cfg.cube_size_m / 2
    for cube, (px, py) in zip(scene_cfg.cubes, extras.cube_park_xy_m, strict=False):
        body = ET.SubElement(worldbody, "body", name=cube.name, pos=_fmt((px, py, half)))
        ET.SubElement(body, "freejoint", name=joint_name(cube.name))
        ET.SubElement(
            body,
            "geom",
            name=f"{cube.name}_geom",
            type="box",
            size=_fmt((half, half, half)),
            mass=f"{physics.cube_mass_kg:.9g}",
            rgba=_fmt(cube.rgba),
            friction=_fmt(physics.cube_friction),
            condim=str(extras.cube_condim),
        )

    ET.SubElement(
        worldbody,
        "camera",
        name=CAMERA_NAME,
        pos=_fmt(camera_cfg.eye_m),
        xyaxes=_fmt(camera_xyaxes(camera_cfg.eye_m, camera_cfg.target_m, camera_cfg.up)),
        fovy=f"{camera_cfg.fov_deg:.9g}",  # MuJoCo: degrees whatever the compiler angle unit
    )
    # The offscreen framebuffer must hold the requested image (MuJoCo's default is 640x480).
    visual = scene.find("visual")
    if visual is None:
        visual = ET.SubElement(scene, "visual")
    glob = visual.find("global")
    if glob is None:
        glob = ET.SubElement(visual, "global")
    glob.set("offwidth", str(max(640, camera_cfg.width)))
    glob.set("offheight", str(max(480, camera_cfg.height)))


def quat_xyzw_from_wxyz(q: np.ndarray) -> np.ndarray:
    """MuJoCo (w, x, y, z) -> project (x, y, z, w)."""
    return np.array([q[1], q[2], q[3], q[0]], dtype=np.float64)


def quat_wxyz_from_xyzw(q: np.ndarray) -> np.ndarray:
    """Project (x, y, z, w) -> MuJoCo (w, x, y, z)."""
    return np.array([q[3], q[0], q[1], q[2]], dtype=np.float64)
