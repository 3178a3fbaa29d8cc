"""`motion-model soak` (`make soak`): the simulated loop for a long while, with faults injected.

Runs the loop `motion-model demo` runs (juggling_world, arm_sim and trajectory_server as
separate processes, with the package's config YAML) next to the recording set-up of
record_demonstrations.launch.py (polhemus_driver on a simulated tracker, polhemus_sim, and
phase_segmenter; in the namespace ``/recording``, so that their ``phase`` and ``events`` stay
apart from the loop's). It keeps an ``~/execute_task`` goal running (a few cycles each; when one
ends, for whatever reason, the next is sent) and injects, at seeded random times:

``target_within_reach`` / ``target_beyond_reach``
    a point published on ``target`` near the juggling workspace, or beyond the arm's reach.
``tracking_error_burst``
    0.1-0.5 s of ``tracking_error`` messages above the server's replanning threshold.
``ee_pose_silence``
    arm_sim stopped (SIGSTOP) for 0.05-2 s, then continued: ``ee_pose`` and ``joint_states``
    go silent and the arm's simulation falls behind, as a stalled controller does.
``model_reload_good`` / ``model_reload_corrupt``
    ``~/load_model`` in the middle of a phase, with the model file, or with a truncated, a
    garbage or a phase-less copy of it, which must be refused while the run goes on.
``arm_restart``
    arm_sim killed (SIGKILL) and started again.
``tracker_replug``
    the simulated tracker unplugged for 0.2-2 s (its control socket's ``hangup``) while the
    driver streams and the segmenter watches.
``goal_cancel`` / ``goal_preempt``
    the running goal cancelled, or a second goal sent while it runs.

Every kind comes at least once (the first round is a shuffle of all of them), none in the
last `tail` of the run, which is left for the loop to show that it resumed. The report (a
table on stdout and a JSON file) has the crashes, the tracebacks in the nodes' logs, the
resident memory of each node after the warm-up and at the end, the joint trajectories sent
beyond the URDF's limits, the cycles and catches, and per fault kind the time from the fault's
end to the next catch and the next cycle (for the tracker, to its next pose). The exit code
is 1 when a target is missed (see :data:`TARGETS`), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import pathlib
import re
import signal
import statistics
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

from motion_model.demo import loop_config
from motion_model.demo import run as demo
from motion_model.demo.domain_ids import claim_domain_id, DomainIdError
from motion_model.demo.processes import executable, NodeProcess
import numpy as np

__all__ = ['FAULT_KINDS', 'TARGETS', 'Fault', 'SoakError', 'schedule', 'fault_summary',
           'rss_growth', 'targets', 'beyond_limits', 'hand_beyond_limits',
           'interpolated_peaks', 'main',
           'register_cli']

FAULT_KINDS = ('target_within_reach', 'target_beyond_reach', 'tracking_error_burst',
               'ee_pose_silence', 'model_reload_good', 'model_reload_corrupt', 'arm_restart',
               'tracker_replug', 'goal_cancel', 'goal_preempt')
#: What a soak must show; any one missed makes the exit code 1.
TARGETS = {
    'crashes': 'no node exited on its own',
    'stalls': 'no 30 s without a phase start or end while a goal ran (STALL_S)',
    'tracebacks': "no traceback in any node's log",
    'rss_growth': 'resident memory of every node grew by less than 10% after the warm-up',
    'beyond_limits': 'no joint trajectory point beyond the URDF limits, no hand plan point '
                     "beyond the server's max_velocity or max_acceleration",
    'faults_injected': 'every fault kind injected at least once',
    'answers': 'every good model loaded, every corrupt one refused',
    'resumed': 'a catch after every fault (and tracker poses after every replug)',
    'clean_exit': 'every node exited with 0 on SIGINT at the end',
}
RSS_GROWTH_LIMIT = 0.10
# Faults are at least this far apart on average [s]: the loop needs a cycle or two to show
# that it recovered.
MIN_SLOT_S = 5.0
# Seconds between two goals (the next is sent this long after one ends).
GOAL_GAP_S = 0.5
# A goal makes this many cycles (drawn per goal).
GOAL_CYCLES = (2, 6)
RSS_PERIOD_S = 30.0
# A goal that runs this long without a phase starting or ending is a stall: cancelled and
# forgotten, so that the rest of the soak goes on [s].
STALL_S = 30.0
# The recording set-up lives here (see the module docstring).
RECORDING_NS = '/recording'
_TRACEBACK = re.compile(r'^Traceback \(most recent call last\):', re.MULTILINE)


class SoakError(Exception):
    """The soak cannot go on; the message says why."""


# -- the ROS-free part: schedule and report -------------------------------------------------
@dataclasses.dataclass
class Fault:
    """One injected fault and what followed it. Times are seconds since the run started."""

    kind: str
    at_s: float                     # when it was scheduled
    started_s: float = math.nan     # when it was injected
    ended_s: float = math.nan       # when the fault was over (the arm continued, restarted...)
    injected: bool = False          # False: it could not be injected (e.g. no goal to cancel)
    expected: bool = True           # the system answered as it must (e.g. corrupt refused)
    detail: str = ''
    resume_catch_s: Optional[float] = None      # fault end -> next catch
    resume_cycle_s: Optional[float] = None      # fault end -> next end of a cycle
    resume_tracker_s: Optional[float] = None    # tracker_replug: plugged in -> next pose


def schedule(rng: np.random.Generator, duration_s: float, warmup_s: float, tail_s: float,
             interval_s: float, kinds: Sequence[str] = FAULT_KINDS) -> List[Fault]:
    """Return the faults of a run: when (seconds since its start) and which kind.

    The window from `warmup_s` to ``duration_s - tail_s`` is cut into equal slots, one fault
    each, at a random time in the middle 60% of its slot (so two faults are at least 40% of
    a slot apart). The slots are `interval_s` long, or shorter to fit every kind once; the
    first ``len(kinds)`` faults are a shuffle of all kinds, the rest drawn at random.

    Raises
    ------
    SoakError
        When the window cannot hold every kind with slots of at least MIN_SLOT_S.
    """
    window = duration_s - tail_s - warmup_s
    if window < MIN_SLOT_S * len(kinds):
        raise SoakError(
            f'{duration_s:g} s with a {warmup_s:g} s warm-up and a {tail_s:g} s tail leave '
            f'{window:g} s for faults; {len(kinds)} kinds need at least '
            f'{MIN_SLOT_S * len(kinds):g} s ({MIN_SLOT_S:g} s each)')
    count = max(len(kinds), int(window // interval_s))
    slot = window / count
    names = list(rng.permutation(list(kinds)))
    names += list(rng.choice(list(kinds), size=count - len(kinds)))
    return [Fault(str(kind), warmup_s + slot * (i + float(rng.uniform(0.2, 0.8))))
            for i, kind in enumerate(names)]


def first_after(times: Sequence[float], t: float) -> Optional[float]:
    """Return the time from `t` to the first of the sorted `times` after it (None: none)."""
    i = int(np.searchsorted(np.asarray(times, dtype=float), t, side='right'))
    return None if i >= len(times) else float(times[i]) - t


def fault_summary(faults: Sequence[Fault]) -> Dict[str, Dict[str, Any]]:
    """Return per kind: how many injected, answered as expected, resumed, and resume times [s].

    Only injected faults count; ``resumed`` counts those followed by a catch (for
    ``tracker_replug`` also by a tracker pose).
    """
    summary: Dict[str, Dict[str, Any]] = {}
    for kind in FAULT_KINDS:
        done = [f for f in faults if f.kind == kind and f.injected]
        entry: Dict[str, Any] = {
            'injected': len(done), 'expected': sum(f.expected for f in done),
            'resumed': sum(_resumed(f) for f in done)}
        for key in ('resume_catch_s', 'resume_cycle_s', 'resume_tracker_s'):
            values = [getattr(f, key) for f in done if getattr(f, key) is not None]
            if values:
                entry[key] = {'median': statistics.median(values), 'max': max(values)}
        summary[kind] = entry
    return summary


def _resumed(fault: Fault) -> bool:
    if fault.kind == 'tracker_replug' and fault.resume_tracker_s is None:
        return False
    return fault.resume_catch_s is not None


def rss_growth(start: Optional[int], end: Optional[int]) -> Optional[float]:
    """Return the relative growth from `start` to `end` (None when either is unknown)."""
    if not start or end is None:
        return None
    return (end - start) / start


def targets(report: Dict[str, Any]) -> Dict[str, Dict[str, Any]]:
    """Return, per entry of :data:`TARGETS`, the value the report shows and whether it is met."""
    summary = report['fault_summary']
    growths = [r['growth'] for r in report['rss'] if r['growth'] is not None]
    missing_rss = [r['node'] for r in report['rss'] if r['growth'] is None]
    unanswered = sum(s['injected'] - s['expected'] for s in summary.values())
    unresumed = sum(s['injected'] - s['resumed'] for s in summary.values())
    not_injected = [k for k, s in summary.items() if s['injected'] == 0]
    unclean = {k: v for k, v in report['exit_codes'].items() if v != 0}
    values: Dict[str, Tuple[Any, bool]] = {
        'crashes': (len(report['crashes']), not report['crashes']),
        'stalls': (len(report['stalls']), not report['stalls']),
        'tracebacks': (sum(report['tracebacks'].values()),
                       not any(report['tracebacks'].values())),
        'rss_growth': (max(growths) if growths else None,
                       bool(growths) and max(growths) < RSS_GROWTH_LIMIT and not missing_rss),
        'beyond_limits': (report['limits']['points_beyond'],
                          report['limits']['points_beyond'] == 0
                          and report['limits']['messages'] > 0),
        'faults_injected': (not_injected or 'all', not not_injected),
        'answers': (unanswered, unanswered == 0),
        'resumed': (unresumed, unresumed == 0 and report['catches'] > 0),
        'clean_exit': (unclean or 'all 0', not unclean),
    }
    return {name: {'value': value, 'met': met, 'target': TARGETS[name]}
            for name, (value, met) in values.items()}


def beyond_limits(msg: Any, kinematics: Any) -> Tuple[int, str]:
    """Return how many points of a JointTrajectory break the chain's limits, and which.

    Parameters
    ----------
    msg : trajectory_msgs.msg.JointTrajectory
        As sent; its joints in any order, velocities and accelerations optional.
    kinematics : motion_model.robot.Kinematics
        The arm's chain: joint names and the URDF's position and velocity limits (and
        acceleration limits where given).

    Returns
    -------
    tuple of (int, str)
        The points beyond a limit (counted per joint and limit broken: see
        :func:`motion_model.robot.check_limits`; every point when the trajectory cannot be
        read against the chain) and a text naming them; ``(0, '')`` when all are within.
    """
    from motion_model import robot

    names = tuple(kinematics.joint_names)
    k = len(msg.points)
    try:
        columns = [list(msg.joint_names).index(name) for name in names]
    except ValueError:
        return k, f'joints {list(msg.joint_names)}, expected {list(names)}'

    def rows(field: str) -> np.ndarray:
        values = np.array([list(getattr(p, field)) or [0.0] * len(msg.joint_names)
                           for p in msg.points], dtype=float).reshape(k, -1)
        return values[:, columns]

    try:
        plan = robot.JointPlan(names, np.array([
            p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points]),
            rows('positions'), rows('velocities'), rows('accelerations'))
        violations = robot.check_limits(plan, kinematics.limits)
    except (robot.RobotError, ValueError, IndexError) as error:
        return k, f'unreadable trajectory: {error}'
    return sum(v.samples for v in violations), '; '.join(str(v) for v in violations)


def hand_beyond_limits(msg: Any, max_velocity: float, max_acceleration: float
                       ) -> Tuple[int, str]:
    """Return how many points of a MultiDOFJointTrajectory break the hand's limits, and which.

    Parameters
    ----------
    msg : trajectory_msgs.msg.MultiDOFJointTrajectory
        The hand's plan as the server sends it on ``cartesian_trajectory``.
    max_velocity, max_acceleration : float
        The server's ``max_velocity`` [m/s] and ``max_acceleration`` [m/s^2], bounds of the
        norms; 0: none.

    Returns
    -------
    tuple of (int, str)
        The points whose speed or acceleration norm is beyond its limit (one count per point
        and limit) and a text with the worst of each; ``(0, '')`` when all are within.
    """
    count, texts = 0, []
    for name, limit, field in (('speed', max_velocity, 'velocities'),
                               ('acceleration', max_acceleration, 'accelerations')):
        if not limit > 0.0:
            continue
        norms = np.array([math.sqrt(v.linear.x ** 2 + v.linear.y ** 2 + v.linear.z ** 2)
                          for p in msg.points for v in getattr(p, field)[:1]])
        over = ~(norms <= limit)
        if np.any(over):
            count += int(np.count_nonzero(over))
            texts.append(f'hand {name} {float(np.nanmax(norms)):.4g} beyond its limit {limit:g} '
                         f'at {int(np.count_nonzero(over))} points')
    return count, '; '.join(texts)


def interpolated_peaks(msg: Any, kinematics: Any, step_s: float = 0.002
                       ) -> Optional[Tuple[float, float]]:
    """Return the peaks of a JointTrajectory as a controller interpolates it between its points.

    The points through :class:`motion_model.robot.JointTrajectoryFollower` (quintic splines
    with velocities and accelerations, as a JointTrajectoryController), from its first point
    (no splice onto an arm's state), sampled every `step_s` seconds.

    Returns
    -------
    tuple of (float, float) or None
        The largest position excursion beyond the limits [rad] (<= 0: within), and the largest
        speed as a fraction of its joint's limit (<= 1: within); None when the trajectory
        cannot be read against the chain.
    """
    from motion_model import robot

    names = tuple(kinematics.joint_names)
    try:
        columns = [list(msg.joint_names).index(name) for name in names]
        times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec
                          for p in msg.points])
        values = {field: np.array([list(getattr(p, field)) for p in msg.points],
                                  dtype=float) for field in
                  ('positions', 'velocities', 'accelerations')}
        for field, rows in values.items():
            values[field] = rows[:, columns] if rows.size else None
        follower = robot.JointTrajectoryFollower(names)
        first = tuple(v[0] for v in values.values() if v is not None)
        follower.set_trajectory(0.0, times - times[0], values['positions'],
                                values['velocities'], values['accelerations'], 0.0, first)
        samples = [follower.sample(t)[:2]
                   for t in np.arange(0.0, float(times[-1] - times[0]) + step_s, step_s)]
    except (robot.RobotError, ValueError, IndexError):
        return None
    limits = kinematics.limits
    q = np.array([s[0] for s in samples])
    qd = np.array([s[1] for s in samples])
    excursion = float(np.max(np.maximum(q - limits.upper, limits.lower - q)))
    return excursion, float(np.max(np.abs(qd) / limits.velocity))


def table_lines(report: Dict[str, Any]) -> List[str]:
    """Return the printed report: the loop, memory, faults and the targets."""
    lines = [f"soak: {report['duration_s'] / 60:.1f} min, seed {report['seed']}: "
             f"{report['cycles']} cycles, {report['catches']} catches, {report['drops']} drops, "
             f"{report['tosses']} tosses; goals {report['goals']['accepted']} accepted, "
             f"{report['goals']['succeeded']} succeeded, {report['goals']['rejected']} "
             f"rejected; crashes {len(report['crashes'])}, stalls {len(report['stalls'])}; "
             'joint trajectories checked '
             f"{report['limits']['messages']} ({report['limits']['points']} points) and hand "
             f"plans {report['limits']['hand_messages']}, points beyond the limits "
             f"{report['limits']['points_beyond']}",
             'interpolated between the points (informational): '
             f"{report['limits']['interpolated_beyond_messages']} trajectories leave the "
             f"limits; peak speed {report['limits']['interpolated_speed_ratio']:.3f} of the "
             f"limit, position {report['limits']['interpolated_excursion_rad']:+.4f} rad "
             'beyond it']
    lines.append(f"{'node':<24}{'RSS start MB':>13}{'RSS end MB':>12}{'growth':>9}"
                 f"{'tracebacks':>12}{'exit':>6}")
    for row in report['rss']:
        growth = '-' if row['growth'] is None else f"{row['growth'] * 100:+.1f}%"
        start = '-' if row['start_bytes'] is None else f"{row['start_bytes'] / 2 ** 20:.1f}"
        end = '-' if row['end_bytes'] is None else f"{row['end_bytes'] / 2 ** 20:.1f}"
        lines.append(f"{row['node']:<24}{start:>13}{end:>12}{growth:>9}"
                     f"{report['tracebacks'].get(row['node'], 0):>12}"
                     f"{str(report['exit_codes'].get(row['node'], '-')):>6}")
    lines.append(f"{'fault':<24}{'injected':>9}{'expected':>9}{'resumed':>8}"
                 f"{'to catch s (median/max)':>26}{'to cycle s':>16}{'tracker s':>14}")

    def times(entry: Dict[str, Any], key: str) -> str:
        value = entry.get(key)
        return '-' if value is None else f"{value['median']:.2f}/{value['max']:.2f}"

    for kind, entry in report['fault_summary'].items():
        lines.append(f"{kind:<24}{entry['injected']:>9}{entry['expected']:>9}"
                     f"{entry['resumed']:>8}{times(entry, 'resume_catch_s'):>26}"
                     f"{times(entry, 'resume_cycle_s'):>16}"
                     f"{times(entry, 'resume_tracker_s'):>14}")
    for name, entry in report['targets'].items():
        lines.append(f"{'met' if entry['met'] else 'MISSED':<7}{name}: {entry['value']} "
                     f"({entry['target']})")
    return lines


# -- the ROS part: the watcher node ---------------------------------------------------------
class Watcher:
    """The soak's node, in a context of its own: what it counts, checks, sends and asks.

    Subscribes ``phase``, ``events``, ``joint_trajectory`` (every point checked against the
    URDF's limits on arrival) and the recording's tracker pose (only its arrival times);
    publishes ``target`` and ``tracking_error``; the client of ``~/execute_task`` and
    ``~/load_model``. It keeps counts and times only: a 30-minute soak must not grow here.
    """

    def __init__(self, domain: int, kinematics: Any, clock: Any, last_phase: str,
                 cycle_reasons: Sequence[str], hand_limits: Tuple[float, float]) -> None:
        import rclpy
        from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
        from motion_model.nodes._common import RELIABLE
        from motion_model.nodes.phase_segmenter import PHASE_QOS
        from motion_model_interfaces.action import ExecuteTask
        from motion_model_interfaces.msg import PhaseEvent, WorldEvent
        from motion_model_interfaces.srv import LoadModel
        from rclpy.action import ActionClient
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

        self.clock = clock      # seconds since the run started
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('soak_watcher', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.kinematics = kinematics
        self.hand_limits = hand_limits
        self.catches: List[float] = []
        self.cycles: List[float] = []
        self.counts = {'toss': 0, 'catch': 0, 'drop': 0}
        self.phase_running = False
        self.last_mark = 0.0
        self.tracker_poses = 0
        self.ee_poses = 0
        self.tracker_waiting: List[Fault] = []
        self.limits: Dict[str, Any] = {
            'messages': 0, 'points': 0, 'points_beyond': 0, 'messages_beyond': 0,
            'hand_messages': 0, 'hand_limits': list(hand_limits),
            'examples': [], 'interpolated_beyond_messages': 0,
            'interpolated_excursion_rad': -math.inf, 'interpolated_speed_ratio': 0.0}
        self._start_kind = PhaseEvent.START
        # A cycle is over when its last phase ends by one of its criteria (not 'stopped').
        self._last_phase = last_phase
        self._cycle_reasons = frozenset(cycle_reasons)
        self.end_reasons: Dict[str, int] = {}
        node = self.node
        node.create_subscription(PhaseEvent, 'phase', self._on_phase, PHASE_QOS)
        node.create_subscription(WorldEvent, 'events', self._on_event, RELIABLE)
        node.create_subscription(JointTrajectory, 'joint_trajectory', self._on_trajectory,
                                 RELIABLE)
        node.create_subscription(MultiDOFJointTrajectory, 'cartesian_trajectory',
                                 self._on_hand_trajectory, RELIABLE)
        node.create_subscription(PoseStamped, f'{RECORDING_NS}/tracker/pose_1',
                                 self._on_tracker_pose, qos_profile_sensor_data, raw=True)
        # Only counted (raw: nothing deserialized): when the arm reports again after a fault.
        node.create_subscription(PoseStamped, 'ee_pose', self._on_ee_pose,
                                 qos_profile_sensor_data, raw=True)
        self.target_pub = node.create_publisher(PointStamped, 'target', RELIABLE)
        self.error_pub = node.create_publisher(Vector3Stamped, 'tracking_error', RELIABLE)
        self.action = ActionClient(node, ExecuteTask, '/trajectory_server/execute_task')
        self.goal_type = ExecuteTask.Goal
        self.load_model = node.create_client(LoadModel, '/trajectory_server/load_model')
        self.load_request = LoadModel.Request

    def spin(self, seconds: float = 0.02) -> None:
        """Handle what arrived, for at most `seconds`."""
        self.executor.spin_once(timeout_sec=seconds)

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def loop_ready(self) -> bool:
        """Tell whether world, arm and server are up and connected."""
        node = self.node
        return (self.action.server_is_ready() and self.load_model.service_is_ready()
                and node.count_subscribers('ee_pose') >= 2            # world, server
                and node.count_publishers('ee_pose') >= 1             # arm
                and node.count_subscribers('joint_trajectory') >= 2   # arm, this node
                and node.count_subscribers('target') >= 1             # server
                and node.count_subscribers('phase') >= 2)             # world, this node

    def _on_phase(self, msg: Any) -> None:
        start = msg.kind == self._start_kind
        self.phase_running = start
        self.last_mark = self.clock()
        if not start and msg.phase == self._last_phase:
            self.end_reasons[msg.reason] = self.end_reasons.get(msg.reason, 0) + 1
            if msg.reason in self._cycle_reasons:
                self.cycles.append(self.clock())

    def _on_event(self, msg: Any) -> None:
        if msg.name in self.counts:
            self.counts[msg.name] += 1
        if msg.name == 'catch':
            self.catches.append(self.clock())

    def _on_ee_pose(self, data: Any) -> None:
        self.ee_poses += 1

    def _on_tracker_pose(self, data: Any) -> None:
        self.tracker_poses += 1
        if self.tracker_waiting:
            now = self.clock()
            for fault in [f for f in self.tracker_waiting if f.ended_s <= now]:
                fault.resume_tracker_s = now - fault.ended_s
                self.tracker_waiting.remove(fault)

    def _on_trajectory(self, msg: Any) -> None:
        self.limits['messages'] += 1
        self.limits['points'] += len(msg.points)
        points, text = beyond_limits(msg, self.kinematics)
        if points:
            self._beyond(points, text)
        # Informational: what a controller's interpolation between the points reaches.
        peaks = interpolated_peaks(msg, self.kinematics)
        if peaks is not None:
            limits = self.limits
            limits['interpolated_excursion_rad'] = max(limits['interpolated_excursion_rad'],
                                                       peaks[0])
            limits['interpolated_speed_ratio'] = max(limits['interpolated_speed_ratio'],
                                                     peaks[1])
            if peaks[0] > 0.0 or peaks[1] > 1.0:
                limits['interpolated_beyond_messages'] += 1

    def _on_hand_trajectory(self, msg: Any) -> None:
        self.limits['hand_messages'] += 1
        points, text = hand_beyond_limits(msg, *self.hand_limits)
        if points:
            self._beyond(points, text)

    def _beyond(self, points: int, text: str) -> None:
        self.limits['points_beyond'] += points
        self.limits['messages_beyond'] += 1
        if len(self.limits['examples']) < 5:
            self.limits['examples'].append(text)


class Goals:
    """Keep an execute_task goal running: when one ends, the next is sent GOAL_GAP_S later."""

    def __init__(self, watcher: Watcher, rng: np.random.Generator) -> None:
        self.watcher = watcher
        self.rng = rng
        self.active: Any = None         # the running goal's handle
        self.sending = 0                # goals sent, not yet answered
        self.next_send = 0.0
        self.accepted_s = 0.0           # when the running goal was accepted
        self.stats = {'sent': 0, 'accepted': 0, 'rejected': 0, 'succeeded': 0, 'aborted': 0,
                      'canceled': 0, 'cycles_completed': 0}
        self.results: List[Dict[str, Any]] = []
        self.paused = False

    def maintain(self, now: float) -> None:
        """Send the next goal when none runs or waits for an answer."""
        if self.paused or self.active is not None or self.sending or now < self.next_send:
            return
        self.send(lambda accepted: None)

    def send(self, answered: Any) -> None:
        """Send a goal; `answered(accepted)` is called with the server's answer."""
        cycles = int(self.rng.integers(GOAL_CYCLES[0], GOAL_CYCLES[1] + 1))
        self.sending += 1
        self.stats['sent'] += 1
        future = self.watcher.action.send_goal_async(self.watcher.goal_type(phase='',
                                                                            cycles=cycles))
        future.add_done_callback(lambda done: self._on_response(done, answered))

    def _on_response(self, future: Any, answered: Any) -> None:
        self.sending = max(0, self.sending - 1)
        handle = future.result()
        accepted = handle is not None and handle.accepted
        if not accepted:
            self.stats['rejected'] += 1
            self.next_send = self.watcher.clock() + GOAL_GAP_S
        else:
            self.stats['accepted'] += 1
            self.active = handle
            self.accepted_s = self.watcher.clock()
            handle.get_result_async().add_done_callback(
                lambda done: self._on_result(handle, done))
        answered(accepted)

    def lost(self) -> None:
        """Forget the running goal and the answers awaited: the server is gone."""
        self.active = None
        self.sending = 0
        self.next_send = self.watcher.clock() + GOAL_GAP_S

    def _on_result(self, handle: Any, future: Any) -> None:
        from action_msgs.msg import GoalStatus

        wrapped = future.result()
        status = {GoalStatus.STATUS_SUCCEEDED: 'succeeded', GoalStatus.STATUS_ABORTED:
                  'aborted', GoalStatus.STATUS_CANCELED: 'canceled'}.get(
                      wrapped.status if wrapped is not None else -1, 'unknown')
        if status in self.stats:
            self.stats[status] += 1
        if wrapped is not None:
            self.stats['cycles_completed'] += int(wrapped.result.cycles_completed)
            if len(self.results) < 200 or status != 'succeeded':
                self.results.append({'t_s': round(self.watcher.clock(), 3), 'status': status,
                                     'message': wrapped.result.message,
                                     'cycles_completed': int(wrapped.result.cycles_completed)})
        if self.active is handle:
            self.active = None
            self.next_send = self.watcher.clock() + GOAL_GAP_S


# -- the run --------------------------------------------------------------------------------
class Soak:
    """The processes, the watcher, the faults: one soak run (see :func:`run`)."""

    def __init__(self, args: argparse.Namespace, out: pathlib.Path, model_path: pathlib.Path,
                 domain: int) -> None:
        self.args = args
        self.out = out
        self.model_path = model_path
        self.domain = domain
        self.log_dir = out / 'logs'
        self.rng = np.random.default_rng(args.seed)
        self.t0 = time.monotonic()
        self.overrides = loop_config.loop_overrides(model_path, args.seed, args.task)
        # node name -> its instances, the running one last
        self.instances: Dict[str, List[NodeProcess]] = {}
        self.expected_exit: set = set()     # instances stopped on purpose
        self.crashes: List[Dict[str, Any]] = []
        self.stalls: List[Dict[str, Any]] = []
        self.rss: Dict[Tuple[str, int], Dict[str, Any]] = {}
        self.rss_series: Dict[str, List[Tuple[float, Optional[int]]]] = {}
        self.stopped: Optional[NodeProcess] = None    # the arm while SIGSTOPped
        self.kinematics, _ = loop_config.arm_kinematics()
        lengths, _ = loop_config.arm_geometry()
        self.reach = (abs(lengths[0] - lengths[1]), lengths[0] + lengths[1])
        self.home = np.array(self.parameters('arm_sim')['initial_position'], dtype=float)
        self.started_at: Dict[Tuple[str, int], float] = {}
        self.link = out / 'tracker'
        self.control = out / 'tracker.sock'
        self.corrupt = self._corrupt_files()
        self.watcher: Optional[Watcher] = None
        self.goals: Optional[Goals] = None
        self.exit_codes: Dict[str, Optional[int]] = {}
        self._next_rss = 0.0

    def clock(self) -> float:
        """Return the seconds since the run started."""
        return time.monotonic() - self.t0

    # -- processes --------------------------------------------------------------------------
    @staticmethod
    def parameters(node: str) -> Dict[str, Any]:
        """Return the parameters of `node` in the package's config/<node>.yaml."""
        import yaml

        return dict(yaml.safe_load((loop_config.config_dir() / f'{node}.yaml').read_text())[
            f'/{node}']['ros__parameters'])

    def _corrupt_files(self) -> List[pathlib.Path]:
        """Write three broken copies of the model: truncated, garbage, a phase missing."""
        text = self.model_path.read_text()
        truncated = self.out / 'corrupt_truncated.json'
        truncated.write_text(text[:len(text) // 2])
        garbage = self.out / 'corrupt_garbage.json'
        garbage.write_bytes(np.random.default_rng(self.args.seed).bytes(4096))
        data = json.loads(text)
        data['phases'] = data['phases'][:-1]
        phaseless = self.out / 'corrupt_phase_missing.json'
        phaseless.write_text(json.dumps(data))
        return [truncated, garbage, phaseless]

    def _log_dir(self, name: str) -> pathlib.Path:
        count = len(self.instances.get(name, []))
        path = self.log_dir if count == 0 else self.log_dir / f'{name}.{count + 1}'
        path.mkdir(parents=True, exist_ok=True)
        return path

    def start(self, name: str) -> NodeProcess:
        """Start (or start again) node `name`; return its process."""
        log_dir = self._log_dir(name)
        if name in self.overrides:
            child = demo.start_child(name, self.domain, log_dir, self.overrides[name])
        elif name == 'polhemus_sim':
            child = NodeProcess(name, self.domain, log_dir, command=[
                executable('polhemus_sim'), '--link', str(self.link), '--control',
                str(self.control), '--seed', str(self.args.seed)]).start()
        else:
            params: Dict[str, Any] = {'port': str(self.link), 'autostart': True} \
                if name == 'polhemus_driver' else {}
            child = NodeProcess(name, self.domain, log_dir,
                                params_file=str(loop_config.config_dir() / f'{name}.yaml'),
                                params=params, remaps={'__ns': RECORDING_NS}).start()
        self.instances.setdefault(name, []).append(child)
        self.started_at[(name, len(self.instances[name]))] = self.clock()
        return child

    def running(self, name: str) -> NodeProcess:
        """Return the running instance of node `name`."""
        return self.instances[name][-1]

    def check_children(self) -> None:
        """Record a node that exited on its own as a crash and start it again."""
        for name, instances in self.instances.items():
            child = instances[-1]
            if child.alive() or id(child) in self.expected_exit:
                continue
            code = child.proc.returncode if child.proc is not None else None
            self.crashes.append({'node': name, 'instance': len(instances),
                                 't_s': round(self.clock(), 3), 'exit_code': code,
                                 'log': str(child.log_path), 'tail': child.tail(15)})
            print(f'soak: {name} exited with code {code} at {self.clock():.1f} s (a crash); '
                  f'starting it again; its last output:\n{child.tail(15)}', flush=True)
            self._sample_rss(name, len(instances), child, 'end')
            child.stop()
            self.start(name)
            if name == 'trajectory_server' and self.goals is not None:
                self.goals.lost()      # its goal died with it: the next goes to the new one

    # -- memory -----------------------------------------------------------------------------
    def _sample_rss(self, name: str, instance: int, child: NodeProcess, which: str) -> None:
        entry = self.rss.setdefault((name, instance), {'start_bytes': None, 'end_bytes': None,
                                                       'started_s': None})
        value = child.rss_bytes()
        if value is not None:
            entry[f'{which}_bytes'] = value
            if which == 'start':
                entry['started_s'] = round(self.clock(), 3)

    def sample_memory(self) -> None:
        """Take the start sample of each instance past its warm-up; every RSS_PERIOD_S a series."""
        now = self.clock()
        for name, instances in self.instances.items():
            for number, child in enumerate(instances, 1):
                entry = self.rss.get((name, number))
                if (entry is None or entry['start_bytes'] is None) and child.alive() \
                        and now >= self._started_at(name, number) + self.args.warmup:
                    self._sample_rss(name, number, child, 'start')
        if now >= self._next_rss:
            self._next_rss = now + RSS_PERIOD_S
            for name, instances in self.instances.items():
                self.rss_series.setdefault(name, []).append(
                    (round(now, 1), instances[-1].rss_bytes()))

    def _started_at(self, name: str, number: int) -> float:
        return self.started_at.get((name, number), 0.0)

    def _lived(self, name: str, number: int) -> float:
        """Return how long instance `number` of `name` ran in the run [s] (until its successor)."""
        end = self.started_at.get((name, number + 1), self.clock())
        return end - self._started_at(name, number)

    # -- spinning ---------------------------------------------------------------------------
    def maintain(self) -> None:
        """Between and during faults: watch the processes, keep a goal running, sample RSS."""
        demo.INTERRUPT.check()
        self.check_children()
        if self.goals is not None:     # the run has started: its clock runs
            self.check_stall()
            self.goals.maintain(self.clock())
            self.sample_memory()

    def check_stall(self) -> None:
        """Cancel and forget a goal under which nothing happened for STALL_S."""
        assert self.goals is not None and self.watcher is not None
        goals, now = self.goals, self.clock()
        quiet = now - max(self.watcher.last_mark, goals.accepted_s)
        if goals.active is None or quiet < STALL_S:
            return
        self.stalls.append({'t_s': round(now, 3), 'quiet_s': round(quiet, 3)})
        print(f'soak: nothing happened for {quiet:.1f} s under a running goal at {now:.1f} s '
              '(a stall): cancelling it', flush=True)
        goals.active.cancel_goal_async()
        goals.lost()

    def spin_for(self, seconds: float) -> None:
        """Spin the watcher for `seconds`, maintaining the run."""
        assert self.watcher is not None
        end = time.monotonic() + seconds
        while True:
            self.maintain()
            left = end - time.monotonic()
            if left <= 0:
                return
            self.watcher.spin(min(0.02, left))

    def wait(self, predicate: Any, timeout: float) -> bool:
        """Spin until `predicate()` or `timeout` seconds passed; return whether it held."""
        assert self.watcher is not None
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return False
            self.maintain()
            self.watcher.spin(0.02)
        return True

    # -- faults -----------------------------------------------------------------------------
    def inject(self, fault: Fault) -> None:
        """Inject `fault` (blocking while it lasts); fill in what happened."""
        fault.started_s = self.clock()
        getattr(self, f'_fault_{fault.kind}')(fault)
        if math.isnan(fault.ended_s):
            fault.ended_s = self.clock()
        print(f'soak: {fault.started_s:7.1f} s {fault.kind}: {fault.detail}'
              + ('' if fault.expected else ' (NOT as expected)')
              + ('' if fault.injected else ' (not injected)'), flush=True)

    def _publish_target(self, fault: Fault, point: np.ndarray) -> None:
        from geometry_msgs.msg import PointStamped

        assert self.watcher is not None
        msg = PointStamped()
        msg.header.frame_id = 'world'       # stamp zero: keep the planned end time
        msg.point.x, msg.point.z = float(point[0]), float(point[1])
        self.watcher.target_pub.publish(msg)
        fault.injected = True
        fault.detail = (f'target ({point[0]:.3f}, {point[1]:.3f}) m, '
                        f'{np.linalg.norm(point):.3f} m from the shoulder (reach '
                        f'{self.reach[0]:.3f}..{self.reach[1]:.3f} m)')

    def _fault_target_within_reach(self, fault: Fault) -> None:
        while True:
            point = self.home + self.rng.uniform([-0.15, -0.25], [0.1, 0.1])
            if self.reach[0] + 0.02 < np.linalg.norm(point) < self.reach[1] - 0.02:
                break
        self._publish_target(fault, point)

    def _fault_target_beyond_reach(self, fault: Fault) -> None:
        angle = self.rng.uniform(-math.pi, math.pi)
        radius = self.reach[1] * self.rng.uniform(1.1, 2.0)
        self._publish_target(fault, radius * np.array([math.cos(angle), math.sin(angle)]))

    def _fault_tracking_error_burst(self, fault: Fault) -> None:
        from geometry_msgs.msg import Vector3Stamped

        assert self.watcher is not None
        duration = float(self.rng.uniform(0.1, 0.5))
        size = float(self.rng.uniform(0.15, 0.5))
        angle = self.rng.uniform(-math.pi, math.pi)
        msg = Vector3Stamped()
        msg.header.frame_id = 'world'
        msg.vector.x, msg.vector.z = size * math.cos(angle), size * math.sin(angle)
        end = time.monotonic() + duration
        sent = 0
        while time.monotonic() < end:
            msg.header.stamp = self.watcher.node.get_clock().now().to_msg()
            self.watcher.error_pub.publish(msg)
            sent += 1
            self.spin_for(0.01)
        fault.injected = True
        fault.detail = f'{sent} tracking errors of {size:.3f} m over {duration:.2f} s'

    def _fault_ee_pose_silence(self, fault: Fault) -> None:
        arm = self.running('arm_sim')
        seconds = float(self.rng.uniform(0.05, 2.0))
        if not arm.signal(signal.SIGSTOP):
            fault.detail = 'arm_sim not running'
            return
        self.stopped = arm
        try:
            self.spin_for(seconds)      # also takes what the arm sent before it stopped
            before = self._ee_poses()
        finally:
            arm.signal(signal.SIGCONT)
            self.stopped = None
        fault.injected = True
        fault.detail = f'arm_sim stopped for {seconds:.2f} s'
        self._arm_reports(fault, before)

    def _ee_poses(self) -> int:
        assert self.watcher is not None
        return self.watcher.ee_poses

    def _arm_reports(self, fault: Fault, before: int) -> None:
        """End `fault` at the arm's next ee_pose after `before` of them (or fail after 30 s)."""
        if self.wait(lambda: self._ee_poses() > before, 30.0):
            fault.ended_s = self.clock()
            fault.detail += f'; ee_pose again {fault.ended_s - fault.started_s:.2f} s after'
        else:
            fault.expected = False
            fault.detail += '; no ee_pose within 30 s after'

    def _reload(self, fault: Fault, path: pathlib.Path, good: bool) -> None:
        assert self.watcher is not None
        watcher = self.watcher
        mid_phase = self.wait(lambda: watcher.phase_running, 5.0)
        future = watcher.load_model.call_async(watcher.load_request(path=str(path)))
        if not self.wait(future.done, 15.0):
            fault.expected = False
            fault.injected = True
            fault.detail = f'{path.name}: no answer from ~/load_model within 15 s'
            return
        response = future.result()
        fault.injected = True
        fault.expected = bool(response.success) == good
        fault.detail = (f"{path.name}{' mid-phase' if mid_phase else ''}: "
                        f"{'loaded' if response.success else 'refused'}: {response.message}")

    def _fault_model_reload_good(self, fault: Fault) -> None:
        self._reload(fault, self.model_path, True)

    def _fault_model_reload_corrupt(self, fault: Fault) -> None:
        self._reload(fault, self.corrupt[int(self.rng.integers(len(self.corrupt)))], False)

    def _fault_arm_restart(self, fault: Fault) -> None:
        arm = self.running('arm_sim')
        self.expected_exit.add(id(arm))
        self._sample_rss('arm_sim', len(self.instances['arm_sim']), arm, 'end')
        arm.signal(signal.SIGKILL)
        arm.stop()
        # Takes what the arm sent before it died: the next ee_pose is the new arm's.
        self.spin_for(0.2)
        before = self._ee_poses()
        self.start('arm_sim')
        fault.injected = True
        fault.detail = 'arm_sim killed (SIGKILL) and started again'
        self._arm_reports(fault, before)

    def _fault_tracker_replug(self, fault: Fault) -> None:
        from motion_model.tracker import send_control
        from motion_model.tracker.errors import TrackerError

        assert self.watcher is not None
        seconds = float(self.rng.uniform(0.2, 2.0))
        try:
            reply = send_control(self.control, f'hangup {seconds:.2f} same')
        except TrackerError as error:
            fault.detail = f'control socket: {error}'
            return
        fault.injected = reply.startswith('ok')
        fault.expected = fault.injected
        fault.detail = f'unplugged for {seconds:.2f} s ({reply})'
        fault.ended_s = self.clock() + seconds
        self.watcher.tracker_waiting.append(fault)

    def _goal_running(self, fault: Fault) -> bool:
        assert self.goals is not None
        goals = self.goals
        if not self.wait(lambda: goals.active is not None, 10.0):
            fault.detail = 'no goal running within 10 s'
            return False
        return True

    def _fault_goal_cancel(self, fault: Fault) -> None:
        assert self.goals is not None
        if not self._goal_running(fault):
            return
        future = self.goals.active.cancel_goal_async()
        answered = self.wait(future.done, 10.0)
        fault.injected = True
        fault.expected = answered and len(future.result().goals_canceling) == 1
        fault.detail = 'cancel ' + ('accepted' if fault.expected else 'not accepted')

    def _fault_goal_preempt(self, fault: Fault) -> None:
        assert self.goals is not None
        goals = self.goals
        if not self._goal_running(fault):
            return
        before = goals.active
        answers: List[bool] = []
        goals.send(answers.append)
        fault.injected = True
        if not self.wait(lambda: bool(answers), 10.0):
            fault.expected = False
            fault.detail = 'no answer to the second goal within 10 s'
            return
        if answers[0]:
            # A server that pre-empts: the first goal must end (aborted or canceled).
            fault.expected = self.wait(lambda: before.status >= 4, 10.0)
            fault.detail = 'second goal accepted; the first ' + (
                'ended' if fault.expected else 'did not end within 10 s')
        else:
            # One goal at a time (the server's contract): the first goes on, unless its
            # cycles happen to be done meanwhile.
            from action_msgs.msg import GoalStatus

            self.spin_for(0.5)
            done = before.status == GoalStatus.STATUS_SUCCEEDED
            fault.expected = goals.active is before or done
            fault.detail = 'second goal rejected while the first runs; the first ' + (
                'goes on' if goals.active is before else
                'succeeded meanwhile' if done else f'ended (status {before.status})')

    # -- the whole run ----------------------------------------------------------------------
    def run(self) -> Dict[str, Any]:
        """Start everything, inject the faults, stop everything; return the report."""
        from motion_model.core.segmentation import TaskSpec

        args = self.args
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for name in ('polhemus_sim', 'juggling_world', 'arm_sim', 'trajectory_server',
                     'polhemus_driver', 'phase_segmenter'):
            self.start(name)
        os.nice(demo.MONITOR_NICENESS)
        last = TaskSpec.load(args.task).phases[-1]
        server = self.parameters('trajectory_server')
        hand_limits = (float(server.get('max_velocity', 0.0)),
                       float(server.get('max_acceleration', 0.0)))
        self.watcher = watcher = Watcher(self.domain, self.kinematics, self.clock, last.name,
                                         [criterion.reason for criterion in last.end],
                                         hand_limits)
        demo.INTERRUPT.deferred = True
        faults: List[Fault] = []
        try:
            if not self.wait(watcher.loop_ready, args.startup_timeout):
                raise SoakError(f'the loop did not connect within {args.startup_timeout:g} s; '
                                f'see the logs in {self.log_dir}')
            if not self.wait(lambda: watcher.tracker_poses > 0, args.startup_timeout):
                raise SoakError(f'no tracker pose within {args.startup_timeout:g} s; see '
                                f"{self.running('polhemus_driver').log_path}")
            self.spin_for(demo.SETTLE_S)
            print(f'soak: started the loop and the recording set-up on ROS_DOMAIN_ID '
                  f'{self.domain} in {self.clock():.1f} s (logs in {self.log_dir})', flush=True)
            # The run's clock starts with the first goal; the warm-up counts from there.
            self.t0 = time.monotonic()
            self.started_at = dict.fromkeys(self.started_at, 0.0)
            self.goals = Goals(watcher, np.random.default_rng(args.seed + 1))
            duration = args.minutes * 60.0
            faults = schedule(self.rng, duration, args.warmup, args.tail, args.fault_interval)
            for fault in faults:
                self.spin_for(max(0.0, fault.at_s - self.clock()))
                self.inject(fault)
            self.spin_for(max(0.0, duration - self.clock()))
            for name, instances in self.instances.items():
                self._sample_rss(name, len(instances), instances[-1], 'end')
            self.goals.paused = True
            if self.goals.active is not None:
                future = self.goals.active.cancel_goal_async()
                self.wait(future.done, 5.0)
            self.spin_for(0.5)
            run_s = self.clock()
        finally:
            demo.INTERRUPT.deferred = False
            if self.stopped is not None:
                self.stopped.signal(signal.SIGCONT)
            watcher.close()
            for name, instances in self.instances.items():
                for child in instances:
                    code = child.stop()
                    if child is instances[-1]:
                        self.exit_codes[name] = code
        return self.report(faults, run_s)

    def report(self, faults: List[Fault], run_s: float) -> Dict[str, Any]:
        """Return the JSON report of a finished run."""
        assert self.watcher is not None and self.goals is not None
        watcher = self.watcher
        for fault in faults:
            if fault.injected:
                fault.resume_catch_s = first_after(watcher.catches, fault.ended_s)
                fault.resume_cycle_s = first_after(watcher.cycles, fault.ended_s)
        tracebacks: Dict[str, int] = {}
        examples: List[str] = []
        rss_rows = []
        young: List[str] = []
        for name, instances in self.instances.items():
            for number, child in enumerate(instances, 1):
                label = name if number == 1 else f'{name}.{number}'
                text = child.output()
                found = list(_TRACEBACK.finditer(text))
                tracebacks[label] = len(found)
                for match in found[:2]:
                    examples.append(f'{label}: ' + text[match.start():match.start() + 2000])
                entry = self.rss.get((name, number), {})
                start, end = entry.get('start_bytes'), entry.get('end_bytes')
                if name == 'polhemus_sim':
                    continue    # the simulated hardware, not a node
                if start is None and child.proc is not None and child.proc.returncode in (
                        0, -signal.SIGKILL) and self._lived(name, number) < self.args.warmup:
                    # Killed, or stopped at the end, before its warm-up was over.
                    young.append(label)
                    continue
                rss_rows.append({'node': label, 'start_bytes': start, 'end_bytes': end,
                                 'start_s': entry.get('started_s'),
                                 'growth': rss_growth(start, end)})
        report: Dict[str, Any] = {
            'seed': self.args.seed, 'minutes': self.args.minutes, 'duration_s': run_s,
            'warmup_s': self.args.warmup, 'tail_s': self.args.tail,
            'finished_utc': datetime.datetime.now(datetime.timezone.utc).isoformat(
                timespec='seconds'),
            'machine': {'cpus': os.cpu_count(), 'load_average': os.getloadavg()[0]},
            'cycles': len(watcher.cycles), 'catches': watcher.counts['catch'],
            'cycle_end_reasons': watcher.end_reasons,
            'drops': watcher.counts['drop'], 'tosses': watcher.counts['toss'],
            'tracker_poses': watcher.tracker_poses,
            'goals': dict(self.goals.stats), 'goal_results': self.goals.results,
            'crashes': self.crashes, 'stalls': self.stalls, 'tracebacks': tracebacks,
            'traceback_examples': examples, 'rss': rss_rows, 'rss_too_young': young,
            'rss_series': self.rss_series, 'limits': watcher.limits,
            'exit_codes': dict(self.exit_codes),
            'faults': [dataclasses.asdict(f) for f in faults],
            'fault_summary': fault_summary(faults),
        }
        report['targets'] = targets(report)
        return report


# -- command line ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the soak's options to `parser`."""
    parser.add_argument('--minutes', type=float, default=30.0,
                        help='length of the run from the first goal [min]')
    parser.add_argument('--seed', type=int, default=0,
                        help="seed of the fault schedule, the server's targets and the goals")
    parser.add_argument('--out', default='out/soak',
                        help='output directory (the report, the logs, the broken models)')
    parser.add_argument('--report', default=None,
                        help='JSON report file (default: OUT/soak_report.json)')
    parser.add_argument('--bag', default=None,
                        help='demonstrations to train from (default: the bundled bag)')
    parser.add_argument('--task', default=None,
                        help="task file (default: the package's config/juggling_task.yaml)")
    parser.add_argument('--model', default=None, help='use this model file instead of training')
    parser.add_argument('--warmup', type=float, default=20.0,
                        help="seconds after its start before a node's first memory sample and "
                        'before the first fault')
    parser.add_argument('--tail', type=float, default=20.0,
                        help='seconds at the end without faults, for the loop to resume')
    parser.add_argument('--fault-interval', type=float, default=15.0,
                        help='mean seconds between faults (shorter when needed to fit every '
                        'kind once)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID of the run (default: a free one no other run holds)')
    parser.add_argument('--startup-timeout', type=float, default=60.0,
                        help='seconds for the processes to come up and connect')


def _checked(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.Namespace:
    if not args.minutes > 0:
        parser.error('--minutes must be positive')
    if args.warmup < 0 or args.tail < 0 or not args.fault_interval > 0:
        parser.error('--warmup and --tail must be >= 0, --fault-interval > 0')
    if args.bag is None:
        args.bag = str(loop_config.default_bag())
    if args.task is None:
        args.task = str(loop_config.config_dir() / 'juggling_task.yaml')
    return args


def register_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``soak`` subcommand to the ``motion-model`` command."""
    parser = subparsers.add_parser(
        'soak', help='run the simulated loop with faults injected, report what held',
        description=(__doc__ or '').split('\n\n')[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(parser)
    parser.set_defaults(func=lambda args: run(_checked(parser, args)))
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the soak with the command-line options `argv`; return the exit code."""
    parser = argparse.ArgumentParser(prog='motion-model soak')
    add_arguments(parser)
    return run(_checked(parser, parser.parse_args(argv)))


def run(args: argparse.Namespace) -> int:
    """Run the soak with the parsed options; return the exit code."""
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report_path = pathlib.Path(args.report) if args.report else out / 'soak_report.json'
    signal.signal(signal.SIGINT, demo.INTERRUPT.handle)
    signal.signal(signal.SIGTERM, demo.INTERRUPT.handle)
    try:
        domain = args.domain_id if args.domain_id is not None \
            else claim_domain_id(keep=True).domain
        schedule(np.random.default_rng(0), args.minutes * 60.0, args.warmup, args.tail,
                 args.fault_interval)   # too short a run fails here, before anything starts
        if args.model is None:
            model_path, _, _ = demo.train(args, out, report=False)
        else:
            model_path = pathlib.Path(args.model)
        report = Soak(args, out, model_path, domain).run()
    except (SoakError, demo.DemoError, DomainIdError) as error:
        print(f'soak: FAILED: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('soak: interrupted; the child processes were stopped', file=sys.stderr)
        return 130
    report_path.write_text(json.dumps(report, indent=1, default=str))
    for line in table_lines(report):
        print(line)
    print(f'soak: report in {report_path}')
    missed = [name for name, entry in report['targets'].items() if not entry['met']]
    if missed:
        print(f"soak: targets missed: {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
