"""launch_test: juggling_sim.launch.py as `ros2 launch` runs it, for a few autostarted cycles.

    launch_test launch_juggling_sim.py model_file:=model.json

With the model `make demo` trains and the package's config/ (the demo's configuration: every
node's parameters are checked to be its YAML's), and run as `make demo` runs it: autostart off,
and an ExecuteTask goal of CYCLES cycles once every node is connected (an autostarted run starts
as soon as the arm listens, and its first toss can come before juggling_world matched the arm:
no release, seen here once under load). The loop must juggle: every cycle tosses, the ball is
caught (one miss allowed, as in the node-level loop test, for a loaded machine). The fallback
releases and far-outside plans, which the load of a busy 2-core machine also causes, are
printed, not asserted. Every node exits 0 when launch stops it.
"""

import time
import unittest

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_common import check_clean_exit, check_parameters, include, output_of, spin_until
from launch_common import TestNode
import launch_testing
import launch_testing.actions
import pytest


NODES = ('juggling_world', 'arm_sim', 'trajectory_server')
CYCLES = 3
# Seconds a cycle may take, start-up included, on a loaded 2-core machine (about 2 s quiet).
CYCLE_TIMEOUT_S = 20.0
# After every node is seen, the nodes' own pairwise matches may take a moment longer (the
# demo's SETTLE_S) [s].
SETTLE_S = 1.5


@pytest.mark.launch_test
def generate_test_description():
    """Run the launch file with the model given to launch_test, waiting for a goal."""
    return LaunchDescription([
        DeclareLaunchArgument('model_file'),
        include('juggling_sim.launch.py', model_file=LaunchConfiguration('model_file'),
                autostart='false'),
        launch_testing.actions.ReadyToTest(),
    ])


class TestTheLoopJuggles(unittest.TestCase):
    """While the launch runs."""

    @classmethod
    def setUpClass(cls):
        cls.node = TestNode('launch_test_juggling_sim')

    @classmethod
    def tearDownClass(cls):
        cls.node.close()

    def test_1_cycles_juggled_as_the_demo(self, proc_output):
        from motion_model_interfaces.action import ExecuteTask
        from motion_model_interfaces.msg import WorldEvent
        from rclpy.action import ActionClient

        cycles = CYCLES
        node = self.node.node
        events = []
        node.create_subscription(WorldEvent, 'events', events.append, 50)
        client = ActionClient(node, ExecuteTask, '/trajectory_server/execute_task')

        def connected():
            # As motion-model demo waits: each node's endpoints matched (the server's plans
            # and the world's hand input among them) and the action server up.
            return client.server_is_ready() and all(
                node.count_publishers(topic) >= 1 and node.count_subscribers(topic) >= n
                for topic, n in (('ee_pose', 2), ('joint_trajectory', 1), ('target', 1),
                                 ('events', 2), ('phase', 1)))

        spin_until(self.node, connected, 60.0, 'the three nodes connected')
        settle = time.monotonic() + SETTLE_S
        spin_until(self.node, lambda: time.monotonic() > settle, SETTLE_S + 5.0,
                   'the connections to settle')
        goal = client.send_goal_async(ExecuteTask.Goal(cycles=cycles))
        spin_until(self.node, goal.done, 20.0, 'the goal accepted')
        self.assertTrue(goal.result().accepted)
        result = goal.result().get_result_async()
        spin_until(self.node, result.done, CYCLE_TIMEOUT_S * cycles, f'{cycles} cycles')
        self.assertTrue(result.result().result.success, result.result().result.message)
        spin_until(self.node, lambda: sum(e.name in ('catch', 'drop') for e in events) >= cycles,
                   10.0, f'the world events of {cycles} cycles')
        client.destroy()
        names = [e.name for e in events]
        world = output_of(proc_output, 'juggling_world')
        server = output_of(proc_output, 'trajectory_server')
        self.assertEqual(names.count('toss'), cycles, names)
        self.assertGreaterEqual(names.count('catch'), cycles - 1, f'{names}\n{world}')
        print(f'juggling_sim.launch.py: {names.count("catch")}/{cycles} catches, '
              f'{world.count("fallback release")} fallback release(s), '
              f'{server.count("planned far outside")} plan(s) far outside the training range')

    def test_2_parameters_are_the_yaml(self):
        # The launch file's own, and the robot definition's (config/robots/planar.yaml).
        arm = ('robot_description_file', 'base_link', 'tip_link')
        given = {'trajectory_server': ('model_file', 'run_on_activate', 'cycles', *arm),
                 'arm_sim': (*arm, 'initial_joint_positions'),
                 'juggling_world': ('task_file',)}
        for name in NODES:
            with self.subTest(node=name):
                check_parameters(self, self.node, name, given.get(name, ()))


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    """After launch stopped the nodes."""

    def test_every_node_exited_cleanly(self, proc_info, proc_output):
        self.assertEqual(sorted(i.process_name.rsplit('-', 1)[0] for i in proc_info),
                         sorted(NODES))
        check_clean_exit(self, proc_info, proc_output)
