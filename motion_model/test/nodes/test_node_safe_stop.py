"""Stops in the simulated loop: the arm frozen (SIGSTOP), the server stopped (SIGINT) mid-run.

juggling_world, arm_sim and trajectory_server run as separate processes with their package
YAML (as juggling_sim.launch.py starts them). While the server executes a goal, the arm's
process is stopped for longer than the server's `pose_silence_stop_s`, then continued: the
server must stop the run, send the arm one hold (the last commanded point, zero velocity) and
nothing else, say so in the goal's result, on /diagnostics and in its log, and take a new goal
once the arm is back.  And a server stopped by SIGINT in the middle of a phase must leave the
arm where it was, not at the end of the phase it had sent.

On a loaded machine the server's ticks, the signal and the test's view all come late: the
waits here are for events (the result, the exit), with wide timeouts, and what is asserted is
what the messages themselves say (the silence the server measured, the plan's time at the
hold's stamp), not how soon the test saw them.
"""

import os
import re
import signal
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
import numpy as np
from numpy.testing import assert_allclose
import pytest
from ros_harness import (assert_held, signal_and_settle, spin_for, stop_mid_phase, TopicCollector,
                         wait_for)
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

pytestmark = pytest.mark.timeout(180)

FREEZE_S = 1.5          # the arm's silence at least, against the YAML's pose_silence_stop_s
SILENCE_STOP_S = 0.5    # the YAML's pose_silence_stop_s
# The server stops on its first tick after SILENCE_STOP_S; a loaded machine delays that tick,
# by far less than this [s].
LATEST_STOP_S = 3.0


def _stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _pose_stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _planned_at(plan, t):
    times = np.array([_stamp(plan) + p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                      for p in plan.points])
    q = np.array([p.positions for p in plan.points])
    return np.array([np.interp(t, times, q[:, j]) for j in range(q.shape[1])])


def _into_a_phase(ros_node, client, poses, phases, processes, joint_listeners,
                  phase='down'):
    """Send a goal of 10 cycles once the loop is connected; return its handle in `phase`.

    `joint_listeners`: the subscribers on joint_trajectory to wait for (the arm, the test's).
    """
    from motion_model_interfaces.action import ExecuteTask
    from motion_model_interfaces.msg import PhaseEvent

    wait_for(ros_node, lambda: poses.messages and client.server_is_ready()
             and ros_node.count_subscribers('ee_pose') >= 3
             and ros_node.count_subscribers('joint_trajectory') >= joint_listeners, 20.0,
             'the three nodes to connect', processes)
    spin_for(ros_node, 1.0)
    seen = len(phases.messages)     # this goal's phases only
    goal = client.send_goal_async(ExecuteTask.Goal(cycles=10))
    wait_for(ros_node, goal.done, 10.0, 'the goal to be accepted', processes)
    assert goal.result().accepted
    # Into the phase: the arm is moving on a plan.
    wait_for(ros_node, lambda: [m for m in phases.messages[seen:] if m.kind == PhaseEvent.START
                                and m.phase == phase], 15.0, f'the {phase} phase', processes)
    return goal.result()


def test_a_frozen_arm_stops_the_run_and_the_server_holds(ros_node, juggling_loop):
    from motion_model_interfaces.action import ExecuteTask
    from motion_model_interfaces.msg import PhaseEvent
    from motion_model.nodes._common import PHASE_QOS
    from rclpy.action import ActionClient

    phases = TopicCollector(ros_node, PhaseEvent, 'phase', qos=PHASE_QOS)
    poses = TopicCollector(ros_node, PoseStamped, 'ee_pose')
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    diagnostics = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
    client = ActionClient(ros_node, ExecuteTask, '/trajectory_server/execute_task')
    world, arm, server = juggling_loop
    processes = [world, arm, server]
    with world, arm, server:
        result = _into_a_phase(ros_node, client, poses, phases, processes,
                               2).get_result_async()
        assert not result.done(), result.result().result.message
        os.kill(arm.proc.pid, signal.SIGSTOP)
        frozen_at = time.monotonic()
        try:
            # Frozen until the server has stopped the run, however late its tick comes, and
            # for FREEZE_S at least.
            wait_for(ros_node, result.done, 30.0, 'the safe stop', processes)
            seen = ros_node.get_clock().now().nanoseconds * 1e-9
            spin_for(ros_node, max(0.0, FREEZE_S - (time.monotonic() - frozen_at)))
        finally:
            os.kill(arm.proc.pid, signal.SIGCONT)
        outcome = result.result().result
        assert not outcome.success and outcome.message.startswith('safe stop: no ee_pose for')
        # Stopped for the silence, not before it: the server measured more than
        # pose_silence_stop_s, and the test saw the stop that long after the arm's last pose.
        silence = float(re.match(r'safe stop: no ee_pose for ([0-9.]+) s', outcome.message)[1])
        assert SILENCE_STOP_S <= silence < LATEST_STOP_S, outcome.message     # 3 decimals
        assert seen - _pose_stamp(poses.messages[-1]) >= SILENCE_STOP_S
        # One hold and nothing after it: no plan towards a pose the server has not heard,
        # also not once the arm is back.
        spin_for(ros_node, 1.0)
        holds = [k for k, m in enumerate(joints.messages) if len(m.points) == 1]
        assert len(holds) == 1 and holds[0] == len(joints.messages) - 1, \
            [len(m.points) for m in joints.messages]
        hold, plan = joints.messages[-1], joints.messages[-2]
        assert not any(hold.points[0].velocities) and not any(hold.points[0].accelerations)
        assert_allclose(hold.points[0].positions, _planned_at(plan, _stamp(hold)), atol=0.02)
        wait_for(ros_node, lambda: any(
            s.name == 'trajectory_server' and s.level == DiagnosticStatus.ERROR
            and 'no ee_pose' in s.message for m in diagnostics.messages for s in m.status),
            15.0, 'the safe stop on /diagnostics', processes)
        assert server.output().count('safe stop: no ee_pose') == 1, server.output()[-3000:]
        # The arm is back: a new goal runs from where it held.
        goal = client.send_goal_async(ExecuteTask.Goal(phase='return'))
        wait_for(ros_node, goal.done, 10.0, 'the new goal to be accepted', processes)
        assert goal.result().accepted
        wait_for(ros_node, lambda: len(joints.messages) > holds[0] + 1, 10.0,
                 'the new plan', processes)
    client.destroy()
    for process in processes:
        assert process.proc.returncode == 0, f'{process.name}:\n{process.output()[-3000:]}'


def _translation(point):
    t = point.transforms[0].translation
    return np.array([t.x, t.y, t.z])


def test_a_server_stopped_in_the_middle_of_a_phase_leaves_the_arm_where_it_was(
        ros_node, juggling_loop):
    from motion_model_interfaces.action import ExecuteTask
    from motion_model_interfaces.msg import PhaseEvent
    from motion_model.nodes._common import PHASE_QOS
    from rclpy.action import ActionClient

    phases = TopicCollector(ros_node, PhaseEvent, 'phase', qos=PHASE_QOS)
    poses = TopicCollector(ros_node, PoseStamped, 'ee_pose')
    plans = TopicCollector(ros_node, MultiDOFJointTrajectory, 'cartesian_trajectory')
    joints = TopicCollector(ros_node, JointTrajectory, 'joint_trajectory')
    client = ActionClient(ros_node, ExecuteTask, '/trajectory_server/execute_task')
    world, arm, server = juggling_loop
    processes = [world, arm, server]

    def attempt():
        # At once: the arm has most of the phase's way still to go.  The return, the longest
        # phase (0.7-0.9 s; 'down' is 0.3-0.4 s).
        with server:
            _into_a_phase(ros_node, client, poses, phases, processes, 2, phase='return')
            # The arm settles, then stays.
            last = signal_and_settle(ros_node, server, poses)
        assert server.proc.returncode == 0 and 'Traceback' not in server.output(), \
            server.output()[-3000:]
        hold, plan = joints.messages[-1], joints.messages[-2]
        assert len(hold.points) == 1 and len(plan.points) > 1, \
            [len(m.points) for m in joints.messages]
        assert len(plans.messages[-1].points) == 1
        phase_end = _translation(plans.messages[-2].points[-1])
        # Whichever phase the stop came in (a loaded machine can deliver the signal after the
        # return), the hold is where the plan sent had the joints at the hold's stamp.
        planned = _planned_at(plan, _stamp(hold))
        assert_allclose(hold.points[0].positions, planned, atol=0.02)
        way_left = np.linalg.norm(phase_end - _hand_at(planned, hold.joint_names))
        spin_for(ros_node, 0.5)
        return way_left, (last, hold, phase_end)

    with world, arm:
        last, hold, phase_end = stop_mid_phase(attempt)
        assert len(last) > 10
        assert np.ptp(last, axis=0).max() < 1e-3, np.ptp(last, axis=0)
        assert_held(last[-1], hold, phase_end)
    client.destroy()


def _hand_at(positions, names):
    """Return where the planar arm's joint `positions` [rad] put the hand [m] (x, y, z)."""
    from motion_model import robot

    kinematics = robot.Kinematics.from_urdf(
        str(robot.planar_arm_urdf()), robot.PLANAR_ARM_BASE_LINK, robot.PLANAR_ARM_TIP_LINK,
        list(names))
    return kinematics.forward(positions)
