"""``s2r export-lerobot``: the LeRobot writer, its sources (session bags, expert sets), resume,
interruption and bad input.

Every dataset is read back with ``LeRobotDataset(repo_id, root=..., video_backend="pyav")`` in a
fresh Python process, its videos decoded, and compared value by value with the source.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sessions import mark_episode

from s2r_cli.errors import BagError, ExportError, RequestError
from s2r_cli.export import ExportConfig, ExportEpisode, ExportRequest, ExportSummary, write_lerobot
from s2r_cli.export import export_lerobot as run_export
from s2r_cli.export.lerobot_writer import SIDECAR_NAME
from s2r_cli.policy.env_state import state_rows

lerobot = pytest.importorskip("lerobot", reason="needs the lerobot extra")


def export_lerobot(
    source: Path,
    out: Path,
    repo_id: str,
    *,
    config: ExportConfig | None = None,
    progress: Any = None,
    **fields: Any,
) -> ExportSummary:
    """The engine's one entry point, called as the tests read best."""
    request = ExportRequest(
        Path(source), Path(out), repo_id, export=config or ExportConfig(), **fields
    )
    return run_export(request, progress) if progress else run_export(request)


REPO = "local/test_export"
HW = (40, 56)


# ----------------------------------------------------------------------------------- helpers


def frame_image(seed: int, t: int, hw: tuple[int, int] = HW) -> np.ndarray:
    """A smooth image (codec-friendly) that differs clearly between frames and episodes."""
    h, w = hw
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), dtype=np.uint8)
    img[..., 0] = (40 + 3 * t + 0.5 * xx) % 256
    img[..., 1] = (60 + 20 * seed + yy) % 256
    img[..., 2] = 128
    x0 = (4 + 5 * t) % (w - 12)
    img[8:20, x0 : x0 + 12] = (250, 250, 20)
    return img


def synthetic_episode(
    i: int, n: int = 12, hw: tuple[int, int] = HW, dt: float = 0.25
) -> ExportEpisode:
    rng = np.random.default_rng(100 + i)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return ExportEpisode(
        episode_id=i,
        instruction=["push the red cube to the left", "push the blue cube to the right"][i % 2],
        images={"front": np.stack([frame_image(i, t, hw) for t in range(n)])},
        state=np.column_stack([rng.normal(size=(n, 3)), q, rng.uniform(0, 0.08, n)]),
        action=np.column_stack([rng.normal(0, 0.01, (n, 3)), q, rng.integers(0, 2, n)]),
        joints=rng.normal(size=(n, 7)),
        action_t_s=np.arange(n) * dt + rng.uniform(0, 0.01, n),
        source_id=f"synthetic:{i}",
        source_path=f"synthetic/{i}",
    )


_LOAD_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    repo_id, root, dump = sys.argv[1:4]
    ds = LeRobotDataset(repo_id, root=root, video_backend="pyav")
    cams = list(ds.meta.camera_keys)
    rows = {k: [] for k in ("episode_index", "frame_index", "action", "observation.state",
                            "observation.joints")}
    tasks, images = [], {c: [] for c in cams}
    for i in range(len(ds)):
        item = ds[i]
        for k in rows:
            rows[k].append(item[k].numpy())
        tasks.append(item["task"])
        for c in cams:
            images[c].append((item[c].numpy().transpose(1, 2, 0) * 255).round().astype(np.uint8))
    arrays = {k: np.array(v) for k, v in rows.items()}
    for c in cams:
        arrays["img:" + c] = np.array(images[c])
    np.savez(dump, **arrays)
    print(json.dumps({"num_episodes": ds.num_episodes, "num_frames": ds.num_frames, "fps": ds.fps,
                      "robot_type": ds.meta.robot_type, "tasks": tasks, "cameras": cams,
                      "names": {k: v["names"] for k, v in ds.meta.features.items()}}))
    """
)


def load_fresh(
    root: Path, tmp_path: Path, repo_id: str = REPO
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Load the dataset in a new interpreter; return its metadata and every frame's values."""
    dump = tmp_path / f"dump_{root.name}_{len(list(tmp_path.glob('dump_*')))}.npz"
    proc = subprocess.run(
        [sys.executable, "-c", _LOAD_SCRIPT, repo_id, str(root), str(dump)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = json.loads(proc.stdout.strip().splitlines()[-1])
    with np.load(dump) as z:
        arrays = {k: z[k] for k in z.files}
    return meta, arrays


def assert_matches(
    meta: dict[str, Any], arrays: dict[str, np.ndarray], episodes: list[ExportEpisode]
) -> None:
    """The loaded dataset holds exactly ``episodes``, in order, value for value."""
    assert meta["num_episodes"] == len(episodes)
    assert meta["num_frames"] == sum(e.n_frames for e in episodes)
    lengths = np.bincount(arrays["episode_index"], minlength=len(episodes))
    assert lengths.tolist() == [e.n_frames for e in episodes]  # one frame per action
    row = 0
    for idx, ep in enumerate(episodes):
        sl = slice(row, row + ep.n_frames)
        assert (arrays["episode_index"][sl] == idx).all()
        assert arrays["frame_index"][sl].tolist() == list(range(ep.n_frames))
        np.testing.assert_array_equal(arrays["action"][sl], ep.action.astype(np.float32))
        np.testing.assert_array_equal(arrays["observation.state"][sl], ep.state.astype(np.float32))
        np.testing.assert_array_equal(
            arrays["observation.joints"][sl], ep.joints.astype(np.float32)
        )
        assert meta["tasks"][sl] == [ep.instruction] * ep.n_frames
        for cam, src in ep.images.items():
            got = arrays["img:observation.images." + cam][sl].astype(np.float64)
            assert got.shape == src.shape
            err = np.abs(got - src.astype(np.float64)).mean(axis=(1, 2, 3))
            assert err.max() < 12.0, (
                f"episode {idx} {cam}: decoded frames differ by {err.max():.1f}"
            )
            # Alignment: decoded frames are closer to their own source frames than to the source
            # shifted by one action either way (averaged over the episode: real scenes change
            # little between two actions, and AV1 noise is of the same order frame by frame).
            d = np.abs(got[:, None] - src[None].astype(np.float64)).mean(axis=(2, 3, 4))
            if ep.n_frames > 1:
                own = np.diag(d).mean()
                assert own < np.diag(d, 1).mean() and own < np.diag(d, -1).mean()
        row += ep.n_frames


# ------------------------------------------------------------------------------ writer tests


@pytest.mark.slow
def test_writer_roundtrip_in_fresh_process(tmp_path: Path) -> None:
    eps = [synthetic_episode(0, 12), synthetic_episode(1, 9)]
    out = tmp_path / "ds"
    seen = []
    result = write_lerobot(iter(eps), out, REPO, on_episode=seen.append)
    assert [w.episode_index for w in seen] == [0, 1]
    assert result.fps == 4  # 1 / median(0.25 s + jitter)
    assert (result.total_episodes, result.total_frames) == (2, 21)
    meta, arrays = load_fresh(out, tmp_path)
    assert meta["fps"] == 4 and meta["robot_type"] == "fr3"
    assert meta["cameras"] == ["observation.images.front"]
    assert meta["names"]["observation.state"] == ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]
    assert meta["names"]["action"] == ["dx", "dy", "dz", "qx", "qy", "qz", "qw", "g"]
    assert meta["names"]["observation.joints"] == [f"fr3_joint{i}" for i in range(1, 8)]
    assert_matches(meta, arrays, eps)
    sidecar = json.loads((out / SIDECAR_NAME).read_text())
    assert [e["source_id"] for e in sidecar["episodes"]] == ["synthetic:0", "synthetic:1"]
    assert sidecar["pending"] is None
    assert not list(out.glob("images/*/episode-*"))  # no temporary PNGs left


@pytest.mark.slow
def test_resume_appends_only_new_episodes(tmp_path: Path) -> None:
    eps = [synthetic_episode(i, 6 + i) for i in range(4)]
    out = tmp_path / "ds"
    write_lerobot(iter(eps[:2]), out, REPO)
    with pytest.raises(RequestError, match="output exists; pass resume"):
        write_lerobot(iter(eps[2:]), out, REPO)
    result = write_lerobot(iter(eps[1:]), out, REPO, resume=True)  # ep 1 is already there
    assert [w.source_id for w in result.written] == ["synthetic:2", "synthetic:3"]
    assert [w.episode_index for w in result.written] == [2, 3]
    again = write_lerobot(iter(eps), out, REPO, resume=True)
    assert again.written == () and again.total_episodes == 4
    meta, arrays = load_fresh(out, tmp_path)
    assert_matches(meta, arrays, eps)


@pytest.mark.slow
def test_interrupted_export_leaves_a_loadable_dataset(tmp_path: Path) -> None:
    eps = [synthetic_episode(i, 8) for i in range(3)]

    def dies_after_one() -> Iterator[ExportEpisode]:
        yield eps[0]
        raise RuntimeError("source died")

    out = tmp_path / "ds"
    with pytest.raises(RuntimeError, match="source died"):
        write_lerobot(dies_after_one(), out, REPO)
    meta, arrays = load_fresh(out, tmp_path)
    assert_matches(meta, arrays, eps[:1])
    write_lerobot(iter(eps), out, REPO, resume=True)
    meta, arrays = load_fresh(out, tmp_path)
    assert_matches(meta, arrays, eps)


@pytest.mark.slow
def test_resume_settles_an_episode_saved_before_the_sidecar_said_so(tmp_path: Path) -> None:
    """A crash right after LeRobot's save_episode leaves the episode 'pending' in the sidecar;
    resume must count it as exported (the dataset holds it), not export it twice."""
    eps = [synthetic_episode(i, 6) for i in range(3)]
    out = tmp_path / "ds"
    write_lerobot(iter(eps[:2]), out, REPO)
    side = json.loads((out / SIDECAR_NAME).read_text())
    side["pending"] = side["episodes"].pop()  # as if the process died before the final write
    (out / SIDECAR_NAME).write_text(json.dumps(side))
    result = write_lerobot(iter(eps), out, REPO, resume=True)
    assert [w.source_id for w in result.written] == ["synthetic:2"]
    meta, arrays = load_fresh(out, tmp_path)
    assert_matches(meta, arrays, eps)


@pytest.mark.slow
def test_image_size_resizes_and_fps_from_config(tmp_path: Path) -> None:
    ep = synthetic_episode(0, 6, hw=(48, 64))
    out = tmp_path / "ds"
    result = write_lerobot([ep], out, REPO, image_size=(24, 32), config=ExportConfig(fps=10))
    assert result.fps == 10
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["features"]["observation.images.front"]["shape"] == [24, 32, 3]
    assert info["fps"] == 10
    # A later episode recorded at another size is refused unless a size is asked for.
    other = synthetic_episode(1, 6, hw=(40, 56))
    with pytest.raises(ExportError, match="pass an image size"):
        write_lerobot([other], out, REPO, resume=True)
    write_lerobot([other], out, REPO, resume=True, image_size=(24, 32))


def test_writer_refuses_bad_episodes_before_writing(tmp_path: Path) -> None:
    ep = synthetic_episode(0, 4)
    with pytest.raises(ExportError, match=r"joints has shape \(3, 7\), expected \(4, 7\)"):
        ExportEpisode(**{**ep.__dict__, "joints": ep.joints[:3]})
    with pytest.raises(ExportError, match="images are"):
        ExportEpisode(**{**ep.__dict__, "images": {"front": ep.images["front"].astype(np.float32)}})
    with pytest.raises(ExportError, match="NaN"):
        ExportEpisode(**{**ep.__dict__, "state": np.full((4, 8), np.nan)})
    one = synthetic_episode(0, 1)
    out = tmp_path / "ds"
    with pytest.raises(ExportError, match="cannot measure the action rate"):
        write_lerobot([one], out, REPO)
    assert not out.exists()


# ------------------------------------------------------------------------------ expert sets


def write_expert_set(
    folder: Path, n: int, *, images: bool = True, failures: tuple[int, ...] = ()
) -> list[Any]:
    """An expert set written with the project's own writers (s2r_cli.experts.episodes / expert_set)."""
    from s2r_cli.config import Config
    from s2r_cli.experts.episodes import ExpertEpisode, episode_filename, save_episode
    from s2r_cli.experts.expert_set import Manifest, ManifestEntry
    from s2r_cli.geometry.chunks import chain_open_loop

    folder.mkdir(parents=True)
    eps, entries = [], []
    m, k, n_t = 2, 4, 90
    for i in range(n):
        rng = np.random.default_rng(i)
        init = np.array([0.45, 0.0, 0.30, 1.0, 0.0, 0.0, 0.0])
        chunks = np.zeros((m, k, 8))
        chunks[..., :3] = rng.normal(0, 0.01, (m, k, 3))
        chunks[..., 6] = 1.0
        chunks[1, 2:, 7] = 1.0
        targets = chain_open_loop(init, chunks)
        t_s = np.arange(n_t) * 0.01
        action_t_s = 0.1 * np.arange(m * k) + 0.003 * i
        T = np.repeat(init[None], n_t, axis=0)
        T[:, :3] += np.cumsum(rng.normal(0, 1e-4, (n_t, 3)), axis=0)
        ep = ExpertEpisode(
            episode_id=i,
            task="push_left_red",
            instruction="push the red cube to the left",
            seed=0,
            success=i not in failures,
            executor="joint",
            object_names=("red", "blue"),
            init_object_poses=np.array(
                [[0.5, 0.1, 0.025, 0, 0, 0, 1.0], [0.5, -0.2, 0.025, 0, 0, 0, 1.0]]
            ),
            init_q_rad=np.zeros(7),
            init_T_base_tcp=init,
            chunks=chunks,
            target_T_base_tcp=targets.T_base_tcp,
            target_gripper=targets.gripper,
            t_s=t_s,
            T_base_tcp=T,
            q_rad=rng.normal(size=(n_t, 7)),
            gripper_width_m=np.linspace(0.08, 0.0, n_t),
            object_poses=np.zeros((n_t, 2, 7)) + np.array([0, 0, 0, 0, 0, 0, 1.0]),
            action_t_s=action_t_s,
            images=np.stack([frame_image(i, t) for t in range(m * k)]) if images else None,
        )
        save_episode(folder / episode_filename(i), ep, "test")
        entries.append(ManifestEntry(i, ep.task, episode_filename(i), ep.success, 1))
        eps.append(ep)
    Manifest(
        s2r_version="test",
        config=Config().model_dump(mode="json"),
        seed=0,
        tasks=("push_left_red",),
        n_per_task=n,
        images=images,
        shard=None,
        complete=True,
        episodes=tuple(entries),
    ).write(folder)
    return eps


def expected_from_expert(ep: Any) -> ExportEpisode:
    idx = np.searchsorted(ep.t_s, ep.action_t_s, side="right") - 1
    return ExportEpisode(
        episode_id=ep.episode_id,
        instruction=ep.instruction,
        images={"front": ep.images},
        state=state_rows(ep.T_base_tcp[idx], ep.gripper_width_m[idx]),
        action=ep.chunks.reshape(-1, 8),
        joints=ep.q_rad[idx],
        action_t_s=ep.action_t_s,
        source_id="",
        source_path="",
    )


@pytest.mark.slow
def test_expert_set_exports_and_matches_its_files(tmp_path: Path) -> None:
    experts = write_expert_set(tmp_path / "experts", 3, failures=(1,))
    out = tmp_path / "datasets" / "sim"
    events = []
    summary = export_lerobot(tmp_path / "experts", out, "local/sim", progress=events.append)
    assert summary.source_kind == "expert set"
    assert (summary.episodes, summary.frames, summary.fps) == (2, 16, 10)
    assert [s.episode_id for s in summary.skipped] == [1]
    assert summary.skipped[0].failure and "failure" in summary.skipped[0].reason
    assert [(e.done, e.total) for e in events] == [(1, 2), (2, 2)]
    assert summary.size_bytes > 0 and summary.duration_s == pytest.approx(1.6)
    meta, arrays = load_fresh(out, tmp_path, "local/sim")
    assert_matches(meta, arrays, [expected_from_expert(experts[i]) for i in (0, 2)])
    # Resume with failures included appends exactly the skipped one.
    again = export_lerobot(
        tmp_path / "experts", out, "local/sim", resume=True, include_failures=True
    )
    assert again.episodes == 1 and again.total_episodes == 3
    assert sorted(s.reason for s in again.skipped) == ["already exported"] * 2


def test_expert_set_without_images_is_refused(tmp_path: Path) -> None:
    write_expert_set(tmp_path / "experts", 1, images=False)
    with pytest.raises(ExportError, match=r"regenerate it with s2r generate-experts --images"):
        export_lerobot(tmp_path / "experts", tmp_path / "out", "local/x")
    assert not (tmp_path / "out").exists()


def test_source_neither_session_nor_expert_set(tmp_path: Path) -> None:
    (tmp_path / "junk").mkdir()
    for path in (tmp_path / "junk", tmp_path / "missing"):
        with pytest.raises(ExportError) as err:
            export_lerobot(path, tmp_path / "out", "local/x")
        msg = str(err.value)
        assert str(path) in msg and "session.json" in msg and "manifest.json" in msg
        assert "\n" not in msg


def test_existing_output_and_bad_repo_id(tmp_path: Path) -> None:
    write_expert_set(tmp_path / "experts", 1)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("mine")
    with pytest.raises(RequestError, match="folder is not empty; pass resume to continue it"):
        export_lerobot(tmp_path / "experts", tmp_path / "out", "local/x")
    with pytest.raises(RequestError, match="expected NAMESPACE/NAME"):
        export_lerobot(tmp_path / "experts", tmp_path / "out2", "no-slash")
    # --resume or --overwrite on a folder that is not an s2r export is refused, left untouched.
    with pytest.raises(RequestError, match="cannot resume: it is not an s2r dataset export"):
        export_lerobot(tmp_path / "experts", tmp_path / "out", "local/x", resume=True)
    with pytest.raises(RequestError, match="refusing to overwrite a folder that is not"):
        export_lerobot(tmp_path / "experts", tmp_path / "out", "local/x", overwrite=True)
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["notes.txt"]


def test_missing_lerobot_extra_is_one_clear_line(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["lerobot"] = None  # as on a robot-side install without the extra
        from s2r_cli.errors import ExportError
        from s2r_cli.export import ExportRequest, export_lerobot
        from pathlib import Path
        try:
            export_lerobot(ExportRequest(Path({str(tmp_path)!r}), Path({str(tmp_path / "out")!r}), "local/x"))
        except ExportError as exc:
            print(exc)
        """
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    assert "pip install 's2r[lerobot]'" in proc.stdout


# --------------------------------------------------------------------------------- sessions


def write_session(
    folder: Path,
    statuses: list[str],
    *,
    n_chunks: int = 3,
    k: int = 4,
    image_gap: tuple[int, float] | None = None,
) -> list[dict[str, Any]]:
    """A session (``s2r_cli.storage.session``) of bags recorded by the project's EpisodeRecorder, in
    time order as a replay does: state at 100 Hz, then at each action start a chunk (every k),
    target and image.
    ``image_gap=(i, dt)`` records the image of action ``i`` ``dt`` seconds late."""
    from s2r_cli.backends.base import RobotState
    from s2r_cli.recording.writer import EpisodeRecorder
    from s2r_cli.storage.session import Session

    session = Session.create(
        folder,
        kind="replay",
        experts=None,
        backend="test",
        executor="joint",
        config={"camera": {"name": "front"}},
    )
    index = []
    for e, status in enumerate(statuses):
        rng = np.random.default_rng(e)
        n_act = n_chunks * k
        t0 = 50.0 + 10 * e
        act_t = t0 + 0.05 + 0.2 * np.arange(n_act) + rng.uniform(0, 0.004, n_act)
        t_end = act_t[-1] + 0.2
        chunks = np.zeros((n_chunks, k, 8))
        chunks[..., :3] = rng.normal(0, 0.01, (n_chunks, k, 3))
        chunks[..., 6] = 1.0
        chunks[-1, 1:, 7] = 1.0
        actions = chunks.reshape(-1, 8)
        bag = f"bags/episode_{e:06d}"
        meta = {
            "episode_id": e,
            "task": "push_right_blue",
            "instruction": "push the blue cube to the right",
            "experts": None,
            "calibration": None,
            "backend": "test",
            "executor": "joint",
            "config": {"camera": {"name": "front"}},
        }
        late = dict([image_gap]) if image_gap else {}
        events = [(float(t), 0, j) for j, t in enumerate(np.arange(t0, t_end, 0.01))]
        events += [(float(t), 1, i) for i, t in enumerate(act_t)]
        events += [(float(t) + late.get(i, 0.0), 2, i) for i, t in enumerate(act_t)]
        events.sort(key=lambda x: (x[0], x[1]))  # same stamp: the action starts, then its image
        with EpisodeRecorder(folder / bag, meta, t_start_s=t0) as rec:
            for t, kind, i in events:
                if kind == 0:
                    rec.on_state(
                        RobotState(
                            t_s=t,
                            q_rad=np.sin(0.01 * i + np.arange(7)),
                            dq_rad_s=np.zeros(7),
                            T_base_tcp=np.array(
                                [0.4 + 0.001 * i, 0.01 * e, 0.2, 0.0, 1.0, 0.0, 0.0]
                            ),
                            gripper_width_m=0.08 - 0.0001 * i,
                        )
                    )
                elif kind == 1:
                    if i % k == 0:
                        rec.record_chunk(t, chunks[i // k])
                    rec.record_target(t, np.array([0.4, 0, 0.2, 0, 1.0, 0, 0]), actions[i, 7])
                else:
                    rec.record_image(t, frame_image(e, i))
        mark_episode(
            session,
            e,
            status,  # type: ignore[arg-type]
            task=meta["task"],
            instruction=meta["instruction"],
            bag=bag,
            reason="" if status == "success" else "cube not moved",
            t_start_unix=1.7e9 + e,
            duration_s=float(t_end - t0),
            motion_s=float(t_end - t0),
        )
        index.append({"bag": bag})
    return index


def expected_from_bag(path: Path) -> ExportEpisode:
    """What the export must hold for a bag, computed independently of the exporter."""
    from s2r_cli.recording.reader import read_episode_bag

    bag = read_episode_bag(path)
    t = bag.target_t_s

    def asof(stamps: np.ndarray) -> np.ndarray:
        return np.array([np.flatnonzero(stamps <= x + 1e-9)[-1] for x in t])

    return ExportEpisode(
        episode_id=int(bag.metadata["episode_id"]),
        instruction=bag.metadata["instruction"],
        images={"front": bag.images(list(asof(bag.image_t_s)))},
        state=state_rows(
            bag.T_base_tcp[asof(bag.tcp_t_s)], bag.gripper_width_m[asof(bag.gripper_t_s)]
        ),
        action=bag.chunks.reshape(-1, 8)[: len(t)],
        joints=bag.q_rad[asof(bag.joint_t_s)],
        action_t_s=t - bag.t_start_s,
        source_id="",
        source_path=str(path),
    )


@pytest.mark.slow
def test_session_exports_and_matches_its_bags(tmp_path: Path) -> None:
    session = tmp_path / "runs" / "lab"
    index = write_session(session, ["success", "failure", "success", "aborted"])
    out = tmp_path / "datasets" / "real"
    summary = export_lerobot(session, out, "local/real")
    assert summary.source_kind == "session"
    assert (summary.episodes, summary.frames, summary.fps) == (2, 24, 5)
    skipped = {s.episode_id: s for s in summary.skipped}
    assert set(skipped) == {1, 3} and skipped[1].failure and not skipped[3].failure
    assert skipped[3].reason == "aborted: cube not moved"  # the read side's rule, as gap-report
    meta, arrays = load_fresh(out, tmp_path, "local/real")
    expected = [expected_from_bag(session / index[i]["bag"]) for i in (0, 2)]
    assert_matches(meta, arrays, expected)
    # The bag's actions are exactly the chunks the recorder was given.
    assert expected[0].action.shape == (12, 8)
    resumed = export_lerobot(session, out, "local/real", resume=True, include_failures=True)
    assert [w.episode_id for w in resumed.written] == [1]  # aborted stays out


@pytest.mark.slow
def test_stale_image_names_topic_and_time(tmp_path: Path) -> None:
    session = tmp_path / "runs" / "s"
    write_session(session, ["success"], image_gap=(5, 0.1))  # image 5 recorded 0.1 s late
    cfg = ExportConfig(max_image_staleness_s=0.15)
    with pytest.raises(
        BagError,
        match=r"/camera/color/image_raw: latest message before t=\d+\.\d+ s is 0\.2\d\d s old",
    ):
        export_lerobot(session, tmp_path / "out", "local/x", config=cfg)
    assert not (tmp_path / "out").exists()  # nothing written, nothing half-made
    # With a looser bound the earlier image is used.
    summary = export_lerobot(
        session, tmp_path / "out", "local/x", config=ExportConfig(max_image_staleness_s=0.3)
    )
    assert summary.frames == 12


@pytest.mark.slow
def test_corrupt_bag_stops_with_one_line_and_keeps_finished_episodes(tmp_path: Path) -> None:
    session = tmp_path / "runs" / "s"
    index = write_session(session, ["success", "success", "success"], n_chunks=2)
    mcap = next((session / index[1]["bag"]).glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])  # truncated, as after a crash mid-copy
    out = tmp_path / "out"
    with pytest.raises(BagError) as err:
        export_lerobot(session, out, "local/x")
    assert str(session / index[1]["bag"]) in str(err.value) and "\n" not in str(err.value)
    meta, arrays = load_fresh(out, tmp_path, "local/x")
    assert_matches(meta, arrays, [expected_from_bag(session / index[0]["bag"])])


def _frame(ep: ExportEpisode, i: int) -> dict[str, Any]:
    return {
        "observation.images.front": ep.images["front"][i],
        "observation.state": ep.state[i].astype(np.float32),
        "observation.joints": ep.joints[i].astype(np.float32),
        "action": ep.action[i].astype(np.float32),
        "task": ep.instruction,
    }


@pytest.mark.slow
def test_partial_episode_is_discarded_not_encoded_into_the_next(tmp_path: Path) -> None:
    """Frames added for an episode that never got saved (an error or Ctrl-C between add_frame
    and save_episode) must not leak into the next episode, which reuses the episode index and
    so the temporary PNG folder LeRobot encodes from."""
    import pandas as pd

    from s2r_cli.export.lerobot_api import (
        dataset_features,
        discard_partial_episode,
        require_lerobot,
    )
    from s2r_cli.scheduling import calling_thread_scheduling_kept

    LeRobotDataset = require_lerobot()
    out = tmp_path / "ds"
    ds = LeRobotDataset.create(
        REPO, fps=4, features=dataset_features({"front": HW}), root=out, robot_type="fr3"
    )
    junk, good = synthetic_episode(7, 10), synthetic_episode(0, 6)
    for i in range(10):
        ds.add_frame(_frame(junk, i))
    discard_partial_episode(ds)
    assert not list(out.glob("images/*/episode-*"))
    for i in range(6):
        ds.add_frame(_frame(good, i))
    with calling_thread_scheduling_kept():  # LeRobot's video encoding raises it to SCHED_FIFO
        ds.save_episode()
        ds.finalize()
    episodes = pd.read_parquet(next((out / "meta" / "episodes").rglob("*.parquet")))
    assert episodes["videos/observation.images.front/to_timestamp"].tolist() == [
        pytest.approx(6 / 4)
    ]
    meta, arrays = load_fresh(out, tmp_path)
    assert_matches(meta, arrays, [good])


# ------------------------------------------------- the real pipeline: generate -> replay -> export


@pytest.fixture(scope="module")
def generated_experts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real expert set from ``generate_expert_set`` (PyBullet), with images, 64x64 camera."""
    from s2r_cli.config import load_config
    from s2r_cli.experts.generate import GenerateRequest, generate_expert_set

    out = tmp_path_factory.mktemp("gen") / "experts"
    cfg = load_config(overrides=["camera.width=64", "camera.height=64"])
    generate_expert_set(GenerateRequest(out, cfg, "push_left_red", 1, 0, images=True))
    return out


@pytest.mark.slow
def test_generated_expert_set_exports_and_matches(generated_experts: Path, tmp_path: Path) -> None:
    from s2r_cli.experts.expert_set import load_expert_set

    experts = load_expert_set(generated_experts)
    out = tmp_path / "sim"
    summary = export_lerobot(generated_experts, out, "local/sim")
    assert summary.episodes == len(experts.episode_ids) == 1
    ep = experts.load(experts.episode_ids[0])
    assert summary.frames == ep.n_actions
    meta, arrays = load_fresh(out, tmp_path, "local/sim")
    assert_matches(meta, arrays, [expected_from_expert(ep)])


@pytest.mark.slow
def test_sim_replay_session_exports_and_matches(generated_experts: Path, tmp_path: Path) -> None:
    from s2r_cli.config import load_config
    from s2r_cli.rollout import ReplayRequest, replay_session

    cfg = load_config(overrides=["camera.width=64", "camera.height=64"])
    session = tmp_path / "runs" / "sim"
    replay_session(ReplayRequest(generated_experts, session, "sim", cfg, guide=False))
    out = tmp_path / "real"
    summary = export_lerobot(session, out, "local/real")
    bags = sorted((session / "bags").iterdir())
    assert summary.episodes == len(bags) == 1
    meta, arrays = load_fresh(out, tmp_path, "local/real")
    assert_matches(meta, arrays, [expected_from_bag(b) for b in bags])


# ------------------------------------------- an evaluation with a trial stopped at chunk 0


class _RefusedFirstTrial:
    """Trial 0: its first chunk holds a NaN (refused before anything moves: a complete bag
    without /target_pose). Trial 1: one chunk, then a NaN (a failure of 8 frames)."""

    def __init__(self) -> None:
        self.resets = 0
        self.t = 0

    @property
    def metadata(self) -> dict[str, Any]:
        return {"policy": "refused-first", "action_dim": 8, "chunk_size": 8}

    def reset(self, context: Any = None) -> None:
        self.resets += 1
        self.t = 0

    def infer(self, obs: Any) -> dict[str, Any]:
        self.t += 1
        chunk = np.zeros((8, 8))
        chunk[:, 2] = 0.005
        chunk[:, 6] = 1.0
        if self.resets == 1 or self.t > 1:
            chunk[3, 1] = np.nan
        return {"actions": chunk}

    def close(self) -> None:
        pass


def test_trial_stopped_at_chunk_0_is_a_skipped_zero_frame_episode(tmp_path: Path) -> None:
    from s2r_cli.config import load_config
    from s2r_cli.evaluate.engine import EvaluateRequest, evaluate_policy
    from s2r_cli.recording.reader import read_episode_bag
    from s2r_cli.storage.session import Session

    cfg = load_config(overrides=["camera.width=64", "camera.height=64"])
    run = tmp_path / "runs" / "eval"
    request = EvaluateRequest(_RefusedFirstTrial(), "sim", cfg, run, "push_left_red", 2)
    summary = evaluate_policy(request)
    assert [(r.episode_id, r.status, r.chunks) for r in summary.results] == [
        (0, "failure", 0),
        (4, "failure", 1),
    ]
    stopped = Session.open(run).entry(0)
    assert stopped is not None and stopped.bag is not None  # complete, without /target_pose
    assert read_episode_bag(run / stopped.bag, required=()).topic_counts["/target_pose"] == 0

    out = tmp_path / "datasets" / "eval"
    result = export_lerobot(run, out, "local/eval", include_failures=True)
    assert [w.episode_id for w in result.written] == [4] and result.frames == 8
    (skip,) = result.skipped
    assert skip.episode_id == 0
    assert skip.reason == (
        "failure: chunk 0: action 3 field dy is not finite; 0 frames: it stopped before its "
        "first action, nothing to export"
    )
    meta, arrays = load_fresh(out, tmp_path, "local/eval")
    want = expected_from_bag(run / "bags" / "episode_000004")
    assert (meta["num_episodes"], meta["num_frames"]) == (1, 8)
    np.testing.assert_array_equal(arrays["action"], want.action.astype(np.float32))
    np.testing.assert_array_equal(arrays["observation.state"], want.state.astype(np.float32))
    np.testing.assert_array_equal(arrays["observation.joints"], want.joints.astype(np.float32))
    assert meta["tasks"] == [want.instruction] * 8
    got = arrays["img:observation.images.front"].astype(np.float64)
    assert got.shape == want.images["front"].shape == (8, 64, 64, 3)
    assert np.abs(got - want.images["front"]).mean() < 12.0  # decoded video
    # without --include-failures nothing is left to export: one line naming both reasons
    with pytest.raises(
        RequestError, match=r"no episodes to export .*0 frames: .*include_failures would export"
    ):
        export_lerobot(run, tmp_path / "none", "local/none")
