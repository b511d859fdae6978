"""Episode data -> ROS 2 messages -> CDR bytes (rosbags' Humble type store, no ROS install).

Kept apart from the bag writer so that the benchmark can time exactly the serialisation the
recorder does, without the writing. rosbags' generated serialisers want every field set and
numpy arrays of the exact dtype (float64 for positions, uint8 for image data); the builders
below are the one place that gets this right.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from s2r_cli.recording import topics as tp

_NS = 1_000_000_000
_EMPTY = np.empty(0, dtype=np.float64)


@functools.cache
def typestore() -> Typestore:
    """The ROS 2 Humble type store (built once per process, ~0.1 s)."""
    return get_typestore(Stores.ROS2_HUMBLE)


def stamp_ns(t_s: float, what: str = "t_s") -> int:
    """Seconds on the backend clock -> integer nanoseconds (the bag timestamp and header stamp)."""
    t_s = float(t_s)
    if not math.isfinite(t_s) or t_s < 0.0 or t_s >= 2.0**31:
        raise ValueError(f"{what}: expected a finite time in [0, 2^31) s, got {t_s!r}")
    # Whole seconds and fraction apart: exact for Unix-epoch stamps (~1.7e9 s), where
    # ``t_s * 1e9`` would already be beyond float64's integer precision (2^53).
    sec = math.floor(t_s)
    return sec * _NS + round((t_s - sec) * _NS)


class CdrEncoder:
    """Builds and serialises the messages of the episode bag. Stateless apart from cached types."""

    def __init__(self) -> None:
        self._ts = typestore()
        types = self._ts.types
        self._Time = types["builtin_interfaces/msg/Time"]
        self._Header = types["std_msgs/msg/Header"]
        self._JointState = types[tp.JOINT_STATE_TYPE]
        self._PoseStamped = types[tp.POSE_STAMPED_TYPE]
        self._PoseArray = types[tp.POSE_ARRAY_TYPE]
        self._Pose = types["geometry_msgs/msg/Pose"]
        self._Point = types["geometry_msgs/msg/Point"]
        self._Quaternion = types["geometry_msgs/msg/Quaternion"]
        self._Image = types[tp.IMAGE_TYPE]
        self._Float64MultiArray = types[tp.FLOAT64_MULTI_ARRAY_TYPE]
        self._MultiArrayLayout = types["std_msgs/msg/MultiArrayLayout"]
        self._MultiArrayDimension = types["std_msgs/msg/MultiArrayDimension"]
        self._String = types[tp.STRING_TYPE]
        self._joint_names = list(tp.JOINT_NAMES)

    # -- message parts -------------------------------------------------------------------------
    def _header(self, t_ns: int, frame_id: str) -> Any:
        sec, nanosec = divmod(t_ns, _NS)
        return self._Header(stamp=self._Time(sec=sec, nanosec=nanosec), frame_id=frame_id)

    def _pose(self, T: NDArray[np.float64]) -> Any:
        x, y, z, qx, qy, qz, qw = (float(v) for v in T)
        return self._Pose(
            position=self._Point(x=x, y=y, z=z),
            orientation=self._Quaternion(x=qx, y=qy, z=qz, w=qw),
        )

    def _ser(self, msg: object, msgtype: str) -> memoryview:
        return self._ts.serialize_cdr(msg, msgtype)

    # -- one method per topic ------------------------------------------------------------------
    def joint_states(
        self, t_ns: int, q_rad: NDArray[np.float64], dq_rad_s: NDArray[np.float64], width_m: float
    ) -> memoryview:
        """7 arm joints + one finger joint at ``width / 2``. The finger velocity is not measured:
        NaN (ROS: unknown); effort is not measured: empty (ROS: field not available)."""
        position = np.empty(8, dtype=np.float64)
        position[:7] = q_rad
        position[7] = 0.5 * width_m
        velocity = np.empty(8, dtype=np.float64)
        velocity[:7] = dq_rad_s
        velocity[7] = np.nan
        msg = self._JointState(
            header=self._header(t_ns, ""),
            name=self._joint_names,
            position=position,
            velocity=velocity,
            effort=_EMPTY,
        )
        return self._ser(msg, tp.JOINT_STATE_TYPE)

    def _scalar_joint(self, t_ns: int, name: str, value: float) -> memoryview:
        msg = self._JointState(
            header=self._header(t_ns, ""),
            name=[name],
            position=np.array([value], dtype=np.float64),
            velocity=_EMPTY,
            effort=_EMPTY,
        )
        return self._ser(msg, tp.JOINT_STATE_TYPE)

    def gripper_width(self, t_ns: int, width_m: float) -> memoryview:
        return self._scalar_joint(t_ns, tp.GRIPPER_WIDTH_NAME, width_m)

    def gripper_command(self, t_ns: int, g: float) -> memoryview:
        return self._scalar_joint(t_ns, tp.GRIPPER_COMMAND_NAME, g)

    def pose_stamped(self, t_ns: int, T_base_x: NDArray[np.float64]) -> memoryview:
        msg = self._PoseStamped(header=self._header(t_ns, tp.FRAME_BASE), pose=self._pose(T_base_x))
        return self._ser(msg, tp.POSE_STAMPED_TYPE)

    def action_chunk(self, chunk: NDArray[np.float64]) -> memoryview:
        """``(k, 8)`` row-major; layout dims ``actions`` (size k, stride 8k), ``action`` (8, 8).
        Float64MultiArray has no header: its time is the bag timestamp."""
        k, n = chunk.shape
        dims = [
            self._MultiArrayDimension(label=tp.CHUNK_DIM_LABELS[0], size=k, stride=k * n),
            self._MultiArrayDimension(label=tp.CHUNK_DIM_LABELS[1], size=n, stride=n),
        ]
        msg = self._Float64MultiArray(
            layout=self._MultiArrayLayout(dim=dims, data_offset=0),
            data=np.ascontiguousarray(chunk, dtype=np.float64).reshape(-1),
        )
        return self._ser(msg, tp.FLOAT64_MULTI_ARRAY_TYPE)

    def image(self, t_ns: int, rgb: NDArray[np.uint8]) -> memoryview:
        height, width, _ = rgb.shape
        msg = self._Image(
            header=self._header(t_ns, tp.FRAME_CAMERA),
            height=height,
            width=width,
            encoding=tp.IMAGE_ENCODING,
            is_bigendian=0,
            step=3 * width,
            data=np.ascontiguousarray(rgb, dtype=np.uint8).reshape(-1),
        )
        return self._ser(msg, tp.IMAGE_TYPE)

    def objects(self, t_ns: int, poses: NDArray[np.float64]) -> memoryview:
        msg = self._PoseArray(
            header=self._header(t_ns, tp.FRAME_BASE), poses=[self._pose(p) for p in poses]
        )
        return self._ser(msg, tp.POSE_ARRAY_TYPE)

    def string(self, text: str) -> memoryview:
        return self._ser(self._String(data=text), tp.STRING_TYPE)
