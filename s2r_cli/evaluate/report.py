"""``evaluation.json``: what an evaluation adds to its session, and the success rates.

``session.json`` (:mod:`s2r_cli.storage.session`) holds every trial's status, reason, bag and
times; ``evaluation.json`` holds only what it does not: the policy (identity and metadata), the
seed and the trial plan, per trial why its loop stopped, the chunks executed and the median
inference time (:class:`TrialRecord`), and the per-task success rates with Wilson 95 % intervals.
A trial is read by joining the two by episode id (:func:`reconcile`); a finished trial without a
record (a crash between the two writes) keeps ``record=None`` rather than invented values.

The file is rewritten atomically after every trial; a rerun of the same evaluation resumes it,
and a different policy or seed in the same folder is refused.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import Field

from s2r_cli.errors import S2RError, SessionError
from s2r_cli.evaluate.closed_loop import Stop
from s2r_cli.metrics.stats import wilson_interval
from s2r_cli.storage.index import IndexFile, Record
from s2r_cli.storage.session import EVALUATION_FILE, EpisodeEntry, Session, Status

CONFIDENCE = 0.95


class TrialRecord(Record):
    """What ``evaluate`` knows of a finished trial beyond its session entry."""

    ERROR: ClassVar[type[S2RError]] = SessionError

    episode_id: int
    trial: int
    stop: Stop
    chunks: int
    infer_ms_median: float | None
    clipped_targets: int = 0


class Rate(Record):
    """``successes`` of ``trials``, the rate and its Wilson interval (``None`` without trials);
    per finished trial, the mean chunks executed and motion time and the median of the trials'
    median inference round trips (``None`` where no trial has the figure)."""

    ERROR: ClassVar[type[S2RError]] = SessionError

    successes: int
    trials: int
    rate: float | None
    ci95: tuple[float, float] | None
    mean_chunks: float | None = None
    mean_motion_s: float | None = None
    median_infer_ms: float | None = None


class EvaluationIndex(IndexFile):
    """``evaluation.json`` (docs/FORMATS.md, "Evaluation"): the identity and plan of the
    evaluation (the last run's request; ``policy`` and ``seed`` are fixed for the folder), the
    success rates and the trial records."""

    FORMAT: ClassVar[str] = "s2r-evaluation"
    FORMAT_VERSION: ClassVar[int] = 2
    WHAT: ClassVar[str] = "evaluation"
    ERROR: ClassVar[type[S2RError]] = SessionError
    IDENTITY: ClassVar[tuple[str, ...]] = ("policy", "seed")

    policy: str
    policy_metadata: dict[str, Any]
    seed: int
    scenes: Literal["sampled", "expert set"]
    stop_on_success: bool
    guide: bool
    tasks: tuple[str, ...]
    trials_per_task: int
    requested_ids: tuple[int, ...]
    confidence: float = CONFIDENCE
    per_task: dict[str, Rate] = Field(default_factory=dict)
    overall: Rate | None = None
    trials: tuple[TrialRecord, ...] = ()


@dataclass(frozen=True)
class EvaluatedTrial:
    """A finished or aborted trial: its session entry (status, reason, bag, times) and, where
    known, evaluate's own :class:`TrialRecord` (``None`` for an aborted trial)."""

    entry: EpisodeEntry
    record: TrialRecord | None

    @property
    def episode_id(self) -> int:
        return self.entry.episode_id

    @property
    def task(self) -> str:
        return self.entry.task

    @property
    def status(self) -> Status:
        return self.entry.status

    @property
    def reason(self) -> str:
        return self.entry.reason

    @property
    def stop(self) -> Stop | None:
        return None if self.record is None else self.record.stop

    @property
    def chunks(self) -> int | None:
        return None if self.record is None else self.record.chunks

    @property
    def infer_ms_median(self) -> float | None:
        return None if self.record is None else self.record.infer_ms_median


@dataclass(frozen=True)
class TaskSummary:
    """``successes`` of ``trials`` finished trials of ``task`` (``"all"`` for the total), with
    the Wilson 95 % interval ``[ci_low, ci_high]`` (``None`` without trials)."""

    task: str
    successes: int
    trials: int
    rate: float | None
    ci_low: float | None
    ci_high: float | None
    mean_chunks: float | None = None
    mean_motion_s: float | None = None
    median_infer_ms: float | None = None

    @classmethod
    def of(cls, task: str, trials: Sequence[EvaluatedTrial]) -> TaskSummary:
        n = len(trials)
        k = sum(t.status == "success" for t in trials)
        p = wilson_interval(k, n, CONFIDENCE)
        chunks = [t.chunks for t in trials if t.chunks is not None]
        motion = [t.entry.motion_s for t in trials if t.entry.motion_s is not None]
        infer = [t.infer_ms_median for t in trials if t.infer_ms_median is not None]
        return cls(
            task,
            k,
            n,
            p.rate,
            p.low,
            p.high,
            statistics.mean(chunks) if chunks else None,
            statistics.mean(motion) if motion else None,
            statistics.median(infer) if infer else None,
        )

    def to_rate(self) -> Rate:
        ci = None if self.ci_low is None or self.ci_high is None else (self.ci_low, self.ci_high)
        return Rate(
            successes=self.successes,
            trials=self.trials,
            rate=self.rate,
            ci95=ci,
            mean_chunks=self.mean_chunks,
            mean_motion_s=self.mean_motion_s,
            median_infer_ms=self.median_infer_ms,
        )


def reconcile(
    ids: Iterable[int], session: Session, records: Mapping[int, TrialRecord]
) -> tuple[EvaluatedTrial, ...]:
    """The finished trials among ``ids`` (in that order): session entry + evaluate's record."""
    out = []
    for i in ids:
        entry = session.entry(i)
        if entry is not None and entry.finished:
            out.append(EvaluatedTrial(entry, records.get(i)))
    return tuple(out)


def summarise(
    tasks: Sequence[str], trials: Sequence[EvaluatedTrial]
) -> tuple[tuple[TaskSummary, ...], TaskSummary]:
    """Per task (in ``tasks`` order) and overall success rates of finished ``trials``."""
    per_task = tuple(TaskSummary.of(t, [x for x in trials if x.task == t]) for t in tasks)
    return per_task, TaskSummary.of("all", trials)


class EvaluationReport:
    """``evaluation.json`` of one folder: this run's plan and the trial records kept."""

    def __init__(self, folder: Path, plan: EvaluationIndex) -> None:
        self.path = Path(folder) / EVALUATION_FILE
        self.plan = plan
        self.records: dict[int, TrialRecord] = {}
        if self.path.is_file():
            old = EvaluationIndex.load(self.path)  # every bad field in one line
            old.check_same(plan, folder)  # another policy or seed: refused
            self.records = {t.episode_id: t for t in old.trials}

    def put(self, episode_id: int, record: TrialRecord | None) -> None:
        """Keep ``record`` for a finished trial; drop any for one that was aborted."""
        if record is None:
            self.records.pop(episode_id, None)
        else:
            self.records[episode_id] = record

    def write(self, session: Session) -> tuple[tuple[TaskSummary, ...], TaskSummary]:
        """Rewrite the file (atomically) from ``session``; returns the summaries written."""
        trials = reconcile(self.plan.requested_ids, session, self.records)
        per_task, overall = summarise(self.plan.tasks, trials)
        doc = self.plan.model_copy(
            update={
                "per_task": {s.task: s.to_rate() for s in per_task},
                "overall": overall.to_rate(),
                "trials": tuple(r for _, r in sorted(self.records.items())),
            }
        )
        doc.write(self.path)
        return per_task, overall
