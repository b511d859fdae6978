"""Domain randomization of sim experts: ``s2r generate-experts --randomize physics,visual``.

Each episode draws its own values from the ``randomize`` ranges, from a random stream of its
own (the set's seed and the episode id: the same values whatever the worker or shard, and the
scenes of an unrandomized set unchanged), applies them to the PyBullet world before its
attempts, and records them in its file (``extra.randomization``) and in the manifest.

* ``physics``: the cube's mass, the cube's and the table's sliding friction;
* ``visual``: the light's direction and intensity, the table's and the cubes' colours, the
  camera's eye and target, and Gaussian pixel noise on every frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from s2r_cli.backends.sim.backend import SimBackend
from s2r_cli.backends.sim.quiet_pybullet import p
from s2r_cli.backends.sim.scene import SimSceneParams, apply_physics
from s2r_cli.config import Config
from s2r_cli.config.randomize import RandomizeConfig
from s2r_cli.errors import RequestError, choices

#: the values of ``--randomize``
RANDOMIZE_KINDS: tuple[str, ...] = ("physics", "visual")
#: where TinyRenderer's light comes from before the jitter (base frame; mostly overhead)
BASE_LIGHT_DIRECTION = (0.4, 0.2, 1.0)
#: TinyRenderer's ambient and diffuse light coefficients, scaled by the drawn intensity
BASE_AMBIENT, BASE_DIFFUSE = 0.6, 0.35
#: the streams of an episode's draws and of its frames' noise (besides the seed and the id)
_DRAW_STREAM, _NOISE_STREAM = 0x52414E44, 0x4E4F4953


def parse_randomize(spec: str | None) -> tuple[str, ...]:
    """``"physics,visual"`` -> ``("physics", "visual")``; ``None``/``""``: nothing."""
    kinds = tuple(dict.fromkeys(k.strip() for k in (spec or "").split(",") if k.strip()))
    bad = [k for k in kinds if k not in RANDOMIZE_KINDS]
    if bad:
        raise RequestError(f"{{randomize}} {bad[0]!r}: expected {choices(RANDOMIZE_KINDS)}")
    return kinds


@dataclass(frozen=True)
class Randomization:
    """One episode's drawn values (``None``: that kind not randomized)."""

    physics: dict[str, float] | None = None
    visual: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {"physics": self.physics, "visual": self.visual}


def episode_rng(seed: int, episode_id: int, stream: int, *more: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(episode_id), stream, *more])


def draw_randomization(
    kinds: tuple[str, ...], cfg: RandomizeConfig, config: Config, seed: int, episode_id: int
) -> Randomization:
    """The values of episode ``episode_id`` of a set seeded ``seed`` (see the module doc)."""
    if not kinds:
        return Randomization()
    rng = episode_rng(seed, episode_id, _DRAW_STREAM)

    def uniform(r: tuple[float, float]) -> float:
        return round(float(rng.uniform(r[0], r[1])), 6)

    physics = visual = None
    phys = {  # drawn whatever the kinds, so that each kind's values do not depend on the other
        "cube_mass_kg": uniform(cfg.cube_mass_kg),
        "cube_lateral_friction": uniform(cfg.cube_lateral_friction),
        "table_lateral_friction": uniform(cfg.table_lateral_friction),
    }
    if "physics" in kinds:
        physics = phys
    tilt = np.radians(cfg.light_direction_jitter_deg) * np.sqrt(rng.uniform())
    light = _tilted(np.asarray(BASE_LIGHT_DIRECTION), tilt, float(rng.uniform(0, 2 * np.pi)))
    jitter = cfg.colour_jitter
    cam = cfg.camera_position_jitter_m
    look = {
        "light_direction": [round(float(v), 6) for v in light],
        "light_intensity": uniform(cfg.light_intensity),
        "table_rgb": _jittered(SimSceneParams.table_rgba[:3], jitter, rng),
        "cube_rgb": {c.name: _jittered(c.rgba[:3], jitter, rng) for c in config.scene.cubes},
        "camera_eye_m": [round(v + float(rng.uniform(-cam, cam)), 6) for v in config.camera.eye_m],
        "camera_target_m": [
            round(v + float(rng.uniform(-cam, cam)), 6) for v in config.camera.target_m
        ],
        "image_noise_std": cfg.image_noise_std,
    }
    if "visual" in kinds:
        visual = look
    return Randomization(physics, visual)


def _tilted(direction: np.ndarray, tilt_rad: float, azimuth_rad: float) -> np.ndarray:
    """``direction`` (normalised) turned by ``tilt_rad`` towards ``azimuth_rad`` around it."""
    d = direction / np.linalg.norm(direction)
    a = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    side = np.cos(azimuth_rad) * a + np.sin(azimuth_rad) * b
    out: np.ndarray = np.cos(tilt_rad) * d + np.sin(tilt_rad) * side
    return out


def _jittered(rgb: tuple[float, ...], jitter: float, rng: np.random.Generator) -> list[float]:
    moved = np.clip(np.asarray(rgb[:3]) + rng.uniform(-jitter, jitter, 3), 0.0, 1.0)
    return [round(float(v), 6) for v in moved]


def apply_randomization(backend: SimBackend, draw: Randomization, config: Config) -> None:
    """Write ``draw`` into the sim world (physics, colours, camera, light); a kind not drawn is
    left as configured. Colours and physics survive the backend's ``reset``."""
    cid, ids = backend.client.cid, backend.client.ids
    if draw.physics is not None:
        apply_physics(cid, ids, config.sim.physics.model_copy(update=draw.physics))
    look = draw.visual
    if look is None:
        return
    p.changeVisualShape(ids.table, -1, rgbaColor=[*look["table_rgb"], 1.0], physicsClientId=cid)
    for name, rgb in look["cube_rgb"].items():
        body = ids.cubes[name]
        p.changeVisualShape(body, -1, rgbaColor=[*rgb, 1.0], physicsClientId=cid)
    k = float(look["light_intensity"])
    eye, target = look["camera_eye_m"], look["camera_target_m"]
    backend.camera.set_look(
        eye_m=(eye[0], eye[1], eye[2]),
        target_m=(target[0], target[1], target[2]),
        light={
            "lightDirection": list(look["light_direction"]),
            "lightAmbientCoeff": BASE_AMBIENT * k,
            "lightDiffuseCoeff": BASE_DIFFUSE * k,
        },
    )


def seed_frame_noise(
    backend: SimBackend, draw: Randomization, seed: int, episode_id: int, attempt: int
) -> None:
    """Pixel noise of an attempt's frames, from a stream of its own (repeatable per attempt)."""
    if draw.visual is None or not draw.visual["image_noise_std"]:
        backend.camera.set_noise(0.0, None)
        return
    rng = episode_rng(seed, episode_id, _NOISE_STREAM, attempt)
    backend.camera.set_noise(float(draw.visual["image_noise_std"]), rng)
