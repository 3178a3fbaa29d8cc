"""The task executor's bookkeeping: what a run asked for, and the latest inputs it was given."""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import List

import numpy as np
from numpy.typing import NDArray

__all__ = ['Run', 'InputState', 'WorldTarget']

FloatArray = NDArray[np.float64]


@dataclass
class Run:
    """What one start() asked for and how far it got."""

    single_phase: str | None
    cycles: int                         # 0: until stopped
    cycle: int = 0
    cycles_completed: int = 0
    replans: int = 0
    phase_started: bool = False
    pose_heard: bool = False            # an arm pose arrived during the run: silence counts
    error_above_since: float | None = None   # the tracking error above the stop since [s]
    # A phase start refused: 'cycle <n>, <phase>: <reason>' each, and since when [s] the arm
    # holds before the next cycle starts (None: not holding).
    refusals: List[str] = field(default_factory=list)
    held_since: float | None = None


@dataclass
class WorldTarget:
    """The world's catch point and when the ball gets there."""

    point: FloatArray                   # (3,) [m]
    reach_time: float | None         # [s]


@dataclass
class InputState:
    """The latest arm pose, world events and targets, as the executor's inputs gave them."""

    pose: FloatArray | None = None
    pose_time: float = -math.inf
    fed_time: float = -math.inf
    events: List[str] = field(default_factory=list)
    ball_flying: bool = False
    world_target: WorldTarget | None = None
    # The last target that came while no ball flew, with its arrival time [s]: the world's
    # catch point can overtake the 'toss' event that makes it one (two topics, no order).
    recent_target: WorldTarget | None = None
    recent_target_time: float = -math.inf
    # The last catch or drop: when it was taken [s], and when the world says it happened [s]
    # (its stamp; the time taken without one). A target for that flight can arrive after it.
    landed_time: float = -math.inf
    landed_stamp: float = -math.inf
    stale_said: bool = False            # a stale target since the landing was reported
    last_tracking_replan: float = -math.inf
