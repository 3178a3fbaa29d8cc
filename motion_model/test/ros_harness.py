"""Multi-process ROS test harness: real executables over real DDS, one ROS_DOMAIN_ID per test.

Tests start the package's installed node executables as separate processes (exactly what
`ros2 run` would start) and talk to them from an rclpy node of their own, in a private
context on the same domain.  Every wait has a timeout that fails the test instead of hanging.

Use::

    def test_x(domain_id, ros_node, tmp_path):
        with RosProcess('arm_sim', domain_id, tmp_path, params_file=cfg('arm_sim.yaml')):
            got = TopicCollector(ros_node, PoseStamped, 'ee_pose')
            wait_for(ros_node, lambda: len(got.messages) > 10, timeout=10.0, what='ee_pose')
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
import os
import pathlib
import signal
import time
from typing import Any

from motion_model.demo.domain_ids import claim_domain_id
from motion_model.demo.processes import executable, NodeProcess, ros_env
from motion_model.demo.robots import load_robot
import pytest

__all__ = ['RosProcess', 'executable', 'ros_env', 'config_file', 'robot_parameters',
           'TopicCollector', 'spin_once', 'spin_for', 'wait_for', 'call_service', 'assert_held',
           'signal_and_settle', 'stop_mid_phase', 'domain_id', 'ros_node']


def _unique_domain_id() -> int:
    """Return a ROS_DOMAIN_ID that this process holds until it exits (outside a fixture)."""
    return claim_domain_id(keep=True).domain


def robot_parameters(node: str, robot: str = 'planar') -> dict[str, Any]:
    """Return the parameters `node` takes from a robot definition (config/robots/<robot>)."""
    return load_robot(robot).node_parameters(node)


def config_file(name: str) -> str:
    """Return the path of a parameter file in the package's config/ directory (source tree)."""
    path = pathlib.Path(__file__).resolve().parents[1] / 'config' / name
    if not path.exists():
        raise FileNotFoundError(f'parameter file {path} not found')
    return str(path)


#: A node executable as a child process (the demo's class: one copy).
RosProcess = NodeProcess


class TopicCollector:
    """Subscribe `topic` on `node` and keep every message with its receive time [s]."""

    def __init__(self, node: Any, msg_type: Any, topic: str, qos: Any = None) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.messages: list[Any] = []
        self.stamps: list[float] = []
        profile = qos if qos is not None else QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = node.create_subscription(msg_type, topic, self._cb, profile)

    def _cb(self, msg: Any) -> None:
        self.messages.append(msg)
        self.stamps.append(time.monotonic())


def spin_once(node: Any, timeout_sec: float = 0.05) -> None:
    """Spin `node` once, with the executor of its own context (see the `ros_node` fixture)."""
    executor = getattr(node, 'test_executor', None)
    if executor is None:
        import rclpy

        rclpy.spin_once(node, timeout_sec=timeout_sec)
    else:
        executor.spin_once(timeout_sec=timeout_sec)


def spin_for(node: Any, seconds: float) -> None:
    """Spin `node` for `seconds`."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spin_once(node, min(0.05, max(0.0, end - time.monotonic())))


def wait_for(node: Any, predicate: Callable[[], bool], timeout: float, what: str,
             processes: Sequence[RosProcess] = ()) -> None:
    """Spin `node` until `predicate()` holds; fail the test after `timeout` seconds.

    The failure message names `what` was awaited and, for each of `processes`, whether it
    died and the tail of its output.
    """
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        for proc in processes:
            if not proc.alive():
                pytest.fail(f'{proc.name} exited ({proc.proc.returncode if proc.proc else "?"})'
                            f' while waiting for {what}:\n{proc.output()[-3000:]}')
        spin_once(node)
    if predicate():
        return
    logs = '\n'.join(f'--- {p.name} ---\n{p.output()[-3000:]}' for p in processes)
    pytest.fail(f'timed out after {timeout:.1f} s waiting for {what}\n{logs}')


# Services whose request may be sent twice with the same outcome (queries, and commands that
# set a state rather than step it): call_service re-sends those. ChangeState is not among them.
_IDEMPOTENT = frozenset({'GenerateTrajectory', 'LoadModel', 'GetState', 'SetParameters',
                         'GetParameters'})
# DDS can lose a service's first response: wait_for_service answers once the request topic is
# matched, and a server that answers before it has matched the client's response reader drops
# the answer (ros2/rmw_fastrtps#390, ros2/rmw_cyclonedds#187). Seen in CI on a loaded machine.
_RESEND_S = 3.0


def call_service(node: Any, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
    """Call a service and return its response; fail the test on timeout.

    A request of an idempotent service (`_IDEMPOTENT`) unanswered after `_RESEND_S` is sent
    again, within the same timeout: a server that never answers still fails the test.
    """
    client = node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            pytest.fail(f'service {name} not available after {timeout:.1f} s')
        resend = srv_type.__name__ in _IDEMPOTENT
        futures = [client.call_async(request)]
        end = time.monotonic() + timeout
        sent = time.monotonic()
        while time.monotonic() < end:
            done = [f for f in futures if f.done()]
            if done:
                return done[0].result()
            if resend and time.monotonic() - sent > _RESEND_S:
                futures.append(client.call_async(request))
                sent = time.monotonic()
            spin_once(node)
        pytest.fail(f'service {name} did not answer within {timeout:.1f} s'
                    f' ({len(futures)} requests sent)')
    finally:
        node.destroy_client(client)


# A stop that comes with less than this of its phase's way left cannot tell holding where the
# arm was from going on to the phase's end [m] (assert_held's margin); a test whose stop came
# so late runs again, up to STOP_ATTEMPTS times (stop_mid_phase).
WAY_LEFT_M = 0.03
STOP_ATTEMPTS = 3


def stop_mid_phase(attempt: Callable[[], tuple[float, Any]]) -> Any:
    """Make `attempt`, a stop in a phase, until one leaves way to go; return what it returned.

    `attempt()` returns the way the arm still had to its phase's end where the stop held it [m],
    and what the test checks then.  A loaded machine can deliver the stop at the phase's very
    end (within WAY_LEFT_M), where holding and going on are alike: that attempt shows neither
    and is made again, up to STOP_ATTEMPTS times; a server that only ever stops there fails.
    """
    late = []
    for _ in range(STOP_ATTEMPTS):
        way_left, result = attempt()
        if way_left > WAY_LEFT_M:
            return result
        late.append(round(float(way_left), 4))
    pytest.fail(f'every stop came within {WAY_LEFT_M} m of its end: {late}')


def signal_and_settle(node: Any, proc: 'RosProcess', poses: 'TopicCollector') -> Any:
    """SIGINT `proc`, wait for it to exit, let the arm settle; return the poses after that."""
    import numpy as np
    from motion_model.nodes._common import pose_to_array

    proc.signal(signal.SIGINT)
    end = time.monotonic() + 20.0
    while proc.alive():
        assert time.monotonic() < end, proc.output()[-3000:]
        spin_for(node, 0.05)
    spin_for(node, 1.0)
    settled = len(poses.messages)
    spin_for(node, 0.5)
    return np.array([pose_to_array(m) for m in poses.messages[settled:]])


def assert_held(final: Any, hold: Any, phase_end: Any) -> None:
    """Assert that the planar arm stopped at `hold`, short of its phase's end [m].

    `final` is the hand's position, `hold` the one-point JointTrajectory the server sent:
    where its joints put the hand is where the arm must be (the same frame: the arm's base is
    at the origin).  Not where the test last saw the arm before the signal: the arm moves on
    while the stop travels, and more so under load.
    """
    import numpy as np
    from motion_model import robot

    kinematics = robot.Kinematics.from_urdf(
        str(robot.planar_arm_urdf()), robot.PLANAR_ARM_BASE_LINK, robot.PLANAR_ARM_TIP_LINK,
        list(hold.joint_names))
    held = kinematics.forward(hold.points[0].positions)
    assert np.linalg.norm(np.asarray(phase_end) - held) > WAY_LEFT_M, (phase_end, held)
    assert np.linalg.norm(np.asarray(final) - held) < 0.01, (final, held, phase_end)


@pytest.fixture
def domain_id() -> Iterator[int]:
    """Yield a ROS_DOMAIN_ID of this test's own, which no other run on the machine holds.

    Claimed through a lock file (:mod:`motion_model.demo.domain_ids`, as the demo claims its
    own) and given back after the test.
    """
    with claim_domain_id() as lease:
        yield lease.domain


@pytest.fixture
def ros_node(domain_id: int) -> Iterator[Any]:
    """Yield an rclpy node in a private context on the test's domain."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node(f'test_node_{os.getpid()}', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    node.test_executor = executor
    try:
        yield node
    finally:
        executor.shutdown()
        node.destroy_node()
        context.try_shutdown()
