"""The episode bag's topic contract: names, ROS 2 message types, frames, joint names.

One table for the writer, the reader and the exporters, so that a topic is spelled in exactly
one place. Every type is a standard ROS 2 (Humble) message, so ``ros2 bag info`` and Foxglove
open the bags without custom definitions. See ``docs/FORMATS.md`` for the rate of each topic.
"""

from __future__ import annotations

from typing import NamedTuple

#: Frame of every pose (the robot base, as in franka_description).
FRAME_BASE = "fr3_link0"
#: ``header.frame_id`` of camera images.
FRAME_CAMERA = "camera_color_optical_frame"

#: Names of the arm joints in ``/joint_states`` (then :data:`FINGER_JOINT_NAME`).
ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"fr3_joint{i}" for i in range(1, 8))
#: One finger joint; its position is half the gripper opening (each finger moves width / 2).
FINGER_JOINT_NAME = "fr3_finger_joint1"
JOINT_NAMES: tuple[str, ...] = (*ARM_JOINT_NAMES, FINGER_JOINT_NAME)
#: ``name`` of the single joint in ``/gripper/width`` (position = opening in metres).
GRIPPER_WIDTH_NAME = "gripper_width"
#: ``name`` of the single joint in ``/gripper/command`` (position = g, 1 closed, 0 open).
GRIPPER_COMMAND_NAME = "gripper"
#: Image encoding of ``/camera/color/image_raw``.
IMAGE_ENCODING = "rgb8"
#: Labels of the two ``/action_chunk`` layout dimensions (k actions x 8 fields).
CHUNK_DIM_LABELS = ("actions", "action")

#: ``format`` value inside the ``/s2r/episode`` JSON (and ``custom_data`` of metadata.yaml).
EPISODE_FORMAT = "s2r-episode"
EPISODE_FORMAT_VERSION = 1

JOINT_STATES = "/joint_states"
TCP_POSE = "/tcp_pose"
TARGET_POSE = "/target_pose"
GRIPPER_COMMAND = "/gripper/command"
GRIPPER_WIDTH = "/gripper/width"
IMAGE = "/camera/color/image_raw"
ACTION_CHUNK = "/action_chunk"
EPISODE = "/s2r/episode"
OBJECTS = "/s2r/objects"
OBJECTS_MEASURED = "/s2r/objects/measured"

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
POSE_STAMPED_TYPE = "geometry_msgs/msg/PoseStamped"
POSE_ARRAY_TYPE = "geometry_msgs/msg/PoseArray"
IMAGE_TYPE = "sensor_msgs/msg/Image"
FLOAT64_MULTI_ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
STRING_TYPE = "std_msgs/msg/String"


class Topic(NamedTuple):
    """One topic of the episode bag. ``required``: a bag without a message on it is invalid."""

    name: str
    msgtype: str
    required: bool


TOPICS: tuple[Topic, ...] = (
    Topic(EPISODE, STRING_TYPE, True),
    Topic(JOINT_STATES, JOINT_STATE_TYPE, True),
    Topic(TCP_POSE, POSE_STAMPED_TYPE, True),
    Topic(GRIPPER_WIDTH, JOINT_STATE_TYPE, True),
    Topic(TARGET_POSE, POSE_STAMPED_TYPE, True),
    Topic(GRIPPER_COMMAND, JOINT_STATE_TYPE, True),
    Topic(ACTION_CHUNK, FLOAT64_MULTI_ARRAY_TYPE, True),
    Topic(IMAGE, IMAGE_TYPE, True),
    # Ground-truth object poses exist only in simulated worlds (lab, sim), never on a real cell.
    Topic(OBJECTS, POSE_ARRAY_TYPE, False),
    # The camera's measured object poses, one message per camera frame (``--objects camera``;
    # the only object poses a real cell records).
    Topic(OBJECTS_MEASURED, POSE_ARRAY_TYPE, False),
)

#: the object-pose topics, by the source of their poses (``--objects``)
OBJECT_TOPICS: dict[str, str] = {"truth": OBJECTS, "camera": OBJECTS_MEASURED}

MSGTYPES: dict[str, str] = {t.name: t.msgtype for t in TOPICS}
REQUIRED_TOPICS: tuple[str, ...] = tuple(t.name for t in TOPICS if t.required)
