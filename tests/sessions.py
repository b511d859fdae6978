"""Sessions for tests and benchmarks: an episode's outcome recorded as the recorders record it,
one :class:`~s2r_cli.storage.session.EpisodeEntry` through :meth:`Session.put`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from s2r_cli.backends.base import RobotState
from s2r_cli.experts.expert_set import load_expert_set
from s2r_cli.recording.writer import EpisodeRecorder
from s2r_cli.storage.session import EpisodeEntry, Session, Status

T0 = 500.0  # backend clock at the start of each recorded episode


def mark_episode(
    session: Session,
    episode_id: int,
    status: Status | str,
    *,
    task: str,
    instruction: str,
    bag: Path | str | None,
    **fields: Any,
) -> EpisodeEntry:
    """Record one episode (``fields``: the other :class:`EpisodeEntry` fields). The entry is
    built unvalidated, so that :meth:`Session.put`, which validates every field, is what
    refuses a bad value (with its :class:`~s2r_cli.errors.SessionError`)."""
    entry = EpisodeEntry.model_construct(
        episode_id=episode_id,
        status=status,
        task=task,
        instruction=instruction,
        bag=None if bag is None else str(bag),
        **fields,
    )
    return session.put(entry)


def record_session(
    path: Path,
    experts: Path,
    *,
    backend: str = "lab",
    kind: str = "replay",
    offset_m: float = 0.0,
    statuses: dict[int, str] | None = None,
    ids: list[int] | None = None,
    with_tcp: bool = True,
    target_shift_m: float = 0.0,
    task_override: dict[int, str] | None = None,
    with_expert_set: bool = True,
    chunks_run: dict[int, int] | None = None,
    chunk_shift: float = 0.0,
    reason: str = "",
    realtime: dict[int, dict[str, Any]] | None = None,
    config: dict[str, Any] | None = None,
) -> Path:
    """A session as ``s2r replay`` (or ``s2r evaluate``, ``kind="evaluate"``) writes it, the
    measured path being the expert's own sim run (offset by ``offset_m`` along x below 5 cm, as
    a contact-phase gap). ``with_expert_set=False``: session.json names no expert set (an
    evaluation on sampled scenes); ``chunks_run``: episode id -> chunks that ran (a trial
    stopped early); ``chunk_shift``: added to every recorded chunk's dx (another policy's);
    ``realtime``: episode id -> its real-time figures (as the lab stores them); ``config``: the
    config the session stores."""
    es = load_expert_set(experts)
    session = Session.create(
        path,
        kind=kind,
        experts=experts if with_expert_set else None,
        backend=backend,
        executor="joint",
        config=config or {},
    )
    for eid in ids if ids is not None else es.episode_ids:
        ep = es.load(eid, with_images=False)
        status = (statuses or {}).get(eid, "success")
        task = (task_override or {}).get(eid, ep.task)
        if status == "aborted":
            mark_episode(
                session,
                eid,
                "aborted",
                task=task,
                instruction=ep.instruction,
                bag=None,
                reason="safety stop",
            )
            continue
        meta = {"episode_id": eid, "task": task, "instruction": ep.instruction, "experts": str(experts),
                "calibration": None, "backend": backend, "executor": "joint", "config": {}}  # fmt: skip
        rec = EpisodeRecorder(
            session.prepare_bag(eid), meta, t_start_s=T0, object_names=ep.object_names
        )
        with rec:
            targets = ep.target_T_base_tcp.copy()
            targets[:, 0] += target_shift_m
            chunks = ep.chunks.copy()
            chunks[..., 0] += chunk_shift
            k = ep.chunks.shape[1]
            for i, (t, T, g) in enumerate(
                zip(ep.action_t_s, targets, ep.target_gripper, strict=True)
            ):
                if i >= (chunks_run or {}).get(eid, len(chunks)) * k:
                    break
                if i % k == 0:
                    rec.record_chunk(T0 + t, chunks[i // k])
                rec.record_target(T0 + t, T, g)
                rec.record_image(T0 + t, np.zeros((4, 4, 3), np.uint8))
            if with_tcp:
                for t, T, q, w in zip(
                    ep.t_s, ep.T_base_tcp, ep.q_rad, ep.gripper_width_m, strict=True
                ):
                    T = T.copy()
                    if T[2] <= 0.05:
                        T[0] += offset_m
                    rec.on_state(RobotState(T0 + t, q.copy(), np.zeros(7), T, float(w)))
            for t, poses in zip(ep.t_s[::10], ep.object_poses[::10], strict=True):
                rec.record_objects(T0 + t, dict(zip(ep.object_names, poses, strict=True)))
        mark_episode(
            session,
            eid,
            status,
            task=task,
            instruction=ep.instruction,
            bag=rec.result_path,
            reason=reason,
            placement_error_m=0.004 * (eid + 1),
            **({"realtime": realtime[eid]} if realtime and eid in realtime else {}),
        )
    return path
