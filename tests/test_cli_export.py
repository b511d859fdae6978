"""``s2r export-lerobot`` through the CLI: a sim replay session and an expert set made with
``--images`` become datasets that load with LeRobot; each bad input is one red line, exit 1."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.recording.reader import read_episode_bag

pytest.importorskip("lerobot", reason="needs the lerobot extra")

runner = CliRunner()
SMALL_CAMERA = ("--set", "camera.width=64", "--set", "camera.height=64")


def run(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), catch_exceptions=False)


def error_line(result) -> str:  # type: ignore[no-untyped-def]
    """The last line of the output: where the one-line error is printed."""
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    return result.output.rstrip("\n").splitlines()[-1]


def export(source: Path, out: Path, repo_id: str, *extra: str):  # type: ignore[no-untyped-def]
    return run(
        "export-lerobot", "--source", str(source), "--out", str(out), "--repo-id", repo_id, *extra
    )


def image_experts(experts: Path, task: str) -> Path:
    """One expert episode of ``task`` with 64x64 camera images."""
    made = run(
        "generate-experts", "--out", str(experts), "-n", "1", "--tasks", task, "--images",
        *SMALL_CAMERA,
    )  # fmt: skip
    assert made.exit_code == 0, made.output
    return experts


def load_dataset(repo_id: str, root: Path):  # type: ignore[no-untyped-def]
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root, video_backend="pyav")


def assert_summary(output: str, episodes: int, frames: int, fps: int) -> None:
    """The closing summary: episodes, frames, duration, size on disk, how to load it."""
    rows = {
        cells[0]: cells[1:]
        for line in output.splitlines()
        if line.startswith("│") and (cells := [c.strip() for c in line.strip("│").split("│")])
    }
    assert rows["episodes"] == [str(episodes), str(episodes)]  # this run, dataset total
    assert rows["frames"] == [str(frames), str(frames)]
    assert rows["duration"][0] == f"{frames / fps:.1f} s at {fps} fps"
    assert rows["size on disk"][1].endswith(" MB") and rows["skipped"][0] == "0"
    assert "load it with: LeRobotDataset(" in output and "video_backend='pyav'" in output


def test_sim_replay_session_exports_a_dataset_that_loads(expert_set: Path, tmp_path: Path) -> None:
    session = tmp_path / "runs" / "sim"
    made = run(
        "replay", "--experts", str(expert_set), "--backend", "sim", "--out", str(session),
        "--episodes", "0", *SMALL_CAMERA,
    )  # fmt: skip
    assert made.exit_code == 0, made.output
    out = tmp_path / "datasets" / "sim_replay"
    result = export(session, out, "local/sim_replay")
    assert result.exit_code == 0, result.output
    ds = load_dataset("local/sim_replay", out)
    assert (ds.num_episodes, ds.num_frames, ds.meta.robot_type) == (1, 64, "fr3")
    assert_summary(result.output, episodes=1, frames=64, fps=ds.fps)
    bag = read_episode_bag(session / "bags" / "episode_000000")
    first, last = ds[0], ds[63]
    assert first["task"] == "push the red cube to the left"
    assert tuple(first["observation.images.front"].shape) == (3, 64, 64)  # the video decodes
    np.testing.assert_array_equal(last["action"].numpy(), bag.chunks[-1, -1].astype(np.float32))


def test_expert_set_with_images_exports_a_dataset_that_loads(tmp_path: Path) -> None:
    experts = image_experts(tmp_path / "experts_img", "push_right_blue")
    out = tmp_path / "datasets" / "sim"
    result = export(experts, out, "local/sim")
    assert result.exit_code == 0, result.output
    ds = load_dataset("local/sim", out)
    assert (ds.num_episodes, ds.num_frames) == (1, 64)
    assert_summary(result.output, episodes=1, frames=64, fps=ds.fps)
    es = load_expert_set(experts)
    ep = es.load(es.episode_ids[0], with_images=False)
    item = ds[10]
    assert item["task"] == ep.instruction
    np.testing.assert_array_equal(item["action"].numpy(), ep.chunks[1, 2].astype(np.float32))
    assert tuple(item["observation.images.front"].shape) == (3, 64, 64)


def test_source_that_is_neither_a_session_nor_an_expert_set(tmp_path: Path) -> None:
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    assert error_line(export(junk, tmp_path / "out", "local/x")) == (
        f"error: {junk}: is neither a session nor an expert set: expected session.json (a folder "
        "from s2r replay / s2r evaluate) or manifest.json (a folder from s2r generate-experts "
        "--images)"
    )
    assert not (tmp_path / "out").exists()


def test_expert_set_without_images(expert_set: Path, tmp_path: Path) -> None:
    assert error_line(export(expert_set, tmp_path / "out", "local/x")) == (
        f"error: {expert_set}: expert set has no camera images; regenerate it with "
        "s2r generate-experts --images"
    )
    assert not (tmp_path / "out").exists()


def test_existing_output_without_resume(expert_set: Path, tmp_path: Path) -> None:
    out = tmp_path / "datasets" / "taken"
    out.mkdir(parents=True)
    (out / "keep.txt").write_text("mine")
    assert error_line(export(expert_set, out, "local/taken")) == (
        f"error: --out {out}: folder is not empty; pass --resume to continue it or "
        "--overwrite to replace it"
    )
    assert [p.name for p in out.iterdir()] == ["keep.txt"]  # untouched


@pytest.mark.parametrize(
    ("size", "message"),
    [
        ("big", "--image-size 'big': expected HxW (e.g. 224x224) or one integer"),
        ("8x8", "--image-size 8x8: expected at least 16 pixels per side"),
        ("224x", "--image-size '224x': expected HxW (e.g. 224x224) or one integer"),
    ],
)
def test_bad_image_size(expert_set: Path, tmp_path: Path, size: str, message: str) -> None:
    result = export(expert_set, tmp_path / "out", "local/x", "--image-size", size)
    assert error_line(result) == f"error: {message}"
    assert not (tmp_path / "out").exists()


def test_objects_source_is_checked(expert_set: Path, tmp_path: Path) -> None:
    result = export(expert_set, tmp_path / "out", "local/x", "--objects", "oracle")
    assert error_line(result) == "error: --objects 'oracle': expected 'truth' or 'camera'"
    result = export(
        expert_set, tmp_path / "out", "local/x", "--objects", "camera", "--no-images",
        "--env-state", "task,objects",
    )  # fmt: skip
    assert error_line(result) == (
        f"error: --objects camera: {expert_set} is an expert set, whose object poses are the "
        "simulator's; the camera's are in a session recorded with --objects camera"
    )
    assert not (tmp_path / "out").exists()


def test_image_storage_images_writes_png_frames_that_load_exactly(tmp_path: Path) -> None:
    """``--image-storage images``: LeRobot's ``use_videos=False``; the frames come back as
    recorded (no video codec in between), and a resume must keep the dataset's storage."""
    from s2r_cli.experts.expert_set import load_expert_set

    experts = image_experts(tmp_path / "experts_img", "push_left_red")
    out = tmp_path / "datasets" / "png"
    result = export(experts, out, "local/png", "--image-storage", "images")
    assert result.exit_code == 0, result.output
    ds = load_dataset("local/png", out)
    assert ds.meta.features["observation.images.front"]["dtype"] == "image"
    assert not list(out.rglob("*.mp4"))
    es = load_expert_set(experts)
    ep = es.load(es.episode_ids[0], with_images=True)
    assert ep.images is not None
    frame = (ds[5]["observation.images.front"].numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(frame.transpose(1, 2, 0), ep.images[5])
    again = export(experts, out, "local/png", "--resume")
    assert error_line(again) == (
        f"error: {out}: features differ: the dataset stores its frames as images, this run "
        "--image-storage video; pass --image-storage images"
    )
    bad = export(experts, tmp_path / "x", "local/x", "--image-storage", "gif")
    assert error_line(bad) == "error: --image-storage 'gif': expected 'video' or 'images'"


def test_crop_is_applied_before_the_resize_and_stored_with_the_dataset(tmp_path: Path) -> None:
    """``--crop``: every frame is cropped, then resized; the framing is in the sidecar (what
    ``lerobot:DIR`` reads back), and a resume or a stateless export must agree with it."""
    import json

    import cv2

    from s2r_cli.config import Config
    from s2r_cli.policy.framing import workspace_crop

    experts = image_experts(tmp_path / "experts_img", "push_left_red")
    out = tmp_path / "datasets" / "crop"
    result = export(
        experts, out, "local/crop", "--crop", "workspace", "--image-size", "16x48",
        "--image-storage", "images",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    es = load_expert_set(experts)
    framing = workspace_crop(es.config)  # the expert set's own camera (64x64)
    assert framing == workspace_crop(Config())  # fractions: the same at 256x256
    sidecar = json.loads((out / "s2r_export.json").read_text())
    assert sidecar["framing"] == framing.to_json()
    ds = load_dataset("local/crop", out)
    assert tuple(ds.meta.features["observation.images.front"]["shape"]) == (16, 48, 3)
    ep = es.load(es.episode_ids[0], with_images=True)
    assert ep.images is not None
    x0, y0, x1, y1 = framing.box_px(64, 64)
    want = cv2.resize(ep.images[5][y0:y1, x0:x1], (48, 16), interpolation=cv2.INTER_AREA)
    frame = (ds[5]["observation.images.front"].numpy() * 255).round().astype(np.uint8)
    np.testing.assert_array_equal(frame.transpose(1, 2, 0), want)
    again = export(experts, out, "local/crop", "--resume", "--image-storage", "images")
    crop = ",".join(f"{v:g}" for v in framing.crop or ())
    assert framing.spec == crop
    assert error_line(again) == (
        f"error: {out}: features differ: the dataset's images are {framing}, this run's full "
        f"frame; pass --crop {crop}"
    )
    stateless = export(experts, tmp_path / "s", "local/s", "--crop", "workspace", "--no-images")
    assert error_line(stateless) == (
        "error: --crop workspace: there are no images to crop (--no-images)"
    )
    bad = export(experts, tmp_path / "b", "local/b", "--crop", "0.5,0,0.2,1")
    assert error_line(bad) == (
        "error: crop 0.5,0,0.2,1: expected fractions of the image 0 <= left < right <= 1 and "
        "0 <= top < bottom <= 1"
    )
