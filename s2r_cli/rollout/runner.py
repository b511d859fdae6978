"""One recorded episode on one open backend: what ``replay`` and ``evaluate`` share.

Both commands must leave the same trace (docs/FORMATS.md, "Session"), so that ``export-lerobot``
and ``gap-report`` read an evaluation session like a replay session. What they share lives here,
once:

* :class:`EpisodeRunner` — backend + kinematics + executor, and the scene set-up before an
  episode (lift clear of the table, open the gripper, place the objects directly or with the
  pointer guide, go to the start configuration);
* :func:`episode_metadata` — the ``/s2r/episode`` metadata (the same keys for both);
* :class:`EpisodeTape` — what every executed action, every observation and the episode end
  leave in the bag (frames rendered off the motion loop).

The recorded episode around them (bag, entry, interruptions) is
:func:`s2r_cli.rollout.episode.record_episode`. The open-loop replay itself (one plan for the
whole episode) is :meth:`EpisodeRunner.execute`; the closed loop (one plan per chunk, from the
measured pose) is :mod:`s2r_cli.evaluate.closed_loop`.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from s2r_cli.backends.base import RobotState, World
from s2r_cli.backends.factory import Backend
from s2r_cli.backends.realtime import RealtimeFigures, RealtimeViolation
from s2r_cli.config import Config
from s2r_cli.execution.executor import ActionPlan, Executor, Plan, plan_open_loop
from s2r_cli.execution.moves import move_tcp_through, move_to_joints
from s2r_cli.experts.episodes import ExpertEpisode
from s2r_cli.geometry.arrays import F64
from s2r_cli.geometry.kinematics import FR3Kinematics
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.rollout.calibrate import (
    CalibrationResult,
    ObjectPlacement,
    PlacementTargets,
    calibrate_scene,
)

EventFn = Callable[[str], None]


@dataclass(frozen=True)
class SceneSetup:
    """How the objects of an episode were placed.

    ``placements``: every object, requested and (where measured) true pose; ``guided``: with the
    pointer guide (then :attr:`calibration` is the guide's result), or placed directly by the
    world (sim: exactly; lab: with the operator's placement error)."""

    placements: CalibrationResult
    guided: bool

    @property
    def calibration(self) -> CalibrationResult | None:
        return self.placements if self.guided else None

    @property
    def placement_error_m(self) -> float | None:
        """Largest horizontal placement error over the objects (``None``: not measured, human)."""
        return self.placements.max_error_m


class EpisodeRunner:
    """Runs episodes on one open backend: shared by ``replay``, ``calibrate`` and ``evaluate``."""

    def __init__(self, backend: Backend, config: Config, on_event: EventFn | None = None) -> None:
        self.backend = backend
        self.config = config
        self.kin = FR3Kinematics(config.robot.tcp_offset_m, config.robot.tcp_yaw_rad)
        self.executor = Executor(self.kin, config.executor, config.safety)
        self.say = on_event or (lambda _m: None)

    # --- episode bracket ----------------------------------------------------------------------

    def begin_episode(self, operator_seed: int) -> None:
        """Before an episode's scene: the world's operator draws its placement errors from
        ``operator_seed`` (so a resumed run places the cubes as an uninterrupted one), and the
        backend's real-time account (lab) starts anew."""
        reseed = getattr(self.backend.world, "reseed", None)
        if callable(reseed):
            reseed(operator_seed)
        realtime = getattr(self.backend, "realtime", None)
        if realtime is not None:
            realtime.reset()

    def end_episode(self) -> RealtimeFigures | None:
        """The episode's real-time figures (``None`` where the backend keeps its own time).
        Raises :class:`RealtimeViolation` if the loop broke its bound during a motion: such an
        episode is aborted, never labelled (call it inside the recorder's ``with``)."""
        realtime = getattr(self.backend, "realtime", None)
        if realtime is None:
            return None
        figures: RealtimeFigures = realtime.figures()
        if figures.violation:
            raise RealtimeViolation(figures.violation)
        return figures

    # --- scene set-up -------------------------------------------------------------------------

    def lift_clear(self) -> None:
        """If the TCP is below the expert's approach height (an episode stopped at the cube, e.g.
        an evaluation that succeeded mid-push), move it straight up to the retract height first,
        through the executor (checked), so that the joint-space move to the next start
        configuration does not sweep through the objects."""
        state = self.backend.driver.state()
        if state.T_base_tcp[2] >= self.config.expert.approach_z_m:
            return
        up = state.T_base_tcp.copy()
        up[2] = self.config.expert.retract_z_m
        self.say(f"lifting the TCP from z={state.T_base_tcp[2]:.3f} m to {up[2]:.3f} m")
        move_tcp_through(self.backend.driver, self.executor, up[None], False, "lift clear")

    def set_scene(
        self,
        object_poses: Mapping[str, ArrayLike],
        q_start_rad: ArrayLike,
        guide: bool,
        pointer_quat_xyzw: ArrayLike,
        start_label: str = "the start configuration",
    ) -> SceneSetup:
        """Lift clear, open the gripper, place the objects (with the pointer guide, or directly
        with ``guide=False``), then bring the arm to ``q_start_rad``."""
        driver, world = self.backend.driver, self.backend.world
        self.lift_clear()
        driver.set_gripper(False)
        poses = {n: np.asarray(T, dtype=np.float64) for n, T in object_poses.items()}
        if guide:
            targets = PlacementTargets.from_poses(poses, np.asarray(pointer_quat_xyzw))
            result = calibrate_scene(self.backend, self.executor, targets, self.config, self.say)
        else:
            placed = []
            for name, T in poses.items():
                true = world.place_object(name, T)
                placed.append(
                    ObjectPlacement(
                        name, T.copy(), None if true is None else np.asarray(true, np.float64)
                    )
                )
            result = CalibrationResult(tuple(placed))
        self.say(f"moving to {start_label}")
        move_to_joints(driver, np.asarray(q_start_rad, dtype=np.float64))
        return SceneSetup(result, guide)

    def prepare(self, ep: ExpertEpisode, guide: bool) -> SceneSetup:
        """The scene of expert episode ``ep`` (objects where its simulation had them, pointed at
        with its initial TCP orientation), the arm at its initial joints."""
        return self.set_scene(
            dict(zip(ep.object_names, ep.init_object_poses, strict=True)),
            ep.init_q_rad,
            guide,
            ep.init_T_base_tcp[3:],
            "the expert's initial configuration",
        )

    # --- open-loop replay ---------------------------------------------------------------------

    def plan(self, ep: ExpertEpisode) -> Plan:
        return plan_open_loop(self.executor, ep.init_T_base_tcp, ep.init_q_rad, ep.chunks)

    def execute(self, ep: ExpertEpisode, plan: Plan, recorder: EpisodeRecorder) -> float:
        """The open-loop replay of ``plan`` (planned from ``ep``); returns the seconds in motion."""
        driver = self.backend.driver
        k = ep.chunks.shape[1]
        flat = ep.chunks.reshape(-1, 8)

        with EpisodeTape(recorder, self.backend) as tape:

            def on_action(action: ActionPlan) -> None:
                i = action.index
                tape.action_start(action, flat[i : i + k] if i % k == 0 else None)

            t0 = driver.now_s()
            # the state before the first action (the driver samples only while it moves): every
            # action start then has a measured state at or before it, as export-lerobot requires
            recorder.on_state(driver.state())
            self.executor.run(driver, plan, recorder, on_action)
            t1 = driver.now_s()
            tape.snapshot()
        return t1 - t0


# --- the bag ----------------------------------------------------------------------------------


def recorded_poses(world: World) -> dict[str, F64] | None:
    """The object poses ``/s2r/objects`` records now: the world's, or for a world measured by
    the camera (``--objects camera``) its ``recorded_poses()`` (the ground truth where the world
    knows it, else the last measurement: no frame rendered inside a motion)."""
    recorded = getattr(world, "recorded_poses", None)
    poses: dict[str, F64] | None = recorded() if callable(recorded) else world.object_poses()
    return poses


def episode_metadata(
    *,
    episode_id: int,
    task: str,
    instruction: str,
    experts: Path | None,
    expert_seed: int | None,
    backend: str,
    config: Config,
    init_T_base_tcp: ArrayLike,
    init_q_rad: ArrayLike,
    calibration: CalibrationResult | None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``/s2r/episode`` metadata of a replay or evaluation episode (same keys for both;
    ``experts``/``expert_seed`` are ``None`` for an episode not taken from an expert set).
    ``extra`` adds command-specific keys (``evaluate``: the policy, trial, seed)."""
    return {
        "episode_id": int(episode_id),
        "task": task,
        "instruction": instruction,
        "experts": None if experts is None else str(Path(experts).resolve()),
        "expert_seed": expert_seed,
        "backend": backend,
        "executor": config.executor.kind,
        "config": config.model_dump(mode="json"),
        "init_T_base_tcp": np.asarray(init_T_base_tcp, dtype=np.float64).tolist(),
        "init_q_rad": np.asarray(init_q_rad, dtype=np.float64).tolist(),
        "calibration": None if calibration is None else calibration.to_json(),
        **dict(extra or {}),
    }


class EpisodeTape:
    """What an executed episode leaves in the bag besides the driver's state samples, written
    without stalling the motion.

    The executor's ``on_action_start`` hook runs inside the driver's sampling loop (lab/fr3:
    franky's motion loop, which also feeds the >= 100 Hz state samples), so a hook that renders a
    frame there starves the state record (seen on the lab: 0.1-0.25 s gaps at every action
    start). Here the hook only records the small messages and freezes the camera
    (:meth:`Camera.capture`, fast); frames render on one worker thread, in order, into the
    recorder (whose ``record_*`` methods are thread-safe). Leaving the ``with`` block waits for
    them, so use it inside the recorder's ``with``::

        with recorder, EpisodeTape(recorder, backend) as tape:
            executor.run(driver, plan, recorder, lambda a: tape.action_start(a, chunk_for(a)))
            tape.snapshot()
    """

    def __init__(self, recorder: EpisodeRecorder, backend: Backend) -> None:
        self.recorder = recorder
        self.backend = backend
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="s2r-frames")
        self._pending: list[Future[None]] = []

    def action_start(self, action: ActionPlan, chunk: ArrayLike | None = None) -> None:
        """At an action's start: the chunk if one is sent now (``/action_chunk``), the target
        and gripper command, a camera frame, the object poses (where the world knows them), all
        on one stamp."""
        t = self.backend.driver.now_s()
        if chunk is not None:
            self.recorder.record_chunk(t, chunk)
        self.recorder.record_target(t, action.T_base_target, 1.0 if action.gripper_closed else 0.0)
        self.frame(t)
        poses = recorded_poses(self.backend.world)
        if poses is not None:
            self.recorder.record_objects(t, poses)

    def frame(self, t_s: float, image: NDArray[np.uint8] | None = None) -> None:
        """A camera frame stamped ``t_s``: ``image`` if already taken, else captured now and
        rendered on the worker thread. A world measured by the camera (``--objects camera``)
        also measures the cubes in that frame, on the worker thread, into
        ``/s2r/objects/measured``."""
        measure = getattr(self.backend.world, "measure_frame", None)

        def record(rgb: NDArray[np.uint8]) -> None:
            self.recorder.record_image(t_s, rgb)
            if callable(measure):
                poses = measure(rgb)
                if poses is not None:
                    self.recorder.record_objects(t_s, poses, measured=True)

        if image is not None and not callable(measure):
            self.recorder.record_image(t_s, image)
            return
        if image is not None:
            taken = image
            self._pending.append(self._pool.submit(lambda: record(taken)))
            return
        render = self.backend.camera.capture()
        self._pending.append(self._pool.submit(lambda: record(render())))

    def snapshot(
        self,
        state: RobotState | None = None,
        image: NDArray[np.uint8] | None = None,
        object_poses: Mapping[str, F64] | None = None,
    ) -> float:
        """The measured state, a camera frame and the object poses now (the episode end, or what
        a closed-loop policy is shown: pass the ``state`` / ``image`` / ``object_poses`` it was
        given). Returns the stamp of the frame."""
        driver = self.backend.driver
        self.recorder.on_state(driver.state() if state is None else state)
        t = driver.now_s()
        self.frame(t, image)
        world = self.backend.world
        # a world measured by the camera records its own rule's poses (recorded_poses)
        measured = hasattr(world, "recorded_poses")
        poses = recorded_poses(world) if object_poses is None or measured else object_poses
        if poses is not None:
            self.recorder.record_objects(t, poses)
        return t

    def wait(self) -> None:
        """Block until every captured frame is recorded; re-raises a render failure."""
        pending, self._pending = self._pending, []
        for future in pending:
            future.result()

    def close(self) -> None:
        try:
            self.wait()
        finally:
            self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> EpisodeTape:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
        if exc_type is None:
            self.close()
            return
        with contextlib.suppress(Exception):  # the exception in flight is the one to report
            self.close()
