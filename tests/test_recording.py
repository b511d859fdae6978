"""Episode bags: write with EpisodeRecorder, read back with rosbags' AnyReader and read_episode_bag."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer

from s2r_cli.backends.base import RobotState
from s2r_cli.errors import BagError
from s2r_cli.recording import topics as tp
from s2r_cli.recording.cdr import typestore
from s2r_cli.recording.reader import asof_index, asof_indices, read_episode_bag
from s2r_cli.recording.writer import EpisodeRecorder

RATE_HZ = 200.0
N_STATES = 400  # 2 s
T0 = 1000.0  # backend clock at episode start
K = 8
M = 4  # chunks
OBJECT_NAMES = ("red_cube", "blue_cube")
IMG_H, IMG_W = 24, 32
MAGIC = b"\x89MCAP\x30\r\n"


def metadata(episode_id: int = 3) -> dict:
    return {
        "episode_id": episode_id,
        "task": "push_left_red",
        "instruction": "push the red cube to the left",
        "experts": "/data/experts",
        "calibration": {"red_cube": np.array([0.5, 0.1, 0.02, 0, 0, 0, 1.0])},
        "backend": "lab",
        "executor": "ik_joint",
        "config": {"speed": 0.2, "step_m": 0.01},
    }


def synthetic(seed: int = 0) -> dict:
    """Deterministic synthetic episode data (all times on the backend clock)."""
    rng = np.random.default_rng(seed)
    t_state = T0 + np.arange(N_STATES) / RATE_HZ
    q = rng.uniform(-1, 1, (N_STATES, 7))
    dq = rng.uniform(-1, 1, (N_STATES, 7))
    quat = rng.normal(size=(N_STATES, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    tcp = np.hstack([rng.uniform(0.2, 0.6, (N_STATES, 3)), quat])
    width = rng.uniform(0.0, 0.08, N_STATES)
    n_act = M * K
    t_act = T0 + 0.01 + np.arange(n_act) * (1.9 / n_act)
    tq = rng.normal(size=(n_act, 4))
    tq /= np.linalg.norm(tq, axis=1, keepdims=True)
    targets = np.hstack([rng.uniform(0.2, 0.6, (n_act, 3)), tq])
    g = (np.arange(n_act) % 16 >= 8).astype(np.float64)
    chunks = rng.normal(size=(M, K, 8))
    images = rng.integers(0, 256, (n_act, IMG_H, IMG_W, 3), dtype=np.uint8)
    t_obj = T0 + np.arange(20) * 0.1
    objects = rng.normal(size=(20, len(OBJECT_NAMES), 7))
    return dict(
        t_state=t_state, q=q, dq=dq, tcp=tcp, width=width, t_act=t_act, targets=targets, g=g,
        chunks=chunks, images=images, t_obj=t_obj, objects=objects,
    )  # fmt: skip


def write_episode(path: Path, d: dict) -> EpisodeRecorder:
    """States from a sampler thread while the main thread records targets, chunks and images."""
    rec = EpisodeRecorder(path, metadata(), t_start_s=T0, object_names=OBJECT_NAMES)

    def sampler() -> None:
        for i in range(N_STATES):
            rec.on_state(
                RobotState(d["t_state"][i], d["q"][i], d["dq"][i], d["tcp"][i], d["width"][i])
            )

    with rec:
        th = threading.Thread(target=sampler)
        th.start()
        for i in range(M * K):
            t = d["t_act"][i]
            if i % K == 0:
                rec.record_chunk(t, d["chunks"][i // K])
            rec.record_target(t, d["targets"][i], d["g"][i])
            rec.record_image(t, d["images"][i])
        for j in range(len(d["t_obj"])):
            rec.record_objects(d["t_obj"][j], dict(zip(OBJECT_NAMES, d["objects"][j], strict=True)))
        th.join()
    return rec


@pytest.fixture(scope="module")
def data() -> dict:
    return synthetic()


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory, data: dict) -> Path:
    path = tmp_path_factory.mktemp("session") / "bags" / "episode_000003"
    rec = write_episode(path, data)
    assert rec.result_path == path
    return path


def ns(t: float) -> int:
    return round(t * 1e9)


# -- the bag on disk -------------------------------------------------------------------------------


def test_bag_folder_is_valid_rosbag2_mcap(bag: Path) -> None:
    files = sorted(p.name for p in bag.iterdir())
    assert files == ["episode_000003.mcap", "metadata.yaml"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["episode_000003.mcap"]
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    types = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
        for t in info["topics_with_message_count"]
    }
    assert types == tp.MSGTYPES
    assert counts[tp.JOINT_STATES] == N_STATES
    assert counts[tp.TARGET_POSE] == counts[tp.GRIPPER_COMMAND] == M * K
    assert counts[tp.ACTION_CHUNK] == M
    assert counts[tp.EPISODE] == 1
    assert info["message_count"] == sum(counts.values())
    assert info["custom_data"]["s2r.recording"] == "complete"
    assert info["starting_time"]["nanoseconds_since_epoch"] == ns(T0)
    raw = (bag / "episode_000003.mcap").read_bytes()
    assert raw.startswith(MAGIC) and raw.endswith(MAGIC)  # complete file: footer written
    # no temporary leftovers beside the bag
    assert sorted(p.name for p in bag.parent.iterdir()) == ["episode_000003"]


def test_anyreader_reads_values_back_exactly(bag: Path, data: dict) -> None:
    got: dict[str, list] = {}
    with AnyReader([bag], default_typestore=typestore()) as reader:
        assert {c.topic for c in reader.connections} == set(tp.MSGTYPES)
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            header = getattr(msg, "header", None)
            if header is not None:  # one clock: header stamp == bag timestamp
                assert header.stamp.sec * 10**9 + header.stamp.nanosec == t
            got.setdefault(conn.topic, []).append((t, msg))

    js = got[tp.JOINT_STATES]
    assert [t for t, _ in js] == [ns(x) for x in data["t_state"]]
    assert list(js[0][1].name) == list(tp.JOINT_NAMES)
    for i, (_, m) in enumerate(js):
        assert m.position.dtype == np.float64
        np.testing.assert_array_equal(m.position[:7], data["q"][i])
        assert m.position[7] == data["width"][i] / 2
        np.testing.assert_array_equal(m.velocity[:7], data["dq"][i])
        assert np.isnan(m.velocity[7]) and m.effort.size == 0
    for i, (_, m) in enumerate(got[tp.TCP_POSE]):
        assert m.header.frame_id == tp.FRAME_BASE
        p, o = m.pose.position, m.pose.orientation
        np.testing.assert_array_equal([p.x, p.y, p.z, o.x, o.y, o.z, o.w], data["tcp"][i])
    np.testing.assert_array_equal([m.position[0] for _, m in got[tp.GRIPPER_WIDTH]], data["width"])
    assert [t for t, _ in got[tp.TARGET_POSE]] == [ns(x) for x in data["t_act"]]
    np.testing.assert_array_equal([m.position[0] for _, m in got[tp.GRIPPER_COMMAND]], data["g"])
    for i, (_, m) in enumerate(got[tp.TARGET_POSE]):
        p, o = m.pose.position, m.pose.orientation
        np.testing.assert_array_equal([p.x, p.y, p.z, o.x, o.y, o.z, o.w], data["targets"][i])
    for i, (_, m) in enumerate(got[tp.ACTION_CHUNK]):
        assert [(d.label, d.size, d.stride) for d in m.layout.dim] == [
            ("actions", K, 8 * K),
            ("action", 8, 8),
        ]
        np.testing.assert_array_equal(m.data.reshape(K, 8), data["chunks"][i])
    for i, (_, m) in enumerate(got[tp.IMAGE]):
        assert (m.height, m.width, m.step, m.encoding, m.is_bigendian) == (
            IMG_H,
            IMG_W,
            3 * IMG_W,
            "rgb8",
            0,
        )
        assert m.header.frame_id == tp.FRAME_CAMERA
        np.testing.assert_array_equal(m.data.reshape(IMG_H, IMG_W, 3), data["images"][i])
    for j, (_, m) in enumerate(got[tp.OBJECTS]):
        poses = [[p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                  p.orientation.z, p.orientation.w] for p in m.poses]  # fmt: skip
        np.testing.assert_array_equal(poses, data["objects"][j])
    ((t_meta, meta_msg),) = got[tp.EPISODE]
    assert t_meta == ns(T0)
    meta = json.loads(meta_msg.data)
    assert meta["format"] == tp.EPISODE_FORMAT and meta["object_names"] == list(OBJECT_NAMES)
    assert meta["calibration"]["red_cube"] == [0.5, 0.1, 0.02, 0, 0, 0, 1.0]


def test_read_episode_bag_matches_what_was_recorded(bag: Path, data: dict) -> None:
    ep = read_episode_bag(bag)
    assert ep.metadata["task"] == "push_left_red" and ep.metadata["episode_id"] == 3
    assert ep.t_start_s == pytest.approx(T0, abs=1e-9)
    assert ep.joint_names == tp.JOINT_NAMES
    for t_s in (ep.joint_t_s, ep.tcp_t_s, ep.gripper_t_s):
        np.testing.assert_allclose(t_s, data["t_state"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ep.q_rad, data["q"])
    np.testing.assert_array_equal(ep.dq_rad_s, data["dq"])
    np.testing.assert_array_equal(ep.T_base_tcp, data["tcp"])
    np.testing.assert_array_equal(ep.gripper_width_m, data["width"])
    np.testing.assert_allclose(ep.target_t_s, data["t_act"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ep.target_T_base_tcp, data["targets"])
    np.testing.assert_array_equal(ep.target_g, data["g"])
    np.testing.assert_allclose(ep.chunk_t_s, data["t_act"][::K], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(ep.chunks, data["chunks"])
    assert ep.chunks.shape == (M, K, 8) and ep.q_rad.dtype == np.float64
    assert ep.object_names == OBJECT_NAMES
    np.testing.assert_array_equal(ep.object_poses, data["objects"])
    np.testing.assert_allclose(ep.object_t_s, data["t_obj"], rtol=0, atol=1e-9)
    assert ep.topic_counts[tp.IMAGE] == ep.n_images == M * K
    assert not ep.q_rad.flags.writeable  # read-only: a frozen result


def test_images_are_read_lazily_by_index_and_asof(bag: Path, data: dict) -> None:
    ep = read_episode_bag(bag)
    np.testing.assert_allclose(ep.image_t_s, data["t_act"], rtol=0, atol=1e-9)
    img = ep.image(5)
    assert img.dtype == np.uint8 and img.shape == (IMG_H, IMG_W, 3)
    np.testing.assert_array_equal(img, data["images"][5])
    np.testing.assert_array_equal(ep.images([7, 0, 31]), data["images"][[7, 0, 31]])
    # as-of: the action start time itself, and just before the next frame
    np.testing.assert_array_equal(ep.image_asof(data["t_act"][9], 0.01), data["images"][9])
    t_between = data["t_act"][9] + 0.5 * (data["t_act"][10] - data["t_act"][9])
    np.testing.assert_array_equal(ep.image_asof(t_between, 1.0), data["images"][9])
    with pytest.raises(BagError, match=r"/camera/color/image_raw.*old"):
        ep.image_asof(t_between, 1e-4)
    with pytest.raises(IndexError):
        ep.image(M * K)


def test_asof_index_rules() -> None:
    stamps = np.array([1.0, 2.0, 3.0])
    assert asof_index(stamps, 2.0, 0.1, topic="/x") == 1  # at
    assert asof_index(stamps, 2.5, 1.0, topic="/x") == 1  # before
    assert asof_index(stamps, 9.0, 10.0, topic="/x") == 2
    assert asof_indices(stamps, [1.0, 3.0, 2.9], 1.0).tolist() == [0, 2, 1]
    with pytest.raises(BagError, match=r"^/tcp_pose: no message at or before t=0\.5"):
        asof_index(stamps, 0.5, 1.0, topic="/tcp_pose")
    with pytest.raises(
        BagError, match=r"^/tcp_pose: latest message before t=2\.500000 s is 0\.500 s old"
    ):
        asof_index(stamps, 2.5, 0.2, topic="/tcp_pose")
    with pytest.raises(BagError, match="no messages"):
        asof_index(np.array([]), 1.0, 1.0, topic="/y")


# -- bad bags ----------------------------------------------------------------------------------------


def _copy_bag(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    return dst


def test_missing_folder_and_non_bag_folder(tmp_path: Path) -> None:
    with pytest.raises(BagError, match=r"episode_000009: episode bag does not exist"):
        read_episode_bag(tmp_path / "episode_000009")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match=r"empty: not a rosbag2 folder \(no metadata.yaml\)"):
        read_episode_bag(tmp_path / "empty")


@pytest.mark.parametrize("keep", [0.5, 0.97, 0.0])
def test_truncated_bag_is_a_bag_error(bag: Path, tmp_path: Path, keep: float) -> None:
    broken = _copy_bag(bag, tmp_path / "broken")
    mcap = broken / "episode_000003.mcap"
    raw = mcap.read_bytes()
    mcap.write_bytes(raw[: int(len(raw) * keep)])
    with pytest.raises(BagError, match=rf"^{broken}: cannot read bag"):
        read_episode_bag(broken)


def test_corrupted_bytes_are_a_bag_error(bag: Path, tmp_path: Path) -> None:
    broken = _copy_bag(bag, tmp_path / "broken")
    mcap = broken / "episode_000003.mcap"
    raw = bytearray(mcap.read_bytes())
    raw[-200:-9] = b"\xff" * 191  # smash the summary section, keep the magic
    mcap.write_bytes(bytes(raw))
    with pytest.raises(BagError, match=rf"^{broken}: cannot read bag"):
        read_episode_bag(broken)


def test_garbage_metadata_yaml_is_a_bag_error(bag: Path, tmp_path: Path) -> None:
    broken = _copy_bag(bag, tmp_path / "broken")
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match=rf"^{broken}: cannot read bag"):
        read_episode_bag(broken)


def test_required_topic_without_messages_is_named(tmp_path: Path) -> None:
    path = tmp_path / "bags" / "episode_000000"
    with EpisodeRecorder(path, metadata(0), t_start_s=1.0) as rec:
        rec.on_state(
            RobotState(1.0, np.zeros(7), np.zeros(7), np.array([0, 0, 0.5, 0, 0, 0, 1.0]), 0.0)
        )
        rec.record_target(1.0, [0, 0, 0.5, 0, 0, 0, 1], 0)
        rec.record_chunk(1.0, np.zeros((K, 8)))
    with pytest.raises(
        BagError, match=rf"^{path}: required topic /camera/color/image_raw is present but empty"
    ):
        read_episode_bag(path)
    ep = read_episode_bag(path, required=())  # an inspection of what is there still works
    assert ep.n_images == 0 and ep.q_rad.shape == (1, 7) and ep.object_poses.shape == (0, 0, 7)


def test_bag_without_s2r_topics_names_the_missing_topic(tmp_path: Path) -> None:
    path = tmp_path / "foreign"
    ts = typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.write(
            conn,
            5,
            ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"),
        )
    with pytest.raises(BagError, match=rf"^{path}: required topic /s2r/episode is missing"):
        read_episode_bag(path)


# -- interrupted and failed recordings ---------------------------------------------------------------


def _some_recording(rec: EpisodeRecorder, n: int = 50) -> None:
    for i in range(n):
        rec.on_state(
            RobotState(
                2.0 + i / 100, np.zeros(7), np.zeros(7), np.array([0, 0, 0.5, 0, 0, 0, 1.0]), 0.04
            )
        )
    rec.record_chunk(2.0, np.zeros((K, 8)))
    rec.record_target(2.0, [0, 0, 0.5, 0, 0, 0, 1], 1)
    rec.record_image(2.0, np.zeros((4, 4, 3), np.uint8))


@pytest.mark.parametrize("exc", [RuntimeError("robot fault"), KeyboardInterrupt()])
def test_exception_mid_episode_leaves_no_bag_at_final_path(
    tmp_path: Path, exc: BaseException
) -> None:
    path = tmp_path / "bags" / "episode_000001"
    rec = EpisodeRecorder(path, metadata(1), t_start_s=2.0)
    with pytest.raises(type(exc)), rec:
        _some_recording(rec)
        raise exc
    assert not path.exists()
    assert rec.status == "aborted" and rec.result_path == rec.aborted_path
    assert sorted(p.name for p in path.parent.iterdir()) == ["episode_000001.aborted"]
    info = yaml.safe_load((rec.aborted_path / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"
    ]
    assert info["custom_data"]["s2r.recording"] == "aborted"
    expected = (
        "interrupted (Ctrl-C)"
        if isinstance(exc, KeyboardInterrupt)
        else "RuntimeError: robot fault"
    )
    assert info["custom_data"]["s2r.abort_reason"] == expected
    ep = read_episode_bag(rec.aborted_path)  # the aborted bag is complete and readable
    assert ep.q_rad.shape == (50, 7)

    # the episode is redone: the new bag lands at the final path and the aborted one goes
    with EpisodeRecorder(path, metadata(1), t_start_s=3.0) as rec2:
        _some_recording(rec2)
    assert sorted(p.name for p in path.parent.iterdir()) == ["episode_000001"]
    assert read_episode_bag(path).t_start_s == pytest.approx(3.0)


CRASH_SCRIPT = """
import os, sys, numpy as np
from s2r_cli.backends.base import RobotState
from s2r_cli.recording.writer import EpisodeRecorder
md = dict(episode_id=2, task="t", instruction="i", experts=None, calibration=None,
          backend="lab", executor="ik", config={})
rec = EpisodeRecorder(sys.argv[1], md, t_start_s=1.0).open()
for i in range(3000):
    rec.on_state(RobotState(1 + i / 100, np.zeros(7), np.zeros(7), np.array([0, 0, .5, 0, 0, 0, 1.]), 0.))
rec.record_image(1.0, np.zeros((256, 256, 3), np.uint8))
import time; time.sleep(0.5)
os._exit(3)  # hard crash: no close, no abort, no cleanup
"""


def test_hard_crash_leaves_only_a_hidden_partial_which_the_next_run_removes(tmp_path: Path) -> None:
    path = tmp_path / "bags" / "episode_000002"
    proc = subprocess.run(
        [sys.executable, "-c", CRASH_SCRIPT, str(path)], capture_output=True, timeout=60
    )
    assert proc.returncode == 3, proc.stderr.decode()
    assert not path.exists()
    leftovers = [p.name for p in path.parent.iterdir()]
    assert len(leftovers) == 1 and leftovers[0].startswith(".episode_000002.partial-")
    with EpisodeRecorder(path, metadata(2), t_start_s=5.0) as rec:
        _some_recording(rec)
    assert sorted(p.name for p in path.parent.iterdir()) == ["episode_000002"]
    read_episode_bag(path)


def test_refuses_to_overwrite_an_existing_bag(bag: Path) -> None:
    with pytest.raises(BagError, match="a bag already exists there"):
        EpisodeRecorder(bag, metadata(), t_start_s=T0).open()


def test_write_failure_surfaces_on_main_thread_and_discards_bag(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "bags" / "episode_000004"
    rec = EpisodeRecorder(path, metadata(4), t_start_s=1.0).open()

    def boom(*_a: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rec._encoder, "image", boom)
    rec.record_image(1.0, np.zeros((4, 4, 3), np.uint8))
    rec._thread.join(timeout=5)  # the writer thread stopped on the error
    # the sampler thread is never disturbed ...
    rec.on_state(
        RobotState(1.0, np.zeros(7), np.zeros(7), np.array([0, 0, 0.5, 0, 0, 0, 1.0]), 0.0)
    )
    # ... the main thread hears about it at the next call and at close
    with pytest.raises(BagError, match="No space left"):
        rec.record_target(1.0, [0, 0, 0.5, 0, 0, 0, 1], 0)
    with pytest.raises(BagError, match=r"recording failed, bag discarded.*No space left"):
        rec.close()
    assert list(path.parent.iterdir()) == []


def test_input_validation(tmp_path: Path) -> None:
    path = tmp_path / "bags" / "episode_000005"
    with pytest.raises(ValueError, match=r"missing keys \['config'\]"):
        EpisodeRecorder(path, {k: v for k, v in metadata().items() if k != "config"}, t_start_s=0.0)
    with pytest.raises(ValueError, match="set by the recorder"):
        EpisodeRecorder(path, {**metadata(), "format": "x"}, t_start_s=0.0)
    rec = EpisodeRecorder(path, metadata(5), t_start_s=1.0, object_names=OBJECT_NAMES).open()
    pose = [0, 0, 0.5, 0, 0, 0, 1]
    with pytest.raises(ValueError, match="uint8"):
        rec.record_image(1.0, np.zeros((4, 4, 3), np.float32))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        rec.record_image(1.0, np.zeros((4, 4), np.uint8))
    rec.record_image(1.0, np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        rec.record_image(1.1, np.zeros((5, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="NaN"):
        rec.record_target(1.0, [np.nan, 0, 0, 0, 0, 0, 1], 0)
    with pytest.raises(ValueError, match="g: expected 0"):
        rec.record_target(1.0, pose, 0.5)
    with pytest.raises(ValueError, match=r"t_s: expected a finite time"):
        rec.record_target(-1.0, pose, 0)
    rec.record_chunk(1.0, np.zeros((K, 8)))
    with pytest.raises(ValueError, match=r"state.dq_rad_s: expected an array of shape \(7,\)"):
        rec.on_state(RobotState(1.0, np.zeros(7), np.zeros(6), np.array(pose, float), 0.0))
    with pytest.raises(ValueError, match="k=4"):
        rec.record_chunk(1.0, np.zeros((4, 8)))
    with pytest.raises(ValueError, match="expected keys"):
        rec.record_objects(1.0, {"red_cube": pose})
    rec.close()
    # after close: records are refused, late sampler samples are dropped quietly
    with pytest.raises(BagError, match="recorder is closed"):
        rec.record_target(2.0, pose, 0)
    rec.on_state(RobotState(2.0, np.zeros(7), np.zeros(7), np.array(pose, float), 0.0))
    assert rec.late_samples == 1


def test_recorder_does_not_keep_references_to_caller_image_buffers(tmp_path: Path) -> None:
    path = tmp_path / "bags" / "episode_000006"
    img = np.full((4, 4, 3), 7, np.uint8)
    target = np.array([0, 0, 0.5, 0, 0, 0, 1.0])
    with EpisodeRecorder(path, metadata(6), t_start_s=1.0) as rec:
        rec.on_state(RobotState(1.0, np.ones(7), np.ones(7), target.copy(), 0.0))
        rec.record_image(1.0, img)
        rec.record_target(1.0, target, 0)
        img[:] = 0  # a camera reusing its buffer
        target[:3] = 9.0
        rec.record_chunk(1.0, np.zeros((K, 8)))
    ep = read_episode_bag(path)
    assert (ep.image(0) == 7).all() and ep.target_T_base_tcp[0, 2] == 0.5


def test_partial_folder_is_hidden_while_recording(tmp_path: Path) -> None:
    path = tmp_path / "bags" / "episode_000007"
    with EpisodeRecorder(path, metadata(7), t_start_s=1.0) as rec:
        _some_recording(rec)
        names = [p.name for p in path.parent.iterdir()]
        assert names == [f".episode_000007.partial-{os.getpid()}"]
        assert not path.exists()
    assert path.exists()


def test_unix_epoch_clock_stamps_round_trip_exactly(tmp_path: Path) -> None:
    """The lab/fr3 driver clock is monotonic anchored to the Unix epoch (~1.7e9 s), where
    ``t * 1e9`` exceeds float64's integer precision: stamps must still be exact."""
    path = tmp_path / "bags" / "episode_000008"
    t0 = 1_765_000_000.123456
    t = t0 + np.cumsum(np.full(300, 0.01))
    pose = np.array([0, 0, 0.5, 0, 0, 0, 1.0])
    with EpisodeRecorder(path, metadata(8), t_start_s=t0) as rec:
        for x in t:
            rec.on_state(RobotState(float(x), np.zeros(7), np.zeros(7), pose, 0.0))
        for x in t[::30]:
            rec.record_target(float(x), pose, 0)
            rec.record_image(float(x), np.zeros((2, 2, 3), np.uint8))
        rec.record_chunk(float(t[0]), np.zeros((K, 8)))
    ep = read_episode_bag(path)
    np.testing.assert_array_equal(ep.joint_t_s, t)
    assert ep.t_start_s == t0
    # the exporter's rule: the frame recorded at an action start is found at that action start
    for i, ta in enumerate(ep.target_t_s):
        assert asof_index(ep.image_t_s, ta, 0.0, topic=tp.IMAGE) == i
        assert asof_index(ep.tcp_t_s, ta, 0.0, topic=tp.TCP_POSE) == 30 * i
    with AnyReader([path]) as reader:
        conn = next(c for c in reader.connections if c.topic == tp.TCP_POSE)
        (_, stamp, raw), *_ = reader.messages(connections=[conn])
        h = reader.deserialize(raw, conn.msgtype).header.stamp
        assert h.sec * 10**9 + h.nanosec == stamp and h.sec == int(t[0])


def test_reference_mcap_reader_decodes_every_message(bag: Path, data: dict) -> None:
    """Foxglove's own MCAP + ROS 2 decoder libraries (what Foxglove-like tools use) read the
    file: an independent check of the container and of the embedded message definitions.
    Needs the dev extras ``mcap`` and ``mcap-ros2-support``."""
    reader_mod = pytest.importorskip("mcap.reader")
    decoder_mod = pytest.importorskip("mcap_ros2.decoder")
    with open(bag / "episode_000003.mcap", "rb") as f:
        reader = reader_mod.make_reader(f, decoder_factories=[decoder_mod.DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        counts: dict[str, int] = {}
        q = []
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == tp.JOINT_STATES:
                stamp = decoded.header.stamp
                assert stamp.sec * 10**9 + stamp.nanosec == message.log_time
                q.append(list(decoded.position)[:7])
    assert counts[tp.JOINT_STATES] == N_STATES and counts[tp.IMAGE] == M * K
    # every topic but the camera's measured poses (this episode was not measured by a camera)
    assert set(counts) == set(tp.MSGTYPES) - {tp.OBJECTS_MEASURED}
    np.testing.assert_array_equal(q, data["q"])


# -- the two object-pose tracks ----------------------------------------------------------------------


def _objects_bag(path: Path, *, truth: bool, measured: bool, shift_m: float = 0.002) -> Path:
    """A bag whose cubes are recorded as ground truth and/or measured (``shift_m`` off in x)."""
    pose = np.array([0.5, 0.1, 0.025, 0, 0, 0, 1.0])
    with EpisodeRecorder(path, metadata(), t_start_s=2.0, object_names=OBJECT_NAMES) as rec:
        _some_recording(rec)
        for i in range(3):
            t = 2.0 + 0.1 * i
            if truth:
                rec.record_objects(t, dict.fromkeys(OBJECT_NAMES, pose))
            if measured:
                seen = pose + np.array([shift_m, 0, 0, 0, 0, 0, 0])
                rec.record_objects(t, dict.fromkeys(OBJECT_NAMES, seen), measured=True)
    return path


def test_object_tracks_by_source_and_the_camera_error(tmp_path: Path) -> None:
    from s2r_cli.recorded.camera_error import camera_errors_m, summarise_camera_errors

    both = read_episode_bag(_objects_bag(tmp_path / "both", truth=True, measured=True))
    assert both.objects().source == "truth" and both.objects().topic == tp.OBJECTS
    camera = both.objects("camera")
    assert camera.topic == tp.OBJECTS_MEASURED and camera.poses.shape == (3, 2, 7)
    assert camera.poses[0, 0, 0] == pytest.approx(0.502)
    assert camera_errors_m(both) == pytest.approx(np.full(6, 0.002))
    summary = summarise_camera_errors([both])
    assert summary is not None and summary.n == 6 and summary.median_m == pytest.approx(0.002)
    assert "median 2.0 mm" in summary.line()

    real_cell = read_episode_bag(_objects_bag(tmp_path / "real", truth=False, measured=True))
    assert real_cell.objects().source == "camera"  # no ground truth: the camera's
    assert len(real_cell.objects("truth").t_s) == 0
    assert camera_errors_m(real_cell).size == 0 and summarise_camera_errors([real_cell]) is None

    sim = read_episode_bag(_objects_bag(tmp_path / "sim", truth=True, measured=False))
    assert len(sim.objects("camera").t_s) == 0
    with pytest.raises(ValueError, match="object source 'oracle': expected truth or camera"):
        sim.objects("oracle")
