"""The simulated juggling loop in lockstep: one process, simulated time, identical for a seed.

``juggling_world``, ``arm_sim`` and ``trajectory_server`` (and the demo's monitor) run as nodes
of one process on one executor with ``use_sim_time: true``. A clock node publishes ``/clock``:
it advances the time to the next timer deadline of any node (rclpy's
``Timer.time_until_next_call()``), then runs every callback that is ready until none is. In one
process Fast DDS hands a published message to the subscribers' queues within ``publish()``, so
draining until idle delivers every message of that instant before time moves on. So a run's
figures do not depend on the machine's load, are the same for a seed, and the loop runs as fast
as the CPU allows (faster than real time on an idle core).

The console script ``juggling_sim`` runs it on its own (``juggling_sim --cycles 3``); the demo
runs it with ``motion-model demo --lockstep``.
"""

from __future__ import annotations

import argparse
import inspect
import pathlib
import sys
import time
from typing import Any, Callable, Dict, List, Mapping, Sequence

from motion_model.core import TaskModel
from motion_model.core.segmentation import TaskSpec
from motion_model.demo import loop_config
from motion_model.demo.domain_ids import DomainIdError
from motion_model.demo.metrics import cycle_metrics, min_toss_speed, summarize
from motion_model.demo.monitor import Recorder
from motion_model.demo.report_text import summary_line
from motion_model.demo.run_log import save_log
from motion_model.nodes.arm_sim import ArmSimNode
from motion_model.nodes.juggling_world import JugglingWorldNode
from motion_model.nodes.reaching_world import ReachingWorldNode
from motion_model.nodes.trajectory_server import TrajectoryServerNode
import rclpy
from rclpy.clock import ROSClock
from rclpy.event_handler import EventHandler
from rclpy.executors import ShutdownException, SingleThreadedExecutor, TimeoutException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock

__all__ = ['LockstepLoop', 'LockstepError', 'node_parameters', 'main']

#: Simulated time at which the run starts [ns] (a round second, not 0: 0 reads as "unset").
START_NS = 1_000 * 10 ** 9
#: The executor's pass over what the loop's timers and subscriptions are not (services, actions)
#: runs at most this often [simulated ns] (see :meth:`LockstepLoop.drain`).
EXECUTOR_PERIOD_NS = 50 * 10 ** 6
#: The loop's nodes, in the order they are built (the world first: the task's, of WORLDS).
NODES = ('juggling_world', 'arm_sim', 'trajectory_server')
#: The world nodes a task can have.
WORLDS = ('juggling_world', 'reaching_world')


class LockstepError(Exception):
    """The lockstep loop cannot go on (nothing left to run, a node failed); says why."""


def node_parameters(name: str, config_dir: pathlib.Path,
                    overrides: Mapping[str, Any] | None = None) -> List[Any]:
    """Return node `name`'s parameters: its config YAML, then `overrides`, sim time on.

    Parameters
    ----------
    name : str
        Node name; its file is ``config_dir / f'{name}.yaml'`` (``/name: ros__parameters:``).
    config_dir : pathlib.Path
        The package's config directory.
    overrides : mapping, optional
        Parameter values that replace the file's.

    Returns
    -------
    list of rclpy.parameter.Parameter
        For ``Node(parameter_overrides=...)``.
    """
    values = loop_config.yaml_parameters(name, config_dir)
    values.update(overrides or {})
    values['use_sim_time'] = True
    return [Parameter(key, value=value) for key, value in values.items()]


def _drop_qos_event_handlers(node: Node) -> List[EventHandler]:
    """Take the QoS event handlers of `node`'s publishers and subscriptions off its executor.

    rclpy gives every publisher and subscription handlers that warn of an incompatible QoS (or
    type); each is one more waitable in every wait set the executor builds, 74 of them in the
    loop's wait set, and a third of its cost.  In one process the loop's QoS are known to match.
    Returns them: ``destroy_node()`` wants them back.
    """
    handlers = [w for w in node.waitables if isinstance(w, EventHandler)]
    for handler in handlers:
        node.remove_waitable(handler)
    return handlers


class _Direct:
    """The loop's timers and subscriptions, run from their handles without a wait set.

    Those whose callbacks take no argument (a timer) or the message alone (a subscription),
    as every one of the loop's nodes has; any other (a timer that wants its TimerInfo) is left
    to the executor.  Taken from the nodes once, when the loop is built: the nodes make no
    timers or subscriptions later.

    A round takes from the subscriptions that may hold a message, not from all of them: an
    empty take costs 4 us, and all but a few of the loop's 600 000 takes a run were empty, a
    sixth of its time.  In one process a message reaches its subscribers' queues within
    ``publish()``, so every publisher of the nodes (those made later too: a lifecycle node
    makes its own at configure; :meth:`sweep` finds those) marks the subscriptions of its topic
    when it publishes; a take that finds nothing unmarks one.  What no watched publisher sends
    (a latched message a subscription gets once its endpoints match, a new publisher's) is
    taken after :meth:`sweep`, which marks them all.  The order in which the callbacks run is
    the same either way.
    """

    def __init__(self, nodes: Sequence[Node]) -> None:
        self._nodes = list(nodes)
        self._timers: List[Any] = []
        self._subscriptions: List[Any] = []
        for node in nodes:
            self._timers += [t for t in node.timers
                             if t.callback is not None and _arguments(t.callback) == 0]
            self._subscriptions += [s for s in node.subscriptions
                                    if _arguments(s.callback) == 1]
        self._marked = [True] * len(self._subscriptions)
        self._by_topic: Dict[str, List[int]] = {}
        for i, subscription in enumerate(self._subscriptions):
            self._by_topic.setdefault(subscription.topic_name, []).append(i)
        self._publishers: Dict[int, Any] = {}
        self._publisher_count = 0
        self._watch_publishers()

    def _watch_publishers(self) -> None:
        """Make every publisher of the nodes not yet watched mark its topic's subscriptions."""
        publishers = [p for node in self._nodes for p in node.publishers]
        if len(publishers) == self._publisher_count:
            return
        self._publisher_count = len(publishers)
        for publisher in publishers:
            if id(publisher) in self._publishers:
                continue
            self._publishers[id(publisher)] = publisher
            marks = self._by_topic.get(publisher.topic_name, [])
            publish = publisher.publish

            def marking(message: Any, publish: Any = publish, marks: List[int] = marks) -> None:
                publish(message)
                for i in marks:
                    self._marked[i] = True
            # An attribute of the instance, in front of the class's method.
            setattr(publisher, 'publish', marking)

    def sweep(self) -> None:
        """Mark every subscription (the next round takes from each); watch new publishers.

        Not every round: until a sweep, what a publisher made meanwhile sends is taken by it.
        """
        self._watch_publishers()
        self._marked = [True] * len(self._subscriptions)

    def run_round(self) -> int:
        """Run every due timer, then one message of every marked subscription; return how many."""
        ran = 0
        for timer in self._timers:
            handle = timer.handle
            if handle.is_timer_ready():
                handle.call_timer()
                ran += 1
                _settle(timer.callback(), timer)
        marked = self._marked
        for i, subscription in enumerate(self._subscriptions):
            if not marked[i]:
                continue
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
            if taken is None:
                marked[i] = False
                continue
            ran += 1
            _settle(subscription.callback(taken[0]), subscription)
        return ran


def _ros_clock(node: Node) -> ROSClock:
    """Return the node's clock, whose ROS time the loop overrides."""
    clock = node.get_clock()
    assert isinstance(clock, ROSClock)      # a Node's clock is always one (rclpy's Node)
    return clock


def _arguments(callback: Callable[..., Any]) -> int:
    """Return how many parameters `callback` takes (-1 when it takes any number)."""
    parameters = inspect.signature(callback).parameters.values()
    if any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in parameters):
        return -1
    return len(parameters)


def _settle(result: Any, entity: Any) -> None:
    """Refuse a coroutine callback: the loop's are plain functions, and this runs none."""
    if inspect.iscoroutine(result):
        result.close()
        raise LockstepError(f'{entity.callback!r} is a coroutine: not run in lockstep')


class LockstepLoop:
    """The three nodes and a monitor node on one executor, advanced by a simulated clock.

    Parameters
    ----------
    config_dir : pathlib.Path
        Where the nodes' YAML files are.
    overrides : mapping of str to mapping
        Per node name, parameter values replacing its file's.
    domain : int
        ROS_DOMAIN_ID of the process's context (DDS still matches the endpoints).
    mode : {'trajectory', 'stream'}
        What the monitor records the desired path from (the server's ``output_mode``; the
        overrides set the nodes' modes).
    world : {'juggling_world', 'reaching_world'}
        The task's world node.
    """

    def __init__(self, config_dir: pathlib.Path, overrides: Mapping[str, Mapping[str, Any]],
                 domain: int, mode: str = 'trajectory', world: str = 'juggling_world') -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.now_ns = START_NS
        self._executor_due_ns = START_NS
        classes: Dict[str, Callable[..., Any]] = {
            'juggling_world': JugglingWorldNode, 'reaching_world': ReachingWorldNode,
            'arm_sim': ArmSimNode, 'trajectory_server': TrajectoryServerNode}
        if world not in WORLDS:
            raise LockstepError(f'world: expected one of {", ".join(WORLDS)}, got {world!r}')
        self.nodes: List[Any] = []
        self._dropped: List[Any] = []
        try:
            self._clock_node = rclpy.create_node(
                'lockstep_clock', context=self.context, start_parameter_services=False,
                parameter_overrides=[Parameter('use_sim_time', value=False)])
            self._clock_pub = self._clock_node.create_publisher(Clock, '/clock', 10)
            self._clock_msg = Clock()
            self._monitor_node = rclpy.create_node(
                'juggling_demo_monitor', context=self.context, start_parameter_services=False,
                parameter_overrides=[Parameter('use_sim_time', value=True)])
            self.nodes.append(self._monitor_node)
            self.recorder = Recorder(self._monitor_node, mode,
                                     needs_ball=world == 'juggling_world')
            self._clocks = [_ros_clock(self._monitor_node)]
            for name in (world, *NODES[1:]):
                # No parameter services: nobody outside sets them, and each of their six
                # services would be one more entity in every wait set of the drain.
                node = classes[name](context=self.context, start_parameter_services=False,
                                     parameter_overrides=node_parameters(
                                         name, config_dir, overrides.get(name)))
                self.nodes.append(node)
                self._clocks.append(_ros_clock(node))
            for node in self.nodes:
                self._dropped.append((node, _drop_qos_event_handlers(node)))
            for node in (self._clock_node, *self.nodes):
                self.executor.add_node(node)
            # In the order they were built: the executor keeps its nodes in a set, and its order
            # (of object ids) would change the order of the callbacks from one run to the next.
            self._ordered = [self._clock_node, *self.nodes]
            self._direct = _Direct(self._ordered)
            # The nodes make no timers later (see _Direct).
            self._timer_handles = [t.handle for node in self.nodes for t in node.timers]
            self.world = self.nodes[1]
        except BaseException:
            self.close()
            raise
        # Once on /clock (a late subscriber of the time sees it), from then on set directly.
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(self.now_ns, 10 ** 9)
        self._clock_pub.publish(self._clock_msg)
        self._set_clocks()
        self.drain()

    def _set_clocks(self) -> None:
        """Set every node's clock to the simulated time.

        What each node's time source does with a /clock message, without the message: on the
        executor, each of the five nodes' /clock callbacks at every step cost as much as the
        loop's own callbacks.
        """
        now = Time(nanoseconds=self.now_ns)
        for clock in self._clocks:
            clock.set_ros_time_override(now)

    def drain(self) -> int:
        """Run every ready callback until none is; return how many ran.

        In rounds: each round runs every due timer and takes one message of every subscription
        that has one, node by node in the executor's order, straight from their handles
        (:class:`_Direct`: those a publish marked); once a round finds nothing, one takes from
        every subscription, and if that finds nothing too, the executor runs whatever else is
        ready (services, actions, the entities :class:`_Direct` leaves to it) until nothing
        is, and a round follows if it ran anything.  rclpy's executor rebuilds its wait set
        in Python for every callback, three quarters of the loop's time before.  Its pass
        runs at most every ``EXECUTOR_PERIOD_NS`` of simulated time (a goal, its feedback and
        its result a few milliseconds later): on a wait set of the five nodes, once a step, it
        cost a quarter of the loop.
        """
        ran = 0
        while True:
            direct = self._direct.run_round()
            ran += direct
            if direct:
                continue
            if self.now_ns < self._executor_due_ns:
                return ran
            # What no publisher of the loop's marked (see _Direct), before the executor's pass.
            self._direct.sweep()
            direct = self._direct.run_round()
            ran += direct
            if direct:
                continue
            waited = 0
            while True:
                try:
                    handler, _, _ = self.executor.wait_for_ready_callbacks(
                        timeout_sec=0, nodes=self._ordered)
                except (TimeoutException, ShutdownException):
                    break
                handler()
                error = handler.exception()
                if error is not None:
                    raise LockstepError(f'a callback raised {error!r}') from error
                waited += 1
            ran += waited
            if not waited:
                self._executor_due_ns = self.now_ns + EXECUTOR_PERIOD_NS
                return ran

    def _next_deadline_ns(self) -> int:
        """Return the time until the next timer of any node is due [ns] (0: one is due)."""
        waits = [handle.time_until_next_call() for handle in self._timer_handles
                 if not handle.is_timer_canceled()]
        waits = [w for w in waits if w is not None]
        if not waits:
            raise LockstepError('no timer left to advance the simulated clock to')
        return max(0, min(waits))

    def step(self) -> None:
        """Advance the clock to the next timer deadline and run everything due."""
        wait = self._next_deadline_ns()
        if wait > 0:
            self.now_ns += wait
            self._set_clocks()
        self.drain()

    @property
    def now(self) -> float:
        """Return the simulated time [s]."""
        return self.now_ns * 1e-9

    def run_until(self, done: Callable[[], bool], timeout_s: float) -> None:
        """Step until `done()` holds; raise :class:`LockstepError` after `timeout_s` [sim s]."""
        end = self.now_ns + int(timeout_s * 1e9)
        while not done():
            if self.now_ns > end:
                raise LockstepError(f'nothing happened within {timeout_s:g} simulated seconds')
            self.step()

    def execute(self, cycles: int, timeout_s: float = 60.0) -> Any:
        """Run `cycles` juggling cycles through ``~/execute_task``; return the action's result."""
        recorder = self.recorder
        # Connected: the server's action and every subscription of the loop matched.
        self.run_until(recorder.ready, 10.0)
        sent = recorder.action.send_goal_async(recorder.goal_type(phase='', cycles=cycles))
        self.run_until(sent.done, 5.0)
        handle = sent.result()
        if handle is None or not handle.accepted:
            raise LockstepError('trajectory_server rejected the execute_task goal')
        result = handle.get_result_async()
        self.run_until(result.done, timeout_s * cycles)
        wrapped = result.result()
        if wrapped is None:
            raise LockstepError('trajectory_server sent no result for the execute_task goal')
        # The last samples of the run's final instant.
        self.drain()
        return wrapped.result

    def close(self) -> None:
        """Destroy the nodes and shut the context down."""
        self.executor.shutdown()
        for node, handlers in self._dropped:
            for handler in handlers:
                node.add_waitable(handler)
        for node in list(self.nodes) + [getattr(self, '_clock_node', None)]:
            if node is not None:
                node.destroy_node()
        self.context.try_shutdown()


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Return the options of ``juggling_sim``."""
    parser = argparse.ArgumentParser(
        prog='juggling_sim', description='Run the simulated juggling loop in lockstep (one '
        'process, simulated time) with a trained model and print the summary.')
    parser.add_argument('--model', required=True, help='task model file (motion-model train)')
    parser.add_argument('--cycles', type=int, default=3, help='juggling cycles')
    parser.add_argument('--seed', type=int, default=0, help="the server's seed")
    parser.add_argument('--mode', choices=('trajectory', 'stream'), default='trajectory',
                        help='whole-phase trajectories or the setpoint stream')
    parser.add_argument('--task', default=None,
                        help="the model's task file (default: the package's juggling task)")
    parser.add_argument('--robot', default='planar',
                        help='the arm: a name of config/robots/ or a robot definition YAML')
    parser.add_argument('--log', default=None, help='write the run log (JSON) here')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script ``juggling_sim``: a lockstep run with a model; print its summary."""
    args = parse_args(sys.argv[1:] if argv is None else argv)
    overrides = loop_config.loop_overrides(pathlib.Path(args.model), args.seed, args.task,
                                           args.robot)
    overrides['trajectory_server']['output_mode'] = args.mode
    overrides['arm_sim']['input_mode'] = args.mode
    started = time.monotonic()
    try:
        domain = loop_config.run_domain_id()
    except DomainIdError as error:
        print(f'juggling_sim: FAILED: {error}', file=sys.stderr)
        return 1
    loop = LockstepLoop(loop_config.config_dir(), overrides, domain, args.mode)
    try:
        result = loop.execute(args.cycles)
        log = loop.recorder.log()
    except LockstepError as error:
        print(f'juggling_sim: FAILED: {error}', file=sys.stderr)
        return 1
    finally:
        loop.close()
    wall = time.monotonic() - started
    first = next(iter(loop_phase_order(args.model)))
    metrics = cycle_metrics(log, first, {}, min_toss_speed(TaskSpec.load(
        args.task or loop_config.default_task())))
    summary = summarize(log, metrics, args.cycles, replans=int(result.replans))
    if args.log:
        save_log(args.log, log)
    simulated = log.ee.times[-1] - log.ee.times[0] if log.ee.times.size else 0.0
    print(f'lockstep: {simulated:.1f} simulated s in {wall:.1f} wall s '
          f'({simulated / wall:.2f} x real time)')
    print(summary_line(summary))
    return 0 if result.success else 1


def loop_phase_order(model_file: str) -> Sequence[str]:
    """Return the phase names of a model file, in task order."""
    return [str(name) for name in TaskModel.load(model_file).phases]


if __name__ == '__main__':
    sys.exit(main())
