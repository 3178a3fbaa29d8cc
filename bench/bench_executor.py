"""rclpy's floor: what a process that takes the server's streams and ticks spends doing nothing.

The trajectory_server takes three streams from the arm at its 250 Hz (``ee_pose``,
``joint_states``, ``tracking_error``, serialized: ``raw=True``) and ticks at 200 Hz. Before
its own work, rclpy and DDS cost something per message and per tick; this group measures that
floor, so a CPU target for the server (issue 17: at most 15 % of a core in ``make demo``) can
be set against it.

- A publisher process (this file, ``publisher``) sends the three streams at 250 Hz as
  ``arm_sim`` publishes them (its ``_publish``: a PoseStamped, a JointState of the planar
  arm's two joints, a Vector3Stamped, reliable) for the whole run.
- A subscriber process (this file, ``subscriber``) spins in ``run_node`` as every node does
  (spin_once in a loop) with: nothing; the 200 Hz timer alone; ``ee_pose``; the three streams;
  the three streams and the 200 Hz timer (the server's floor). Subscriptions as the server's:
  raw, its QoS; every callback only counts. Its CPU time (``time.process_time()``, every thread)
  over a fixed wall window after a settle period, as a share of a core.
- Each case on the EventsExecutor and on the SingleThreadedExecutor (``MOTION_MODEL_EXECUTOR``,
  as the nodes pick it), one right after the other, the order swapped every repeat; medians of
  the repeats, and of the events / single ratios of each pair (both saw the same load).
- Per message and per tick [us]: the difference to the idle case over the messages (ticks)
  per second, per repeat, median; and per further message of a burst (the three streams less
  the one, over the two streams' messages): the arm sends its three messages together, so the
  first of a burst pays for the wake-up and the others for little more than their callback.

Every process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on a ROS_DOMAIN_ID claimed
with :func:`motion_model.demo.domain_ids.claim_domain_id`. The run raises if a subscriber
received under 90 % of the messages sent in its window, or ticked under 90 % of 200 Hz: the
figure would not be the cost of the rate it names.
"""

import argparse
import json
import os
import pathlib
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, NamedTuple

from benchlib import Row

GROUP = 'executor'
STREAM_HZ = 250.0          # arm_sim's rate_hz
TICK_HZ = 200.0            # the trajectory_server's rate_hz
SETTLE_S = 2.0             # after the first message of every stream (or the start)
WINDOW_S = 8.0
REPEATS = 3
MIN_SHARE = 0.9            # of the messages sent (ticks due) a figure needs
EXECUTORS = ('events', 'single')
STREAMS = ('ee_pose', 'joint_states', 'tracking_error')
# A PID not ours that outlives the run would hold a core; the subscriber's own limit.
SUBSCRIBER_TIMEOUT_S = 60.0
HERE = pathlib.Path(__file__).resolve()


class Case(NamedTuple):
    """One subscriber configuration: the streams it takes and whether it ticks."""

    label: str
    streams: tuple[str, ...]
    timer: bool


CASES = (
    Case('nothing (spin_once loop)', (), False),
    Case('200 Hz timer', (), True),
    Case('1 stream at 250 Hz (ee_pose)', STREAMS[:1], False),
    Case('3 streams at 250 Hz', STREAMS, False),
    Case("3 streams + 200 Hz timer (the server's floor)", STREAMS, True),
)


# ------------------------------------------------------------------------------ the processes
def _publisher(times_file: str) -> None:
    """Publish the arm's three streams at 250 Hz until SIGINT; save the tick times.

    The monotonic time of every tick (one message on each stream) goes to ``times_file``
    (``.npy``), so the bench counts what was sent in a subscriber's window.
    """
    from geometry_msgs.msg import PoseStamped, Vector3Stamped
    from motion_model.nodes._common import RELIABLE
    from motion_model.nodes._spin import run_node
    import numpy as np
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    ticks: list[float] = []

    class ArmStreams(Node):
        def __init__(self) -> None:
            super().__init__('bench_executor_arm')
            self._joints = self.create_publisher(JointState, 'joint_states', RELIABLE)
            self._pose = self.create_publisher(PoseStamped, 'ee_pose', RELIABLE)
            self._error = self.create_publisher(Vector3Stamped, 'tracking_error', RELIABLE)
            self._joint_msg = JointState(name=['shoulder', 'elbow'])
            self._pose_msg = PoseStamped()
            self._pose_msg.header.frame_id = 'world'
            self._error_msg = Vector3Stamped()
            self._error_msg.header.frame_id = 'world'
            self.create_timer(1.0 / STREAM_HZ, self._tick)

        def _tick(self) -> None:
            # Moving numbers, as an arm's: arm_sim fills the messages the same way.
            t = time.monotonic()
            stamp = self.get_clock().now().to_msg()
            s, c = float(np.sin(t)), float(np.cos(t))
            joints = self._joint_msg
            joints.header.stamp = stamp
            joints.position = [s, c]
            joints.velocity = [c, -s]
            joints.effort = [0.1 * s, 0.1 * c]
            self._joints.publish(joints)
            pose = self._pose_msg
            pose.header.stamp = stamp
            p = pose.pose.position
            p.x, p.y, p.z = 0.4 + 0.1 * s, 0.0, 0.3 + 0.1 * c
            q = pose.pose.orientation
            q.x, q.y, q.z, q.w = 0.0, s, 0.0, c
            self._pose.publish(pose)
            error = self._error_msg
            error.header.stamp = stamp
            v = error.vector
            v.x, v.y, v.z = 1e-3 * s, 0.0, 1e-3 * c
            self._error.publish(error)
            ticks.append(t)

    try:
        run_node(ArmStreams)
    finally:
        np.save(times_file, np.array(ticks))


def _subscriber(streams: list[str], timer: bool, settle_s: float, window_s: float) -> None:
    """Spin as the nodes do with `streams` and `timer`; print the window's figures as JSON.

    A thread waits for a message on every stream, then ``settle_s``, reads the CPU time and
    the counts, sleeps ``window_s``, reads them again, prints one line ``RESULT {...}`` and
    ends the node with SIGINT, as a launch would.
    """
    from geometry_msgs.msg import PoseStamped, Vector3Stamped
    from motion_model.nodes._common import STREAM_IN
    from motion_model.nodes._spin import default_executor, run_node
    from motion_model.nodes.trajectory_server import _JOINT_STATES_IN
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    types = {'ee_pose': (PoseStamped, STREAM_IN), 'joint_states': (JointState, _JOINT_STATES_IN),
             'tracking_error': (Vector3Stamped, STREAM_IN)}
    counts = dict.fromkeys(streams, 0)
    tick_count = [0]
    executor_name: list[str] = []

    class Floor(Node):
        def __init__(self) -> None:
            super().__init__('bench_executor_floor')
            for topic in streams:
                msg_type, qos = types[topic]
                self.create_subscription(msg_type, topic, self._counter(topic), qos, raw=True)
            if timer:
                self.create_timer(1.0 / TICK_HZ, self._on_tick)
            threading.Thread(target=measure, daemon=True).start()

        @staticmethod
        def _counter(topic: str) -> Any:
            def count(_data: bytes) -> None:
                counts[topic] += 1
            return count

        @staticmethod
        def _on_tick() -> None:
            tick_count[0] += 1

    def measure() -> None:
        end = time.monotonic() + 30.0
        while not all(counts.values()) and time.monotonic() < end:
            time.sleep(0.05)
        if not all(counts.values()):
            print('RESULT ' + json.dumps({'error': 'no message on ' + ', '.join(
                t for t, n in counts.items() if not n) + ' within 30 s'}), flush=True)
        else:
            time.sleep(settle_s)
            received0, ticks0 = dict(counts), tick_count[0]
            t0, cpu0 = time.monotonic(), time.process_time()
            time.sleep(window_s)
            t1, cpu1 = time.monotonic(), time.process_time()
            print('RESULT ' + json.dumps({
                'executor': executor_name[0] if executor_name else '',
                't0': t0, 't1': t1, 'cpu': cpu1 - cpu0,
                'received': {t: counts[t] - received0[t] for t in streams},
                'ticks': tick_count[0] - ticks0}), flush=True)
        os.kill(os.getpid(), signal.SIGINT)

    def executor() -> Any:
        spinner = default_executor()
        executor_name.append(type(spinner).__name__)
        return spinner

    run_node(Floor, executor=executor)


# ---------------------------------------------------------------------------------- the bench
def _environment(domain: int, executor: str | None = None) -> dict[str, str]:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    if executor is not None:
        env['MOTION_MODEL_EXECUTOR'] = executor
    return env


def _stop(proc: subprocess.Popen[Any]) -> None:
    """End `proc` (its own process group): SIGINT, then SIGKILL after 10 s."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10.0)
        except ProcessLookupError:
            pass


def _measure(case: Case, executor: str, domain: int) -> dict[str, Any]:
    """Run one subscriber; return its RESULT (the window's CPU time, counts, bounds)."""
    command = [sys.executable, str(HERE), 'subscriber', '--streams', *case.streams,
               '--settle', str(SETTLE_S), '--window', str(WINDOW_S)]
    if case.timer:
        command.append('--timer')
    proc = subprocess.Popen(command, env=_environment(domain, executor), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=SUBSCRIBER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise RuntimeError(f'{executor}, {case.label}: the subscriber did not finish within '
                           f'{SUBSCRIBER_TIMEOUT_S:g} s') from None
    finally:
        _stop(proc)
    lines = [line for line in out.splitlines() if line.startswith('RESULT ')]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f'{executor}, {case.label}: the subscriber exited with '
                           f'{proc.returncode} and no result:\n{err[-2000:]}')
    result: dict[str, Any] = json.loads(lines[-1][len('RESULT '):])
    if 'error' in result:
        raise RuntimeError(f'{executor}, {case.label}: {result["error"]}')
    want = {'events': 'EventsExecutor', 'single': 'SingleThreadedExecutor'}[executor]
    if result['executor'] != want:
        raise RuntimeError(f'{executor}, {case.label}: the subscriber spun on the '
                           f'{result["executor"]}, not the {want}')
    return result


def _check(case: Case, executor: str, result: dict[str, Any], ticks: Any) -> None:
    """Raise unless the subscriber got 90 % of what was sent and of the ticks due."""
    import numpy as np
    wall = result['t1'] - result['t0']
    sent = int(np.count_nonzero((ticks >= result['t0']) & (ticks < result['t1'])))
    for topic, received in result['received'].items():
        if received < MIN_SHARE * sent:
            raise RuntimeError(f'{executor}, {case.label}: {topic}: received {received} of the '
                               f'{sent} messages sent in the {wall:.1f} s window (under '
                               f'{MIN_SHARE:.0%}, load average {os.getloadavg()[0]:.1f}): '
                               f'the CPU figure would not be that of {STREAM_HZ:g} Hz')
    if case.timer and result['ticks'] < MIN_SHARE * TICK_HZ * wall:
        raise RuntimeError(f'{executor}, {case.label}: {result["ticks"]} ticks in the '
                           f'{wall:.1f} s window, under {MIN_SHARE:.0%} of {TICK_HZ:g} Hz '
                           f'(load average {os.getloadavg()[0]:.1f})')


def _share(result: dict[str, Any]) -> float:
    """Return the subscriber's CPU over its window as a share of one core [%]."""
    return 100.0 * result['cpu'] / (result['t1'] - result['t0'])


def _rate(result: dict[str, Any]) -> float:
    """Return the messages per second the subscriber took, all its streams together [1/s]."""
    return sum(result['received'].values()) / (result['t1'] - result['t0'])


def _tick_rate(result: dict[str, Any]) -> float:
    return result['ticks'] / (result['t1'] - result['t0'])


def run() -> list[Row]:
    """Run every case on both executors, alternately, REPEATS times (about 6 minutes)."""
    import numpy as np
    from motion_model.demo.domain_ids import claim_domain_id
    from motion_model.testing.records import cpu_model

    load0 = os.getloadavg()[0]
    # results[case][executor]: one result a repeat.
    results: dict[str, dict[str, list[dict[str, Any]]]] = {
        case.label: {name: [] for name in EXECUTORS} for case in CASES}
    with claim_domain_id() as lease, tempfile.TemporaryDirectory(prefix='bench_executor_') \
            as tmp:
        times_file = pathlib.Path(tmp) / 'ticks.npy'
        publisher = subprocess.Popen(
            [sys.executable, str(HERE), 'publisher', '--times', str(times_file)],
            env=_environment(lease.domain), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            start_new_session=True)
        try:
            for repeat in range(REPEATS):
                order = EXECUTORS if repeat % 2 == 0 else EXECUTORS[::-1]
                for case in CASES:
                    for name in order:
                        if publisher.poll() is not None:
                            raise RuntimeError(f'the publisher exited with '
                                               f'{publisher.returncode}')
                        results[case.label][name].append(_measure(case, name, lease.domain))
        finally:
            _stop(publisher)
        if publisher.returncode != 0 or not times_file.exists():
            stderr = publisher.stderr.read() if publisher.stderr else ''
            raise RuntimeError(f'the publisher exited with {publisher.returncode}:\n'
                               f'{stderr[-2000:]}')
        ticks = np.load(times_file, allow_pickle=False)
    load = f'{load0:.1f}-{os.getloadavg()[0]:.1f}'
    for case in CASES:
        for name in EXECUTORS:
            for result in results[case.label][name]:
                _check(case, name, result, ticks)
    span = ticks[-1] - ticks[0]
    publisher_hz = (len(ticks) - 1) / span if span > 0 else 0.0

    def shares(label: str, name: str) -> list[float]:
        return [_share(r) for r in results[label][name]]

    rows: list[Row] = []
    idle, timer, one, three, floor = (case.label for case in CASES)
    derived: dict[str, dict[str, float]] = {}
    for name in EXECUTORS:
        for case in CASES:
            ratio = statistics.median(
                a / b for a, b in zip(shares(case.label, 'events'), shares(case.label, 'single')))
            note = (f'{ratio:.2f} x single (same run, median of {REPEATS} pairs)'
                    if name == 'events' else '')
            if case.label == floor:
                note = '; '.join(filter(None, (note, f'{cpu_model()}, load average {load}; '
                                               "issue 17's target for the whole server: 15 %")))
            rows.append(Row(GROUP, f'{name}: {case.label}',
                            statistics.median(shares(case.label, name)), '% of a core', None,
                            note))
        # Per repeat: the difference to the idle subscriber of the same repeat, over what it
        # took per second.
        per_message = [1e4 * (_share(m) - _share(i)) / _rate(m)
                       for m, i in zip(results[three][name], results[idle][name])]
        per_message_one = [1e4 * (_share(m) - _share(i)) / _rate(m)
                           for m, i in zip(results[one][name], results[idle][name])]
        # The streams arrive together (one tick of the arm sends all three): what a message
        # costs beyond the first of its burst, which pays for the wake-up.
        per_further = [1e4 * (_share(m) - _share(o)) / (_rate(m) - _rate(o))
                       for m, o in zip(results[three][name], results[one][name])]
        per_tick = [1e4 * (_share(t) - _share(i)) / _tick_rate(t)
                    for t, i in zip(results[timer][name], results[idle][name])]
        derived[name] = {'message': statistics.median(per_message),
                         'tick': statistics.median(per_tick)}
        rows.append(Row(GROUP, f'{name}: CPU per message (3 streams - nothing)',
                        derived[name]['message'], 'us', None,
                        f'from 1 stream: {statistics.median(per_message_one):.3g} us'))
        rows.append(Row(GROUP, f'{name}: CPU per further message of a burst '
                        '(3 streams - 1 stream)', statistics.median(per_further), 'us', None))
        rows.append(Row(GROUP, f'{name}: CPU per tick (200 Hz timer - nothing)',
                        derived[name]['tick'], 'us', None))
    for what, key in (('message', 'message'), ('tick', 'tick')):
        rows.append(Row(GROUP, f'events / single: CPU per {what}',
                        derived['events'][key] / derived['single'][key], 'x', None,
                        'medians of the same run'))
    rows.append(Row(GROUP, "events / single: the server's floor",
                    statistics.median(a / b for a, b in zip(shares(floor, 'events'),
                                                            shares(floor, 'single'))),
                    'x', None, f'median of {REPEATS} pairs measured one after the other; '
                    f'the publisher at {publisher_hz:.1f} Hz'))
    return rows


def main(argv: list[str] | None = None) -> None:
    """Run a role (publisher, subscriber) or, without one, the whole group and print it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    roles = parser.add_subparsers(dest='role')
    pub = roles.add_parser('publisher', help='send the three streams at 250 Hz until SIGINT')
    pub.add_argument('--times', required=True, help='.npy file for the tick times')
    sub = roles.add_parser('subscriber', help='take streams and tick; print the CPU figures')
    sub.add_argument('--streams', nargs='*', default=[], choices=STREAMS)
    sub.add_argument('--timer', action='store_true', help=f'a {TICK_HZ:g} Hz timer too')
    sub.add_argument('--settle', type=float, default=SETTLE_S)
    sub.add_argument('--window', type=float, default=WINDOW_S)
    args = parser.parse_args(argv)
    if args.role == 'publisher':
        _publisher(args.times)
    elif args.role == 'subscriber':
        _subscriber(args.streams, args.timer, args.settle, args.window)
    else:
        for row in run():
            print(row)


if __name__ == '__main__':
    main()
