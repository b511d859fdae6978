"""Open-loop execution of an episode's chunks (replay and expert generation share it).

The whole episode is planned — chained targets, interpolation, IK, safety envelope — before
the first motion, so an unsafe expert never moves the robot at all.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from s2r_cli.executor import Executor, Plan
from s2r_cli.geometry.chunks import chain_open_loop

F64 = NDArray[np.float64]


def plan_open_loop(
    executor: Executor,
    T_base_start: F64,
    q_start_rad: F64,
    chunks: F64,
    gripper_closed_start: bool = False,
) -> Plan:
    """Chain the chunks on their targets (paper eq. 5) and plan the whole episode."""
    targets = chain_open_loop(T_base_start, chunks)
    return executor.plan(
        T_base_start, q_start_rad, targets, gripper_closed_start, label="expert target"
    )
