"""The whole simulated loop over DDS: juggling_world, arm_sim and trajectory_server, 3 cycles.

Each node is its own process with its package YAML (as juggling_sim.launch.py starts them);
the server executes a model trained on the virtual performer (the `model_file` fixture) through
its ~/execute_task action; the test only watches. As motion-model demo does, the world predicts
the catch at the height the performer caught and the arm starts where the performer started.
"""

from geometry_msgs.msg import PoseStamped, Vector3Stamped
from motion_model.nodes._common import vector3_to_array
import numpy as np
import pytest
from ros_harness import config_file, spin_for, spin_once, TopicCollector, wait_for

pytestmark = pytest.mark.timeout(120)

CYCLES = 3
PHASES = ['toss', 'down', 'catch', 'return']


def test_the_simulated_arm_juggles_three_cycles(ros_node, juggling_loop):
    from motion_model_interfaces.action import ExecuteTask
    from motion_model_interfaces.msg import PhaseEvent, WorldEvent
    from motion_model.nodes._common import PHASE_QOS
    from rclpy.action import ActionClient

    events = TopicCollector(ros_node, WorldEvent, 'events')
    phases = TopicCollector(ros_node, PhaseEvent, 'phase', qos=PHASE_QOS)
    errors = TopicCollector(ros_node, Vector3Stamped, 'tracking_error')
    poses = TopicCollector(ros_node, PoseStamped, 'ee_pose')
    client = ActionClient(ros_node, ExecuteTask, '/trajectory_server/execute_task')
    world, arm, server = juggling_loop
    processes = [world, arm, server]
    with world, arm, server:
        # Before the run: every node's endpoints are in the graph and the server takes goals;
        # then a moment for the nodes to match each other as the test's node matched them.
        def connected():
            return poses.messages and client.server_is_ready() and all(
                ros_node.count_publishers(topic) >= 1 and ros_node.count_subscribers(topic) >= n
                for topic, n in (('ee_pose', 3), ('joint_trajectory', 1), ('target', 1),
                                 ('events', 2), ('phase', 2), ('tracking_error', 2)))

        wait_for(ros_node, connected, 20.0, 'the three nodes to connect', processes)
        spin_for(ros_node, 1.0)
        goal = client.send_goal_async(ExecuteTask.Goal(cycles=CYCLES))
        wait_for(ros_node, goal.done, 10.0, 'the goal to be accepted', processes)
        assert goal.result().accepted
        result = goal.result().get_result_async()
        wait_for(ros_node, result.done, 25.0 * CYCLES, f'{CYCLES} juggling cycles', processes)
        for _ in range(10):   # the last events and phase messages
            spin_once(ros_node, 0.02)
        outcome = result.result().result
        logs = '\n'.join(f'--- {p.name}\n{p.output()[-2000:]}' for p in processes)

    assert outcome.success, outcome.message + logs
    assert outcome.cycles_completed == CYCLES
    ended = [m.phase for m in phases.messages if m.kind == PhaseEvent.END]
    started = [m.phase for m in phases.messages if m.kind == PhaseEvent.START]
    assert started == PHASES * CYCLES, logs
    assert ended == PHASES * CYCLES, logs
    names = [e.name for e in events.messages]
    timeline = [(m.header.stamp.sec % 100 + round(1e-9 * m.header.stamp.nanosec, 3), m.name,
                 round(m.velocity.z, 2)) for m in events.messages]
    # Every cycle throws the ball (by the criterion or, at the toss's end, by the fallback
    # release) and the arm catches it; one miss is allowed, for a loaded test machine.
    assert names.count('toss') == CYCLES, timeline
    assert names.count('catch') >= CYCLES - 1, f'{timeline}\n{logs}'
    # The world predicts the catch point from noisy observations of the ball (the package's
    # juggling_world.yaml), so the target moves while the ball flies and the server replans.
    assert outcome.replans >= CYCLES, outcome.replans
    # The arm follows the setpoints it is sent (typically to a few millimetres; a missed ball
    # can make the server send unreachable points, so the median, not the rms).
    error = np.array([np.linalg.norm(vector3_to_array(m)) for m in errors.messages])
    assert error.size > 100
    assert np.median(error) < 0.02, f'rms {np.sqrt(np.mean(error ** 2)):.3f} m'


@pytest.mark.timeout(600)
def test_the_loop_in_lockstep_catches_every_ball(domain_id, model_file):
    """The same three nodes in one process in simulated time: no load, so no slack."""
    import pathlib

    from motion_model.demo.lockstep import LockstepLoop
    from motion_model.demo.loop_config import loop_overrides

    overrides = loop_overrides(pathlib.Path(model_file), 0, config_file('juggling_task.yaml'))
    loop = LockstepLoop(pathlib.Path(config_file('juggling_world.yaml')).parent, overrides,
                        domain_id)
    try:
        outcome = loop.execute(CYCLES)
        log = loop.recorder.log()
    finally:
        loop.close()
    assert outcome.success, outcome.message
    assert outcome.cycles_completed == CYCLES
    assert [p.phase for p in log.phases if p.kind == 'start'] == PHASES * CYCLES
    assert [p.phase for p in log.phases if p.kind == 'end'] == PHASES * CYCLES
    timeline = [(round(e.time, 3), e.name, round(float(e.velocity[1]), 2)) for e in log.events]
    assert [e.name for e in log.events] == ['toss', 'catch'] * CYCLES, timeline
    assert outcome.replans >= CYCLES, outcome.replans
    error = np.linalg.norm(log.tracking_error.values, axis=1)
    assert error.size > 100
    assert np.sqrt(np.mean(error ** 2)) < 0.01, f'rms {np.sqrt(np.mean(error ** 2)):.4f} m'
