"""The trajectory_server's runs: asked for, waiting for the arm, running, and `~/execute_task`.

A run is asked for by ``run_on_activate`` or by an execute_task goal; it waits up to
``start_wait_s`` for the arm (something listening to what the server sends, and a fresh
``ee_pose``), so that the first phase starts where the arm is, then runs on the server's
:class:`~motion_model.core.execution.TaskExecutor`.  One goal at a time; a goal's result is its
run's :class:`~motion_model.core.execution.FinishedNotice`.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
from typing import Any, Protocol

from geometry_msgs.msg import Point
from motion_model.core.errors import ModelError
from motion_model.core.execution import ExecutionError, FinishedNotice, TaskExecutor
from motion_model.nodes._server_outputs import ArmOutputs
from motion_model_interfaces.action import ExecuteTask
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.node import Node
from rclpy.task import Future

__all__ = ['Run', 'RunHost', 'Runs']


@dataclasses.dataclass
class Run:
    """A run asked for (run_on_activate or an execute_task goal), waiting or running."""

    phase: str | None
    cycles: int
    deadline: float                 # start even without the arm at this executor time [s]
    goal: ServerGoalHandle | None = None    # the goal's handle; None for run_on_activate
    done: Future | None = None      # a goal's: resolved with the run's FinishedNotice
    serial: int = 0                 # the run's number once started; 0 while waiting


class RunHost(Protocol):
    """What the runs need of the server."""

    @property
    def task_executor(self) -> TaskExecutor | None:
        """Return the executor (None: no model loaded)."""

    @property
    def lifecycle_label(self) -> str:
        """Return the lifecycle state: goals are taken only when 'active'."""

    @property
    def pose_timeout_s(self) -> float:
        """Return how fresh an ee_pose must be for the arm to count as there [s]."""

    @property
    def start_wait_s(self) -> float:
        """Return how long a run waits for the arm [s] (the parameter, which may change)."""

    def now(self) -> float:
        """Return the executor time [s]."""

    def arm_ready(self) -> bool:
        """Tell whether the arm listens and reports its pose."""

    def handle_notices(self, executor: TaskExecutor) -> None:
        """Publish what the executor reported."""

    def set_ticking(self) -> None:
        """Run the tick only while a run waits or runs."""


class _DeferredActionServer(ActionServer):
    """An ActionServer whose goal runs without a coroutine waiting in the executor.

    rclpy runs a goal's execute callback as a Task that stays pending until the callback
    returns, and rclpy's EventsExecutor (Jazzy, Kilted) resumes a pending Task without pause: a
    whole core for the length of a goal, whatever the coroutine awaits.  Here the accepted goal's
    ``execute()`` (rclpy's default accepted callback: the goal goes to EXECUTING) calls
    `on_execute` instead of scheduling anything; :meth:`finish` schedules the execute callback
    once the result is known, which ends the goal and returns its result at once.
    """

    def __init__(self, node: Node, action_type: Any, name: str,
                 on_execute: Callable[[ServerGoalHandle], None], **kwargs: Any) -> None:
        self._on_execute = on_execute
        super().__init__(node, action_type, name, self._not_finished, **kwargs)

    def notify_execute(self, goal_handle: ServerGoalHandle,
                       execute_callback: Callable[[ServerGoalHandle], Any] | None) -> None:
        """Hand a goal that ``execute()`` started to `on_execute`; see :meth:`finish`."""
        if execute_callback is None:
            self._on_execute(goal_handle)
        else:
            super().notify_execute(goal_handle, execute_callback)

    def finish(self, goal_handle: ServerGoalHandle,
               execute_callback: Callable[[ServerGoalHandle], Any]) -> None:
        """Run `execute_callback` (it ends the goal and returns its result) in the next spin."""
        super().notify_execute(goal_handle, execute_callback)

    def _not_finished(self, goal_handle: ServerGoalHandle) -> ExecuteTask.Result:
        # Only a goal started with an explicit callback comes here, and none is.
        raise RuntimeError('execute_task: a goal was executed without its run')


class Runs:
    """The runs of a server node, its `~/execute_task` action, and how a run stops.

    Parameters
    ----------
    node : Node
        The server: it owns the action server and logs.
    host : RunHost
        The server's state, as the runs see it.
    outputs : ArmOutputs
        The server's outputs: what the arm listens to, the hold.
    """

    def __init__(self, node: Node, host: RunHost, outputs: ArmOutputs) -> None:
        self._node = node
        self._host = host
        self._outputs = outputs
        self.serial = 0                 # runs started; a goal waits for its own run's end
        self.waiting: Run | None = None     # asked for, not started: no arm yet
        self.goal: Run | None = None        # the run serving the execute_task goal
        self._goal_accepted = False         # accepted, its execute callback not yet running
        self._action = _DeferredActionServer(
            node, ExecuteTask, '~/execute_task', self._on_execute,
            goal_callback=self._on_goal, cancel_callback=lambda _: CancelResponse.ACCEPT)

    def new(self, phase: str | None, cycles: int, goal: ServerGoalHandle | None = None,
            done: Future | None = None) -> Run:
        """Return a run of `phase` (None: the task) that waits at most start_wait_s from now."""
        return Run(phase, cycles, self._host.now() + self._host.start_wait_s, goal, done)

    def request(self, run: Run) -> None:
        """Start `run` now if the arm is there, else when it comes (it replaces a waiting run)."""
        self.waiting = run
        self.start_waiting()
        self._host.set_ticking()
        if self.waiting is run:
            self._node.get_logger().info(f'waiting up to {self._host.start_wait_s:g} s for the '
                                         f'arm ({self._outputs.listener()} and an ee_pose)')

    def start_waiting(self) -> None:
        """Start the waiting run if the arm is ready or its deadline passed."""
        run, host = self.waiting, self._host
        if run is None:
            return
        ready = host.arm_ready()
        if not ready and host.now() < run.deadline:
            return
        self.waiting = None
        if not ready:
            self._node.get_logger().warning(
                f'no arm after {host.start_wait_s:g} s (start_wait_s): no '
                f'{self._outputs.listener()}, or no ee_pose for {host.pose_timeout_s:g} s; '
                'starting anyway')
        try:
            run.serial = self._start(run.phase, run.cycles)
            host.set_ticking()
        except ModelError as error:
            self._node.get_logger().error(f'the run could not start: {error}')
            if run.done is not None:
                run.done.set_result(FinishedNotice(host.now(), False, str(error), 0, 0))

    def drop_waiting(self, why: str) -> None:
        """Forget the run waiting for the arm; its goal ends with `why`."""
        run, self.waiting = self.waiting, None
        if run is not None and run.done is not None and not run.done.done():
            run.done.set_result(FinishedNotice(self._host.now(), False,
                                               f'{why} before it started', 0, 0))

    def stop(self, why: str) -> None:
        """End the run (or the wait for the arm) and send the hold."""
        self.drop_waiting(why)
        executor = self._host.task_executor
        if executor is not None:
            if executor.running:
                executor.stop(self._host.now(), why)
                self._host.handle_notices(executor)      # the phase's end and the goal's result
            self.hold(executor)

    def controller_failed(self, message: str) -> None:
        """Stop the run and hold: the controller did not execute what it was sent."""
        executor = self._host.task_executor
        self._node.get_logger().error(message)
        if executor is not None and executor.running:
            executor.stop(self._host.now(), message)
            self._host.handle_notices(executor)
            # As after a safe stop: a controller that refused or aborted this goal may still
            # execute one before it (or another commander's), so the arm is told to stop where
            # the last plan sent has it now.
            self.hold(executor)

    def hold(self, executor: TaskExecutor) -> None:
        """Send the arm the last setpoint with zero velocity (see ArmOutputs.hold)."""
        self._outputs.hold(executor, self._host.now())

    def finished(self, notice: FinishedNotice) -> None:
        """Give the goal whose run ended its result."""
        goal = self.goal
        if goal is not None and goal.serial and goal.serial == self.serial \
                and goal.done is not None and not goal.done.done():
            goal.done.set_result(notice)

    def _start(self, phase: str | None, cycles: int) -> int:
        """Start a run; return its serial number."""
        executor = self._host.task_executor
        if executor is None:
            raise ExecutionError('no model loaded: call ~/load_model first')
        if self._outputs.joints is not None:
            # Its first plan starts where the arm is, its orientation held from there.
            self._outputs.joints.start_run()
        executor.start(self._host.now(), phase, cycles)
        # The end of a run this one replaced belongs to that one.
        self._host.handle_notices(executor)
        self.serial += 1
        what = f'phase {phase!r}' if phase else f'{cycles or "endless"} cycle(s)'
        self._node.get_logger().info(f'run {self.serial}: {what}')
        return self.serial

    # -- the action -------------------------------------------------------------------------
    def _on_goal(self, goal: ExecuteTask.Goal) -> GoalResponse:
        label = self._host.lifecycle_label
        if label != 'active':
            self._node.get_logger().warning(
                f'execute_task goal refused: the node is {label}, it commands the arm only '
                'when active (ros2 lifecycle set /trajectory_server activate)')
            return GoalResponse.REJECT
        if self.goal is not None or self._goal_accepted:
            self._node.get_logger().warning('execute_task goal refused: another goal is running')
            return GoalResponse.REJECT
        self._goal_accepted = True
        return GoalResponse.ACCEPT

    def _on_execute(self, goal_handle: ServerGoalHandle) -> None:
        """Start serving a goal that went to EXECUTING: its run is asked for, nothing waits."""
        self._goal_accepted = False
        request = goal_handle.request
        done: Future = Future()
        run = self.new(request.phase or None, max(int(request.cycles), 1), goal_handle, done)
        self.goal = run
        # A Future without an executor calls this at once, from set_result (finished(), a
        # cancel, a run that could not start).
        done.add_done_callback(lambda _: self._action.finish(goal_handle, self._result))
        self.request(run)

    def _result(self, goal_handle: ServerGoalHandle) -> ExecuteTask.Result:
        """End the goal with its run's result (the execute callback, run once at the end)."""
        run, self.goal = self.goal, None
        # Only the goal's run's done future, resolved with its notice, schedules this.
        assert run is not None and run.done is not None
        notice = run.done.result()
        assert isinstance(notice, FinishedNotice)
        result = ExecuteTask.Result(success=notice.success, message=notice.message,
                                    cycles_completed=notice.cycles_completed,
                                    replans=notice.replans,
                                    phases_refused=len(notice.refusals),
                                    refusals=list(notice.refusals))
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
        elif notice.success:
            goal_handle.succeed()
        else:
            goal_handle.abort()
        return result

    def feedback(self) -> None:
        """Stop the goal's run on a cancel request; otherwise send the goal its feedback."""
        run, host = self.goal, self._host
        executor = host.task_executor
        if run is None or executor is None or run.done is None or run.done.done():
            return
        handle = run.goal
        assert handle is not None       # the goal's run (made by _on_execute) has its handle
        if handle.is_cancel_requested:
            if run.serial == 0:
                self.waiting = None
                host.set_ticking()
                run.done.set_result(FinishedNotice(host.now(), False,
                                                   'canceled before it started', 0, 0))
            else:
                executor.stop(host.now(), 'canceled')
                host.handle_notices(executor)
                # In trajectory mode the arm has the rest of the phase: it stops where it is.
                self.hold(executor)
            return
        if not run.serial or executor.phase is None:
            return      # waiting for the arm, or for the first phase to start: nothing runs yet
        feedback = ExecuteTask.Feedback(phase=executor.phase, cycle=executor.cycle,
                                        tau=executor.tau)
        plan = executor.plan()
        if plan is not None and plan.handed_out > 0:
            x, y, z = plan.positions[plan.handed_out - 1].tolist()
            feedback.setpoint = Point(x=x, y=y, z=z)
        handle.publish_feedback(feedback)
