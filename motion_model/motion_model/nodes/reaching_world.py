"""The ``reaching_world`` node: targets to reach, some of which jump mid-movement.

The reaching task's world, as a centre-out experiment with double steps runs it: when the
`reach_phase` starts (the server's ``phase`` START), a target appears at a random point of the
box `target_min`..`target_max` (seeded) and goes out on ``target``; on a `jump_fraction` of the
reaches it jumps `jump_after_onset_s` after the phase's start, mostly sideways by `jump_m` (as
:class:`~motion_model.sim.reaching.ReachingDemonstrator`'s person saw them; up or down in a box
flat in y, a planar arm's), and the new point goes out. The trajectory server replans the
running reach to it (eq. 10). When the `hold_phase` starts, the target goes out again: the
hand holds where it reached. Every reach is kept in :attr:`ReachingWorldNode.trials` (when the
target appeared and jumped, where it was, when the server's next plan came, where the hand was
at the reach's end and at the hold's end), which ``motion-model demo --task
config/reaching_task.yaml --lockstep`` reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Any, List

from geometry_msgs.msg import PointStamped, PoseStamped
from motion_model.nodes._common import (declare_parameters, LATCHED, Param, PHASE_QOS,
                                        point_stamped, RELIABLE, stamped_xyz, STREAM_IN)
from motion_model.nodes._spin import run_node
from motion_model.sim.reaching import ReachStyle
from motion_model_interfaces.msg import PhaseEvent
import numpy as np
from rclpy.node import Node
from trajectory_msgs.msg import MultiDOFJointTrajectory

__all__ = ['ReachingWorldNode', 'ReachTrial', 'main']

_STYLE = ReachStyle()
PARAMETERS: tuple[Param, ...] = (
    Param('seed', 0, 'Seed of the targets, the jumps and their times.', read_only=True),
    Param('target_min', list(_STYLE.workspace_low), 'Corner of the box the targets are drawn '
          "from (uniform), [x, y, z] in frame_id [m]: by default the demonstrations'.",
          read_only=True),
    Param('target_max', list(_STYLE.workspace_high), 'The opposite corner [m].',
          read_only=True),
    Param('jump_fraction', 1.0 / 3.0, 'Share of the reaches whose target jumps.', (0.0, 1.0),
          read_only=True),
    Param('jump_after_onset_s', list(_STYLE.jump_after_onset_s), 'The jump comes this long '
          'after the reach phase starts, uniform between the two [s].', read_only=True),
    Param('jump_m', list(_STYLE.jump_m), 'How far a target jumps, uniform between the two '
          "[m]: sideways (along y, towards the box's middle), a little up or down.",
          read_only=True),
    Param('reach_phase', 'reach', 'The phase that starts a target.', read_only=True),
    Param('hold_phase', 'hold', 'The phase at whose start the target goes out again (the hand '
          "holds at it); '': none.", read_only=True),
    Param('rate_hz', 100.0, 'How often a due jump is looked for [Hz].', (1.0, 2000.0),
          read_only=True),
    Param('frame_id', 'world', 'Frame of `target` (the hand poses are read in it).',
          read_only=True),
)


@dataclass
class ReachTrial:
    """One reach as the world saw it; times are the ROS clock's [s]."""

    started: float
    start: np.ndarray                       # the hand at the phase's start [m]
    target: np.ndarray
    jump_time: float = math.nan             # when the target jumped (NaN: it did not)
    new_target: np.ndarray | None = None
    planned_after_jump: float = math.nan    # the server's first plan after the jump
    #: The same two instants on the process's monotonic clock [s]: in lockstep (simulated time
    #: stands still while the callbacks run) their difference is what the replan took.
    jump_wall: float = math.nan
    planned_wall: float = math.nan
    ended: float = math.nan                 # the reach phase's end
    end: np.ndarray | None = None        # the hand there [m]
    held: float = math.nan                  # the hold phase's end (the hand at rest before)
    rest: np.ndarray | None = None       # the hand there [m]: the reach's end point
    due_jump: float = math.nan              # when the jump is due (NaN: none)
    jump_to: np.ndarray | None = field(default=None, repr=False)
    #: The hand during the reach and the hold: rows (t [s], x, y, z [m]) as ee_pose stamped
    #: them.
    path: List[tuple[float, float, float, float]] = field(default_factory=list, repr=False)

    @property
    def final_target(self) -> np.ndarray:
        """Return where the hand should end: the jumped target, or the first one."""
        return self.target if self.new_target is None else self.new_target


class ReachingWorldNode(Node):
    """Publish targets at each reach's start, and jumps; keep every reach (see the module)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('reaching_world', **kwargs)
        declare_parameters(self, PARAMETERS)

        def value(name: str) -> Any:
            return self.get_parameter(name).value

        self._rng = np.random.default_rng(int(value('seed')))
        self._low = np.array(value('target_min'), dtype=float)
        self._high = np.array(value('target_max'), dtype=float)
        if self._low.shape != (3,) or self._high.shape != (3,) or not np.all(
                self._low <= self._high):
            raise ValueError(f'target_min {self._low.tolist()} and target_max '
                             f'{self._high.tolist()}: expected two corners [x, y, z], min <= '
                             'max')
        self._jump_fraction = float(value('jump_fraction'))
        self._jump_after = sorted(float(v) for v in value('jump_after_onset_s'))
        self._jump_m = sorted(float(v) for v in value('jump_m'))
        self._reach = str(value('reach_phase'))
        self._hold = str(value('hold_phase'))
        self._frame_id = str(value('frame_id'))
        self.trials: List[ReachTrial] = []
        self._hand: np.ndarray | None = None
        self._target_pub = self.create_publisher(PointStamped, 'target', LATCHED)
        self.create_subscription(PhaseEvent, 'phase', self._on_phase, PHASE_QOS)
        self.create_subscription(PoseStamped, 'ee_pose', self._on_pose, STREAM_IN, raw=True)
        self.create_subscription(MultiDOFJointTrajectory, 'cartesian_trajectory', self._on_plan,
                                 RELIABLE)
        self.create_timer(1.0 / float(value('rate_hz')), self._on_timer)
        self.get_logger().info(
            f'reaching world ready: targets in {np.round(self._low, 3).tolist()}..'
            f'{np.round(self._high, 3).tolist()} m, {self._jump_fraction:.0%} jump '
            f'{self._jump_m[0]:g}-{self._jump_m[1]:g} m at {self._jump_after[0]:g}-'
            f'{self._jump_after[1]:g} s')

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, data: bytes) -> None:
        pose = stamped_xyz(data, PoseStamped)
        self._hand = np.array([pose.x, pose.y, pose.z])
        if self.trials and math.isnan(self.trials[-1].held):
            self.trials[-1].path.append(
                (pose.stamp.sec + 1e-9 * pose.stamp.nanosec, pose.x, pose.y, pose.z))

    def _publish(self, point: np.ndarray) -> None:
        # Stamped now: "reach it when the plan says" (the server keeps the planned end time).
        self._target_pub.publish(point_stamped(self.get_clock().now().to_msg(), self._frame_id,
                                               point))

    def _on_phase(self, msg: PhaseEvent) -> None:
        now = self._now()
        hand = self._hand.copy() if self._hand is not None else np.full(3, math.nan)
        if msg.phase == self._reach and msg.kind == PhaseEvent.START:
            target = self._low + self._rng.uniform(0.0, 1.0, 3) * (self._high - self._low)
            trial = ReachTrial(now, hand, target)
            if self._rng.uniform() < self._jump_fraction:
                trial.due_jump = now + float(self._rng.uniform(self._jump_after[0],
                                                               self._jump_after[1]))
                trial.jump_to = self._jumped(target)
            self.trials.append(trial)
            self._publish(target)
        elif msg.phase == self._reach and msg.kind == PhaseEvent.END and self.trials:
            trial = self.trials[-1]
            if math.isnan(trial.ended):
                trial.ended, trial.end = now, hand
                trial.due_jump = math.nan          # a reach over before its jump: none
        elif msg.phase == self._hold and msg.kind == PhaseEvent.START and self.trials:
            self._publish(self.trials[-1].final_target)
        elif msg.phase == self._hold and msg.kind == PhaseEvent.END and self.trials:
            trial = self.trials[-1]
            if math.isnan(trial.held):
                trial.held, trial.rest = now, hand

    def _jumped(self, target: np.ndarray) -> np.ndarray:
        """Return a jumped target: mostly sideways, towards the box's middle."""
        middle = 0.5 * (self._low + self._high)
        side = 1.0 if target[1] < middle[1] else -1.0
        direction = np.array([0.0, side, float(self._rng.normal(0.0, 0.3))])
        size = float(self._rng.uniform(self._jump_m[0], self._jump_m[1]))
        if self._low[1] == self._high[1]:
            # Targets in the x-z plane (a planar arm's task): up or down, towards the middle.
            direction = np.array([float(self._rng.normal(0.0, 0.3)), 0.0,
                                  1.0 if target[2] < middle[2] else -1.0])
        return target + size * direction / float(np.linalg.norm(direction))

    def _on_timer(self) -> None:
        if not self.trials:
            return
        trial = self.trials[-1]
        if not math.isnan(trial.due_jump) and self._now() >= trial.due_jump:
            trial.jump_time, trial.new_target = self._now(), trial.jump_to
            trial.due_jump = math.nan
            assert trial.new_target is not None
            trial.jump_wall = time.monotonic()
            self._publish(trial.new_target)

    def _on_plan(self, msg: MultiDOFJointTrajectory) -> None:
        if not self.trials:
            return
        trial = self.trials[-1]
        if not math.isnan(trial.jump_time) and math.isnan(trial.planned_after_jump):
            # Arrival: the target's move to the corrected plan, as the arm would get it.
            trial.planned_after_jump, trial.planned_wall = self._now(), time.monotonic()


def main(args: List[str] | None = None) -> None:
    """Run the node until shut down."""
    run_node(ReachingWorldNode, args)


if __name__ == '__main__':
    main()
