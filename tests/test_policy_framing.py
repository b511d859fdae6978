"""The policy image's framing (:mod:`s2r_cli.policy.framing`): the crop's validation and pixel
bounds, the workspace crop against PyBullet's own projection, and where a checkpoint's framing
is read from."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from s2r_cli.config import Config
from s2r_cli.errors import PolicyError, RequestError
from s2r_cli.policy.framing import (
    FRAMING_FILE,
    FULL_FRAME,
    Framing,
    framing_of_checkpoint,
    parse_crop,
    workspace_crop,
)


def test_crop_bounds_are_one_rounding_at_any_size() -> None:
    f = Framing((0.25, 0.5, 0.75, 1.0))
    assert f.box_px(256, 256) == (64, 128, 192, 256)
    assert f.box_px(96, 96) == (24, 48, 72, 96)
    stack = np.arange(4 * 96 * 96 * 3, dtype=np.uint32).reshape(4, 96, 96, 3).astype(np.uint8)
    cropped = f.apply(stack)
    assert cropped.shape == (4, 48, 48, 3)
    np.testing.assert_array_equal(f.apply(stack[2]), cropped[2])  # one frame = one of a stack
    np.testing.assert_array_equal(cropped[1], stack[1, 48:96, 24:72])
    assert FULL_FRAME.apply(stack) is stack


@pytest.mark.parametrize(
    ("box", "message"),
    [
        ((0.5, 0.0, 0.4, 1.0), "0 <= left < right <= 1"),
        ((0.0, 0.0, 1.0, 1.2), "0 <= left < right <= 1 and 0 <= top < bottom <= 1"),
        ((0.0, float("nan"), 1.0, 1.0), "expected 4 finite fractions"),
    ],
)
def test_bad_crops_are_refused(box: tuple[float, ...], message: str) -> None:
    with pytest.raises(RequestError, match=message):
        Framing(box)  # type: ignore[arg-type]


def test_a_crop_too_small_for_the_image_is_refused() -> None:
    with pytest.raises(RequestError, match="4x4 pixels of a 16x16 image; expected at least 8"):
        Framing((0.0, 0.0, 0.25, 0.25)).box_px(16, 16)


def test_parse_crop() -> None:
    assert parse_crop(None) == FULL_FRAME and parse_crop("none") == FULL_FRAME
    assert parse_crop("workspace") == "workspace"
    assert parse_crop("0.1,0.2,0.9,1") == Framing((0.1, 0.2, 0.9, 1.0))
    for f in (FULL_FRAME, Framing((0.1, 0.2, 0.9, 1.0))):
        assert parse_crop(f.spec) == f  # the --crop value that reproduces it
    with pytest.raises(RequestError, match=r"crop '0.1,0.2': expected workspace, none, or L,T,R,B"):
        parse_crop("0.1,0.2")


def test_json_round_trip_and_bad_documents() -> None:
    f = Framing((0.1, 0.2, 0.9, 1.0))
    assert Framing.from_json(json.loads(json.dumps(f.to_json())), "x") == f
    assert Framing.from_json({"crop": None}, "x") == FULL_FRAME
    with pytest.raises(PolicyError, match=r"f.json: framing \{'crop': 'all'\}: expected"):
        Framing.from_json({"crop": "all"}, "f.json")
    with pytest.raises(PolicyError, match="f.json: crop 0.9,0,0.1,1: expected fractions"):
        Framing.from_json({"crop": [0.9, 0, 0.1, 1]}, "f.json")


def test_workspace_crop_holds_the_workspace_as_pybullet_projects_it() -> None:
    """The crop's projection is the renderer's: every corner of the widened task region, as
    PyBullet's camera projects it, lies inside the crop, tightly (within the padding)."""
    from s2r_cli.backends.sim.backend import SimBackend
    from s2r_cli.backends.sim.params import sim_params_from_config

    config = Config()
    crop = workspace_crop(config)
    assert crop.crop is not None
    x0, y0, x1, y1 = crop.box_px(config.camera.height, config.camera.width)
    tasks, cube = config.tasks, config.scene.cube_size_m
    reach = tasks.push_distance_m + cube
    corners = np.array(
        [
            (x, y, z)
            for x in (tasks.region_x_m[0] - cube, tasks.region_x_m[1] + cube)
            for y in (tasks.region_y_m[0] - reach, tasks.region_y_m[1] + reach)
            for z in (0.0, cube)
        ]
    )
    with SimBackend(sim_params_from_config(config)) as backend:
        uv = backend.camera.project(corners)
    assert np.all(uv[:, 0] >= x0) and np.all(uv[:, 0] <= x1)
    assert np.all(uv[:, 1] >= y0) and np.all(uv[:, 1] <= y1)
    span = uv.max(axis=0) - uv.min(axis=0)
    assert x1 - x0 <= span[0] * 1.1 + 2 and y1 - y0 <= span[1] * 1.1 + 2
    assert (y1 - y0) < 0.6 * config.camera.height  # the wall and the near edge are dropped


def _checkpoint(tmp_path: Path, root: object) -> Path:
    folder = tmp_path / "ckpt"
    folder.mkdir()
    (folder / "train_config.json").write_text(json.dumps({"dataset": {"root": root}}))
    return folder


def test_checkpoint_framing_comes_from_its_dataset_or_its_own_file(tmp_path: Path) -> None:
    bare = tmp_path / "bare"
    bare.mkdir()
    assert framing_of_checkpoint(bare)[0] == FULL_FRAME  # save_pretrained alone
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "s2r_export.json").write_text(json.dumps({"framing": {"crop": [0.1, 0.2, 0.9, 1.0]}}))
    folder = _checkpoint(tmp_path, str(ds))
    framing, where = framing_of_checkpoint(folder)
    assert framing == Framing((0.1, 0.2, 0.9, 1.0)) and where == str(ds / "s2r_export.json")
    (folder / FRAMING_FILE).write_text(json.dumps({"crop": None}))  # the checkpoint's own wins
    assert framing_of_checkpoint(folder)[0] == FULL_FRAME


def test_checkpoint_whose_dataset_is_gone_is_refused(tmp_path: Path) -> None:
    folder = _checkpoint(tmp_path, str(tmp_path / "moved"))
    with pytest.raises(PolicyError, match=r"which is gone, so its image framing is unknown"):
        framing_of_checkpoint(folder)
    (folder / FRAMING_FILE).write_text("{not json")
    with pytest.raises(PolicyError, match=r"s2r_framing.json: not readable JSON"):
        framing_of_checkpoint(folder)
