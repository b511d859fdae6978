"""``ensemble:A+B[+...]``: several chunk policies asked the same observation, their chunks averaged.

Why: two vision ACTs of equal success rate on the lab succeed on nearly independent trials, so
the mean of their chunks might be better than either. This is the plain checkpoint ensemble: no
weights, every member sees every observation and is reset with every episode. (Measured on the
lab's validation seed, docs/results.md run 10: two vision checkpoints averaged scored no better
than the better one alone; averaging does not fix a policy that picks the wrong cube.)

Combining an action ``(dx, dy, dz, qx, qy, qz, qw, g)`` over the members:

* translation (m): the mean;
* rotation delta: the normalised mean of the unit quaternions, each first put in the first
  member's hemisphere (the chordal mean; exact for equal rotations, close to the geodesic mean
  for the few-degree deltas of a chunk), then ``w >= 0`` as every policy's output;
* gripper: the majority of the members' {0, 1}; a tie goes to the first member.

The members must return chunks of one length, each a valid chunk
(:func:`s2r_cli.geometry.chunks.check_chunk`: finite, unit rotations, gripper in {0, 1}) before it
is averaged, so that a broken member is named rather than hidden in the mean.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from s2r_cli.errors import PolicyError, PoseError
from s2r_cli.geometry.chunks import check_chunk
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext, Policy, reads_object_poses

F64 = NDArray[np.float64]


def mean_chunk(chunks: Sequence[F64]) -> F64:
    """The element-wise ensemble of ``(H, 8)`` chunks of one length (rules in the module doc)."""
    if not chunks:
        raise PolicyError("ensemble: no chunks to average")
    stack = np.stack([np.asarray(c, dtype=np.float64) for c in chunks])  # (M, H, 8)
    out = np.empty(stack.shape[1:], dtype=np.float64)
    out[:, :3] = stack[:, :, :3].mean(axis=0)
    quats = stack[:, :, 3:7]
    sign = np.where(np.sum(quats * quats[0], axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    mean_q = (quats * sign).mean(axis=0)
    # never zero: aligned with the first member, the sum projects >= 1 onto it (unit inputs)
    mean_q = mean_q / np.linalg.norm(mean_q, axis=-1, keepdims=True)
    out[:, 3:7] = np.where(mean_q[:, 3:4] < 0.0, -mean_q, mean_q)
    closed = (stack[:, :, 7] >= 0.5).sum(axis=0)
    members = stack.shape[0]
    majority = np.where(2 * closed > members, 1.0, 0.0)
    tie = 2 * closed == members
    out[:, 7] = np.where(tie, (stack[0, :, 7] >= 0.5).astype(np.float64), majority)
    return out


class EnsemblePolicy:
    """Asks every member, returns :func:`mean_chunk` of their replies.

    ``names``: one label per member (its SPEC), used in errors and the metadata.
    """

    def __init__(self, members: Sequence[Policy], names: Sequence[str]) -> None:
        if len(members) < 2 or len(members) != len(names):
            raise PolicyError(
                f"ensemble: expected at least 2 members with one name each, got "
                f"{len(members)} members and {len(names)} names"
            )
        self._members = list(members)
        self._names = list(names)
        self._closed = False
        metas = [m.metadata for m in self._members]
        sizes = {meta.get("chunk_size") for meta in metas}
        needs = sorted({str(n) for meta in metas for n in (meta.get("needs") or ())})
        if any(reads_object_poses(meta) for meta in metas) and "object_poses" not in needs:
            needs.append("object_poses")
        self._metadata: dict[str, Any] = {
            "policy": "ensemble(" + ", ".join(self._names) + ")",
            "action_dim": protocol.ACTION_DIM,
            "chunk_size": sizes.pop() if len(sizes) == 1 else None,
            "members": [dict(meta) for meta in metas],
        }
        if needs:
            self._metadata["needs"] = needs

    @property
    def metadata(self) -> dict[str, Any]:
        return dict(self._metadata)

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        chunks: list[F64] = []
        for name, member in zip(self._names, self._members, strict=True):
            reply = member.infer(obs)
            what = f"ensemble member {name}"
            actions = protocol.check_actions(
                reply.get("actions") if isinstance(reply, Mapping) else None, what=what
            )
            try:  # finite, unit rotations, gripper in {0, 1}: the mean would hide a bad one
                actions = check_chunk(actions, what)
            except PoseError as exc:
                raise PolicyError(str(exc)) from None
            if chunks and len(actions) != len(chunks[0]):
                raise PolicyError(
                    f"ensemble: member {name} returned {len(actions)} actions, "
                    f"{self._names[0]} {len(chunks[0])}; the members must return chunks of one "
                    "length"
                )
            chunks.append(actions)
        return {"actions": mean_chunk(chunks)}

    def reset(self, context: EpisodeContext | None = None) -> None:
        for member in self._members:
            member.reset(context)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for member in self._members:
            member.close()
