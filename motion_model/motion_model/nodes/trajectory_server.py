"""The `trajectory_server` node: a trained task model as whole, replanned trajectories for an arm.

A thin lifecycle adapter over :class:`motion_model.core.execution.TaskExecutor` (running the
task), :class:`motion_model.robot.JointSpace` (the arm's joint space from its URDF: every plan
checked against the joint limits before it is sent) and :mod:`motion_model.core.requests`
(one-off constrained trajectories).  Each phase's plan, and the tail of every replan, goes out
whole as a JointTrajectory and a MultiDOFJointTrajectory (with `follow_joint_trajectory_action`
and control_msgs installed also as a FollowJointTrajectory goal); `output_mode` `stream` adds a
setpoint stream.  Deactivate, a cancel, a safe stop, a controller's failure and SIGINT or
SIGTERM hold the arm.  All times are ROS time.

The reference (what each topic carries, the lifecycle, the safe stop, the hold) is the node's
page docs/nodes/trajectory_server.md, which `make docs` writes from this node and
docs/src/nodes/trajectory_server.md.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
import math
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from motion_model import robot
from motion_model.core.errors import ModelError
from motion_model.core.execution import ExecutionError, ExecutorConfig, TaskExecutor
from motion_model.core.segmentation import TaskSpec
from motion_model.nodes._common import chosen, declare_parameters, default_task_file, fed
from motion_model.nodes._common import point_to_array, RELIABLE, stamped_xyz
from motion_model.nodes._common import STREAM_IN
from motion_model.nodes._messages import Epoch, ServerMessages
from motion_model.nodes._robot_description import RobotDescription
from motion_model.nodes._server_diagnostics import ServerStats
from motion_model.nodes._server_notices import NoticeHandler
from motion_model.nodes._server_outputs import ArmOutputs, joint_space
from motion_model.nodes._server_parameters import EXECUTOR, OUTPUT_MODE, PARAMETERS
from motion_model.nodes._server_runs import Runs
from motion_model.nodes._server_task import answer_generate, answer_load_model, ServerTask
from motion_model.nodes._spin import run_node
from motion_model_interfaces.msg import WorldEvent
from motion_model_interfaces.srv import GenerateTrajectory, LoadModel
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

__all__ = ['TrajectoryServerNode', 'main']

# The plan is for people and tools to look at: ten updates a second are plenty.
_PATH_PERIOD_S = 0.1
_FEEDBACK_PERIOD_S = 0.05
# The joint states only seed the inverse kinematics of a run's first phase.
_JOINT_STATES_IN = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                              history=HistoryPolicy.KEEP_LAST)


class TrajectoryServerNode(LifecycleNode):
    """Stream a task model's setpoints, replan them live, answer generation requests."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('trajectory_server', **kwargs)
        declare_parameters(self, PARAMETERS)
        param = self.get_parameter
        # What configure loads (the task, the settings, the model and its executor); cleanup
        # drops it.  Every callback runs on one thread (run_node's executor): the TaskExecutor
        # needs no lock, and a goal's run waits for the arm and ends without blocking the tick.
        # A MultiThreadedExecutor cost twice the CPU here and, on two busy cores, held the
        # 200 Hz tick back for up to 140 ms, in the middle of a toss.
        self._task: ServerTask | None = None
        self.lifecycle_label = 'unconfigured'
        self._pose_received = -math.inf     # when the last ee_pose arrived [executor s]
        self._stats = ServerStats()
        self._frame_id = str(param('frame_id').value)
        self._epoch = Epoch(self.get_clock().now().nanoseconds)
        self._rate_hz = float(param('rate_hz').value)
        self._trajectory_rate = float(param('trajectory_rate_hz').value)
        # Lifecycle publishers: nothing goes to the arm unless the node is active.
        self._outputs = ArmOutputs(
            self, ServerMessages(self._frame_id, str(param('tip_link').value), self._epoch),
            chosen(self, OUTPUT_MODE) == 'stream', self._trajectory_rate,
            bool(param('publish_band').value),
            str(param('follow_joint_trajectory_action').value),
            lambda message: self._runs.controller_failed(message))
        # Diagnostics live outside the lifecycle (as the polhemus_driver's): an unconfigured or
        # inactive server says so.
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # The three streams at the arm's rate come serialized (raw): the node reads the few
        # numbers it needs from them, and the joint states only when no run is going on.
        self.create_subscription(JointState, 'joint_states', self._on_joint_states,
                                 _JOINT_STATES_IN, raw=True)
        # Events first: the executor handles ready subscriptions in creation order, and the
        # world's 'toss' must come before the catch point it publishes with it.
        self.create_subscription(WorldEvent, 'events', self._on_event, RELIABLE)
        self.create_subscription(PoseStamped, 'ee_pose', self._on_pose, STREAM_IN, raw=True)
        self.create_subscription(PointStamped, 'target', self._on_target, RELIABLE)
        self.create_subscription(Vector3Stamped, 'tracking_error', self._on_tracking_error,
                                 STREAM_IN, raw=True)
        self.create_service(GenerateTrajectory, '~/generate_trajectory',
                            lambda request, response: answer_generate(self._task, request,
                                                                      response))
        self.create_service(LoadModel, '~/load_model', lambda request, response:
                            answer_load_model(self._task, self.get_logger(), request, response))
        self._runs = Runs(self, self, self._outputs)
        self._notices = NoticeHandler(self.get_logger(), self._stats, self._outputs, self._runs)
        # The tick and the feedback run only while a run waits or runs (see set_ticking):
        # an idle server does nothing at 200 Hz.
        # Not `_timers`: rclpy's Node keeps its own timers under that name.
        self._ticking = True
        # A stream needs a setpoint every row; whole trajectories need the tick only for the
        # end criteria's fallback, the stops and the wait (the executor follows the clock).
        self._tick_hz = (self._rate_hz if self._outputs.stream
                         else min(self._rate_hz, float(param('trajectory_tick_hz').value)))
        self._run_timers = [self.create_timer(1.0 / self._tick_hz, self._on_timer),
                            self.create_timer(_FEEDBACK_PERIOD_S, self._runs.feedback),
                            self.create_timer(_PATH_PERIOD_S, self._on_path_timer)]
        self.create_timer(float(param('diagnostics_period_s').value), self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.set_ticking()
        self._autostart = bool(param('autostart').value)
        self._description = RobotDescription(self, self._on_description)
        if self._autostart:
            if self._description.text is None:
                self.get_logger().warning(f'{self._description.waiting_for}: configuring when '
                                          'it arrives')
            else:
                self._start_up()

    def _start_up(self) -> None:
        # At once, not from a timer: a client that finds the services gets a configured
        # server, as before the node had a lifecycle.
        if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
            self.trigger_activate()

    def _on_description(self) -> None:
        """Configure an autostarted server once the URDF came on the topic."""
        if self._autostart and self.lifecycle_label == 'unconfigured':
            self._start_up()

    # -- what the runs see (Runs' RunHost) --------------------------------------------------
    @property
    def task_executor(self) -> TaskExecutor | None:
        """Return the task executor (None: unconfigured, or no model loaded)."""
        return None if self._task is None else self._task.executor

    @property
    def pose_timeout_s(self) -> float:
        """Return how fresh an ee_pose must be for the arm to count as there [s]."""
        return (ExecutorConfig() if self._task is None else self._task.config).pose_timeout_s

    @property
    def start_wait_s(self) -> float:
        """Return how long a run waits for the arm [s]."""
        return float(self.get_parameter('start_wait_s').value)

    def now(self) -> float:
        """Return the executor time [s]: ROS time since the epoch."""
        return self._epoch.seconds(self.get_clock().now().nanoseconds)

    def arm_ready(self) -> bool:
        """Tell whether an arm listens to what this node sends and reports its pose."""
        return (self._outputs.listens()
                and self.now() - self._pose_received <= self.pose_timeout_s)

    # -- lifecycle --------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the task, the settings, the arm's joint space and the model."""
        task_file = str(self.get_parameter('task_file').value) or default_task_file()
        try:
            spec = TaskSpec.load(task_file)
            config = self._config_from_parameters()
        except (ModelError, OSError) as error:
            self.get_logger().error(f'configure failed: {error}')
            return TransitionCallbackReturn.FAILURE
        try:
            # Nothing is sent unchecked: without the arm's description there is no configure.
            joints = self._outputs.joints = joint_space(self, self._description,
                                                        config.max_time_scale,
                                                        self._trajectory_rate)
        except robot.RobotError as error:
            self.get_logger().error(f'configure failed: {error}')
            return TransitionCallbackReturn.FAILURE
        self._task = ServerTask(spec, config, joints.check)
        model_file = str(self.get_parameter('model_file').value)
        if model_file:
            ok, message = self._task.load(model_file)
            if ok:
                self.get_logger().info(message)
            else:
                self.get_logger().error(f'configure failed: {message}')
                self._release()
                return TransitionCallbackReturn.FAILURE
        else:
            self.get_logger().warning('no model_file given: waiting for ~/load_model')
        self.lifecycle_label = 'inactive'
        self.get_logger().info(
            f"task {spec.name!r} ({', '.join(spec.phase_names)}) from {task_file}; "
            f'setpoints at {config.rate_hz:g} Hz in frame {self._frame_id!r}')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start commanding: runs may start; with run_on_activate one does."""
        result = super().on_activate(state)
        self.lifecycle_label = 'active'
        self.get_logger().info('active: commanding the arm')
        if self.get_parameter('run_on_activate').value:
            if self.task_executor is None:
                self.get_logger().error('run_on_activate: no model loaded, nothing to run')
            else:
                self._runs.request(self._runs.new(None, int(self.get_parameter('cycles').value)))
        self.set_ticking()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop commanding: end the run and hold the last setpoint, then silence the outputs."""
        self._runs.stop('deactivated')
        self.lifecycle_label = 'inactive'
        self.get_logger().info('inactive: holding, not commanding the arm')
        result = super().on_deactivate(state)
        self.set_ticking()
        return result

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the model, the task and the joint space."""
        self._release()
        self.lifecycle_label = 'unconfigured'
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop and hold if commanding, then release everything."""
        if self.lifecycle_label == 'active':
            self._runs.stop('shut down')
        self._release()
        self.lifecycle_label = 'finalized'
        result = super().on_shutdown(state)
        self.set_ticking()
        return result

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Recover from a transition that raised: hold if commanding, release, unconfigure."""
        self.get_logger().error(f'error in a lifecycle transition from {state.label}: releasing')
        if self.lifecycle_label == 'active':
            self._runs.stop('lifecycle error')
        self._release()
        self.lifecycle_label = 'unconfigured'
        self.set_ticking()
        return TransitionCallbackReturn.SUCCESS

    def before_exit(self) -> Callable[[], bool]:
        """Shut down through the lifecycle before the process exits (on SIGINT or SIGTERM).

        run_node calls it while the context is still valid: an active server holds the arm as
        at deactivate, and the goal ends.  The callable returned tells when the goal's execute
        callback has returned and, with follow_joint_trajectory_action, the controller has
        answered the hold goal.  (Not whether the topics' subscribers acknowledged the hold:
        Fast DDS acknowledges at its heartbeat, every 3 s by default, longer than run_node
        waits.)
        """
        if self.lifecycle_label != 'finalized':
            self.trigger_shutdown()
        return lambda: self._runs.goal is None and self._outputs.answered()

    def _release(self) -> None:
        self._task = None
        self._outputs.joints = None
        self._runs.waiting = None

    def set_ticking(self) -> None:
        """Run the tick and the feedback timer only while a run waits or runs.

        In stream mode the tick also goes on after a run, sending the hold setpoint, while the
        node is active.
        """
        executor = self.task_executor
        busy = self._runs.waiting is not None or (executor is not None and executor.running)
        want = self.lifecycle_label == 'active' and (
            busy or (self._outputs.stream and executor is not None))
        if want == self._ticking:
            return
        self._ticking = want
        self._stats.last_tick = math.inf      # a restarted tick is not late
        for timer in self._run_timers:
            if want:
                timer.reset()
            else:
                timer.cancel()

    def _config_from_parameters(self) -> ExecutorConfig:
        values = {p.name: self.get_parameter(p.name).value for p in PARAMETERS}
        return ExecutorConfig(**fed(PARAMETERS, EXECUTOR, values),
                              executes_trajectories=not self._outputs.stream)

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        """Hand the executor's settings to ExecutorConfig, which validates them."""
        changes = fed(PARAMETERS, EXECUTOR, {p.name: p.value for p in params},
                      writable_only=True)
        try:
            if self._task is not None:
                self._task.configure(**changes)
            else:
                # Unconfigured: checked here, taken at configure.
                dataclasses.replace(self._config_from_parameters(), **changes)
        except (ExecutionError, TypeError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    # -- subscriptions ----------------------------------------------------------------------
    def _in_frame(self, frame: str, what: str) -> bool:
        if frame and frame != self._frame_id:
            self.get_logger().warning(f'{what} in frame {frame!r}, expected {self._frame_id!r}:'
                                      ' ignored', throttle_duration_sec=5.0)
            return False
        return True

    def _on_pose(self, data: bytes) -> None:
        executor = self.task_executor
        if executor is None:
            return
        pose = stamped_xyz(data, PoseStamped)
        if not self._in_frame(pose.frame_id, 'ee_pose'):
            return
        t = self._epoch.time_of(pose.stamp)
        now = self.now()
        try:
            executor.on_pose(now if t is None else t, (pose.x, pose.y, pose.z))
        except ExecutionError as error:
            self.get_logger().warning(f'ee_pose ignored: {error}', throttle_duration_sec=5.0)
            return
        self._pose_received = now
        self.handle_notices(executor)

    def _on_target(self, msg: PointStamped) -> None:
        executor = self.task_executor
        if executor is None or not self._in_frame(msg.header.frame_id, 'target'):
            return
        # The executor refuses one outside the workspace or not finite (a TargetNotice).
        executor.on_target(self.now(), point_to_array(msg), self._epoch.time_of(msg.header.stamp))
        self.handle_notices(executor)

    def _on_tracking_error(self, data: bytes) -> None:
        executor = self.task_executor
        if executor is None or not executor.running:
            return
        error = stamped_xyz(data, Vector3Stamped)
        if not self._in_frame(error.frame_id, 'tracking_error'):
            return
        if executor.on_tracking_error(self.now(), (error.x, error.y, error.z)):
            self.handle_notices(executor)

    def _on_event(self, msg: WorldEvent) -> None:
        executor = self.task_executor
        if executor is not None:
            executor.on_event(self.now(), msg.name, self._epoch.time_of(msg.header.stamp))

    def _on_joint_states(self, data: bytes) -> None:
        joints, executor = self._outputs.joints, self.task_executor
        if joints is None or (executor is not None and executor.running):
            return      # only a run's first phase needs it
        msg = deserialize_message(data, JointState)
        try:
            joints.set_seed(msg.name, msg.position, msg.velocity)
        except robot.ParameterError:
            self.get_logger().warning(f'joint_states has joints {list(msg.name)}, expected '
                                      f'{list(joints.joint_names)}: ignored',
                                      throttle_duration_sec=5.0)

    # -- the tick ---------------------------------------------------------------------------
    def _on_timer(self) -> None:
        executor = self.task_executor
        if executor is None:
            return
        self._runs.start_waiting()
        t = self.now()
        self._stats.tick(t, 1.0 / self._tick_hz)
        setpoint = executor.step(t)
        self.handle_notices(executor)
        if setpoint is not None:
            self._outputs.setpoint(setpoint)

    def handle_notices(self, executor: TaskExecutor) -> None:
        """Publish what the executor reported; resolve the goal whose run ended."""
        if self._notices.handle(executor):
            self.set_ticking()

    def _on_path_timer(self) -> None:
        executor = self.task_executor
        if executor is not None:
            self._outputs.path(executor)

    def _publish_diagnostics(self) -> None:
        """Publish the server's state on /diagnostics, in every lifecycle state."""
        task, executor = self._task, self.task_executor
        running = executor is not None and executor.running
        msg = DiagnosticArray(status=[self._stats.status(
            self.now(), self.lifecycle_label, self._outputs.hardware_id, task is not None,
            None if task is None or task.model is None else task.model_path,
            (executor.phase or '') if executor is not None and running else None,
            executor.cycle if executor is not None else 0, self._runs.waiting is not None,
            self._runs.serial)])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Run the trajectory_server node (console script `trajectory_server`)."""
    # On rclpy's EventsExecutor (run_node's default; MOTION_MODEL_EXECUTOR=single: the
    # SingleThreadedExecutor): the action's goals keep no coroutine waiting in it (_server_runs).
    run_node(TrajectoryServerNode, args)


if __name__ == '__main__':
    main()
