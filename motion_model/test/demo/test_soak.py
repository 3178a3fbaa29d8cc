"""`motion-model soak`: its schedule, its limit check and its targets, and a 2-minute soak.

The 2-minute soak is the real thing (`make soak` for 2 minutes): the loop's nodes and the
recording set-up as processes over DDS, every fault kind injected at least once. It asserts
what the report must show: no crash, no traceback, no point beyond the limits, every kind
injected, a catch within the resume deadline after every fault, and at most the bounded share of
the tosses dropped.
"""

import dataclasses
import json
import math
import os
import subprocess
import sys

from builtin_interfaces.msg import Duration
from motion_model.demo import loop_config
from motion_model.testing.soak.checks import beyond_limits, hand_beyond_limits, interpolated_peaks
from motion_model.testing.soak.report import (DROP_RATE_LIMIT, fault_summary,
                                              RESUME_DEADLINE_S, rss_growth, TARGETS, targets)
from motion_model.testing.soak.schedule import (Fault, FAULT_KINDS, first_after, first_fresh_catch,
                                                schedule, SoakError)
import numpy as np
import pytest
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint


def test_schedule_has_every_kind_once_first_within_the_window():
    rng = np.random.default_rng(3)
    faults = schedule(rng, duration_s=600.0, warmup_s=20.0, tail_s=30.0, interval_s=10.0)
    kinds = [f.kind for f in faults]
    assert sorted(kinds[:len(FAULT_KINDS)]) == sorted(FAULT_KINDS)
    assert len(faults) == 55        # (600 - 30 - 20) / 10
    times = np.array([f.at_s for f in faults])
    assert times[0] > 20.0 and times[-1] < 570.0
    assert np.all(np.diff(times) >= 0.4 * 10.0 - 1e-9)
    # Seeded: the same faults for the same seed.
    again = schedule(np.random.default_rng(3), 600.0, 20.0, 30.0, 10.0)
    assert [(f.kind, f.at_s) for f in again] == [(f.kind, f.at_s) for f in faults]


def test_schedule_fits_every_kind_into_a_short_run_or_says_it_cannot():
    faults = schedule(np.random.default_rng(0), 120.0, 20.0, 20.0, 15.0)
    assert sorted(f.kind for f in faults) == sorted(FAULT_KINDS)
    with pytest.raises(SoakError, match=r'10 kinds need at least 50 s'):
        schedule(np.random.default_rng(0), 60.0, 20.0, 20.0, 15.0)


def test_first_after():
    assert first_after([1.0, 2.0, 5.0], 2.0) == pytest.approx(3.0)
    assert first_after([1.0, 2.0, 5.0], 0.5) == pytest.approx(0.5)
    assert first_after([1.0, 2.0], 2.5) is None
    assert first_after([], 0.0) is None


def test_a_fresh_catch_is_of_a_ball_tossed_after_the_time():
    tosses, catches = [1.0, 3.0, 5.0], [2.0, 6.0]      # the toss at 3 s dropped
    # At 1.5 s the ball tossed at 1 s flies: its catch at 2 s does not count.
    assert first_fresh_catch(tosses, catches, 1.5) == pytest.approx(4.5)
    assert first_fresh_catch(tosses, catches, 0.5) == pytest.approx(1.5)
    assert first_fresh_catch(tosses, catches, 5.5) is None
    assert first_fresh_catch(tosses, [2.0], 1.5) is None


def _trajectory(names, positions, velocities=None):
    msg = JointTrajectory(joint_names=list(names))
    for i, q in enumerate(positions):
        point = JointTrajectoryPoint(positions=[float(v) for v in q],
                                     time_from_start=Duration(sec=0, nanosec=i * 20_000_000))
        if velocities is not None:
            point.velocities = [float(v) for v in velocities[i]]
        msg.points.append(point)
    return msg


def test_beyond_limits_counts_the_points_a_trajectory_sends_beyond_the_urdf():
    kinematics = loop_config.arm_kinematics()
    limits = kinematics.limits
    names = list(kinematics.joint_names)
    middle = (limits.lower + limits.upper) / 2
    inside = [middle, middle + 0.01, middle + 0.02]
    assert beyond_limits(_trajectory(names, inside), kinematics) == (0, '')
    # The joints in another order are read by name.
    assert beyond_limits(_trajectory(names[::-1], [q[::-1] for q in inside]),
                         kinematics)[0] == 0
    above = [middle, np.array([limits.upper[0] + 0.01, middle[1]]),
             np.array([limits.upper[0] + 0.02, middle[1]])]
    points, text = beyond_limits(_trajectory(names, above), kinematics)
    assert points == 2 and names[0] in text and 'position' in text
    fast = [v * limits.velocity for v in (0.5, 1.01, 0.9)]
    points, text = beyond_limits(_trajectory(names, inside, fast), kinematics)
    assert points == 2 and 'velocity' in text     # the second point, both joints
    assert beyond_limits(_trajectory(['a', 'b'], inside), kinematics)[0] == 3


def test_hand_beyond_limits_checks_speed_and_acceleration_norms():
    from geometry_msgs.msg import Twist
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    msg = MultiDOFJointTrajectory(joint_names=['hand'])
    for vx, vz, az in ((3.0, 4.0, 10.0), (3.0, 4.1, 10.0), (0.0, 0.0, -121.0)):
        velocity, acceleration = Twist(), Twist()
        velocity.linear.x, velocity.linear.z, acceleration.linear.z = vx, vz, az
        msg.points.append(MultiDOFJointTrajectoryPoint(velocities=[velocity],
                                                       accelerations=[acceleration]))
    assert hand_beyond_limits(msg, 5.0, 0.0)[0] == 1      # |(3, 4.1)| > 5
    points, text = hand_beyond_limits(msg, 5.0, 120.0)
    assert points == 2 and 'speed' in text and 'acceleration 121' in text
    assert hand_beyond_limits(msg, 0.0, 0.0) == (0, '')    # no limits set
    assert hand_beyond_limits(msg, 6.0, 200.0) == (0, '')


def test_interpolated_peaks_see_what_the_points_do_not():
    kinematics = loop_config.arm_kinematics()
    names = list(kinematics.joint_names)
    vmax = kinematics.limits.velocity
    times = np.array([0.0, 0.1])

    def message(velocity):
        msg = JointTrajectory(joint_names=names)
        for t, q in zip(times, (np.zeros(2), 0.095 * vmax)):
            msg.points.append(JointTrajectoryPoint(
                positions=q.tolist(), velocities=(velocity * vmax).tolist(),
                accelerations=[0.0, 0.0], time_from_start=Duration(nanosec=int(t * 1e9))))
        return msg

    # At rest at both points, 0.95 of the speed limit on average: the spline's peak is beyond.
    stop_and_go = message(0.0)
    assert beyond_limits(stop_and_go, kinematics) == (0, '')
    excursion, speed = interpolated_peaks(stop_and_go, kinematics)
    assert speed == pytest.approx(0.95 * 1.875, rel=0.01)      # a quintic's peak speed
    assert excursion < 0.0
    # At the average speed throughout: the spline is a line, within the limit.
    _, speed = interpolated_peaks(message(0.95), kinematics)
    assert speed == pytest.approx(0.95, rel=1e-6)


def _report(**changes):
    faults = [Fault(kind, 30.0 + i, 30.0 + i, 30.5 + i, True, True,
                    resume_catch_s=1.0, resume_cycle_s=2.0,
                    resume_tracker_s=0.5 if kind == 'tracker_replug' else None)
              for i, kind in enumerate(FAULT_KINDS)]
    report = {'fault_summary': fault_summary(faults), 'crashes': [], 'stalls': [],
              'tracebacks': {'arm_sim': 0}, 'catches': 30, 'drops': 3, 'tosses': 33,
              'exit_codes': {'arm_sim': 0},
              'limits': {'points_beyond': 0, 'interpolated_beyond_messages': 0,
                         'messages': 100},
              'rss': [{'node': 'arm_sim', 'growth': rss_growth(100, 105)}]}
    report.update(changes)
    return report


def test_targets_met_and_each_one_missed():
    met = targets(_report())
    assert all(entry['met'] for entry in met.values()), met
    assert set(met) == set(TARGETS)
    missed = {
        'crashes': _report(crashes=[{'node': 'arm_sim'}]),
        'stalls': _report(stalls=[{'t_s': 50.0, 'quiet_s': 30.0}]),
        'tracebacks': _report(tracebacks={'arm_sim': 1}),
        'rss_growth': _report(rss=[{'node': 'arm_sim', 'growth': rss_growth(100, 111)}]),
        'beyond_limits': _report(limits={'points_beyond': 1, 'interpolated_beyond_messages': 0,
                                         'messages': 100}),
        # Every point within, and the spline between two of them beyond.
        'spline': _report(limits={'points_beyond': 0, 'interpolated_beyond_messages': 1,
                                  'messages': 100}),
        'clean_exit': _report(exit_codes={'arm_sim': -2}),
        'drop_rate': _report(drops=4, tosses=34),
    }
    for name, report in missed.items():
        result = targets(report)
        assert [n for n, e in result.items() if not e['met']] == [
            'beyond_limits' if name == 'spline' else name]
    # At the bound it is met; with no toss at all it is not.
    assert targets(_report(drops=1, tosses=10))['drop_rate'] == {
        'value': 0.1, 'met': True, 'target': TARGETS['drop_rate']}
    assert not targets(_report(catches=0, drops=0, tosses=0))['drop_rate']['met']


def test_a_fault_without_a_catch_after_it_or_not_injected_misses_its_target():
    faults = [Fault(kind, 30.0, 30.0, 31.0, True, True, resume_catch_s=1.0,
                    resume_tracker_s=0.5) for kind in FAULT_KINDS]
    faults[0].resume_catch_s = None
    summary = fault_summary(faults)
    assert summary[faults[0].kind]['resumed'] == 0
    assert not targets(_report(fault_summary=summary))['resumed']['met']
    faults[0].resume_catch_s = 1.0
    faults[1].injected = False
    summary = fault_summary(faults)
    result = targets(_report(fault_summary=summary))
    assert not result['faults_injected']['met']
    assert result['faults_injected']['value'] == [faults[1].kind]
    faults[1].injected = True
    faults[2].expected = False      # e.g. a corrupt model accepted
    assert not targets(_report(fault_summary=fault_summary(faults)))['answers']['met']


def test_a_fault_resumes_only_within_the_deadline():
    faults = [Fault(kind, 30.0, 30.0, 31.0, True, True, resume_catch_s=RESUME_DEADLINE_S,
                    resume_tracker_s=RESUME_DEADLINE_S) for kind in FAULT_KINDS]
    assert targets(_report(fault_summary=fault_summary(faults)))['resumed']['met']
    # A catch later than the deadline is no resumption, nor are tracker poses late after a
    # replug, even when the catch came in time.
    for attribute, kind in (('resume_catch_s', FAULT_KINDS[0]),
                            ('resume_tracker_s', 'tracker_replug')):
        late = [dataclasses.replace(f) for f in faults]
        fault = next(f for f in late if f.kind == kind)
        setattr(fault, attribute, RESUME_DEADLINE_S + 0.01)
        summary = fault_summary(late)
        assert summary[kind]['resumed'] == 0 and summary[kind]['injected'] == 1
        result = targets(_report(fault_summary=summary))
        assert not result['resumed']['met'] and result['resumed']['value'] == 1


@pytest.mark.timeout(300)
def test_a_two_minute_soak_survives_every_fault(tmp_path, domain_id):
    out = tmp_path / 'soak'
    result = subprocess.run(
        [sys.executable, '-m', 'motion_model.cli', 'soak', '--minutes', '2', '--seed', '0',
         '--out', str(out), '--domain-id', str(domain_id),
         '--record', str(tmp_path / 'soak_record.json')],
        capture_output=True, text=True, timeout=280, env=dict(os.environ))
    output = result.stdout + result.stderr
    report_file = out / 'soak_report.json'
    assert report_file.exists(), output[-5000:]
    report = json.loads(report_file.read_text())
    summary = report['fault_summary']
    assert report['crashes'] == [], output[-5000:]
    assert report['stalls'] == [], output[-5000:]
    assert sum(report['tracebacks'].values()) == 0, report['traceback_examples']
    assert report['limits']['messages'] > 100 and report['limits']['hand_messages'] > 100
    assert report['limits']['points_beyond'] == 0, report['limits']['examples']
    assert report['limits']['interpolated_beyond_messages'] == 0, report['limits']
    assert all(entry['injected'] >= 1 for entry in summary.values()), summary
    assert all(entry['expected'] == entry['injected'] for entry in summary.values()), \
        [f for f in report['faults'] if not f['expected']]

    # Every fault followed by a catch within the deadline (a replug also by tracker poses).
    def late(wait):
        return wait is None or wait > RESUME_DEADLINE_S

    injected = [f for f in report['faults'] if f['injected']]
    assert [f for f in injected if late(f['resume_catch_s']) or (
        f['kind'] == 'tracker_replug' and late(f['resume_tracker_s']))] == []
    assert all(entry['resumed'] == entry['injected'] for entry in summary.values()), summary
    # The drops bounded, those the faults cost included; and the loop ran the whole time: a
    # cycle takes about 2 s, and the run's 120 s less the goals' gaps and the faults' pauses
    # leave room for some 50.
    assert report['tosses'] >= 30 and report['catches'] + report['drops'] <= report['tosses']
    assert report['drops'] <= DROP_RATE_LIMIT * report['tosses'], (
        report['drops'], report['tosses'], report['cycle_end_reasons'])
    assert all(math.isfinite(f['ended_s']) for f in report['faults'])
    assert all(code == 0 for code in report['exit_codes'].values()), report['exit_codes']
    missed = [name for name, entry in report['targets'].items() if not entry['met']]
    assert result.returncode == (1 if missed else 0), output[-3000:]
    assert missed == [], {name: report['targets'][name] for name in missed}
    assert 'soak: report in' in result.stdout
    # Its record: the figures the README quotes, from this report, and no path of the machine.
    record = json.loads((tmp_path / 'soak_record.json').read_text())
    figures = record['figures']
    assert figures['catches'] == str(report['catches'])
    assert figures['points-beyond'] == '0' and figures['crashes'] == '0'
    assert figures['targets'] == f"{len(report['targets'])}/{len(report['targets'])} met"
    assert all(figures[f'fault-{kind}-injected'] == str(entry['injected'])
               for kind, entry in summary.items())
    assert record['data']['catches'] == report['catches']
    assert record['command'].startswith('motion-model soak --minutes 2 --seed 0 --record ')
    # (The command names the record as it was given: here a path of pytest's.)
    assert str(tmp_path) not in json.dumps(record['data'])
