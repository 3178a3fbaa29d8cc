"""The trajectory_server's lifecycle, safe stop and /diagnostics, as a process over real DDS.

The lifecycle is driven through the node's real lifecycle services (what `ros2 lifecycle set`
and a lifecycle manager call); the test node plays the arm's part where one is needed.
"""

import os
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from motion_model_interfaces.action import ExecuteTask
from motion_model_interfaces.msg import PhaseEvent
from motion_model_interfaces.srv import GenerateTrajectory, LoadModel
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.action import ActionClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import call_service, config_file, robot_parameters, RosProcess, spin_for
from ros_harness import TopicCollector, wait_for
from server_fixtures import load_spec, synthetic_model
from trajectory_msgs.msg import JointTrajectory

pytestmark = pytest.mark.timeout(180)

SERVER = '/trajectory_server'
LATCHED = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope='module')
def model():
    return synthetic_model(load_spec())


@pytest.fixture
def model_file(model, tmp_path):
    path = tmp_path / 'model.json'
    model.save(path)
    return str(path)


def server(domain_id, tmp_path, **params):
    params.setdefault('start_wait_s', 0.0)
    return RosProcess('trajectory_server', domain_id, tmp_path,
                      params_file=config_file('trajectory_server.yaml'),
                      params={**robot_parameters('trajectory_server'), **params})


def state_of(node):
    return call_service(node, GetState, f'{SERVER}/get_state', GetState.Request(),
                        timeout=15.0).current_state.id


def transition(node, transition_id):
    request = ChangeState.Request()
    request.transition.id = transition_id
    return call_service(node, ChangeState, f'{SERVER}/change_state', request,
                        timeout=15.0).success


def send_goal(node, proc, client, **goal):
    future = client.send_goal_async(ExecuteTask.Goal(**goal))
    wait_for(node, future.done, 10.0, 'the goal response', [proc])
    return future.result()


def generate(node, model):
    request = GenerateTrajectory.Request(
        phase='down', conditions=[float(c) for c in model['down'].training.conditions_mean],
        duration=0.45, sample_rate=200.0)
    return call_service(node, GenerateTrajectory, f'{SERVER}/generate_trajectory', request)


def server_status(diagnostics):
    """Return the latest trajectory_server DiagnosticStatus and its values as a dict."""
    for msg in reversed(diagnostics.messages):
        for status in msg.status:
            if status.name == 'trajectory_server':
                return status, {v.key: v.value for v in status.values}
    return None, {}


def wait_status(node, proc, diagnostics, predicate, what):
    wait_for(node, lambda: predicate(*server_status(diagnostics)), 10.0, what, [proc])
    return server_status(diagnostics)


def is_hold(msg):
    return len(msg.points) == 1 and not any(msg.points[0].velocities) \
        and not any(msg.points[0].accelerations)


def the_hold(messages):
    """Return (the last plan, the hold) of joint trajectories that must end in one hold.

    Counted as they matter, not as they came: any number of plans (a phase can start or a
    replan come while the test acts), then exactly one hold, and nothing after it.
    """
    holds = [k for k, m in enumerate(messages) if is_hold(m)]
    assert holds == [len(messages) - 1] and len(messages) >= 2, \
        [len(m.points) for m in messages]
    return messages[-2], messages[-1]


def planned_at(plan, t):
    """Return the joint positions of a JointTrajectory at time t [s] (interpolated)."""
    t0 = plan.header.stamp.sec + 1e-9 * plan.header.stamp.nanosec
    times = np.array([t0 + p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in plan.points])
    q = np.array([p.positions for p in plan.points])
    return np.array([np.interp(t, times, q[:, j]) for j in range(q.shape[1])])


def stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_configure_activate_deactivate_through_the_lifecycle_services(
        domain_id, ros_node, tmp_path, model, model_file):
    diagnostics = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    client = ActionClient(ros_node, ExecuteTask, f'{SERVER}/execute_task')
    with server(domain_id, tmp_path, model_file=model_file, autostart=False) as proc:
        assert client.wait_for_server(timeout_sec=15.0)
        assert state_of(ros_node) == State.PRIMARY_STATE_UNCONFIGURED
        # Unconfigured: no model, nothing generated or run, and /diagnostics says so.
        reply = generate(ros_node, model)
        assert not reply.success and 'unconfigured' in reply.message
        assert not call_service(ros_node, LoadModel, f'{SERVER}/load_model',
                                LoadModel.Request(path=model_file)).success
        assert not send_goal(ros_node, proc, client, phase='down').accepted
        status, values = wait_status(ros_node, proc, diagnostics, lambda s, v: s is not None,
                                     '/diagnostics')
        assert values['lifecycle_state'] == 'unconfigured' and values['model_loaded'] == 'false'

        # Configured (inactive): the model is loaded and generates; goals are still refused.
        assert transition(ros_node, Transition.TRANSITION_CONFIGURE)
        assert state_of(ros_node) == State.PRIMARY_STATE_INACTIVE
        assert generate(ros_node, model).success
        assert not send_goal(ros_node, proc, client, phase='down').accepted
        assert 'execute_task goal refused: the node is inactive' in proc.output()
        wait_status(ros_node, proc, diagnostics,
                    lambda s, v: v.get('lifecycle_state') == 'inactive'
                    and v.get('model_loaded') == 'true', 'inactive on /diagnostics')

        # Active: a goal runs; deactivating in the middle ends it and holds the arm.
        assert transition(ros_node, Transition.TRANSITION_ACTIVATE)
        assert state_of(ros_node) == State.PRIMARY_STATE_ACTIVE
        handle = send_goal(ros_node, proc, client, cycles=3)
        assert handle.accepted
        result = handle.get_result_async()
        wait_for(ros_node, lambda: joints.messages, 10.0, 'the first plan', [proc])
        status, values = wait_status(ros_node, proc, diagnostics,
                                     lambda s, v: v.get('running') == 'true', 'a running phase')
        assert values['lifecycle_state'] == 'active' and values['phase'] in load_spec().phase_names
        for key in ('replans_per_s', 'replans', 'tick_overruns', 'limit_refusals', 'safe_stops'):
            assert key in values
        spin_for(ros_node, 0.15)
        assert not any(is_hold(m) for m in joints.messages)
        assert transition(ros_node, Transition.TRANSITION_DEACTIVATE)
        assert state_of(ros_node) == State.PRIMARY_STATE_INACTIVE
        wait_for(ros_node, result.done, 10.0, 'the result of the deactivated run', [proc])
        res = result.result()
        assert res.status == 6 and not res.result.success     # GoalStatus.STATUS_ABORTED
        assert res.result.message == 'deactivated'
        wait_for(ros_node, lambda: any(is_hold(m) for m in joints.messages), 5.0, 'the hold',
                 [proc])
        assert [m for m in phases.messages if m.kind == PhaseEvent.END and m.reason == 'stopped']
        # Inactive: nothing more goes to the arm after the one hold, and goals are refused
        # again.
        spin_for(ros_node, 1.0)
        plan, hold = the_hold(joints.messages)
        # The hold is where the last plan sent had the joints when it came.
        assert_allclose(hold.points[0].positions, planned_at(plan, stamp(hold)), atol=0.02)
        assert not send_goal(ros_node, proc, client, phase='down').accepted
        # Cleanup drops the model.
        assert transition(ros_node, Transition.TRANSITION_CLEANUP)
        assert state_of(ros_node) == State.PRIMARY_STATE_UNCONFIGURED
        assert not generate(ros_node, model).success
    client.destroy()
    assert proc.proc.returncode == 0, proc.output()[-3000:]


@pytest.mark.parametrize('mode', ['trajectory', 'stream'])
def test_a_sustained_tracking_error_stops_the_run_and_holds(
        domain_id, ros_node, tmp_path, model_file, mode):
    diagnostics = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    setpoints = TopicCollector(ros_node, PoseStamped, 'setpoint')
    velocities = TopicCollector(ros_node, TwistStamped, 'setpoint_velocity')
    error_pub = ros_node.create_publisher(Vector3Stamped, 'tracking_error', 10)
    client = ActionClient(ros_node, ExecuteTask, f'{SERVER}/execute_task')
    size = {'z': 0.0}

    def publish_error():
        msg = Vector3Stamped()
        msg.header.frame_id = 'world'
        msg.header.stamp = ros_node.get_clock().now().to_msg()
        msg.vector.z = size['z']
        error_pub.publish(msg)

    with server(domain_id, tmp_path, model_file=model_file, tracking_error_threshold_m=0.1,
                tracking_error_stop_m=0.2, tracking_error_stop_s=0.3, output_mode=mode) as proc:
        assert client.wait_for_server(timeout_sec=15.0)
        wait_for(ros_node, lambda: ros_node.count_subscribers('tracking_error') > 0, 10.0,
                 'the server on tracking_error', [proc])
        ros_node.create_timer(0.01, publish_error)
        handle = send_goal(ros_node, proc, client, cycles=5)
        assert handle.accepted
        result = handle.get_result_async()
        wait_for(ros_node, lambda: joints.messages, 10.0, 'the first plan', [proc])
        # A burst shorter than tracking_error_stop_s only replans.
        size['z'] = 0.3
        spin_for(ros_node, 0.05)
        size['z'] = 0.0
        spin_for(ros_node, 0.5)
        assert not result.done(), result.result().result.message
        # A sustained one stops the run.
        size['z'] = 0.3
        started = time.monotonic()
        wait_for(ros_node, result.done, 10.0, 'the safe stop', [proc])
        assert time.monotonic() - started >= 0.3
        res = result.result().result
        assert not res.success and res.message.startswith('safe stop: tracking error 0.300 m')
        assert res.replans >= 1
        wait_for(ros_node, lambda: is_hold(joints.messages[-1]), 5.0, 'the hold', [proc])
        status, values = wait_status(ros_node, proc, diagnostics,
                                     lambda s, v: v.get('safe_stops') == '1', 'the safe stop')
        assert status.level == DiagnosticStatus.ERROR and 'tracking error' in status.message
        assert values['running'] == 'false' and int(values['replans']) >= 1
        assert 'safe stop: tracking error' in proc.output()
        if mode == 'stream':
            # The stream goes on at the last setpoint before the stop, with zero velocity.
            stopped = stamp(joints.messages[-1])      # the hold's stamp: when it stopped
            spin_for(ros_node, 0.3)
            # A setpoint is stamped with its row's time, up to half a period ahead of the tick
            # that sent it: the run's last one can be stamped after the stop.  So the hold is
            # found in the order sent: the first setpoint from the stop on whose velocity
            # (published with it, the same stamp) is zero.
            twist = {stamp(m): m.twist.linear for m in velocities.messages}

            def still(m):
                v = twist.get(stamp(m))
                return v is not None and v.x == v.z == 0.0

            hold = next(i for i, m in enumerate(setpoints.messages)
                        if stamp(m) >= stopped and still(m))
            before, after = setpoints.messages[:hold], setpoints.messages[hold:]
            assert before and len(after) > 20
            last = before[-1].pose.position
            for m in after:
                assert_allclose([m.pose.position.x, m.pose.position.z], [last.x, last.z],
                                atol=1e-9)
            # Every velocity published with them is zero (the last ones may still be on their
            # way: a loaded machine delivers the two topics apart).
            assert sum(still(m) for m in after) > 20
            assert all(still(m) for m in after if stamp(m) in twist)
        # It waits for a new goal, and takes one.
        size['z'] = 0.0
        assert send_goal(ros_node, proc, client, phase='down').accepted
    client.destroy()


def test_a_frozen_server_counts_its_tick_overruns(domain_id, ros_node, tmp_path, model_file):
    diagnostics = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
    client = ActionClient(ros_node, ExecuteTask, f'{SERVER}/execute_task')
    with server(domain_id, tmp_path, model_file=model_file) as proc:
        assert client.wait_for_server(timeout_sec=15.0)
        assert send_goal(ros_node, proc, client, cycles=20).accepted
        _, values = wait_status(ros_node, proc, diagnostics,
                                lambda s, v: v.get('running') == 'true', 'a running phase')
        before = int(values['tick_overruns'])
        os.kill(proc.proc.pid, signal.SIGSTOP)
        try:
            time.sleep(0.3)
        finally:
            os.kill(proc.proc.pid, signal.SIGCONT)
        wait_status(ros_node, proc, diagnostics,
                    lambda s, v: int(v.get('tick_overruns', 0)) > before, 'the overrun')
    client.destroy()


def spin_until_exit(node, proc, timeout=20.0):
    """Spin `node` until `proc` exits; return its exit code."""
    end = time.monotonic() + timeout
    while proc.alive():
        assert time.monotonic() < end, f'still running {timeout:g} s after the signal'
        spin_for(node, 0.05)
    spin_for(node, 0.5)     # what arrived before the exit, still to be taken
    return proc.proc.returncode


@pytest.mark.parametrize('mode, sig, goal', [('trajectory', signal.SIGINT, True),
                                             ('stream', signal.SIGTERM, False)],
                         ids=['trajectory-SIGINT-goal', 'stream-SIGTERM-run_on_activate'])
def test_a_signal_in_the_middle_of_a_run_holds_the_arm_before_the_server_exits(
        domain_id, ros_node, tmp_path, model_file, mode, sig, goal):
    # Without the hold a JointTrajectoryController plays the rest of the phase's plan, and a
    # stream-following controller keeps the last setpoint moving at its velocity.
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    setpoints = TopicCollector(ros_node, PoseStamped, 'setpoint')
    velocities = TopicCollector(ros_node, TwistStamped, 'setpoint_velocity')
    client = ActionClient(ros_node, ExecuteTask, f'{SERVER}/execute_task')
    with server(domain_id, tmp_path, model_file=model_file, output_mode=mode,
                run_on_activate=not goal, cycles=5) as proc:
        assert client.wait_for_server(timeout_sec=15.0)
        if goal:
            handle = send_goal(ros_node, proc, client, cycles=5)
            assert handle.accepted
            result = handle.get_result_async()
        wait_for(ros_node, lambda: joints.messages
                 and (mode == 'trajectory' or setpoints.messages), 10.0, 'the first plan', [proc])
        spin_for(ros_node, 0.15)
        assert not any(is_hold(m) for m in joints.messages)
        # As a terminal's Ctrl-C under `ros2 launch` does: the group, then the launcher again.
        proc.signal(sig)
        proc.signal(sig)
        code = spin_until_exit(ros_node, proc)
    output = proc.output()
    assert code == 0 and 'Traceback' not in output, output[-3000:]
    plan, hold = the_hold(joints.messages)
    # Where the last plan sent had the joints when the signal came: the arm stops there.
    assert_allclose(hold.points[0].positions, planned_at(plan, stamp(hold)), atol=0.02)
    if goal:
        # The goal's client hears why its run ended.
        assert result.done()
        res = result.result()
        assert res.status == 6 and res.result.message == 'shut down', res.result.message
    if mode == 'stream':
        # The last setpoint is where the stream was, with zero velocity.
        last, before = setpoints.messages[-1], setpoints.messages[-2]
        assert stamp(last) >= stamp(hold) - 1e-9
        assert_allclose([last.pose.position.x, last.pose.position.z],
                        [before.pose.position.x, before.pose.position.z], atol=0.02)
        speed = velocities.messages[-1].twist.linear
        assert speed.x == speed.y == speed.z == 0.0
        assert any(m.twist.linear.x or m.twist.linear.z for m in velocities.messages)
    assert 'exiting before' not in output, output[-3000:]
    client.destroy()
