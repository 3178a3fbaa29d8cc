"""run_node's shutdown: a signal that lands in a publishing callback ends the node quietly.

A SIGINT or SIGTERM shuts the rclpy context down at once, also while a timer callback is about
to publish; the publish then raises RCLError ("context is invalid"). That race is made certain
here: the callback shuts the context down itself, then publishes.
"""

import subprocess
import sys

from ros_harness import ros_env

NODE = """
import sys
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from std_msgs.msg import String
from motion_model.nodes._common import run_node

class Publisher(Node):
    def __init__(self):
        super().__init__('shutdown_probe')
        self.pub = self.create_publisher(String, 'probe', 10)
        self.create_timer(0.01, self.tick)

    def tick(self):
        if sys.argv[1] == 'shutdown':
            # What rclpy's signal handler does: rcl_shutdown, the entities left as they are.
            self.context.handle.shutdown()
        else:
            raise _rclpy.RCLError('failed')   # in a running node: a real failure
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
