"""Read an episode bag back into numpy arrays (through rosbags' ``AnyReader``).

One pass over the bag deserialises every small message (states, targets, chunks, object poses,
metadata); images are not decoded in that pass — only their stamps are kept, and
:meth:`BagEpisode.image` / :meth:`BagEpisode.images` read the frames on demand, so a long
episode with large frames costs no memory until its images are needed.

Stamps are seconds on the recording backend's clock (bag timestamp / 1e9; the writer sets
``header.stamp`` to the same value). :func:`asof_index` picks the latest message at or before a
time, the rule the exporters use to align topics with action boundaries.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection

from s2r_cli.errors import BagError
from s2r_cli.geometry.arrays import F64
from s2r_cli.recording import topics as tp
from s2r_cli.recording.cdr import typestore

I64 = NDArray[np.int64]

#: Errors rosbags (and the file system) raise for a missing, truncated or corrupt bag.
_READ_ERRORS: tuple[type[BaseException], ...] = (
    OSError,
    ValueError,
    KeyError,
    IndexError,
    AssertionError,
    struct.error,
    EOFError,
)


def _rosbags_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.serde import SerdeError

    return (AnyReaderError, ReaderError, SerdeError)


_BAG_READ_ERRORS = _READ_ERRORS + _rosbags_errors()


def _frozen(a: NDArray[Any]) -> NDArray[Any]:
    a.setflags(write=False)
    return a


def _ns_to_s(ns: Sequence[int]) -> F64:
    """Integer ns -> float s, whole seconds apart (exact to float precision at epoch times)."""
    a = np.asarray(ns, dtype=np.int64)
    sec = a // 1_000_000_000
    return _frozen(sec.astype(np.float64) + (a - sec * 1_000_000_000).astype(np.float64) * 1e-9)


def asof_index(
    stamps_s: ArrayLike, t_s: float, max_staleness_s: float, *, topic: str = "topic"
) -> int:
    """Index of the latest message with stamp ``<= t_s`` (stamps sorted ascending).

    Raises :class:`BagError` naming ``topic`` and ``t_s`` if there is none, or if the latest is
    older than ``max_staleness_s``. A slack of a few float ulps (<= 1 us for Unix-epoch
    times) absorbs the rounding of stamps written from the same time value.
    """
    return int(asof_indices(stamps_s, np.array([t_s]), max_staleness_s, topic=topic)[0])


def asof_indices(
    stamps_s: ArrayLike, ts_s: ArrayLike, max_staleness_s: float, *, topic: str = "topic"
) -> I64:
    """Vectorised :func:`asof_index` for many query times ``ts_s``."""
    stamps = np.asarray(stamps_s, dtype=np.float64)
    ts = np.asarray(ts_s, dtype=np.float64).reshape(-1)
    # Slack: half a nanosecond, or a few float ulps for Unix-epoch times (ulp ~0.24 us there).
    slack = np.maximum(0.5e-9, 4.0 * np.spacing(np.abs(ts)))
    idx = np.searchsorted(stamps, ts + slack, side="right") - 1
    for j in range(ts.size):
        i = int(idx[j])
        if i < 0:
            first = f"first at {stamps[0]:.6f} s" if stamps.size else "no messages"
            raise BagError(f"{topic}: no message at or before t={ts[j]:.6f} s ({first})")
        if ts[j] - stamps[i] > max_staleness_s:
            raise BagError(
                f"{topic}: latest message before t={ts[j]:.6f} s is {ts[j] - stamps[i]:.3f} s old "
                f"(at {stamps[i]:.6f} s), more than the allowed {max_staleness_s} s"
            )
    return idx.astype(np.int64)


class ObjectTrack(NamedTuple):
    """One object-pose topic of a bag: ``source`` (``truth``/``camera``), its ``topic``, the
    stamps ``t_s`` ``(O,)`` (backend clock) and ``poses`` ``(O, n_obj, 7)`` ``T_base_object``."""

    source: str
    topic: str
    t_s: F64
    poses: F64


@dataclass(frozen=True, eq=False)
class BagEpisode:
    """An episode bag as read-only numpy arrays, one group per topic (times in seconds on the
    backend clock; subtract :attr:`t_start_s` for times from the episode start).

    Images are read lazily: :attr:`image_t_s` holds their stamps; :meth:`image`,
    :meth:`image_asof` and :meth:`images` read frames from the bag.
    """

    path: Path
    metadata: dict[str, Any]
    t_start_s: float
    #: Topic -> number of messages in the bag.
    topic_counts: dict[str, int]
    joint_names: tuple[str, ...]
    joint_t_s: F64  # (N,)
    q_rad: F64  # (N, 7)
    dq_rad_s: F64  # (N, 7)
    tcp_t_s: F64  # (N,)
    T_base_tcp: F64  # (N, 7)
    gripper_t_s: F64  # (N,)
    gripper_width_m: F64  # (N,)
    target_t_s: F64  # (M,) action i starts at target_t_s[i]
    target_T_base_tcp: F64  # (M, 7)
    target_g: F64  # (M,)
    chunk_t_s: F64  # (C,)
    chunks: F64  # (C, k, 8)
    image_t_s: F64  # (I,)
    object_names: tuple[str, ...]
    object_t_s: F64  # (O,) /s2r/objects: the ground truth (sim, lab)
    object_poses: F64  # (O, n_obj, 7)
    measured_t_s: F64  # (P,) /s2r/objects/measured: the camera's (--objects camera)
    measured_poses: F64  # (P, n_obj, 7)
    _image_ns: tuple[int, ...] = field(repr=False, default=())

    def objects(self, source: str | None = None) -> ObjectTrack:
        """The object poses of ``source``: ``truth`` (``/s2r/objects``), ``camera``
        (``/s2r/objects/measured``), or ``None``: the ground truth where the bag has it, else
        the camera's (a real cell's). An absent track is empty (``len(track.t_s) == 0``)."""
        if source not in (None, *tp.OBJECT_TOPICS):
            raise ValueError(f"object source {source!r}: expected truth or camera")
        if source is None:
            source = "truth" if len(self.object_t_s) or not len(self.measured_t_s) else "camera"
        if source == "truth":
            return ObjectTrack(source, tp.OBJECTS, self.object_t_s, self.object_poses)
        return ObjectTrack(source, tp.OBJECTS_MEASURED, self.measured_t_s, self.measured_poses)

    @property
    def n_images(self) -> int:
        return len(self._image_ns)

    def image(self, i: int) -> NDArray[np.uint8]:
        """Image ``i`` (in stamp order) as ``(H, W, 3)`` uint8 RGB."""
        return self.images([i])[0]

    def image_asof(self, t_s: float, max_staleness_s: float) -> NDArray[np.uint8]:
        """The latest image at or before ``t_s``, at most ``max_staleness_s`` old."""
        return self.image(
            asof_index(self.image_t_s, t_s, max_staleness_s, topic=self._topic(tp.IMAGE))
        )

    def images(self, indices: Sequence[int]) -> NDArray[np.uint8]:
        """Images at ``indices`` as ``(n, H, W, 3)`` uint8, read in one pass over the bag."""
        idx = [int(i) for i in indices]
        for i in idx:
            if not 0 <= i < self.n_images:
                raise IndexError(f"{self.path}: image index {i} out of range [0, {self.n_images})")
        if not idx:
            return np.empty((0, 0, 0, 3), dtype=np.uint8)
        wanted = set(idx)
        got: dict[int, NDArray[np.uint8]] = {}
        lo, hi = self._image_ns[min(idx)], self._image_ns[max(idx)]
        # Index of the first message at `lo` (images sharing a stamp keep their stored order).
        k = self._image_ns.index(lo)
        try:
            with AnyReader([self.path], default_typestore=typestore()) as reader:
                conns = [c for c in reader.connections if c.topic == tp.IMAGE]
                if not conns:
                    raise BagError(f"{self.path}: {tp.IMAGE} is missing")
                for _conn, _t, raw in reader.messages(connections=conns, start=lo, stop=hi + 1):
                    if k in wanted:
                        msg = reader.deserialize(raw, tp.IMAGE_TYPE)
                        got[k] = self._decode_image(msg, k)
                    k += 1
        except BagError:
            raise
        except _BAG_READ_ERRORS as err:
            raise BagError(f"{self.path}: cannot read {tp.IMAGE}: {err}") from err
        missing = wanted - set(got)
        if missing:
            raise BagError(f"{self.path}: {tp.IMAGE}: images {sorted(missing)} could not be read")
        return np.stack([got[i] for i in idx])

    def _decode_image(self, msg: Any, i: int) -> NDArray[np.uint8]:
        if msg.encoding != tp.IMAGE_ENCODING:
            raise BagError(
                f"{self._topic(tp.IMAGE)}: image {i} has encoding {msg.encoding!r}, "
                f"expected {tp.IMAGE_ENCODING!r}"
            )
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
        data = np.asarray(msg.data, dtype=np.uint8)
        if step < 3 * w or data.size != h * step:
            raise BagError(
                f"{self._topic(tp.IMAGE)}: image {i} has {data.size} bytes for {h}x{w}, step {step}"
            )
        return data.reshape(h, step)[:, : 3 * w].reshape(h, w, 3).copy()

    def _topic(self, topic: str) -> str:
        return f"{self.path}: {topic}"


# -- reading ------------------------------------------------------------------------------------


def read_episode_bag(
    path: Path | str, *, required: Collection[str] = tp.REQUIRED_TOPICS
) -> BagEpisode:
    """Read the episode bag folder ``path`` (written by :class:`EpisodeRecorder`).

    ``required``: topics that must hold at least one message (default: every topic except the
    ground-truth objects; pass fewer to inspect an aborted bag). Raises :class:`BagError`
    naming the bag and the topic for a missing folder, a corrupt or truncated file, a missing
    topic or an inconsistent message.
    """
    path = Path(path)
    if not path.is_dir():
        what = "does not exist" if not path.exists() else "is not a bag folder"
        raise BagError(f"{path}: episode bag {what}")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: not a rosbag2 folder (no metadata.yaml)")
    try:
        return _read(path, required)
    except BagError:
        raise
    except _BAG_READ_ERRORS as err:
        raise BagError(f"{path}: cannot read bag: {type(err).__name__}: {err}") from err


def _read(path: Path, required: Collection[str]) -> BagEpisode:
    ns: dict[str, list[int]] = {t.name: [] for t in tp.TOPICS}
    meta_text: list[str] = []
    joint_names: list[str] = []
    arm: list[int] = []
    q: list[F64] = []
    dq: list[F64] = []
    tcp: list[F64] = []
    width: list[float] = []
    targets: list[F64] = []
    g: list[float] = []
    chunks: list[F64] = []
    objects: list[F64] = []
    measured: list[F64] = []

    def where(topic: str, t: int) -> str:
        return f"{path}: {topic} at t={t * 1e-9:.6f} s"

    with AnyReader([path], default_typestore=typestore()) as reader:
        conns: list[Connection] = []
        for c in reader.connections:
            expected = tp.MSGTYPES.get(c.topic)
            if expected is None:
                continue
            if c.msgtype != expected:
                raise BagError(f"{path}: {c.topic} has type {c.msgtype}, expected {expected}")
            conns.append(c)
        # (an empty connection list would mean "all topics" to AnyReader)
        for conn, t, raw in reader.messages(connections=conns) if conns else ():
            topic = conn.topic
            ns[topic].append(t)
            if topic == tp.IMAGE:
                continue  # frames are decoded on demand (BagEpisode.images)
            msg: Any = reader.deserialize(raw, conn.msgtype)
            if topic == tp.JOINT_STATES:
                if msg.name != joint_names:  # first message, or a change of joint set
                    joint_names = list(msg.name)
                    missing = [n for n in tp.ARM_JOINT_NAMES if n not in joint_names]
                    if missing:
                        raise BagError(f"{where(topic, t)}: joints {missing} missing")
                    arm = [joint_names.index(n) for n in tp.ARM_JOINT_NAMES]
                pos, vel = np.asarray(msg.position), np.asarray(msg.velocity)
                if pos.size != len(joint_names) or vel.size != pos.size:
                    raise BagError(
                        f"{where(topic, t)}: {len(joint_names)} names but "
                        f"position/velocity sizes {pos.size}/{vel.size}"
                    )
                q.append(pos[arm])
                dq.append(vel[arm])
            elif topic in (tp.TCP_POSE, tp.TARGET_POSE):
                (tcp if topic == tp.TCP_POSE else targets).append(_pose(msg.pose))
            elif topic in (tp.GRIPPER_WIDTH, tp.GRIPPER_COMMAND):
                if len(msg.position) != 1:
                    raise BagError(
                        f"{where(topic, t)}: expected 1 position, got {len(msg.position)}"
                    )
                (width if topic == tp.GRIPPER_WIDTH else g).append(float(msg.position[0]))
            elif topic == tp.ACTION_CHUNK:
                chunks.append(_chunk(msg, where(topic, t)))
            elif topic in (tp.OBJECTS, tp.OBJECTS_MEASURED):
                (objects if topic == tp.OBJECTS else measured).append(
                    np.array([_pose(p) for p in msg.poses], dtype=np.float64).reshape(-1, 7)
                )
            elif topic == tp.EPISODE:
                meta_text.append(msg.data)
        counts = {c.topic: c.msgcount for c in conns}

    for topic in required:
        if not ns.get(topic):
            present = "present but empty" if topic in counts else "missing"
            raise BagError(f"{path}: required topic {topic} is {present}")
    if not meta_text:
        raise BagError(f"{path}: {tp.EPISODE} is missing: not an s2r episode bag")
    metadata = _metadata(meta_text[0], path)

    if ns[tp.TARGET_POSE] != ns[tp.GRIPPER_COMMAND]:
        raise BagError(
            f"{path}: {tp.TARGET_POSE} ({len(targets)} messages) and {tp.GRIPPER_COMMAND} "
            f"({len(g)}) do not pair one to one with equal stamps"
        )
    if len({c.shape for c in chunks}) > 1:
        raise BagError(
            f"{path}: {tp.ACTION_CHUNK}: chunks of different sizes {sorted({c.shape[0] for c in chunks})}"
        )
    object_names = tuple(str(n) for n in metadata.get("object_names", []))
    for topic, rows in ((tp.OBJECTS, objects), (tp.OBJECTS_MEASURED, measured)):
        for i, o in enumerate(rows):
            if o.shape[0] != len(object_names):
                t = ns[topic][i]
                raise BagError(
                    f"{where(topic, t)}: {o.shape[0]} poses, metadata object_names has {len(object_names)}"
                )

    def stack(rows: list[F64], shape_tail: tuple[int, ...]) -> F64:
        if not rows:
            return _frozen(np.empty((0, *shape_tail), dtype=np.float64))
        return _frozen(np.array(rows, dtype=np.float64).reshape(-1, *shape_tail))

    k = chunks[0].shape[0] if chunks else 0
    return BagEpisode(
        path=path,
        metadata=metadata,
        t_start_s=ns[tp.EPISODE][0] * 1e-9,
        topic_counts=counts,
        joint_names=tuple(joint_names),
        joint_t_s=_ns_to_s(ns[tp.JOINT_STATES]),
        q_rad=stack(q, (7,)),
        dq_rad_s=stack(dq, (7,)),
        tcp_t_s=_ns_to_s(ns[tp.TCP_POSE]),
        T_base_tcp=stack(tcp, (7,)),
        gripper_t_s=_ns_to_s(ns[tp.GRIPPER_WIDTH]),
        gripper_width_m=_frozen(np.array(width, dtype=np.float64)),
        target_t_s=_ns_to_s(ns[tp.TARGET_POSE]),
        target_T_base_tcp=stack(targets, (7,)),
        target_g=_frozen(np.array(g, dtype=np.float64)),
        chunk_t_s=_ns_to_s(ns[tp.ACTION_CHUNK]),
        chunks=stack(chunks, (k, 8)),
        image_t_s=_ns_to_s(ns[tp.IMAGE]),
        object_names=object_names,
        object_t_s=_ns_to_s(ns[tp.OBJECTS]),
        object_poses=stack(objects, (len(object_names), 7)),
        measured_t_s=_ns_to_s(ns[tp.OBJECTS_MEASURED]),
        measured_poses=stack(measured, (len(object_names), 7)),
        _image_ns=tuple(ns[tp.IMAGE]),
    )


def _pose(p: Any) -> F64:
    o = p.orientation
    return np.array(
        [p.position.x, p.position.y, p.position.z, o.x, o.y, o.z, o.w], dtype=np.float64
    )


def _chunk(msg: Any, where: str) -> F64:
    dims = msg.layout.dim
    data = np.asarray(msg.data, dtype=np.float64)
    if len(dims) != 2 or dims[1].size != 8 or data.size != dims[0].size * 8:
        shape = [(d.label, d.size) for d in dims]
        raise BagError(f"{where}: layout {shape} with {data.size} values, expected (k, 8)")
    off = int(msg.layout.data_offset)
    return data[off : off + dims[0].size * 8].reshape(dims[0].size, 8)


def _metadata(text: str, path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as err:
        raise BagError(f"{path}: {tp.EPISODE}: not valid JSON ({err})") from err
    if not isinstance(meta, dict) or meta.get("format") != tp.EPISODE_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise BagError(f"{path}: {tp.EPISODE}: format {got!r}, expected {tp.EPISODE_FORMAT!r}")
    if meta.get("format_version") != tp.EPISODE_FORMAT_VERSION:
        raise BagError(
            f"{path}: {tp.EPISODE}: format_version {meta.get('format_version')!r}, "
            f"expected {tp.EPISODE_FORMAT_VERSION}"
        )
    return meta
