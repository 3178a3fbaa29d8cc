"""``motion-model soak``: the simulated loop for a long while, with faults injected.

One module per concern:

- :mod:`.schedule`: the fault kinds and when each comes (ROS-free);
- :mod:`.checks`: every plan the server sends, checked against the limits (ROS-free);
- :mod:`.report`: the targets a soak must meet, and its table (ROS-free);
- :mod:`.processes`: the nodes as child processes, their crashes, memory and logs;
- :mod:`.watcher`: the soak's rclpy node, what it counts and sends;
- :mod:`.goals`: the ``~/execute_task`` goals kept running;
- :mod:`.faults`: each fault, injected;
- :mod:`.run`: the whole run, and the command line.
"""

__all__ = ['checks', 'faults', 'goals', 'processes', 'report', 'run', 'schedule', 'watcher']
