"""The soak's goals: one ``~/execute_task`` goal kept running, and what became of each.

:class:`Goals` sends a goal of a few cycles through the :class:`~.watcher.Watcher`'s action
client whenever none runs, :data:`GOAL_GAP_S` after the last one ended, and counts how each
ended (by :class:`action_msgs.msg.GoalStatus`).
"""

from __future__ import annotations

from typing import Any, Callable, Dict, List

from action_msgs.msg import GoalStatus
from motion_model.testing.soak.watcher import Watcher
import numpy as np
from rclpy.action.client import ClientGoalHandle
from rclpy.task import Future

__all__ = ['Goals', 'GOAL_GAP_S', 'GOAL_CYCLES']

# Seconds between two goals (the next is sent this long after one ends).
GOAL_GAP_S = 0.5
# A goal makes this many cycles (drawn per goal).
GOAL_CYCLES = (2, 6)
_ENDINGS = {GoalStatus.STATUS_SUCCEEDED: 'succeeded', GoalStatus.STATUS_ABORTED: 'aborted',
            GoalStatus.STATUS_CANCELED: 'canceled'}


class Goals:
    """Keep an execute_task goal running: when one ends, the next is sent GOAL_GAP_S later."""

    def __init__(self, watcher: Watcher, rng: np.random.Generator) -> None:
        self.watcher = watcher
        self.rng = rng
        self.active: ClientGoalHandle | None = None     # the running goal's handle
        self.sending = 0                # goals sent, not yet answered
        self.next_send = 0.0
        self.accepted_s = 0.0           # when the running goal was accepted
        self.stats = {'sent': 0, 'accepted': 0, 'rejected': 0, 'succeeded': 0, 'aborted': 0,
                      'canceled': 0, 'cycles_completed': 0}
        self.results: List[Dict[str, Any]] = []
        self.paused = False

    def maintain(self, now: float) -> None:
        """Send the next goal when none runs or waits for an answer."""
        if self.paused or self.active is not None or self.sending or now < self.next_send:
            return
        self.send(lambda accepted: None)

    def send(self, answered: Callable[[bool], None]) -> None:
        """Send a goal; `answered(accepted)` is called with the server's answer."""
        cycles = int(self.rng.integers(GOAL_CYCLES[0], GOAL_CYCLES[1] + 1))
        self.sending += 1
        self.stats['sent'] += 1
        future = self.watcher.action.send_goal_async(self.watcher.goal_type(phase='',
                                                                            cycles=cycles))
        future.add_done_callback(lambda done: self._on_response(done, answered))

    def _on_response(self, future: Future, answered: Callable[[bool], None]) -> None:
        self.sending = max(0, self.sending - 1)
        handle: ClientGoalHandle | None = future.result()
        accepted = handle is not None and handle.accepted
        if handle is None or not accepted:
            self.stats['rejected'] += 1
            self.next_send = self.watcher.clock() + GOAL_GAP_S
        else:
            self.stats['accepted'] += 1
            self.active = accepted_handle = handle
            self.accepted_s = self.watcher.clock()
            handle.get_result_async().add_done_callback(
                lambda done: self._on_result(accepted_handle, done))
        answered(accepted)

    def lost(self) -> None:
        """Forget the running goal and the answers awaited: the server is gone."""
        self.active = None
        self.sending = 0
        self.next_send = self.watcher.clock() + GOAL_GAP_S

    @staticmethod
    def ended(handle: ClientGoalHandle) -> bool:
        """Tell whether a goal has ended: succeeded, aborted or canceled."""
        return handle.status in _ENDINGS

    @staticmethod
    def succeeded(handle: ClientGoalHandle) -> bool:
        """Tell whether a goal has succeeded."""
        return handle.status == GoalStatus.STATUS_SUCCEEDED

    def _on_result(self, handle: ClientGoalHandle, future: Future) -> None:
        wrapped = future.result()
        status = _ENDINGS.get(wrapped.status if wrapped is not None else -1, 'unknown')
        if status in self.stats:
            self.stats[status] += 1
        if wrapped is not None:
            self.stats['cycles_completed'] += int(wrapped.result.cycles_completed)
            if len(self.results) < 200 or status != 'succeeded':
                self.results.append({'t_s': round(self.watcher.clock(), 3), 'status': status,
                                     'message': wrapped.result.message,
                                     'cycles_completed': int(wrapped.result.cycles_completed)})
        if self.active is handle:
            self.active = None
            self.next_send = self.watcher.clock() + GOAL_GAP_S
