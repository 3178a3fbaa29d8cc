"""A control_msgs/FollowJointTrajectory action client that reports what the controller refused.

The trajectory_server sends each joint trajectory it publishes to a ros2_control controller's
action too, where one is named; control_msgs is optional (it comes with ros2_control).
"""

from __future__ import annotations

from collections.abc import Callable
import importlib
from typing import Any

from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.task import Future
from trajectory_msgs.msg import JointTrajectory

__all__ = ['FollowJointTrajectoryClient']

# FollowJointTrajectory.Result.SUCCESSFUL (the action's own constant, not imported: optional).
_SUCCESSFUL = 0
_ENDED = {GoalStatus.STATUS_CANCELED: 'canceled', GoalStatus.STATUS_ABORTED: 'aborted'}


class FollowJointTrajectoryClient:
    """Each joint trajectory as a FollowJointTrajectory goal; a failure is reported once.

    A goal replaces the one before (a controller preempts it): only the latest goal's outcome
    counts.  ``on_failure`` gets a message naming what the controller did: rejected the goal,
    or ended it otherwise than succeeded with error code 0.
    """

    def __init__(self, node: Node, name: str, action: Any,
                 on_failure: Callable[[str], None]) -> None:
        self.name = name
        self._action = action
        self._on_failure = on_failure
        self._client: ActionClient = ActionClient(node, action, name)
        self._latest = 0
        self._response: Future | None = None    # of the latest goal

    @classmethod
    def create(cls, node: Node, name: str,
               on_failure: Callable[[str], None]) -> FollowJointTrajectoryClient | None:
        """Return the client of action `name`, or None ('' or no control_msgs, said so)."""
        if not name:
            return None
        try:
            action = importlib.import_module('control_msgs.action').FollowJointTrajectory
        except ImportError as error:
            node.get_logger().error(
                f'follow_joint_trajectory_action {name!r} is off: control_msgs is not '
                f'installed ({error}); it comes with ros2_control, or build it from source '
                "(the README's `make env ROS_VENDOR_DIR=...`). Trajectories go out on the "
                'joint_trajectory topic only')
            return None
        return cls(node, name, action, on_failure)

    def ready(self) -> bool:
        """Tell whether the controller's action server is there."""
        return bool(self._client.server_is_ready())

    def send(self, trajectory: JointTrajectory) -> None:
        """Send a trajectory_msgs/JointTrajectory as the new goal."""
        self._latest += 1
        serial = self._latest
        future = self._client.send_goal_async(self._action.Goal(trajectory=trajectory))
        future.add_done_callback(lambda done: self._on_response(serial, done))
        self._response = future

    def answered(self) -> bool:
        """Tell whether the controller answered the latest goal (accepted or rejected it)."""
        return self._response is None or self._response.done()

    def _on_response(self, serial: int, future: Future) -> None:
        handle: Any = future.result()
        if not handle.accepted:
            self._fail(serial, 'the controller rejected the trajectory goal')
            return
        handle.get_result_async().add_done_callback(
            lambda done: self._on_result(serial, done))

    def _on_result(self, serial: int, future: Future) -> None:
        response: Any = future.result()
        result = response.result
        if response.status == GoalStatus.STATUS_SUCCEEDED and result.error_code == _SUCCESSFUL:
            return
        state = _ENDED.get(response.status, f'status {response.status}')
        self._fail(serial, f'the controller {state} the trajectory goal (error_code '
                   f'{result.error_code}): {result.error_string or "no message"}')

    def _fail(self, serial: int, message: str) -> None:
        if serial != self._latest:
            return      # a goal a newer one replaced
        self._on_failure(message)
