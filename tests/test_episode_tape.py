"""EpisodeTape (s2r_cli.rollout): what an executed episode leaves in the bag, frames rendered
off the motion loop, in order, on one worker thread."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from s2r_cli.backends.factory import Backend, open_backend
from s2r_cli.config import Config
from s2r_cli.execution.executor import Executor
from s2r_cli.geometry.chunks import TargetChunk
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.recording.reader import read_episode_bag
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.runner import EpisodeTape

CFG = Config()
N_ACTIONS = 6


@pytest.fixture(scope="module")
def sim() -> Iterator[Backend]:
    backend = open_backend("sim", CFG)
    try:
        yield backend
    finally:
        backend.close()


def _metadata() -> dict[str, Any]:
    return {
        "episode_id": 0,
        "task": "push_left_red",
        "instruction": "push the red cube to the left",
        "experts": None,
        "calibration": None,
        "backend": "sim",
        "executor": CFG.executor.kind,
        "config": CFG.model_dump(mode="json"),
    }


def _recorder(path: Path, backend: Backend) -> EpisodeRecorder:
    names = getattr(backend.world, "object_names", ())
    return EpisodeRecorder(path, _metadata(), t_start_s=backend.driver.now_s(), object_names=names)


def _plan(backend: Backend) -> tuple[Executor, Any, NDArray[np.float64]]:
    """A short executed path: N_ACTIONS targets 1 cm apart along +y, the gripper closing at
    the third (two motions: the executor pauses where the gripper changes)."""
    kin = FR3Kinematics(CFG.robot.tcp_offset_m, CFG.robot.tcp_yaw_rad)
    executor = Executor(kin, CFG.executor, CFG.safety)
    state = backend.driver.state()
    poses = np.repeat(state.T_base_tcp[None], N_ACTIONS, axis=0)
    poses[:, 1] += 0.01 * np.arange(1, N_ACTIONS + 1)
    grip = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    plan = executor.plan(state.T_base_tcp, state.q_rad, TargetChunk(poses, grip), False)
    chunk = np.zeros((N_ACTIONS, 8))
    chunk[:, 6] = 1.0
    return executor, plan, chunk


class _Camera:
    """A camera whose frames say which capture they are (every pixel = the capture's number),
    and which thread captured / rendered them. ``fail_at``: that capture's render raises."""

    def __init__(self, delays_s: list[float], fail_at: int | None = None) -> None:
        self.delays_s = delays_s
        self.fail_at = fail_at
        self.captured_on: list[str] = []
        self.rendered_on: list[str] = []
        self.rendered: list[int] = []
        self.name, self.width, self.height = "fake", 16, 16

    def capture(self) -> Callable[[], NDArray[np.uint8]]:
        i = len(self.captured_on)
        self.captured_on.append(threading.current_thread().name)

        def render() -> NDArray[np.uint8]:
            time.sleep(self.delays_s[i % len(self.delays_s)])
            self.rendered_on.append(threading.current_thread().name)
            if i == self.fail_at:
                raise RuntimeError(f"render {i} failed")
            self.rendered.append(i)
            return np.full((self.height, self.width, 3), i, dtype=np.uint8)

        return render

    def frame(self) -> NDArray[np.uint8]:
        return self.capture()()


class _WithCamera:
    """The real sim backend's driver and world, with another camera."""

    def __init__(self, backend: Backend, camera: _Camera) -> None:
        self._backend, self.camera = backend, camera
        self.name, self.realtime = backend.name, None
        self.driver, self.world = backend.driver, backend.world


def test_an_executed_episode_leaves_targets_chunks_frames_and_objects_on_one_stamp(
    sim: Backend, tmp_path: Path
) -> None:
    sim.reset()  # type: ignore[attr-defined]
    executor, plan, chunk = _plan(sim)
    bag = tmp_path / "ep"
    stamps: list[float] = []
    with _recorder(bag, sim) as rec, EpisodeTape(rec, sim) as tape:

        def hook(action: Any) -> None:
            stamps.append(sim.driver.now_s())
            tape.action_start(action, chunk if action.index == 0 else None)

        executor.run(sim.driver, plan, rec, hook)
        t_end = tape.snapshot()
    ep = read_episode_bag(bag)

    # one target per action, in order, on the driver's clock at the action's start
    assert len(stamps) == N_ACTIONS
    assert all(a < b for a, b in zip(stamps, [*stamps[1:], t_end], strict=True))
    np.testing.assert_allclose(ep.target_t_s, stamps)
    np.testing.assert_allclose(ep.target_T_base_tcp, [a.T_base_target for a in plan.actions])
    np.testing.assert_array_equal(ep.target_g, [0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(ep.chunk_t_s, stamps[:1])
    np.testing.assert_allclose(ep.chunks[0], chunk)
    # a frame and the object poses at every action start and at the snapshot, same stamps
    np.testing.assert_allclose(ep.image_t_s, [*stamps, t_end])
    np.testing.assert_allclose(ep.object_t_s, [*stamps, t_end])
    assert ep.n_images == N_ACTIONS + 1
    assert ep.image(0).shape == (CFG.camera.height, CFG.camera.width, 3)
    # the snapshot also recorded the measured state at its stamp; the final object poses are
    # the world's
    assert ep.joint_t_s[-1] == pytest.approx(t_end)
    final = sim.world.object_poses()
    assert final is not None
    for j, name in enumerate(ep.object_names):
        np.testing.assert_allclose(ep.object_poses[-1, j], final[name], atol=1e-9)


def test_snapshot_records_what_a_policy_was_shown(sim: Backend, tmp_path: Path) -> None:
    sim.reset()  # type: ignore[attr-defined]
    shown = np.full((CFG.camera.height, CFG.camera.width, 3), 7, dtype=np.uint8)
    poses = {n: np.array([0.5, 0.0, 0.025, 0.0, 0.0, 0.0, 1.0]) for n in ("red", "blue")}
    state = sim.driver.state()
    bag = tmp_path / "ep"
    with _recorder(bag, sim) as rec, EpisodeTape(rec, sim) as tape:
        t = tape.snapshot(state=state, image=shown, object_poses=poses)
    ep = read_episode_bag(bag, required=())
    np.testing.assert_allclose(ep.image_t_s, [t])
    np.testing.assert_array_equal(ep.image(0), shown)
    np.testing.assert_allclose(ep.object_poses[0], [poses[n] for n in ep.object_names])
    np.testing.assert_allclose(ep.q_rad[-1], state.q_rad)


def test_frames_render_in_capture_order_on_one_worker_thread(sim: Backend, tmp_path: Path) -> None:
    sim.reset()  # type: ignore[attr-defined]
    # renders of very different lengths: a pool of several threads would finish out of order
    camera = _Camera(delays_s=[0.05, 0.0, 0.03, 0.0, 0.01])
    backend = _WithCamera(sim, camera)
    bag = tmp_path / "ep"
    n = 10
    stamps = []
    with _recorder(bag, sim) as rec, EpisodeTape(rec, backend) as tape:  # type: ignore[arg-type]
        for i in range(n):
            stamps.append(0.01 * (i + 1) + sim.driver.now_s())
            tape.frame(stamps[-1])
        # capturing did not wait for rendering
        assert len(camera.rendered) < n
    assert camera.rendered == list(range(n))
    assert set(camera.captured_on) == {threading.current_thread().name}
    assert len(set(camera.rendered_on)) == 1
    assert camera.rendered_on[0] != threading.current_thread().name
    assert camera.rendered_on[0].startswith("s2r-frames")
    ep = read_episode_bag(bag, required=())
    np.testing.assert_allclose(ep.image_t_s, stamps)
    np.testing.assert_array_equal(ep.images(range(n))[:, 0, 0, 0], np.arange(n))


def test_close_waits_for_every_pending_frame(sim: Backend, tmp_path: Path) -> None:
    sim.reset()  # type: ignore[attr-defined]
    camera = _Camera(delays_s=[0.3])
    backend = _WithCamera(sim, camera)
    with _recorder(tmp_path / "ep", sim) as rec:
        tape = EpisodeTape(rec, backend)  # type: ignore[arg-type]
        for i in range(3):
            tape.frame(float(i) + 1.0)
        assert camera.rendered == []
        tape.close()
        assert camera.rendered == [0, 1, 2]  # all done when close returns, recorder still open
    assert read_episode_bag(tmp_path / "ep", required=()).n_images == 3


def test_a_render_failure_is_re_raised_by_wait(sim: Backend, tmp_path: Path) -> None:
    sim.reset()  # type: ignore[attr-defined]
    camera = _Camera(delays_s=[0.0], fail_at=1)
    backend = _WithCamera(sim, camera)
    with _recorder(tmp_path / "ep", sim) as rec:
        tape = EpisodeTape(rec, backend)  # type: ignore[arg-type]
        for i in range(3):
            tape.frame(float(i) + 1.0)
        with pytest.raises(RuntimeError, match="render 1 failed"):
            tape.wait()
        assert camera.rendered[:1] == [0]  # the frame before it was rendered
        tape.wait()  # the failure was reported once
        tape.close()


def test_leaving_the_with_block_reports_a_render_failure(sim: Backend, tmp_path: Path) -> None:
    sim.reset()  # type: ignore[attr-defined]
    backend = _WithCamera(sim, _Camera(delays_s=[0.0], fail_at=0))
    with (
        pytest.raises(RuntimeError, match="render 0"),
        _recorder(tmp_path / "ep", sim) as rec,
        EpisodeTape(rec, backend) as tape,  # type: ignore[arg-type]
    ):
        tape.frame(1.0)


def test_the_exception_in_flight_is_the_one_reported(sim: Backend, tmp_path: Path) -> None:
    """A render failure while the episode is already failing does not mask that failure."""
    sim.reset()  # type: ignore[attr-defined]
    backend = _WithCamera(sim, _Camera(delays_s=[0.0], fail_at=0))
    with (
        pytest.raises(KeyError, match="episode"),
        _recorder(tmp_path / "ep", sim) as rec,
        EpisodeTape(rec, backend) as tape,  # type: ignore[arg-type]
    ):
        tape.frame(1.0)
        raise KeyError("episode failed")
