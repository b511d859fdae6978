"""The one rule for which recorded episodes count.

A recorded episode counts when it has a label (``success`` or ``failure``: an aborted episode
is an incomplete recording), when its run kept real time, and, for a reader that needs them,
when its bag holds the objects' poses. The real-time bound is the one the episode was recorded
under: ``lab.realtime_min_sim_wall`` of the config stored in the session's ``session.json``
(the default where the session stored none), so ``--set lab.realtime_min_sim_wall=0.7`` moves
the lab's abort and every reader's rule together.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from s2r_cli.backends.realtime import RealtimeBound, RealtimeFigures
from s2r_cli.errors import SessionError
from s2r_cli.recording import topics as tp
from s2r_cli.storage.session import FINISHED, EpisodeEntry, Session

if TYPE_CHECKING:
    from s2r_cli.recording.reader import BagEpisode

__all__ = ["EpisodeRule", "realtime_problem"]


def realtime_problem(entry: EpisodeEntry, min_sim_wall: float) -> str | None:
    """Why an episode's real-time figures (lab) put it outside the bound, or ``None``: its loop
    ran below ``min_sim_wall`` over a window, or broke the bound during a motion (an episode
    recorded with the lab's abort switched off, or by an s2r without the abort). A lockstep
    episode (``lab.clock=lockstep``) ran on the lab's own clock: its sim/wall ratio changes
    nothing in it and is not held against it."""
    if entry.realtime is None:
        return None
    try:
        rt = RealtimeFigures.from_json(dict(entry.realtime))
    except (KeyError, TypeError):
        return "its real-time figures in session.json are incomplete"
    if rt.violation:
        return f"recorded although {rt.violation}"
    if rt.clock == "wall" and rt.min_window_sim_wall < min_sim_wall:
        return (
            f"the lab ran below real time (sim/wall {rt.min_window_sim_wall:.2f} over a window, "
            f"bound {min_sim_wall:g})"
        )
    return None


def _stored_bound(session: Session) -> float:
    """``lab.realtime_min_sim_wall`` of the session's stored config (default if absent)."""
    lab: Any = session.info.config.get("lab")
    value = lab.get("realtime_min_sim_wall") if isinstance(lab, Mapping) else None
    if value is None:
        return RealtimeBound().min_sim_wall
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value <= 1:
        raise SessionError(
            f"{session.index_path}: config.lab.realtime_min_sim_wall is {value!r}, "
            "expected a number in (0, 1]"
        )
    return float(value)


@dataclass(frozen=True)
class EpisodeRule:
    """Which recorded episodes count (see the module docstring).

    ``min_sim_wall``: the real-time bound (:meth:`of_session` reads the session's own);
    ``needs_bag``: the reader reads the recording (``rank-agreement`` reads labels alone);
    ``needs_objects``: a bag must hold at least two object-pose samples of ``objects``
    (:meth:`~s2r_cli.recording.reader.BagEpisode.objects`: ``truth``, ``camera``, or ``None``:
    the ground truth where recorded, else the camera's)."""

    min_sim_wall: float = RealtimeBound().min_sim_wall
    needs_bag: bool = True
    needs_objects: bool = False
    objects: str | None = None

    @classmethod
    def of_session(
        cls, session: Session, *, needs_bag: bool = True, needs_objects: bool = False
    ) -> EpisodeRule:
        """The rule of ``session``: the bound it was recorded under."""
        return cls(_stored_bound(session), needs_bag=needs_bag, needs_objects=needs_objects)

    def label(self, entry: EpisodeEntry) -> bool | None:
        """The entry's success label where it counts: ``None`` when aborted, or when the run
        lost real time (its outcome was not the physics' alone)."""
        if entry.status not in FINISHED or realtime_problem(entry, self.min_sim_wall):
            return None
        return entry.status == "success"

    def entry_problem(self, entry: EpisodeEntry) -> str | None:
        """Why the entry does not count, from ``session.json`` alone, or ``None``."""
        if entry.status not in FINISHED:
            return f"{entry.status}: {entry.reason or 'no reason given'}"
        late = realtime_problem(entry, self.min_sim_wall)
        if late is not None:
            return late
        if self.needs_bag and entry.bag is None:
            return f"no bag recorded ({entry.status}: {entry.reason or 'no reason given'})"
        return None

    def bag_problem(self, bag: BagEpisode) -> str | None:
        """Why the entry's (read) bag does not count, or ``None``."""
        if len(bag.tcp_t_s) < 2:
            return f"{bag.path}: {len(bag.tcp_t_s)} {tp.TCP_POSE} message(s), need at least 2"
        if self.needs_objects and len(bag.objects(self.objects).t_s) < 2:
            topics = (
                " or ".join(tp.OBJECT_TOPICS.values())
                if self.objects is None
                else tp.OBJECT_TOPICS[self.objects]
            )
            return (
                f"{bag.path}: no object poses ({topics}): a real cell records them only "
                "when its camera measures the cubes (--objects camera)"
            )
        return None
