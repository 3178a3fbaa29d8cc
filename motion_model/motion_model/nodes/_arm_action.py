"""The arm_sim's ``~/follow_joint_trajectory`` action, as a JointTrajectoryController serves it.

A goal's trajectory is checked on acceptance (a bad one is rejected), then handed to the arm;
the goal succeeds when its trajectory's end passes, and aborts when a newer trajectory (a goal
or the ``joint_trajectory`` topic) replaces it. control_msgs is optional: without it there is
no action, and the topic works alone.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import importlib
from typing import Any, TYPE_CHECKING

from motion_model import robot
from motion_model.nodes._common import joint_trajectory_arrays
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.node import Node
from rclpy.task import Future
from trajectory_msgs.msg import JointTrajectory

if TYPE_CHECKING:
    from control_msgs.action import FollowJointTrajectory   # optional: imported where it is

__all__ = ['TrajectoryGoals']

# FollowJointTrajectory.Result.INVALID_GOAL (the action's own constant; control_msgs is optional).
_INVALID_GOAL = -1


class _Goal:
    """A goal being executed: done when its end passes or it is replaced."""

    def __init__(self, end_time: float) -> None:
        """Wait for the trajectory's end at ``end_time`` [s]."""
        self.end_time = end_time
        self.done: Future = Future()

    def finish(self, ok: bool, message: str) -> None:
        """Resolve the goal (once): success, or why not."""
        if not self.done.done():
            self.done.set_result((ok, message))


class TrajectoryGoals:
    """The action server and the goal it executes.

    Parameters
    ----------
    node : Node
        The arm's node.
    joint_names : sequence of str
        The arm's joints, which a goal's trajectory must name.
    take : callable
        Hands a trajectory to the arm; returns why it refused it (None: taken).
    end_time : callable
        The end of the trajectory the arm follows [s] (None: none).
    """

    def __init__(self, node: Node, joint_names: Sequence[str],
                 take: Callable[[JointTrajectory], str | None],
                 end_time: Callable[[], float | None]) -> None:
        self._node = node
        self._joint_names = list(joint_names)
        self._take = take
        self._end_time = end_time
        self._goal: _Goal | None = None
        self.server: ActionServer | None = None
        try:
            self._action: Any = importlib.import_module(
                'control_msgs.action').FollowJointTrajectory
        except ImportError as error:
            node.get_logger().info(
                f'no ~/follow_joint_trajectory action: control_msgs is not installed ({error});'
                ' the joint_trajectory topic works without it')
            return
        self.server = ActionServer(node, self._action, '~/follow_joint_trajectory', self._execute,
                                   goal_callback=self._on_goal,
                                   cancel_callback=lambda _: CancelResponse.ACCEPT)

    def replaced(self) -> None:
        """Say that the arm took a newer trajectory: the goal executed, if any, aborts."""
        if self._goal is not None:
            self._goal.finish(False, 'replaced by a newer trajectory')

    def tick(self, t: float) -> None:
        """Say that the arm's time is ``t`` [s]: a goal whose trajectory ended succeeds."""
        goal = self._goal
        if goal is not None and t >= goal.end_time:
            goal.finish(True, '')

    def _on_goal(self, goal: FollowJointTrajectory.Goal) -> GoalResponse:
        # The trajectory is checked on acceptance, as a JTC does: a bad one is rejected.
        try:
            names, times, positions, _, _ = joint_trajectory_arrays(goal.trajectory)
            robot.validate_trajectory(self._joint_names, names, times, positions)
        except robot.RobotError as error:
            self._node.get_logger().warning(f'follow_joint_trajectory goal rejected: {error}')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def _execute(self, handle: ServerGoalHandle) -> FollowJointTrajectory.Result:
        result = self._action.Result()
        refused = self._take(handle.request.trajectory)
        if refused is not None:
            handle.abort()
            result.error_code, result.error_string = _INVALID_GOAL, refused
            return result
        goal = _Goal(self._end_time() or 0.0)
        self._goal = goal
        try:
            outcome = await goal.done
            assert outcome is not None      # finish() resolves it, never a cancel
            ok, message = outcome
        finally:
            if self._goal is goal:
                self._goal = None
        result.error_string = message
        if handle.is_cancel_requested:
            handle.canceled()
        elif ok:
            handle.succeed()
        else:
            result.error_code = _INVALID_GOAL
            handle.abort()
        return result
