"""run_node's shutdown: a signal that lands in a callback, or a second signal, ends it quietly.

A SIGINT or SIGTERM shuts the rclpy context down at once, also while a timer callback is about
to publish; the publish then raises RCLError ("context is invalid"), and a message being taken
can raise RuntimeError ("Unable to convert call argument '0'"). That race is made certain
here: the callback shuts the context down itself, then publishes or raises. Ctrl-C in a
terminal signals the whole process group, and ``ros2 launch`` forwards it again: each node gets
SIGINT twice, the second one during its clean-up.  A node's ``before_exit`` runs on SIGINT and
SIGTERM while it can still publish, with either executor, also when the node is idle (a signal
wakes the executor), and a ``before_exit`` that never says it is done does not hold the exit up.
"""

import os
import signal
import subprocess
import sys
import time

import pytest
from ros_harness import config_file, ros_env, RosProcess, spin_for, TopicCollector, wait_for
from std_msgs.msg import String

NODE = """
import sys
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from std_msgs.msg import String
from motion_model.nodes._spin import run_node

class Publisher(Node):
    def __init__(self):
        super().__init__('shutdown_probe')
        self.pub = self.create_publisher(String, 'probe', 10)
        self.create_timer(0.01, self.tick)

    def tick(self):
        mode = sys.argv[1]
        if mode in ('shutdown', 'take'):
            # What rclpy's signal handler does: rcl_shutdown, the entities left as they are.
            self.context.handle.shutdown()
        if mode == 'error':
            raise _rclpy.RCLError('failed')   # in a running node: a real failure
        if mode in ('take', 'runtime'):
            # What take_message raises when the context goes away under it.
            raise RuntimeError("Unable to convert call argument '0' to Python object")
        self.pub.publish(String(data='x'))

run_node(Publisher)
print('returned')
"""


def _run(mode, domain_id):
    return subprocess.run([sys.executable, '-c', NODE, mode], capture_output=True, text=True,
                          timeout=60, env=ros_env(domain_id))


def test_a_publish_after_the_shutdown_ends_the_node_without_a_traceback(domain_id):
    result = _run('shutdown', domain_id)
    assert result.returncode == 0 and 'Traceback' not in result.stderr, result.stderr
    assert 'returned' in result.stdout


def test_an_rcl_error_while_the_node_runs_is_not_hidden(domain_id):
    result = _run('error', domain_id)
    assert result.returncode != 0
    assert 'Traceback' in result.stderr and 'returned' not in result.stdout


def test_a_take_error_after_the_shutdown_ends_the_node_without_a_traceback(domain_id):
    result = _run('take', domain_id)
    assert result.returncode == 0 and 'Traceback' not in result.stderr, result.stderr
    assert 'returned' in result.stdout


def test_a_runtime_error_while_the_node_runs_is_not_hidden(domain_id):
    result = _run('runtime', domain_id)
    assert result.returncode != 0
    assert 'RuntimeError' in result.stderr and 'returned' not in result.stdout


def test_sigint_twice_ends_a_node_with_exit_code_0_and_no_traceback(domain_id, tmp_path):
    # juggling_world: timers, subscriptions and publishers, the clean-up of a real node.
    with RosProcess('juggling_world', domain_id, tmp_path,
                    params_file=config_file('juggling_world.yaml')) as node:
        end = time.monotonic() + 30.0
        while 'juggling world ready' not in node.output():
            assert node.alive() and time.monotonic() < end, node.output()
            time.sleep(0.1)
        # As a terminal's Ctrl-C under `ros2 launch` does: the group, then the launcher again.
        os.killpg(node.proc.pid, signal.SIGINT)
        time.sleep(0.002)
        os.killpg(node.proc.pid, signal.SIGINT)
        code = node.proc.wait(20.0)
        output = node.output()
    assert code == 0 and 'Traceback' not in output, output


HOOK_NODE = """
import os
import signal
import sys
from rclpy.node import Node
from std_msgs.msg import String
from motion_model.nodes._common import RELIABLE
from motion_model.nodes._spin import run_node

class LastWords(Node):
    # Idle once its subscriber is matched: nothing would wake the executor but the signal.
    def __init__(self):
        super().__init__('last_words_probe')
        self.pub = self.create_publisher(String, 'last_words', RELIABLE)
        self.poll = self.create_timer(0.05, self.matched)

    def matched(self):
        if self.pub.get_subscription_count() > 0:
            self.destroy_timer(self.poll)
            print('matched', flush=True)

    def before_exit(self):
        if sys.argv[1] == 'again':
            os.kill(os.getpid(), signal.SIGINT)     # the launcher's SIGINT after the terminal's
        self.pub.publish(String(data='bye'))
        return lambda: sys.argv[1] != 'never'

run_node(LastWords)
print('returned')
"""


def _last_words(ros_node, domain_id, tmp_path, mode, sig, executor='events'):
    """Run the probe, signal it once it is connected; return its exit code and output."""
    words = TopicCollector(ros_node, String, 'last_words')
    probe = RosProcess('last_words', domain_id, tmp_path,
                       command=[sys.executable, '-c', HOOK_NODE, mode],
                       env={'MOTION_MODEL_EXECUTOR': executor})
    with probe:
        wait_for(ros_node, lambda: 'matched' in probe.output(), 20.0, 'the probe', [probe])
        spin_for(ros_node, 0.5)     # and an idle probe
        probe.signal(sig)
        end = time.monotonic() + 20.0
        while probe.alive():
            assert time.monotonic() < end, probe.output()
            spin_for(ros_node, 0.05)
        spin_for(ros_node, 0.5)
        code, output = probe.proc.returncode, probe.output()
    assert code == 0 and 'Traceback' not in output, output
    assert 'returned' in output
    assert [m.data for m in words.messages] == ['bye'], output
    return output


@pytest.mark.parametrize('executor, sig, mode', [('events', signal.SIGINT, 'again'),
                                                 ('single', signal.SIGTERM, 'done')])
def test_before_exit_publishes_on_a_signal_before_the_node_exits(
        ros_node, domain_id, tmp_path, executor, sig, mode):
    output = _last_words(ros_node, domain_id, tmp_path, mode, sig, executor)
    assert f'{signal.Signals(sig).name}: stopping' in output


def test_a_before_exit_that_never_finishes_does_not_hold_the_exit_up(
        ros_node, domain_id, tmp_path):
    output = _last_words(ros_node, domain_id, tmp_path, 'never', signal.SIGINT)
    assert 'exiting before what was sent was handled (waited 2 s)' in output
