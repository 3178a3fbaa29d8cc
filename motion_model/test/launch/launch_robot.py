"""launch_test: robot.launch.py with the tracker driver on the simulated tracker.

    launch_test launch_robot.py model_file:=model.json tracker_link:=/tmp/tracker

`polhemus_sim` stands in for the tracker on a pseudo-terminal (linked at `tracker_link`), and
robot.launch.py starts trajectory_server and, with use_tracker, polhemus_driver on it, with its
topics remapped as a robot would (TOPICS). Checked: the driver streams poses, the server takes
a generate_trajectory request for conditions inside the model's training range, every remapped
topic has the server on it and the default name nobody, every node's parameters are its YAML's,
and everything exits 0 when launch stops it. To test another node or topic of the launch file,
add it to NODES / TOPICS.
"""

import pathlib
import unittest

from ament_index_python.packages import get_package_prefix
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.substitutions import LaunchConfiguration
from launch_common import call, check_clean_exit, check_parameters, include, spin_until, TestNode
import launch_testing
import launch_testing.actions
import pytest


# Launched node -> parameters the launch file sets itself (not the YAML's).
NODES = {'trajectory_server': ('model_file', 'output_mode', 'autostart', 'robot_description_file',
                               'base_link', 'tip_link', 'follow_joint_trajectory_action'),
         'polhemus_driver': ('port', 'autostart')}
# The arm: the planar arm's URDF as a robot would give its own, its controller by name.
ARM = {'robot_description_file': 'package://motion_model/urdf/planar_arm.urdf',
       'base_link': 'base_link', 'tip_link': 'hand', 'controller': 'arm_controller'}
# Launch argument -> (topic it is remapped to, 'pub' or 'sub': what the server does on it).
# (joint_trajectory_topic is left to its default: the controller's /arm_controller/...)
TOPICS = {
    'cartesian_trajectory_topic': ('/arm_controller/cartesian_trajectory', 'pub'),
    'joint_states_topic': ('/arm/joint_states', 'sub'),
    'ee_pose_topic': ('/arm_controller/pose', 'sub'),
    'tracking_error_topic': ('/arm_controller/tracking_error', 'sub'),
    'target_topic': ('/robot/target', 'sub'),
    'events_topic': ('/robot/events', 'sub'),
}
POLHEMUS_SIM = str(pathlib.Path(get_package_prefix('motion_model'), 'lib', 'motion_model',
                                'polhemus_sim'))


@pytest.mark.launch_test
def generate_test_description():
    """Start the simulated tracker and the launch file on it."""
    link = LaunchConfiguration('tracker_link')
    return LaunchDescription([
        DeclareLaunchArgument('model_file'),
        DeclareLaunchArgument('tracker_link'),
        ExecuteProcess(cmd=[POLHEMUS_SIM, '--link', link], name='polhemus_sim',
                       output='screen'),
        include('robot.launch.py', model_file=LaunchConfiguration('model_file'),
                use_tracker='true', port=link, **ARM,
                **{argument: topic for argument, (topic, _) in TOPICS.items()}),
        launch_testing.actions.ReadyToTest(),
    ])


class TestRobotSide(unittest.TestCase):
    """While the launch runs."""

    @classmethod
    def setUpClass(cls):
        cls.node = TestNode('launch_test_robot')

    @classmethod
    def tearDownClass(cls):
        cls.node.close()

    def test_driver_streams_the_simulated_tracker(self):
        from geometry_msgs.msg import PoseStamped
        from rclpy.qos import qos_profile_sensor_data

        poses = []
        self.node.node.create_subscription(PoseStamped, 'tracker/pose_1', poses.append,
                                           qos_profile_sensor_data)
        spin_until(self.node, lambda: len(poses) >= 100, 60.0, '100 poses on tracker/pose_1')
        self.assertEqual(poses[-1].header.frame_id, 'tracker')

    def _wait_active(self):
        from lifecycle_msgs.msg import State
        from lifecycle_msgs.srv import GetState

        def active():
            reply = call(self.node, GetState, '/trajectory_server/get_state',
                         GetState.Request(), timeout=30.0)
            return reply.current_state.id == State.PRIMARY_STATE_ACTIVE

        spin_until(self.node, active, 60.0, 'the server active (configured, then activated)')

    def test_server_generates_inside_the_training_range(self):
        from motion_model_interfaces.srv import GenerateTrajectory

        # A lifecycle node: its services are there before the launch's configure reaches it.
        self._wait_active()

        # Means of the bundled model's toss conditions (`motion-model inspect`).
        request = GenerateTrajectory.Request(
            phase='toss', conditions=[0.583, -0.011, 0.585, 0.215], duration=0.45,
            sample_rate=200.0)
        reply = call(self.node, GenerateTrajectory, '/trajectory_server/generate_trajectory',
                     request, timeout=60.0)
        self.assertTrue(reply.success, reply.message)
        self.assertNotIn('extrapolating', reply.message)
        self.assertEqual(len(reply.time), 91)

    def test_the_launch_configures_and_activates_the_server(self):
        self._wait_active()

    def test_topics_are_remapped(self):
        node = self.node.node
        for argument, (topic, direction) in TOPICS.items():
            default = '/' + argument.removesuffix('_topic')
            count = node.count_publishers if direction == 'pub' else node.count_subscribers
            with self.subTest(argument=argument):
                spin_until(self.node, lambda: count(topic) >= 1, 30.0,
                           f'the server on {topic} ({argument})')
                self.assertEqual(count(default), 0, f'{default} is still used')

    def test_the_plans_go_to_the_named_controller(self):
        node = self.node.node
        spin_until(self.node, lambda: node.count_publishers('/arm_controller/joint_trajectory')
                   >= 1, 30.0, 'the server on /arm_controller/joint_trajectory')
        self.assertEqual(node.count_publishers('/joint_trajectory'), 0)

    def test_parameters_are_the_yaml(self):
        for name, given in NODES.items():
            with self.subTest(node=name):
                check_parameters(self, self.node, name, given)


@launch_testing.post_shutdown_test()
class TestShutdown(unittest.TestCase):
    """After launch stopped the processes."""

    def test_every_process_exited_cleanly(self, proc_info, proc_output):
        self.assertEqual(sorted(i.process_name.rsplit('-', 1)[0] for i in proc_info),
                         sorted([*NODES, 'polhemus_sim']))
        check_clean_exit(self, proc_info, proc_output)
