"""The whole simulated juggling loop: juggling_world, arm_sim and trajectory_server.

    ros2 launch motion_model juggling_sim.launch.py model_file:=model.json
    ros2 launch motion_model juggling_sim.launch.py robot:=panda model_file:=out/model.json \
        task_file:=out/panda_task.yaml

The server sends the simulated arm its plans, the world watches the arm's hand (`ee_pose`),
throws and catches the ball, and tells the server where the ball will come down (`target`) and
what happened (`events`). Each node reads its parameters from the package's config/ YAML, and
the arm's from its robot definition (config/robots/<robot>.yaml: its URDF, chain and start; for
a robot the task is retargeted onto, the world scaled with it: train the model on the
retargeted task file, which `motion-model demo --robot <robot>` writes). The server configures
and activates itself (its `autostart` parameter); this file's `autostart` argument is whether it
starts juggling when active (the server's `run_on_activate`).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def _nodes(context):
    """Return the three nodes with the robot definition's parameters on top of the YAML."""
    # Imported here: the package's Python is only needed once the launch runs.
    from motion_model.demo import loop_config
    from motion_model.demo.robots import load_robot

    def value(name):
        return LaunchConfiguration(name).perform(context)

    robot = load_robot(value('robot'))
    world = robot.node_parameters('juggling_world')
    task = value('task_file')
    if task:
        world['task_file'] = task
    if robot.retarget is not None:
        world.update(loop_config.retargeted_world({**loop_config.world_parameters(), **world},
                                                  robot.retarget))
    server = {**robot.node_parameters('trajectory_server'),
              'model_file': value('model_file'), 'run_on_activate': value('autostart') == 'true',
              'cycles': int(value('cycles'))}
    if task:
        server['task_file'] = task
    if robot.retarget is not None:
        server.update(loop_config.retargeted_workspace(
            {**loop_config.yaml_parameters('trajectory_server'), **server}, robot.retarget))
    return [
        Node(package='motion_model', executable='juggling_world', name='juggling_world',
             parameters=[value('world_params'), world], output='screen'),
        Node(package='motion_model', executable='arm_sim', name='arm_sim',
             parameters=[value('arm_params'), robot.node_parameters('arm_sim')],
             output='screen'),
        Node(package='motion_model', executable='trajectory_server', name='trajectory_server',
             parameters=[value('server_params'), server], output='screen'),
    ]


def generate_launch_description():
    """Return the launch description of the simulated loop."""
    config = PathJoinSubstitution([FindPackageShare('motion_model'), 'config'])
    return LaunchDescription([
        DeclareLaunchArgument(
            'model_file', description='Trained task model (JSON, from `motion-model train`) '
            'the trajectory server executes.'),
        DeclareLaunchArgument(
            'robot', default_value='planar',
            description='The arm: a name of config/robots/ (planar, panda, ur5) or a robot '
            'definition YAML.'),
        DeclareLaunchArgument(
            'task_file', default_value='',
            description="The model's task file; '': the server's task_file (the package's "
            'juggling task). A retargeted robot needs its retargeted one.'),
        DeclareLaunchArgument(
            'autostart', default_value='true', choices=['true', 'false'],
            description='Start juggling at once; false: wait for a goal on '
            '/trajectory_server/execute_task.'),
        DeclareLaunchArgument(
            'cycles', default_value='0',
            description='Juggling cycles of the autostarted run (0: until stopped).'),
        DeclareLaunchArgument(
            'world_params', default_value=PathJoinSubstitution([config, 'juggling_world.yaml']),
            description='Parameter file of juggling_world.'),
        DeclareLaunchArgument(
            'arm_params', default_value=PathJoinSubstitution([config, 'arm_sim.yaml']),
            description='Parameter file of arm_sim.'),
        DeclareLaunchArgument(
            'server_params',
            default_value=PathJoinSubstitution([config, 'trajectory_server.yaml']),
            description='Parameter file of trajectory_server.'),
        OpaqueFunction(function=_nodes),
    ])
