"""The trajectory_server node within the hand's limits, as a separate process over real DDS.

The test records everything the node sends (joint_trajectory and cartesian_trajectory) while the
target jumps, and checks every point against the limits the node was given.
"""

from geometry_msgs.msg import PointStamped
from motion_model_interfaces.msg import PhaseEvent, WorldEvent
import numpy as np
from numpy.testing import assert_allclose
import pytest
from ros_harness import spin_for, TopicCollector, wait_for
from server_fixtures import load_spec, synthetic_model
from test_server_node import _discovered, _phase_events, _points, _run_phase, _stamp, _t
from test_server_node import LATCHED, server
import yaml

MAX_VELOCITY = 2.2          # [m/s]
MAX_ACCELERATION = 22.0     # [m/s^2]


@pytest.fixture(scope='module')
def model():
    return synthetic_model(load_spec())


@pytest.fixture
def model_file(model, tmp_path):
    path = tmp_path / 'model.json'
    model.save(path)
    return str(path)


@pytest.fixture
def timed_task_file(tmp_path):
    """Return a task file where 'down' ends only when its plan is over (tau_complete)."""
    data = load_spec().to_dict()
    data['phases'][1]['end'] = [{'criterion': 'tau_complete'}]
    path = tmp_path / 'task.yaml'
    path.write_text(yaml.safe_dump(data))
    return str(path)


def _hand(msg):
    """Return times [s], positions, velocities and accelerations (k, 3) of the hand's plan."""
    t0 = _stamp(msg)
    times = np.array([t0 + _t(p.time_from_start) for p in msg.points])
    rows = [[(q.transforms[0].translation.x, q.transforms[0].translation.y,
              q.transforms[0].translation.z),
             (q.velocities[0].linear.x, q.velocities[0].linear.y, q.velocities[0].linear.z),
             (q.accelerations[0].linear.x, q.accelerations[0].linear.y,
              q.accelerations[0].linear.z)] for q in msg.points]
    p, v, a = (np.array([r[i] for r in rows]) for i in range(3))
    return times, p, v, a


def _target(x, z, stamp_ns=0):
    msg = PointStamped()
    msg.header.frame_id = 'world'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10 ** 9)
    msg.point.x, msg.point.z = float(x), float(z)
    return msg


def _within(plans):
    """Check every point of every hand trajectory against the limits."""
    for times, p, v, a in plans:
        assert np.linalg.norm(v, axis=1).max() <= MAX_VELOCITY * (1 + 1e-6)
        assert np.linalg.norm(a, axis=1).max() <= MAX_ACCELERATION * (1 + 1e-6)
        # The points' velocities are what the positions do (a 200 Hz grid: no hidden jump).
        mean = np.diff(p, axis=0) / np.diff(times)[:, None]
        assert np.linalg.norm(mean, axis=1).max() <= MAX_VELOCITY * (1 + 1e-6)


def _continuous(plans):
    """Each tail takes over on a point of the plan before it, with its position and velocity."""
    for (t_old, p_old, v_old, _), (t_new, p_new, v_new, _) in zip(plans, plans[1:]):
        k = int(np.argmin(np.abs(t_old - t_new[0])))
        assert abs(t_old[k] - t_new[0]) < 1e-6
        assert_allclose(p_new[0], p_old[k], atol=1e-9)
        assert_allclose(v_new[0], v_old[k], atol=1e-9)


# The target's jumps from the phase's planned end [m] (x, z): each comes once the replan of the
# one before it is in, so that each must give a replan of its own.
JUMPS = ([0.0, -0.12], [0.08, -0.16], [-0.04, -0.2])
ATTEMPTS = 3


def test_nothing_sent_is_beyond_the_hands_limits_when_the_target_jumps(
        domain_id, ros_node, tmp_path, model_file, timed_task_file):
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    phases = TopicCollector(ros_node, PhaseEvent, 'phase', LATCHED)
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    hands = TopicCollector(ros_node, MultiDOFJointTrajectory, 'cartesian_trajectory')
    target_pub = ros_node.create_publisher(PointStamped, 'target', 10)
    # 'minimal' replans: a 12 cm jump raises the peak acceleration tenfold (bench_replan.py).
    with server(domain_id, tmp_path, model_file=model_file, task_file=timed_task_file,
                trajectory_rate_hz=200.0, handoff_lead_s=0.05, replan_mode='minimal',
                max_velocity=MAX_VELOCITY, max_acceleration=MAX_ACCELERATION,
                max_time_scale=10.0) as proc:
        client = _discovered(ros_node, proc, publishers=('joint_trajectory',
                                                         'cartesian_trajectory', 'phase'),
                             subscribers=('target',))
        for _ in range(ATTEMPTS):
            first, joints_first = len(hands.messages), len(joints.messages)
            starts = len(_phase_events(phases, 'down', PhaseEvent.START))
            result = _run_phase(ros_node, proc, client, 'down')
            wait_for(ros_node, lambda: len(hands.messages) > first
                     and len(_phase_events(phases, 'down', PhaseEvent.START)) > starts, 10.0,
                     'the first trajectory', [proc])
            start = _phase_events(phases, 'down', PhaseEvent.START)[-1]
            end = np.array(start.conditions[2:])
            for jump in JUMPS:
                received = len(hands.messages)
                target_pub.publish(_target(*(end + np.array(jump))))
                wait_for(ros_node, lambda: len(hands.messages) > received or result.done(),
                         10.0, 'the replan', [proc])
            wait_for(ros_node, result.done, 15.0, 'the end of down', [proc])
            res = result.result().result
            assert res.success, res.message
            wait_for(ros_node, lambda: len(hands.messages) == first + 1 + res.replans
                     and len(joints.messages) - joints_first == len(hands.messages) - first,
                     5.0, 'every tail', [proc])
            # Every jump replanned, unless a loaded machine delivered one after the last point
            # at which the phase may still be replanned (min_replan_horizon_s), where the server
            # rightly keeps its plan: that phase shows less, and is run again.
            if res.replans == len(JUMPS):
                break
        output = proc.output()
    assert res.replans == len(JUMPS), output
    assert 're-timed from' in output and 'to meet the limits' in output, output
    # Every point of every trajectory sent: the hand's speed and acceleration within the
    # limits, the joints' speeds within the URDF's (10 and 15 rad/s).
    plans = [_hand(m) for m in hands.messages[first:]]
    _within(plans)
    for msg in joints.messages[joints_first:]:
        _, _, qd, _ = _points(msg)
        assert np.all(np.abs(qd) <= [10.0, 15.0])
    # Each tail takes over on a point of the trajectory before it, with its position and
    # velocity; the last reaches the last target, later than the first plan ended.
    _continuous(plans)
    assert_allclose(plans[-1][1][-1, [0, 2]], end + np.array(JUMPS[-1]), atol=1e-9)
    assert plans[-1][0][-1] > plans[0][0][-1] + 0.02


def test_at_the_catch_deadline_a_replan_keeps_what_fits_and_says_so(
        domain_id, ros_node, tmp_path, model_file):
    from trajectory_msgs.msg import MultiDOFJointTrajectory

    hands = TopicCollector(ros_node, MultiDOFJointTrajectory, 'cartesian_trajectory')
    target_pub = ros_node.create_publisher(PointStamped, 'target', 10)
    event_pub = ros_node.create_publisher(WorldEvent, 'events', 10)
    with server(domain_id, tmp_path, model_file=model_file, trajectory_rate_hz=200.0,
                handoff_lead_s=0.05, replan_mode='minimal', max_velocity=MAX_VELOCITY,
                max_acceleration=MAX_ACCELERATION) as proc:
        client = _discovered(ros_node, proc, publishers=('cartesian_trajectory', 'phase'),
                             subscribers=('target', 'events'))
        # The ball flies: its predicted catch point and time make the catch's end.
        event_pub.publish(WorldEvent(name='toss'))
        spin_for(ros_node, 0.1)
        reach_ns = ros_node.get_clock().now().nanoseconds + 700_000_000
        point = np.array([0.35, 0.05])
        target_pub.publish(_target(*point, reach_ns))
        spin_for(ros_node, 0.05)
        result = _run_phase(ros_node, proc, client, 'catch')
        wait_for(ros_node, lambda: hands.messages, 10.0, 'the catch plan', [proc])
        # The prediction jumps 15 cm, same time, 0.4 s before it: far more than the limits
        # allow so late.  Timed from the deadline, not from when the plan came, which a loaded
        # machine delays.
        spin_for(ros_node, (reach_ns - ros_node.get_clock().now().nanoseconds) * 1e-9 - 0.4)
        target_pub.publish(_target(*(point + np.array([0.15, -0.05])), reach_ns))
        wait_for(ros_node, lambda: len(hands.messages) >= 2, 5.0, 'the replan', [proc])
        spin_for(ros_node, max(0.0, (reach_ns - ros_node.get_clock().now().nanoseconds) * 1e-9))
        event_pub.publish(WorldEvent(name='catch'))
        wait_for(ros_node, result.done, 10.0, 'the end of the catch', [proc])
        output = proc.output()
    assert result.result().result.success, result.result().result.message
    assert 'the deadline allows at most' in output and '% of the correction' in output, output
    plans = [_hand(m) for m in hands.messages]
    _within(plans)
    _continuous(plans)
    # The world's time holds; the plan goes part of the way to the new point.
    assert plans[-1][0][-1] == pytest.approx(reach_ns * 1e-9, abs=1e-6)
    reached = plans[-1][1][-1, [0, 2]]
    share = np.dot(reached - point, [0.15, -0.05]) / np.dot([0.15, -0.05], [0.15, -0.05])
    assert 0.0 < share < 0.95
