"""The trajectory_server node as a separate process, over real DDS.

Each test starts the installed executable with the package's parameter file and a model fitted
here from synthetic demonstrations, and talks to it from a test node on its own domain.
"""

import math
import os

from geometry_msgs.msg import PointStamped, PoseStamped, TwistStamped, Vector3Stamped
from motion_model.core.basis import basis_derivative
from motion_model_interfaces.action import ExecuteTask
from motion_model_interfaces.msg import PhaseEvent
from motion_model_interfaces.srv import GenerateTrajectory, LoadModel
from nav_msgs.msg import Path
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.action import ActionClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import (assert_held, call_service, config_file, RosProcess, signal_and_settle,
                         stop_mid_phase)
from ros_harness import robot_parameters, spin_for
from ros_harness import TopicCollector, wait_for
from server_fixtures import load_spec, synthetic_model
import yaml

SERVER = '/trajectory_server'
LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope='module')
def model():
    return synthetic_model(load_spec())


@pytest.fixture
def model_file(model, tmp_path):
    path = tmp_path / 'model.json'
    # With the residual factor, so that the server can fill positions_std.
    model.save(path, include_uncertainty=True)
    return str(path)


@pytest.fixture
def timed_task_file(tmp_path):
    """Return a task file where 'down' ends only when its plan is over (tau_complete)."""
    data = load_spec().to_dict()
    data['phases'][1]['end'] = [{'criterion': 'tau_complete'}]
    path = tmp_path / 'task.yaml'
    path.write_text(yaml.safe_dump(data))
    return str(path)


def server(domain_id, tmp_path, executor=None, **params):
    """Return the server process; `executor` 'single' runs it on the SingleThreadedExecutor."""
    # These tests play the arm's part themselves (or none): a run starts at once.
    params.setdefault('start_wait_s', 0.0)
    env = None if executor is None else {'MOTION_MODEL_EXECUTOR': executor}
    return RosProcess('trajectory_server', domain_id, tmp_path, env=env,
                      params_file=config_file('trajectory_server.yaml'),
                      params={**robot_parameters('trajectory_server'), **params})


def generate_request(phase, conditions, duration=0.4, rate=200.0, fv=(), free=()):
    req = GenerateTrajectory.Request()
    req.phase = phase
    req.conditions = [float(c) for c in conditions]
    req.duration = float(duration)
    req.sample_rate = float(rate)
    req.final_velocity_names = [name for name, _ in fv]
    req.final_velocity_values = [float(value) for _, value in fv]
    req.free_conditions = list(free)
    return req


def set_parameter(node, name, value):
    param = Parameter(name=name)
    if isinstance(value, bool):
        param.value = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, float):
        param.value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    else:
        param.value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    request = SetParameters.Request(parameters=[param])
    return call_service(node, SetParameters, f'{SERVER}/set_parameters', request).results[0]


def test_generate_trajectory_meets_constraints_and_refuses_bad_requests(
        domain_id, ros_node, tmp_path, model, model_file):
    q = model['toss'].training.conditions_mean
    with server(domain_id, tmp_path, model_file=model_file) as proc:
        res = call_service(ros_node, GenerateTrajectory, f'{SERVER}/generate_trajectory',
                           generate_request('toss', q, fv=[('z', 0.5)], free=['end.z']),
                           timeout=15.0)
        assert res.success, res.message
        assert res.variable_names == ['x', 'z']
        positions = np.array(res.positions).reshape(-1, 2)
        velocities = np.array(res.velocities).reshape(-1, 2)
        assert len(res.time) == positions.shape[0] == 81
        # The band: same layout as positions, 0 at the exact start, positive inside.
        std = np.array(res.positions_std).reshape(-1, 2)
        assert std.shape == positions.shape
        assert np.all(std >= 0.0) and np.all(std[0] == 0.0) and np.all(std[1:-1] > 0.0)
        assert velocities[-1, 1] == pytest.approx(0.5, abs=1e-6)
        assert_allclose(np.array(res.conditions_used)[:3], q[:3], rtol=0, atol=0)
        assert_allclose(positions[0], q[:2], atol=1e-12)
        assert positions[-1, 1] == pytest.approx(res.conditions_used[3], abs=1e-12)
        p = np.array(res.coefficients).reshape(-1, 2)
        assert p.shape == (model['toss'].n_harmonics + 2, 2)
        assert (basis_derivative(1.0, p.shape[0] - 2)[0] @ p / res.duration)[1] == \
            pytest.approx(0.5, abs=1e-9)
        bad = [
            (generate_request('juggle', q), "unknown phase 'juggle'"),
            (generate_request('toss', q[:3]), '3 conditions given, expected 4'),
            (generate_request('toss', [q[0], math.nan, q[2], q[3]]), 'start.z NaN or inf'),
            (generate_request('toss', q, rate=0.0), 'sample_rate must be a finite number > 0'),
            (generate_request('toss', q, rate=-5.0), 'sample_rate must be'),
            (generate_request('toss', q, duration=10.0, rate=1e6), 'at most 1000000'),
            (generate_request('toss', q, duration=math.inf), 'duration inf is not a finite'),
            (generate_request('toss', q, fv=[('y', 0.0)]), "unknown variable 'y'"),
            (generate_request('toss', q, fv=[('z', 0.0)], free=['end.w']),
             "unknown free condition 'end.w'"),
            (generate_request('toss', q, fv=[('z', 0.0)], free=['start.x']), 'cannot move'),
        ]
        mismatched = generate_request('toss', q)
        mismatched.final_velocity_names = ['z', 'x']
        mismatched.final_velocity_values = [0.0]
        bad.append((mismatched, '2 final velocity names but 1 values'))
        for request, message in bad:
            res = call_service(ros_node, GenerateTrajectory, f'{SERVER}/generate_trajectory',
                               request)
            assert not res.success and message in res.message, (message, res.message)
            assert len(res.positions) == 0
        # Runtime parameters are checked; read-only ones refused.
        assert set_parameter(ros_node, 'replan_mode', 'hyperplane').successful
        refused = set_parameter(ros_node, 'replan_mode', 'sideways')
        assert not refused.successful and 'minimal, hyperplane' in refused.reason
        assert not set_parameter(ros_node, 'tracking_error_threshold_m', -1.0).successful
        assert not set_parameter(ros_node, 'rate_hz', 500.0).successful
        assert set_parameter(ros_node, 'velocity_continuity', False).successful
        assert proc.alive()


def test_load_model_refuses_a_bad_file_and_keeps_serving(domain_id, ros_node, tmp_path, model,
                                                         model_file):
    corrupt = tmp_path / 'corrupt.json'
    corrupt.write_text(open(model_file).read()[:200])
    wrong_task = tmp_path / 'other.json'
    other = synthetic_model(load_spec())
    other._phases.pop('catch')    # a model without the task's catch phase
    other.save(wrong_task)
    q = model['down'].training.conditions_mean
    with server(domain_id, tmp_path, model_file=model_file):
        for path, message in ((corrupt, 'not valid JSON'), (tmp_path / 'missing.json', ''),
                              (wrong_task, "no phase 'catch'")):
            res = call_service(ros_node, LoadModel, f'{SERVER}/load_model',
                               LoadModel.Request(path=str(path)), timeout=15.0)
            assert not res.success
            assert message in res.message and 'still using the model' in res.message
            assert res.phases == ['toss', 'down', 'catch', 'return']
            gen = call_service(ros_node, GenerateTrajectory, f'{SERVER}/generate_trajectory',
                               generate_request('down', q))
            assert gen.success, gen.message
        res = call_service(ros_node, LoadModel, f'{SERVER}/load_model',
                           LoadModel.Request(path=model_file))
        assert res.success and res.phases == ['toss', 'down', 'catch', 'return']


def assert_no_jumps(p, v, t):
    """Check that each setpoint step is what the velocity covers between the two ticks.

    Half a period is added either way: a setpoint is the plan row nearest to its tick.
    """
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    speed = np.maximum(np.linalg.norm(v[:-1], axis=1), np.linalg.norm(v[1:], axis=1))
    allowed = speed * (np.diff(t) + 0.005) + 1e-3
    assert np.all(steps <= allowed), (steps - allowed).max()


def _phase_events(collector, phase, kind):
    return [m for m in collector.messages if m.phase == phase and m.kind == kind]


def _stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _discovered(node, proc, publishers=('setpoint', 'setpoint_velocity', 'phase'),
                subscribers=('target', 'ee_pose', 'tracking_error')):
    """Wait until the test node and the server see each other's topics and action."""
    client = ActionClient(node, ExecuteTask, f'{SERVER}/execute_task')
    wait_for(node, lambda: client.server_is_ready()
             and all(node.count_publishers(t) > 0 for t in publishers)
             and all(node.count_subscribers(t) > 0 for t in subscribers), 15.0,
             'discovery of the server', [proc])
    spin_for(node, 0.2)    # the endpoints match just after the graph shows them
    return client


def _run_phase(node, proc, client, phase):
    """Send an execute_task goal for one phase; return the result future."""
    future = client.send_goal_async(ExecuteTask.Goal(phase=phase))
    wait_for(node, future.done, 10.0, 'the goal response', [proc])
    assert future.result().accepted
    return future.result().get_result_async()


def _move_the_target(node, proc, client, phases, target_pub, moved, plans, attempts=3):
    """Run 'down' and move its target early in it, again until the server replans.

    Returns that phase's START event, the new end point, when the target was sent [s] and the
    count of plans received before that phase.  `moved(start)` gives the new end point;
    `plans()` counts the plans received (the target goes once this phase's plan is in).  On a
    loaded machine the target can reach the server after the last point at which the phase
    may still be replanned, and the server then rightly keeps its plan: such a phase is run
    again, up to `attempts` times.
    """
    for _ in range(attempts):
        starts, received = len(_phase_events(phases, 'down', PhaseEvent.START)), plans()
        result = _run_phase(node, proc, client, 'down')
        wait_for(node, lambda: len(_phase_events(phases, 'down', PhaseEvent.START)) > starts
                 and plans() > received, 10.0, 'the down phase and its plan', [proc])
        spin_for(node, 0.06)
        start = _phase_events(phases, 'down', PhaseEvent.START)[-1]
        new_end = moved(start)
        target = PointStamped()
        target.header.frame_id = 'world'
        target.point.x, target.point.z = float(new_end[0]), float(new_end[1])
        sent_at = node.get_clock().now().nanoseconds * 1e-9
        target_pub.publish(target)
        wait_for(node, result.done, 10.0, 'the end of down', [proc])
        assert result.result().result.success
        if result.result().result.replans == 1:
            return start, new_end, sent_at, received
    pytest.fail(f'no replan in {attempts} phases: the target never came in time')


def test_stream_mode_a_moved_target_is_reached_at_tau_1_without_jumps(
        domain_id, ros_node, tmp_path, model_file, timed_task_file):
    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    setpoints = TopicCollector(ros_node, PoseStamped, 'setpoint')
    velocities = TopicCollector(ros_node, TwistStamped, 'setpoint_velocity')
    paths = TopicCollector(ros_node, Path, 'planned_path', LATCHED)
    target_pub = ros_node.create_publisher(PointStamped, 'target', 10)
    with server(domain_id, tmp_path, model_file=model_file, task_file=timed_task_file,
                output_mode='stream') as proc:
        client = _discovered(ros_node, proc, subscribers=('target',))

        def moved(start):
            # The plan this phase started with is the latest path when its START came.
            moved.old_path = paths.messages[-1]
            return np.array(start.conditions[2:]) + np.array([0.05, -0.04])

        start, new_end, _, _ = _move_the_target(ros_node, proc, client, phases, target_pub,
                                                moved, lambda: len(paths.messages))
        old_path = moved.old_path
        planned_end = np.array(start.conditions[2:])
        ends = len(_phase_events(phases, 'down', PhaseEvent.START))
        wait_for(ros_node, lambda: len(_phase_events(phases, 'down', PhaseEvent.END)) >= ends,
                 5.0, 'the END event', [proc])
        end = _phase_events(phases, 'down', PhaseEvent.END)[-1]
        assert end.reason == 'tau_complete'
        wait_for(ros_node, lambda: paths.messages[-1].poses[-1].pose.position.x
                 == pytest.approx(new_end[0]), 5.0, 'the replanned path', [proc])
        wait_for(ros_node, lambda: _stamp(velocities.messages[-1]) > _stamp(end), 5.0,
                 'the setpoints after the phase', [proc])
    t0, t1 = _stamp(start), _stamp(end)
    down = [(m, v) for m, v in zip(setpoints.messages, velocities.messages)
            if t0 <= _stamp(m) <= t1]
    assert all(_stamp(m) == _stamp(v) for m, v in down)
    p = np.array([[m.pose.position.x, m.pose.position.z] for m, _ in down])
    v = np.array([[w.twist.linear.x, w.twist.linear.z] for _, w in down])
    # The phase ran to tau = 1: its last row, the new target (6 cm off the old end), is what
    # the server holds once the run is over.
    held = setpoints.messages[-1].pose.position
    assert_allclose([held.x, held.z], new_end, atol=1e-9)
    assert np.linalg.norm(new_end - planned_end) > 0.05
    # What was sent before the target came is the old plan; the new plan leaves it at the
    # hand-off without a jump, with the old plan's velocity there (central difference).
    old = np.array([[q.pose.position.x, q.pose.position.z] for q in old_path.poses])
    old_t = np.array([_stamp(q) for q in old_path.poses])
    # A setpoint is the plan row nearest to its tick's time.
    rows = np.searchsorted(old_t, np.array([_stamp(m) for m, _ in down]) + 0.0025) - 1
    rows = np.clip(rows, 0, len(old_t) - 1)
    same = np.all(np.abs(p - old[rows]) < 1e-9, axis=1)
    handoff = int(np.argmin(same)) - 1
    assert handoff > 3 and np.all(same[:handoff + 1]) and not same[handoff + 1]
    # The velocity does not jump at the hand-off: the positions advance by the trapezoid of the
    # velocities sent on either side, to jerk dt^3 / 12 (~0.03 mm; times 8 when a late tick
    # skipped a row). A velocity jump J adds J dt / 2: 0.3 mm for the 0.13 m/s this replan
    # makes without continuity (see test_server_execution for that case).
    h = handoff
    gap = int(rows[h + 1] - rows[h])
    mismatch = np.linalg.norm(p[h + 1] - p[h] - 0.5 * (v[h] + v[h + 1]) * gap / 200.0)
    assert mismatch < 1.5e-4 * gap ** 3, mismatch
    assert_no_jumps(p, v, np.array([_stamp(m) for m, _ in down]))


def test_stream_mode_a_tracking_error_restarts_the_plan_from_the_arm(
        domain_id, ros_node, tmp_path, model_file, timed_task_file):
    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    setpoints = TopicCollector(ros_node, PoseStamped, 'setpoint')
    velocities = TopicCollector(ros_node, TwistStamped, 'setpoint_velocity')
    pose_pub = ros_node.create_publisher(PoseStamped, 'ee_pose', 10)
    error_pub = ros_node.create_publisher(Vector3Stamped, 'tracking_error', 10)
    lag = np.array([0.0, -0.06])
    with server(domain_id, tmp_path, model_file=model_file, task_file=timed_task_file,
                tracking_error_threshold_m=0.04, output_mode='stream') as proc:
        client = _discovered(ros_node, proc, subscribers=('ee_pose', 'tracking_error'))
        result = _run_phase(ros_node, proc, client, 'down')
        wait_for(ros_node, lambda: _phase_events(phases, 'down', PhaseEvent.START), 10.0,
                 'the down phase', [proc])
        spin_for(ros_node, 0.1)
        last = setpoints.messages[-1]
        actual = np.array([last.pose.position.x, last.pose.position.z]) + lag
        pose = PoseStamped()
        pose.header.frame_id = 'world'
        # Measured when the last setpoint seen was due: the server compares it with that row,
        # however late it arrives.
        pose.header.stamp = last.header.stamp
        pose.pose.position.x, pose.pose.position.z = float(actual[0]), float(actual[1])
        error = Vector3Stamped()
        error.header = pose.header
        error.vector.x, error.vector.z = float(-lag[0]), float(-lag[1])
        count = len(setpoints.messages)
        pose_pub.publish(pose)
        error_pub.publish(error)
        wait_for(ros_node, result.done, 10.0, 'the end of down', [proc])
        assert result.result().result.replans == 1
    # The setpoints jump by the arm's lag (6 cm below the plan) in one step, then go on
    # smoothly from there.  A step is compared with what the velocities at its two ends cover
    # (the trapezoid rule), so a stalled tick, which makes a long step, is no jump.
    # Setpoint and velocity are paired by their stamp: a loaded reader may miss one of either.
    twist = {_stamp(m): (m.twist.linear.x, m.twist.linear.z) for m in velocities.messages}
    window = [m for m in setpoints.messages[count - 3:count + 60] if _stamp(m) in twist]
    p = np.array([[m.pose.position.x, m.pose.position.z] for m in window])
    v = np.array([twist[_stamp(m)] for m in window])
    t = np.array([_stamp(m) for m in window])
    excess = np.diff(p, axis=0) - 0.5 * (v[:-1] + v[1:]) * np.diff(t)[:, None]
    k = int(np.argmax(np.linalg.norm(excess, axis=1)))
    assert k >= 2, 'the jump came before the pose was sent'
    assert np.linalg.norm(excess[k] - lag) < 0.01, (excess[k], lag)
    assert_no_jumps(p[k + 1:], v[k + 1:], t[k + 1:])


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_the_action_runs_a_phase_with_feedback_and_can_be_cancelled(domain_id, ros_node,
                                                                    tmp_path, model_file,
                                                                    executor):
    """On rclpy's EventsExecutor (the default) and on the SingleThreadedExecutor (the fallback)."""
    from trajectory_msgs.msg import JointTrajectory

    client = ActionClient(ros_node, ExecuteTask, f'{SERVER}/execute_task')
    feedback = []
    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')

    def send(phase, cycles):
        future = client.send_goal_async(ExecuteTask.Goal(phase=phase, cycles=cycles),
                                        feedback_callback=lambda f: feedback.append(f.feedback))
        wait_for(ros_node, future.done, 10.0, 'the goal response', [proc])
        return future.result()

    with server(domain_id, tmp_path, executor, model_file=model_file) as proc:
        assert client.wait_for_server(timeout_sec=15.0)
        wait_for(ros_node, lambda: f'spinning on the {executor.capitalize()}' in proc.output(),
                 10.0, f'the server on the {executor} executor', [proc])
        handle = send('down', 0)
        assert handle.accepted
        result = handle.get_result_async()
        wait_for(ros_node, result.done, 10.0, 'the result of the down phase', [proc])
        res = result.result().result
        assert res.success and res.cycles_completed == 1, res.message
        assert feedback and {f.phase for f in feedback} == {'down'}
        taus = [f.tau for f in feedback]
        assert taus == sorted(taus) and 0.0 < taus[-1] <= 1.0
        wait_for(ros_node, lambda: len(phases.messages) >= 2, 5.0, 'the phase events', [proc])
        assert [(m.phase, m.kind) for m in phases.messages] == \
            [('down', PhaseEvent.START), ('down', PhaseEvent.END)]
        # A whole-task run, cancelled in its first phase; a second goal meanwhile is refused.
        feedback.clear()
        handle = send('', 3)
        assert handle.accepted
        wait_for(ros_node, lambda: len(feedback) > 2, 10.0, 'feedback', [proc])
        assert not send('', 1).accepted
        cancel = handle.cancel_goal_async()
        wait_for(ros_node, cancel.done, 10.0, 'the cancel response', [proc])
        result = handle.get_result_async()
        wait_for(ros_node, result.done, 10.0, 'the cancelled result', [proc])
        res = result.result()
        assert res.status == 5     # action_msgs/GoalStatus.STATUS_CANCELED
        assert not res.result.success and res.result.cycles_completed == 0
        assert feedback[0].phase == 'toss' and feedback[0].cycle == 0
        wait_for(ros_node, lambda: [m for m in phases.messages if m.kind == PhaseEvent.END
                                    and m.reason == 'stopped'], 5.0, 'the stopped phase', [proc])
        # The arm had the rest of the phase: it gets a hold (one point, zero velocity).
        wait_for(ros_node, lambda: joints.messages and len(joints.messages[-1].points) == 1,
                 5.0, 'the hold after the cancel', [proc])
        assert not any(joints.messages[-1].points[0].velocities)
        # Now idle: the goal slot is free again.
        handle = send('return', 0)
        assert handle.accepted
    client.destroy()


def test_stream_mode_a_run_waits_for_the_arm_and_starts_where_it_is(
        domain_id, ros_node, tmp_path, model_file):
    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    pose_pub = ros_node.create_publisher(PoseStamped, 'ee_pose', 10)
    arm = np.array([0.31, -0.12])     # where the arm is: not the demonstrations' mean start
    pose = PoseStamped()
    pose.header.frame_id = 'world'
    pose.pose.position.x, pose.pose.position.z = arm.tolist()
    pose.pose.orientation.w = 1.0

    def publish_pose():
        pose.header.stamp = ros_node.get_clock().now().to_msg()
        pose_pub.publish(pose)

    with server(domain_id, tmp_path, model_file=model_file, start_wait_s=60.0,
                output_mode='stream') as proc:
        client = ActionClient(ros_node, ExecuteTask, f'{SERVER}/execute_task')
        assert client.wait_for_server(timeout_sec=15.0)
        result = _run_phase(ros_node, proc, client, 'down')
        # No arm listens and none reports: the run waits.
        spin_for(ros_node, 1.0)
        assert not _phase_events(phases, 'down', PhaseEvent.START)
        # An arm that listens but does not report its pose is not enough either.
        setpoints = TopicCollector(ros_node, PoseStamped, 'setpoint')
        paths = TopicCollector(ros_node, Path, 'planned_path', LATCHED)
        spin_for(ros_node, 1.0)
        assert not _phase_events(phases, 'down', PhaseEvent.START)
        assert not setpoints.messages
        # Once it reports, the phase starts from where it is.
        ros_node.create_timer(0.01, publish_pose)
        wait_for(ros_node, lambda: _phase_events(phases, 'down', PhaseEvent.START), 10.0,
                 'the down phase to start', [proc])
        start = _phase_events(phases, 'down', PhaseEvent.START)[0]
        assert list(start.condition_names[:2]) == ['start.x', 'start.z']
        assert_allclose(start.conditions[:2], arm, atol=1e-9)
        wait_for(ros_node, lambda: setpoints.messages and paths.messages, 5.0,
                 'a setpoint and the plan', [proc])
        # The plan starts where the arm is, and the first setpoint is that plan at its stamp:
        # how far along depends on when the (possibly late, under load) first tick came.
        plan = paths.messages[0].poses
        assert_allclose([plan[0].pose.position.x, plan[0].pose.position.z], arm, atol=1e-6)
        stamps = np.array([_stamp(p) for p in plan])
        first = setpoints.messages[0]
        t = _stamp(first)
        assert stamps[0] <= t <= stamps[-1]
        # The row nearest to the tick (either neighbour of a tie, to the stamps' rounding).
        near = np.abs(stamps - t) <= 0.5 / 200.0 + 1e-6
        rows = np.array([[p.pose.position.x, p.pose.position.z] for p in plan])[near]
        assert np.min(np.linalg.norm(rows - [first.pose.position.x, first.pose.position.z],
                                     axis=1)) < 1e-6
        wait_for(ros_node, result.done, 10.0, 'the end of down', [proc])
        assert result.result().result.success
        client.destroy()


def _path_array(msg):
    """Return the poses' times [s] from the first (k,) and positions (k, 3) [m] of a Path.

    In integer nanoseconds first: a Unix time as a float has only 0.24 us resolution.
    """
    ns = [q.header.stamp.sec * 10 ** 9 + q.header.stamp.nanosec for q in msg.poses]
    return (np.array([(n - ns[0]) * 1e-9 for n in ns]),
            np.array([[q.pose.position.x, q.pose.position.y, q.pose.position.z]
                      for q in msg.poses]))


@pytest.mark.parametrize('publish_band', [True, False])
def test_the_band_is_published_beside_the_planned_path_only_when_asked_for(
        domain_id, ros_node, tmp_path, model_file, timed_task_file, publish_band):
    from motion_model.core import TaskModel
    from motion_model.core.phase_model import band_factor

    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    paths = TopicCollector(ros_node, Path, 'planned_path', LATCHED)
    lowers = TopicCollector(ros_node, Path, 'planned_band_lower', LATCHED)
    uppers = TopicCollector(ros_node, Path, 'planned_band_upper', LATCHED)
    params = {'publish_band': True} if publish_band else {}     # off: the file's default
    with server(domain_id, tmp_path, model_file=model_file, task_file=timed_task_file,
                **params) as proc:
        client = _discovered(ros_node, proc, publishers=(
            'planned_path', 'planned_band_lower', 'planned_band_upper', 'phase'),
            subscribers=('target',))
        result = _run_phase(ros_node, proc, client, 'down')
        wait_for(ros_node, result.done, 10.0, 'the end of down', [proc])
        assert result.result().result.success and result.result().result.replans == 0
        wait_for(ros_node, lambda: paths.messages and _phase_events(
            phases, 'down', PhaseEvent.START), 5.0, 'the plan', [proc])
        if not publish_band:
            # Latched: a band sent at any time would arrive; none was.
            spin_for(ros_node, 1.0)
            assert lowers.messages == [] and uppers.messages == []
            return
        wait_for(ros_node, lambda: lowers.messages and uppers.messages, 5.0, 'the band',
                 [proc])
        start = _phase_events(phases, 'down', PhaseEvent.START)[0]
        q = np.array(start.conditions)
        times, planned = _path_array(paths.messages[0])
        assert len(paths.messages) == len(lowers.messages) == len(uppers.messages) == 1
        lower_t, lower = _path_array(lowers.messages[0])
        upper_t, upper = _path_array(uppers.messages[0])
        # The same rows as the planned path, its frame, at most 200 poses.
        assert 20 < times.shape[0] <= 200
        assert np.array_equal(lower_t, times) and np.array_equal(upper_t, times)
        assert lowers.messages[0].poses[0].header.stamp == paths.messages[0].poses[0].header.stamp
        assert all(m.header.frame_id == 'world' for m in (lowers.messages[0],
                                                          uppers.messages[0]))
        assert np.all(lower <= planned) and np.all(planned <= upper)
        assert_allclose((lower + upper) / 2.0, planned, rtol=0, atol=1e-12)
        assert np.all(upper[1:-1, [0, 2]] - lower[1:-1, [0, 2]] > 0.0)
        assert np.array_equal(lower[:, 1], planned[:, 1])      # y is not planned
        # Its half-width is t_{0.975, dof} times the std generate_trajectory gives for the
        # phase at the conditions it was planned for, on the same grid (the server's 200 Hz).
        duration = float(times[-1])
        gen = call_service(ros_node, GenerateTrajectory, f'{SERVER}/generate_trajectory',
                           generate_request('down', q, duration=duration, rate=200.0))
        assert gen.success, gen.message
        assert list(gen.variable_names) == ['x', 'z']
        gen_t = np.array(gen.time)
        std = np.array(gen.positions_std).reshape(-1, 2)
        rows = np.array([int(np.argmin(np.abs(gen_t - t))) for t in times])
        assert_allclose(gen_t[rows], times, rtol=0, atol=2e-9)
        dof = float(np.min(TaskModel.load(model_file)['down'].predict(q).dof))
        half = (upper - lower)[:, [0, 2]] / 2.0
        assert_allclose(half, band_factor(0.95, dof) * std[rows], rtol=1e-6, atol=1e-9)
        assert band_factor(0.95, dof) > 1.96


# -- trajectory mode (the default): whole plans for a joint trajectory controller ----------------
def _t(duration):
    return duration.sec + 1e-9 * duration.nanosec


def _points(msg):
    """Return times [s] and positions, velocities, accelerations (k, n) of a JointTrajectory."""
    t0 = _stamp(msg)
    return (np.array([t0 + _t(p.time_from_start) for p in msg.points]),
            np.array([p.positions for p in msg.points]),
            np.array([p.velocities for p in msg.points]),
            np.array([p.accelerations for p in msg.points]))


def _hand(msg):
    """Return times [s], positions and velocities (k, 3) of a MultiDOFJointTrajectory."""
    t0 = _stamp(msg)
    times = np.array([t0 + _t(p.time_from_start) for p in msg.points])
    p = np.array([[q.transforms[0].translation.x, q.transforms[0].translation.y,
                   q.transforms[0].translation.z] for q in msg.points])
    v = np.array([[q.velocities[0].linear.x, q.velocities[0].linear.y,
                   q.velocities[0].linear.z] for q in msg.points])
    return times, p, v


def test_a_phase_is_sent_whole_and_a_replan_sends_the_tail_from_the_hand_off(
        domain_id, ros_node, tmp_path, model_file, timed_task_file):
    from motion_model.sim.arm import forward_kinematics
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    hands = TopicCollector(ros_node, MultiDOFJointTrajectory, 'cartesian_trajectory')
    setpoints = TopicCollector(ros_node, PoseStamped, 'setpoint')
    target_pub = ros_node.create_publisher(PointStamped, 'target', 10)
    # A point per plan row, so that the tail's first point is a point of the first trajectory.
    with server(domain_id, tmp_path, model_file=model_file, task_file=timed_task_file,
                trajectory_rate_hz=200.0, handoff_lead_s=0.05) as proc:
        client = _discovered(ros_node, proc, publishers=('joint_trajectory',
                                                         'cartesian_trajectory', 'phase'),
                             subscribers=('target',))
        start, new_end, sent_at, before = _move_the_target(
            ros_node, proc, client, phases, target_pub,
            lambda start: np.array(start.conditions[2:]) + np.array([0.05, -0.04]),
            lambda: min(len(joints.messages), len(hands.messages)))
        # That phase's trajectory and its tail.
        wait_for(ros_node, lambda: min(len(joints.messages), len(hands.messages)) >= before + 2,
                 5.0, 'the tail', [proc])
    assert setpoints.messages == [], 'trajectory mode sends no setpoint stream'
    first, tail = joints.messages[before:before + 2]
    hand_first, hand_tail = hands.messages[before:before + 2]
    assert list(first.joint_names) == ['shoulder', 'elbow']
    # The phase's plan, whole, from its start: the first point is where the phase starts.
    t1, q1, qd1, qdd1 = _points(first)
    assert _stamp(first) == pytest.approx(_stamp(start), abs=1e-9) and t1[0] == _stamp(first)
    assert q1.shape == qd1.shape == qdd1.shape == (t1.shape[0], 2) and t1.shape[0] > 20
    assert_allclose(forward_kinematics(q1[0], (0.5, 0.45)), start.conditions[:2], atol=1e-5)
    ht1, hp1, hv1 = _hand(hand_first)
    assert_allclose(ht1, t1, atol=1e-9)
    assert_allclose(hp1[:, [0, 2]], [forward_kinematics(q, (0.5, 0.45)) for q in q1], atol=1e-5)
    # Velocities and accelerations are the derivatives of the positions (to the grid's order).
    assert_allclose(np.gradient(q1, t1, axis=0)[1:-1], qd1[1:-1], atol=0.05 * np.abs(qd1).max())
    # The tail starts at the hand-off, at least the lead after the target came, on a point of
    # the first trajectory, with its position and velocity: a controller replaces the rest of
    # what it executes without a jump.
    t2, q2, qd2, _ = _points(tail)
    assert _stamp(tail) >= sent_at + 0.05 - 0.01
    k = int(np.argmin(np.abs(t1 - t2[0])))
    assert abs(t1[k] - t2[0]) < 1e-6 and 0 < k < t1.shape[0] - 10
    assert_allclose(q2[0], q1[k], atol=1e-5)
    assert_allclose(qd2[0], qd1[k], atol=1e-4)
    ht2, hp2, hv2 = _hand(hand_tail)
    assert_allclose(hp2[0], hp1[k], atol=1e-9)
    assert_allclose(hv2[0], hv1[k], atol=1e-9)
    # ... and it ends at the new target; the old plan did not.
    assert_allclose(hp2[-1, [0, 2]], new_end, atol=1e-9)
    assert np.linalg.norm(hp1[-1, [0, 2]] - new_end) > 0.05
    # Nothing sent is beyond the URDF's limits (10 and 15 rad/s).
    for qd in (qd1, qd2):
        assert np.all(np.abs(qd) <= [10.0, 15.0])


def test_a_plan_beyond_a_joint_limit_is_re_timed_or_refused_never_sent(
        domain_id, ros_node, tmp_path, model_file):
    from motion_model import robot
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    urdf = tmp_path / 'slow_arm.urdf'
    text = robot.planar_arm_urdf().read_text()
    urdf.write_text(text.replace('velocity="10.0"', 'velocity="0.4"')
                    .replace('velocity="15.0"', 'velocity="0.4"'))
    for max_scale in (1.0, 100.0):
        joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
        hands = TopicCollector(ros_node, MultiDOFJointTrajectory, 'cartesian_trajectory')
        with server(domain_id, tmp_path, model_file=model_file, robot_description_file=str(urdf),
                    max_time_scale=max_scale) as proc:
            client = _discovered(ros_node, proc, publishers=('joint_trajectory', 'phase'),
                                 subscribers=('target',))
            result = _run_phase(ros_node, proc, client, 'down')
            wait_for(ros_node, result.done, 30.0, 'the end of down', [proc])
            res = result.result().result
            spin_for(ros_node, 0.3)
            output = proc.output()
        if max_scale == 1.0:
            # Refused, naming the joint and the limit; nothing went out.
            assert not res.success
            assert "phase 'down' refused" in res.message and 'limit 0.4 rad/s' in res.message
            assert "joint '" in res.message and 'max_scale 1' in res.message, res.message
            assert joints.messages == [] and hands.messages == []
        else:
            # Re-timed slower until it fits: what went out is within the limits.
            assert res.success, res.message
            assert 're-timed' in output and 'limit 0.4 rad/s' in output
            assert len(joints.messages) == 1
            _, _, qd, _ = _points(joints.messages[0])
            assert np.abs(qd).max() <= 0.4 and np.abs(qd).max() > 0.3
        ros_node.destroy_subscription(joints.sub)
        ros_node.destroy_subscription(hands.sub)


def test_a_refused_phase_start_does_not_end_the_run(domain_id, ros_node, tmp_path,
                                                    model_file):
    """Every toss is beyond the joints' limits: each cycle's ball is lost, and the run goes on."""
    from diagnostic_msgs.msg import DiagnosticArray
    from motion_model import robot
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    urdf = tmp_path / 'slow_arm.urdf'
    text = robot.planar_arm_urdf().read_text()
    urdf.write_text(text.replace('velocity="10.0"', 'velocity="0.4"')
                    .replace('velocity="15.0"', 'velocity="0.4"'))
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    hands = TopicCollector(ros_node, MultiDOFJointTrajectory, 'cartesian_trajectory')
    diagnostics = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
    with server(domain_id, tmp_path, model_file=model_file, robot_description_file=str(urdf),
                max_time_scale=1.0, diagnostics_period_s=0.2) as proc:
        client = _discovered(ros_node, proc, publishers=('joint_trajectory', 'phase'),
                             subscribers=('target',))
        sent = client.send_goal_async(ExecuteTask.Goal(cycles=2))
        wait_for(ros_node, sent.done, 10.0, 'the goal response', [proc])
        result = sent.result().get_result_async()
        wait_for(ros_node, result.done, 30.0, 'the end of the run', [proc])
        res = result.result().result
        assert res.success, res.message
        assert res.cycles_completed == 2 and res.phases_refused == 2
        assert res.message == '2 cycle(s) done, 2 of them ended by a refused phase'
        for cycle, refusal in enumerate(res.refusals, 1):
            assert refusal.startswith(f'cycle {cycle}, toss: joint ')
            assert 'limit 0.4 rad/s' in refusal
        # The arm was told to hold, and sent nothing else.
        wait_for(ros_node, lambda: len(hands.messages) >= 2, 5.0, 'the holds', [proc])
        assert all(len(m.points) == 1 for m in hands.messages) and joints.messages == []

        def refusals_reported():
            for msg in reversed(diagnostics.messages):
                for status in msg.status:
                    if status.name == 'trajectory_server':
                        return {v.key: v.value for v in status.values}
            return {}
        wait_for(ros_node, lambda: refusals_reported().get('phases_refused') == '2', 5.0,
                 'the refusals on /diagnostics', [proc])
        assert refusals_reported()['last_refusal'].startswith('toss: joint ')
        assert "cycle 2: phase 'toss' refused" in proc.output()
    for collector in (joints, hands, diagnostics):
        ros_node.destroy_subscription(collector.sub)


def test_a_target_outside_the_workspace_or_not_finite_is_refused_and_counted(
        domain_id, ros_node, tmp_path, model_file, timed_task_file):
    from diagnostic_msgs.msg import DiagnosticArray
    from trajectory_msgs.msg import JointTrajectory

    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    diagnostics = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
    target_pub = ros_node.create_publisher(PointStamped, 'target', 10)

    def target(x, y, z):
        msg = PointStamped()
        msg.header.frame_id = 'world'
        msg.point.x, msg.point.y, msg.point.z = x, y, z
        target_pub.publish(msg)

    def status():
        for msg in reversed(diagnostics.messages):
            for entry in msg.status:
                if entry.name == 'trajectory_server':
                    return {v.key: v.value for v in entry.values}
        return {}
    # The package's config sets the demo's box: x 0.15..0.85, y -0.05..0.05, z -0.45..0.4 m.
    with server(domain_id, tmp_path, model_file=model_file, task_file=timed_task_file,
                diagnostics_period_s=0.2) as proc:
        client = _discovered(ros_node, proc, publishers=('joint_trajectory', 'phase'),
                             subscribers=('target',))
        result = _run_phase(ros_node, proc, client, 'down')
        wait_for(ros_node, lambda: joints.messages, 10.0, 'the plan of down', [proc])
        target(0.9, 0.0, -0.6)              # beyond x and z
        target(0.5, 0.0, math.nan)
        wait_for(ros_node, result.done, 10.0, 'the end of down', [proc])
        res = result.result().result
        assert res.success and res.replans == 0, res.message
        assert len(joints.messages) == 1        # nothing planned toward them
        wait_for(ros_node, lambda: status().get('targets_refused') == '2', 5.0,
                 'the refusals on /diagnostics', [proc])
        assert 'is not finite' in status()['last_target_refusal']
        output = proc.output()
        assert ('target [0.9, 0.0, -0.6] m is outside the workspace (x 0.15..0.85, y '
                '-0.05..0.05, z -0.45..0.4 m): x 0.9 above 0.85, z -0.6 below -0.45: refused, '
                'nothing planned toward it') in output
        # On the edge of the box: taken (idle, it changes nothing, and is not counted).
        target(0.85, 0.05, -0.45)
        spin_for(ros_node, 0.6)
        assert status()['targets_refused'] == '2'
    for collector in (joints, diagnostics):
        ros_node.destroy_subscription(collector.sub)


def test_a_urdf_without_the_tip_link_is_refused_by_name(domain_id, ros_node, tmp_path,
                                                        model_file):
    # Nothing goes out unchecked: a URDF the chain is not in fails the configure.
    with server(domain_id, tmp_path, model_file=model_file, tip_link='gripper') as proc:
        wait_for(ros_node, lambda: 'configure failed' in proc.output(), 15.0,
                 'the refusal', [proc])
        assert "tip_link 'gripper' is not a link of the URDF" in proc.output()
        assert 'active: commanding the arm' not in proc.output()


def test_without_a_robot_description_it_waits_for_one_on_the_topic(domain_id, ros_node,
                                                                   tmp_path, model_file):
    from std_msgs.msg import String
    from motion_model import robot

    params = {name: value for name, value in robot_parameters('trajectory_server').items()
              if name != 'robot_description_file'}      # config's '': from the topic
    with RosProcess('trajectory_server', domain_id, tmp_path,
                    params_file=config_file('trajectory_server.yaml'),
                    params={**params, 'model_file': model_file}) as proc:
        wait_for(ros_node, lambda: 'no robot description' in proc.output(), 15.0,
                 'the server saying what it waits for', [proc])
        assert 'robot_description' in proc.output() and 'active:' not in proc.output()
        # As robot_state_publisher publishes it: reliable, transient local.
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        publisher = ros_node.create_publisher(String, 'robot_description', latched)
        publisher.publish(String(data=robot.planar_arm_urdf().read_text()))
        wait_for(ros_node, lambda: 'active: commanding the arm' in proc.output(), 15.0,
                 'the configure once the URDF came', [proc])
        assert 'joint space from the robot_description topic' in proc.output()
        ros_node.destroy_publisher(publisher)


# Set (`.ci/run` sets it): a missing control_msgs fails the FollowJointTrajectory tests instead
# of skipping them, as it fails the launch and CLI tests without the ROS tools.
REQUIRE = 'MOTION_MODEL_REQUIRE_ROS_TOOLS'


def _control_msgs():
    try:
        from control_msgs.action import FollowJointTrajectory
    except ImportError as error:
        message = (f'control_msgs is not installed ({error}): the FollowJointTrajectory modes '
                   'need it; build the vendored control_msgs with `make env ROS_VENDOR_DIR=DIR` '
                   '(DIR holding control_msgs-*-trimmed-src.tar.gz, e.g. ../shared/vendor)')
        if os.environ.get(REQUIRE) == '1':
            pytest.fail(f'{REQUIRE}=1 but {message}', pytrace=False)
        pytest.skip(message)
    return FollowJointTrajectory


def test_the_follow_joint_trajectory_client_drives_the_arm_and_stops_on_a_rejection(
        domain_id, ros_node, tmp_path, model_file):
    _control_msgs()
    from motion_model import robot
    from trajectory_msgs.msg import JointTrajectory

    action = '/arm_sim/follow_joint_trajectory'
    arm = RosProcess('arm_sim', domain_id, tmp_path, params_file=config_file('arm_sim.yaml'))
    with arm, server(domain_id, tmp_path, model_file=model_file,
                     follow_joint_trajectory_action=action) as proc:
        client = _discovered(ros_node, proc, publishers=('joint_trajectory', 'phase'),
                             subscribers=('ee_pose',))
        result = _run_phase(ros_node, proc, client, 'down')
        wait_for(ros_node, result.done, 20.0, 'the end of down', [proc, arm])
        res = result.result().result
        assert res.success, res.message + proc.output()[-2000:]
        assert 'control_msgs is not installed' not in proc.output()
    # A controller whose joints are not the plan's rejects the goal: the run stops, saying so.
    renamed = tmp_path / 'renamed.urdf'
    renamed.write_text(robot.planar_arm_urdf().read_text()
                       .replace('"shoulder"', '"j1"').replace('"elbow"', '"j2"'))
    arm = RosProcess('arm_sim', domain_id, tmp_path, params_file=config_file('arm_sim.yaml'))
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    with arm, server(domain_id, tmp_path, model_file=model_file, start_wait_s=10.0,
                     robot_description_file=str(renamed),
                     follow_joint_trajectory_action=action) as proc:
        client = _discovered(ros_node, proc, publishers=('joint_trajectory', 'phase'),
                             subscribers=('ee_pose',))
        result = _run_phase(ros_node, proc, client, 'down')
        wait_for(ros_node, result.done, 20.0, 'the stopped run', [proc, arm])
        res = result.result().result
        assert not res.success and 'rejected the trajectory goal' in res.message, res.message
        assert 'follow_joint_trajectory goal rejected' in arm.output()
        # As after a safe stop, the arm is told to hold: a one-point, zero-velocity trajectory
        # after the plan, where that plan had the joints when the run stopped.
        wait_for(ros_node, lambda: len(joints.messages) >= 2, 5.0, 'the hold', [proc, arm])
    plan, hold = joints.messages[:2]
    assert len(plan.points) > 20 and list(hold.joint_names) == ['j1', 'j2']
    assert len(hold.points) == 1
    assert not any(hold.points[0].velocities) and not any(hold.points[0].accelerations)
    assert _stamp(hold) > _stamp(plan)
    # Where the controller has the joints then: the quintic it plays between the points.
    t, q, qd, qdd = _points(plan)
    follower = robot.JointTrajectoryFollower(['j1', 'j2'], q[0])
    follower.set_trajectory(t[0], t - t[0], q, qd, qdd, now=t[0])
    # (To the stamp's rounding: the joints move at about 2 rad/s.)
    assert_allclose(hold.points[0].positions, follower.sample(_stamp(hold))[0], atol=1e-6)


def test_a_signal_replaces_the_controllers_goal_with_the_hold(domain_id, ros_node, tmp_path,
                                                              model_file):
    _control_msgs()
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    action = '/arm_sim/follow_joint_trajectory'
    # The arm hears the server through the action only: its joint_trajectory is elsewhere.
    arm = RosProcess('arm_sim', domain_id, tmp_path, params_file=config_file('arm_sim.yaml'),
                     remaps={'joint_trajectory': 'not_the_servers'})
    poses = TopicCollector(ros_node, PoseStamped, 'ee_pose')
    hands = TopicCollector(ros_node, MultiDOFJointTrajectory, 'cartesian_trajectory')
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')

    def attempt():
        plans = len(hands.messages)
        # It waits for the arm's action server: the hold goal needs it as much as the plan.
        with server(domain_id, tmp_path, model_file=model_file, start_wait_s=10.0,
                    follow_joint_trajectory_action=action) as proc:
            client = _discovered(ros_node, proc, publishers=('joint_trajectory', 'phase'),
                                 subscribers=())
            # The toss starts slowly and speeds up: the arm has most of its way still to go.
            _run_phase(ros_node, proc, client, 'toss')
            wait_for(ros_node, lambda: len(hands.messages) > plans, 10.0, 'the plan',
                     [proc, arm])
            # The arm settles where the hold goal put it, then stays (the topic does not reach
            # it).
            last = signal_and_settle(ros_node, proc, poses)
        output = proc.output()
        assert proc.proc.returncode == 0 and 'Traceback' not in output, output[-3000:]
        assert 'exiting before' not in output, output[-3000:]
        plan, hold = hands.messages[-2:]
        assert len(plan.points) > 1 and len(hold.points) == 1
        plan_end = _hand(plan)[1][-1]
        return float(np.linalg.norm(plan_end - _hand(hold)[1][0])), (last, plan_end)

    with arm:
        # The arm publishes only to readers it has matched, and the settle reads it: on a
        # loaded machine the test's reader matched the arm seconds after the server's did.
        wait_for(ros_node, lambda: poses.messages, 15.0, "the arm's ee_pose", [arm])
        last, plan_end = stop_mid_phase(attempt)
    assert len(last) > 10, (f'{len(last)} ee_pose in the 0.5 s after the stop; arm_sim: '
                            + arm.output()[-3000:])
    assert np.ptp(last, axis=0).max() < 1e-3, np.ptp(last, axis=0)
    assert_held(last[-1], joints.messages[-1], plan_end)


def test_without_control_msgs_the_action_client_mode_says_what_is_missing(
        domain_id, ros_node, tmp_path, model_file):
    # A robot without control_msgs, made here whether or not it is installed: a package of
    # that name first on the server's path that fails to import, as a missing one does.
    hidden = tmp_path / 'hidden' / 'control_msgs'
    hidden.mkdir(parents=True)
    (hidden / '__init__.py').write_text(
        "raise ModuleNotFoundError(\"No module named 'control_msgs'\", name='control_msgs')\n")
    path = os.pathsep.join(filter(None, [str(hidden.parent), os.environ.get('PYTHONPATH')]))
    proc = RosProcess('trajectory_server', domain_id, tmp_path,
                      params_file=config_file('trajectory_server.yaml'),
                      params={**robot_parameters('trajectory_server'), 'start_wait_s': 0.0,
                              'model_file': model_file,
                              'follow_joint_trajectory_action': '/arm/follow_joint_trajectory'},
                      env={'PYTHONPATH': path})
    with proc:
        wait_for(ros_node, lambda: 'control_msgs is not installed' in proc.output(), 15.0,
                 'the message', [proc])
        assert 'joint_trajectory topic only' in proc.output()
