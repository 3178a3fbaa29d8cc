"""The robot side: the trajectory server for a real arm, and optionally the tracker driver.

    ros2 launch motion_model robot.launch.py model_file:=model.json tip_link:=panda_hand_tcp \
        base_link:=panda_link0 controller:=panda_arm_controller ee_pose_topic:=/arm/pose

The arm's URDF comes as its robot_state_publisher publishes it, on `/robot_description`
(`robot_description_file:=` a path or package:// URI instead); the server refuses to configure
without it. By default (`output_mode:=trajectory`) the server sends each phase whole, and the
tail after every replan, as trajectory_msgs/JointTrajectory to the ros2_control
JointTrajectoryController `controller` (on `/<controller>/joint_trajectory`; with
`use_action:=true` also as goals of `/<controller>/follow_joint_trajectory`), every row and the
spline the controller plays between the points checked against the URDF's limits first.
With `output_mode:=stream` it also streams geometry_msgs/PoseStamped setpoints (and the
TwistStamped velocity feed-forward) for a Cartesian controller. The arm's reported end-effector
pose drives the phase criteria and the replanning. Every topic is remapped by an argument.
With `use_tracker:=true` the Polhemus driver runs too, e.g. to measure the hand of the robot
(`ee_pose_topic:=tracker/pose_1`) or a person's hand next to it.

The server is a lifecycle node, and this file drives it (its `autostart` parameter off): it
configures it at once (model, task, URDF) and, with `activate:=true` (the default), activates it
when configured. With `activate:=false` it waits, configured, for an operator:
`ros2 lifecycle set /trajectory_server activate` starts commanding, `deactivate` holds the arm.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.substitutions import FindPackageShare
from lifecycle_msgs.msg import Transition


def generate_launch_description():
    """Return the launch description of the robot side."""
    config = PathJoinSubstitution([FindPackageShare('motion_model'), 'config'])
    topics = {
        'joint_trajectory': "Topic of the JointTrajectory plans (a JointTrajectoryController's "
                            '~/joint_trajectory).',
        'cartesian_trajectory': "Topic of the hand's MultiDOFJointTrajectory plans.",
        'joint_states': 'Topic of the JointState the inverse kinematics starts from.',
        'setpoint': 'Topic of the PoseStamped setpoint stream (output_mode stream).',
        'setpoint_velocity': 'Topic of the TwistStamped velocity feed-forward.',
        'ee_pose': "Topic of the arm's measured end-effector PoseStamped.",
        'tracking_error': 'Topic of the Vector3Stamped tracking error (desired minus actual).',
        'target': 'Topic of PointStamped targets that move the running phase.',
        'events': 'Topic of the world events (WorldEvent: toss, catch, drop).',
    }
    arguments = [
        DeclareLaunchArgument(
            'model_file', description='Trained task model (JSON, from `motion-model train`).'),
        DeclareLaunchArgument(
            'robot_description_file', default_value='',
            description="The arm's URDF (a path or package://<package>/<file>); '': the "
            '/robot_description topic, as robot_state_publisher publishes it.'),
        DeclareLaunchArgument(
            'base_link', default_value='base_link',
            description='URDF link at the root of the chain (the robot base).'),
        DeclareLaunchArgument(
            'tip_link', description='URDF link that follows the plan (the hand or tool).'),
        DeclareLaunchArgument(
            'controller', default_value='joint_trajectory_controller',
            description='The JointTrajectoryController: its ~/joint_trajectory topic and '
            '~/follow_joint_trajectory action.'),
        DeclareLaunchArgument(
            'use_action', default_value='false', choices=['true', 'false'],
            description='Also send each trajectory as a FollowJointTrajectory goal of the '
            'controller (needs control_msgs).'),
        DeclareLaunchArgument(
            'server_params',
            default_value=PathJoinSubstitution([config, 'trajectory_server.yaml']),
            description='Parameter file of trajectory_server.'),
        DeclareLaunchArgument(
            'output_mode', default_value='trajectory', choices=['trajectory', 'stream'],
            description='trajectory: JointTrajectory plans only; stream: also the setpoint '
            'stream at rate_hz.'),
        DeclareLaunchArgument(
            'activate', default_value='true', choices=['true', 'false'],
            description='Activate the server once configured (it commands the arm); false: '
            'leave it configured for `ros2 lifecycle set /trajectory_server activate`.'),
        DeclareLaunchArgument(
            'use_tracker', default_value='false', choices=['true', 'false'],
            description='Also start the Polhemus driver.'),
        DeclareLaunchArgument(
            'port', default_value='/dev/ttyUSB0',
            description='Serial device of the tracker (with use_tracker).'),
        DeclareLaunchArgument(
            'tracker_params',
            default_value=PathJoinSubstitution([config, 'polhemus_driver.yaml']),
            description='Parameter file of polhemus_driver (with use_tracker).'),
    ]
    # The controller's own topic by default; every other topic keeps its name.
    defaults = {'joint_trajectory': PathJoinSubstitution(
        ['/', LaunchConfiguration('controller'), 'joint_trajectory'])}
    arguments += [DeclareLaunchArgument(f'{name}_topic', default_value=defaults.get(name, name),
                                        description=text)
                  for name, text in topics.items()]
    action = PythonExpression([
        "'/' + '", LaunchConfiguration('controller'), "' + '/follow_joint_trajectory' if '",
        LaunchConfiguration('use_action'), "' == 'true' else ''"])
    # namespace='' spelled out: Humble's LifecycleNode requires it.
    server = LifecycleNode(
        package='motion_model', executable='trajectory_server', name='trajectory_server',
        namespace='',
        parameters=[LaunchConfiguration('server_params'),
                    {'model_file': LaunchConfiguration('model_file'),
                     'output_mode': LaunchConfiguration('output_mode'), 'autostart': False,
                     'robot_description_file': LaunchConfiguration('robot_description_file'),
                     'base_link': LaunchConfiguration('base_link'),
                     'tip_link': LaunchConfiguration('tip_link'),
                     'follow_joint_trajectory_action': action}],
        remappings=[(name, LaunchConfiguration(f'{name}_topic')) for name in topics],
        output='screen')

    def change_state(transition):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(server),
                                           transition_id=transition))

    return LaunchDescription([
        *arguments,
        server,
        change_state(Transition.TRANSITION_CONFIGURE),
        # From configuring only: a later deactivate (inactive again) must not re-activate it.
        RegisterEventHandler(
            OnStateTransition(target_lifecycle_node=server, start_state='configuring',
                              goal_state='inactive',
                              entities=[change_state(Transition.TRANSITION_ACTIVATE)]),
            condition=IfCondition(LaunchConfiguration('activate'))),
        Node(package='motion_model', executable='polhemus_driver', name='polhemus_driver',
             condition=IfCondition(LaunchConfiguration('use_tracker')),
             parameters=[LaunchConfiguration('tracker_params'),
                         {'port': LaunchConfiguration('port'), 'autostart': True}],
             output='screen'),
    ])
