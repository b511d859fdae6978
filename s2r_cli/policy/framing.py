"""The policy image's framing: how a camera image becomes the policy's, shared by the export and
``lerobot:DIR``: a crop, and optionally the cubes recoloured by the task (below).

On the default camera the table fills under half of the frame and a cube is about 10 px wide
at 256x256, 4 px at 96x96. A policy image can instead be a crop of the region where the cubes
are pushed, resized to the policy's size afterwards. The crop is one definition:

* ``s2r export-lerobot --crop`` crops every recorded frame before it is resized and stored, and
  writes the definition into the dataset's sidecar (``s2r_export.json``, key ``framing``);
* ``lerobot:DIR`` reads it back at inference, from ``DIR/s2r_framing.json`` if present, else from
  the sidecar of the dataset the checkpoint was trained on (``DIR/train_config.json``'s
  ``dataset.root``, which ``lerobot-train`` writes into every checkpoint), and crops the camera
  image the same way before its own resize.

The box is in fractions of the image (``left, top, right, bottom``, 0..1, ``left < right``,
``top < bottom``), so one framing fits a camera recorded at 256x256 and at 96x96. Its pixel
bounds are ``round(fraction * size)``, the same function on both sides. ``--crop workspace``
derives the box from the configuration: the tasks' sampling region widened by the push
distance and a cube on every side (the stand-off lies inside: the finger starts behind the cube
on the side it pushes towards the region), projected through ``camera`` (pinhole, vertical field
of view, square pixels), padded by :data:`WORKSPACE_PAD` and clipped to the image. The box keeps
the workspace's aspect; export it at a size of the same aspect (``--image-size``) to keep pixels
square. On the default camera the workspace spans the image's whole width (rows 99-171 of 256),
so the crop drops the wall and the table's near edge: a cube gains vertical, not horizontal,
pixels (docs/ARCHITECTURE.md, "Framing").

**Recolouring by the task** (``export-lerobot --target-colour red``). The vision ACT's lab
failures are nearly all about *which* cube: it pushes the other one, or descends between the two
(docs/results.md, run 15). With a target colour, an image whose task names the other colour has
the two cubes' colours swapped (:func:`s2r_cli.policy.recolour.swap_colours`), and the policy is
told the task with the target colour (``push_left_blue`` is seen as ``push_left_red`` and an
image where the cubes traded colours): the cube to push always looks the same, so the policy
need not bind a colour word to a colour. The actions are not touched (the cube to push is
where it was). ``lerobot:DIR`` does the same with the trial's task before the crop; the cubes'
colours travel in the definition (``cube_rgb``), so inference needs no scene configuration. A
real cell has what it reads: the camera image and the instruction's colour, and the cubes'
colours, which its configuration names.

Nothing here imports torch or lerobot.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import PolicyError, RequestError, choices
from s2r_cli.geometry.arrays import F64
from s2r_cli.policy.recolour import RGB, swap_colours
from s2r_cli.tasks import COLORS, Task

if TYPE_CHECKING:
    from s2r_cli.config.sections import Config

#: ``DIR/s2r_framing.json``: a checkpoint's own framing (over its dataset's)
FRAMING_FILE = "s2r_framing.json"
#: the sidecar's key
FRAMING_KEY = "framing"
#: the smallest crop side, in pixels of the recorded image
MIN_SIDE_PX = 8
#: ``--crop workspace``: padding around the projected workspace, a fraction of its size
WORKSPACE_PAD = 0.05


@dataclass(frozen=True)
class Framing:
    """``crop``: ``(left, top, right, bottom)`` fractions of the image; ``None``: the full frame.
    ``target_colour``: one of :data:`s2r_cli.tasks.COLORS`, the colour the cube to push is shown
    in (``None``: the colours as recorded); ``cube_rgb``: then the cubes' ``(name, rgb)``, one
    per colour of the tasks (rgb 0..1, every channel > 0)."""

    crop: tuple[float, float, float, float] | None = None
    target_colour: str | None = None
    cube_rgb: tuple[tuple[str, RGB], ...] = ()

    def __post_init__(self) -> None:
        self._check_recolour()
        if self.crop is None:
            return
        box = tuple(float(v) for v in self.crop)
        if len(box) != 4 or not all(math.isfinite(v) for v in box):
            raise RequestError(f"crop {self.crop!r}: expected 4 finite fractions L,T,R,B")
        left, top, right, bottom = box
        if not (0.0 <= left < right <= 1.0 and 0.0 <= top < bottom <= 1.0):
            raise RequestError(
                f"crop {','.join(f'{v:g}' for v in box)}: expected fractions of the image "
                "0 <= left < right <= 1 and 0 <= top < bottom <= 1"
            )
        object.__setattr__(self, "crop", box)

    def _check_recolour(self) -> None:
        if self.target_colour is None:
            if self.cube_rgb:
                raise RequestError("framing: cube colours given without a target colour")
            return
        if self.target_colour not in COLORS:
            raise RequestError(
                f"{{target_colour}} {self.target_colour!r}: expected one of {choices(COLORS)}"
            )
        rgb = {str(name): tuple(float(v) for v in c) for name, c in self.cube_rgb}
        if sorted(rgb) != sorted(COLORS) or len(self.cube_rgb) != len(COLORS):
            raise RequestError(
                f"{{target_colour}}: needs the cubes {choices(COLORS)} in scene.cubes, the "
                f"source has {choices(rgb) if rgb else 'none'}"
            )
        for name, c in rgb.items():
            if len(c) != 3 or not all(math.isfinite(v) and 0.0 < v <= 1.0 for v in c):
                raise RequestError(
                    f"{{target_colour}}: cube {name!r} rgb {list(c)}: expected 3 channels in "
                    "(0, 1] (the recolouring scales channel by channel)"
                )
        ordered = tuple((name, rgb[name]) for name in COLORS)
        object.__setattr__(self, "cube_rgb", ordered)

    def task_seen(self, task: Task) -> Task:
        """The task the policy is told: ``task`` with the target colour, if there is one."""
        if self.target_colour is None:
            return task
        return Task(task.direction, self.target_colour)

    def poses_seen(self, poses: Mapping[str, F64], task: Task) -> dict[str, F64]:
        """Object poses by name as the policy is given them for ``task``: where the image is
        recoloured, the two cubes' entries exchanged with their colours."""
        out = dict(poses)
        if not self.recolours(task):
            return out
        a, b = COLORS
        for name, other in ((a, b), (b, a)):
            if other in poses:
                out[name] = poses[other]
            else:
                out.pop(name, None)
        return out

    def recolours(self, task: Task) -> bool:
        """Whether an image of ``task`` has its cubes' colours swapped."""
        return self.target_colour is not None and task.color != self.target_colour

    def view(self, images: NDArray[np.uint8], task: Task | None) -> NDArray[np.uint8]:
        """The policy images of ``(..., H, W, 3)`` camera images of ``task``: recoloured (see the
        module docstring), then cropped. ``task`` may be ``None`` only without a target colour."""
        if self.target_colour is not None:
            if task is None:
                raise PolicyError(
                    f"{self}: the images are recoloured by the task; no task was given"
                )
            if self.recolours(task):
                (_, a), (_, b) = self.cube_rgb
                images = swap_colours(images, a, b)
        return self.apply(images)

    @property
    def spec(self) -> str:
        """The ``--crop`` value that gives this framing: ``none`` or ``L,T,R,B``."""
        return "none" if self.crop is None else ",".join(f"{v:g}" for v in self.crop)

    @property
    def options(self) -> str:
        """The export options that give this framing, e.g. ``{crop} none`` or ``{crop}
        0,0.3,1,0.7 {target_colour} red`` (the CLI names the ``{...}`` placeholders)."""
        text = f"{{crop}} {self.spec}"
        if self.target_colour is not None:
            text += f" {{target_colour}} {self.target_colour}"
        return text

    def __str__(self) -> str:
        text = (
            "full frame" if self.crop is None else "crop " + ",".join(f"{v:.4g}" for v in self.crop)
        )
        if self.target_colour is not None:
            text += f", the cube to push shown {self.target_colour}"
        return text

    def box_px(self, height: int, width: int) -> tuple[int, int, int, int]:
        """``(x0, y0, x1, y1)``: the crop's pixel bounds (``x1``, ``y1`` exclusive) in an image
        of ``height x width``; :class:`RequestError` if a side is under :data:`MIN_SIDE_PX`."""
        if self.crop is None:
            return 0, 0, width, height
        left, top, right, bottom = self.crop
        x0, x1 = round(left * width), round(right * width)
        y0, y1 = round(top * height), round(bottom * height)
        if x1 - x0 < MIN_SIDE_PX or y1 - y0 < MIN_SIDE_PX:
            raise RequestError(
                f"{self}: {x1 - x0}x{y1 - y0} pixels of a {width}x{height} image; expected at "
                f"least {MIN_SIDE_PX} per side"
            )
        return x0, y0, x1, y1

    def apply(self, images: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """Crop ``(..., H, W, C)`` images (one frame or a stack); the full frame is returned as is."""
        if self.crop is None:
            return images
        x0, y0, x1, y1 = self.box_px(int(images.shape[-3]), int(images.shape[-2]))
        return np.ascontiguousarray(images[..., y0:y1, x0:x1, :])

    def to_json(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"crop": None if self.crop is None else list(self.crop)}
        if self.target_colour is not None:
            doc["target_colour"] = self.target_colour
            doc["cube_rgb"] = {name: list(rgb) for name, rgb in self.cube_rgb}
        return doc

    @classmethod
    def from_json(cls, doc: object, where: str) -> Framing:
        """From :meth:`to_json`'s form; :class:`PolicyError` naming ``where`` otherwise."""
        crop = doc.get("crop", "missing") if isinstance(doc, Mapping) else "missing"
        if crop is not None and not (
            isinstance(crop, list)
            and len(crop) == 4
            and all(isinstance(v, int | float) for v in crop)
        ):
            raise PolicyError(
                f'{where}: framing {doc!r}: expected {{"crop": null}} or {{"crop": [L, T, R, B]}}'
            )
        assert isinstance(doc, Mapping)
        target = doc.get("target_colour")
        rgb = doc.get("cube_rgb") or {}
        if not (target is None or isinstance(target, str)) or not (
            isinstance(rgb, Mapping)
            and all(
                isinstance(c, list) and all(isinstance(v, int | float) for v in c)
                for c in rgb.values()
            )
        ):
            raise PolicyError(
                f'{where}: framing {doc!r}: expected "target_colour" a colour name and '
                '"cube_rgb" {"red": [r, g, b], "blue": [r, g, b]}'
            )
        try:
            return cls(
                None if crop is None else (crop[0], crop[1], crop[2], crop[3]),
                target_colour=target,
                cube_rgb=tuple((str(k), cast(RGB, tuple(c))) for k, c in rgb.items()),
            )
        except RequestError as exc:
            raise PolicyError(f"{where}: {exc}") from None


FULL_FRAME = Framing()


def workspace_crop(config: Config) -> Framing:
    """The crop that frames where the cubes are pushed (see the module docstring)."""
    from s2r_cli.perception.plane import camera_rays

    tasks, cube = config.tasks, config.scene.cube_size_m
    reach = tasks.push_distance_m + cube
    xs = (tasks.region_x_m[0] - cube, tasks.region_x_m[1] + cube)
    ys = (tasks.region_y_m[0] - reach, tasks.region_y_m[1] + reach)
    corners = np.array([(x, y, z) for x in xs for y in ys for z in (0.0, cube)])
    eye, M = camera_rays(config.camera)
    uvw = (corners - eye) @ np.linalg.inv(M).T
    if np.any(uvw[:, 2] <= 0):
        raise RequestError("crop workspace: part of the workspace is behind the camera")
    uv = uvw[:, :2] / uvw[:, 2:3]
    w, h = config.camera.width, config.camera.height
    (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
    pad_u, pad_v = WORKSPACE_PAD * (u1 - u0), WORKSPACE_PAD * (v1 - v0)
    box = (
        max(0.0, (u0 - pad_u) / w),
        max(0.0, (v0 - pad_v) / h),
        min(1.0, (u1 + pad_u) / w),
        min(1.0, (v1 + pad_v) / h),
    )
    return Framing(box)


def parse_crop(spec: str | None) -> Framing | Literal["workspace"]:
    """``--crop``: ``None`` (the full frame), ``workspace`` (resolved against the source's own
    camera by the export: :func:`workspace_crop`) or ``L,T,R,B`` fractions."""
    if spec is None or spec.strip().lower() in ("", "none", "full"):
        return FULL_FRAME
    if spec.strip().lower() == "workspace":
        return "workspace"
    try:
        values = tuple(float(v) for v in spec.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise RequestError(
            f"{{crop}} {spec!r}: expected workspace, none, or L,T,R,B fractions of the image "
            "(e.g. 0.1,0.3,0.7,0.9)"
        )
    return Framing((values[0], values[1], values[2], values[3]))


def framing_of_checkpoint(folder: Path) -> tuple[Framing, str]:
    """A ``lerobot:DIR`` checkpoint's framing and where it was read (see the module docstring).

    No ``s2r_framing.json`` and no ``train_config.json``: the full frame (a folder written by
    ``save_pretrained`` alone). A ``train_config.json`` whose dataset is gone is an error: the
    images the policy was trained on may have been cropped, and a guess would feed it others.
    """
    own = folder / FRAMING_FILE
    if own.is_file():
        return Framing.from_json(_read_json(own), str(own)), str(own)
    train = folder / "train_config.json"
    if not train.is_file():
        return FULL_FRAME, "no train_config.json: the full frame"
    dataset = _read_json(train).get("dataset") or {}
    root = dataset.get("root") if isinstance(dataset, Mapping) else None
    if root is None:
        return FULL_FRAME, f"{train}: no dataset.root: the full frame"
    from s2r_cli.export.sidecar import SIDECAR_NAME

    sidecar = Path(root) / SIDECAR_NAME
    if not Path(root).is_dir():
        where = "" if Path(root).is_absolute() else ", relative to the working directory"
        raise PolicyError(
            f"lerobot:{folder}: trained on {root} ({train.name}'s dataset.root{where}), which "
            f"is gone, so its image framing is unknown; restore the dataset or write {own} "
            '({"crop": null} for full frames)'
        )
    if not sidecar.is_file():
        return FULL_FRAME, f"{root}: not an s2r export: the full frame"
    doc = _read_json(sidecar)
    return Framing.from_json(doc.get(FRAMING_KEY, {"crop": None}), str(sidecar)), str(sidecar)


def _read_json(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PolicyError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise PolicyError(f"{path}: expected a JSON object")
    return doc
