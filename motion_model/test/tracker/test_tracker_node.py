"""polhemus_driver and polhemus_sim as separate processes over a pseudo-terminal and real DDS.

The simulator logs every record it sends; the test subscribes to the driver's poses and
diagnostics and checks the poses against that log (float32 precision after unit
conversion), the rate, the lifecycle transitions through the node's services, and each
injected fault: no crash, no corrupt pose, diagnostics report it, streaming resumes.
"""

import csv
import json
import pathlib
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from motion_model.tracker import send_control
from motion_model.tracker.simulator import MARKER_POSITION_M
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import (
    call_service, config_file, executable, RosProcess, spin_for, TopicCollector, wait_for)

DRIVER = {'watchdog_timeout_s': 0.3, 'reinit_wait_s': 0.6, 'baud_rate': 921600,
          'diagnostics_period_s': 0.25}
# Matches the driver's best-effort (sensor-data) publisher, but keeps 1000 messages rather than
# 5: on a loaded host this test's executor may not take each pose within 5 device periods, and a
# pose lost in the test's own reader would count against the driver.
SENSOR_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
PERIOD_S = 1.0 / 240.0      # the LIBERTY's rate


class Sim:
    """polhemus_sim as a child process with a symlink, a control socket and a send log."""

    def __init__(self, domain, tmp_path, model='liberty', stations='1'):
        self.link = tmp_path / 'tracker'
        self.control = tmp_path / 'control.sock'
        self.log = tmp_path / 'sent.csv'
        self.process = RosProcess('polhemus_sim', domain, tmp_path, command=[
            executable('polhemus_sim'), '--model', model, '--stations', stations, '--link',
            str(self.link), '--control', str(self.control), '--log', str(self.log),
            '--reinit-delay', '0.3'])

    def __enter__(self):
        self.process.__enter__()
        deadline = time.monotonic() + 10.0
        while not (self.control.exists() and self.link.exists()):
            if time.monotonic() > deadline or not self.process.alive():
                pytest.fail(f'polhemus_sim did not start:\n{self.process.output()}')
            time.sleep(0.02)
        return self

    def __exit__(self, *exc):
        self.process.stop()

    def command(self, text):
        reply = send_control(self.control, text)
        assert reply.startswith('ok'), reply
        return reply

    def status(self):
        return json.loads(self.command('status')[3:])


def sent_poses(log_path, station=1):
    with open(log_path, newline='') as f:
        rows = [r for r in csv.DictReader(f) if r['kind'] == 'ok' and int(r['station'])
                == station]
    return np.array([[float(r[k]) for k in ('x_m', 'y_m', 'z_m', 'qw', 'qx', 'qy', 'qz')]
                     for r in rows])


def received(messages):
    return np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z,
                      m.pose.orientation.w, m.pose.orientation.x, m.pose.orientation.y,
                      m.pose.orientation.z] for m in messages])


def assert_all_poses_were_sent(messages, log_path, atol=1e-6):
    got = received(messages)
    sent = sent_poses(log_path)
    assert len(got) and len(sent)
    assert np.all(np.abs(got[:, :3] - MARKER_POSITION_M).max(axis=1) > 1e-3), 'error record'
    distance = np.abs(got[:, None, :] - sent[None, :, :]).max(axis=2).min(axis=1)
    assert distance.max() < atol, f'{np.sum(distance >= atol)} poses nobody sent'


def stamp_s(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def diagnostics(collector, name):
    """Return the key/values of the latest status called `name`, with its level and message."""
    for msg in reversed(collector.messages):
        for status in msg.status:
            if status.name == name:
                values = {v.key: v.value for v in status.values}
                values['level'] = int.from_bytes(status.level, 'little') \
                    if isinstance(status.level, bytes) else int(status.level)
                values['message'] = status.message
                return values
    return {}


def diag_int(collector, name, key):
    return int(diagnostics(collector, name).get(key, -1))


def change_state(node, transition):
    response = call_service(node, ChangeState, '/polhemus_driver/change_state',
                            ChangeState.Request(transition=Transition(id=transition)))
    return response.success


def lifecycle_state(node):
    return call_service(node, GetState, '/polhemus_driver/get_state',
                        GetState.Request()).current_state.label


def test_lifecycle_services_poses_and_rate(domain_id, ros_node, tmp_path):
    with Sim(domain_id, tmp_path) as sim, RosProcess(
            'polhemus_driver', domain_id, tmp_path, params_file=config_file(
                'polhemus_driver.yaml'), params={'port': str(sim.link), **DRIVER}) as driver:
        poses = TopicCollector(ros_node, PoseStamped, 'tracker/pose_1', SENSOR_QOS)
        diag = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
        assert lifecycle_state(ros_node) == 'unconfigured'
        assert change_state(ros_node, Transition.TRANSITION_CONFIGURE)
        assert lifecycle_state(ros_node) == 'inactive'
        status = sim.status()
        assert (status['format'], status['streaming']) == ('binary', False)
        assert status['active'] == [1]
        spin_for(ros_node, 0.5)
        assert poses.messages == []

        assert change_state(ros_node, Transition.TRANSITION_ACTIVATE)
        wait_for(ros_node, lambda: len(poses.messages) >= 480, 15.0, '2 s of poses',
                 [driver, sim.process])
        wait_for(ros_node, lambda: diagnostics(diag, 'polhemus_driver: station 1').get(
            'message') == 'streaming', 5.0, 'diagnostics of an active station', [driver])
        assert_all_poses_were_sent(poses.messages, sim.log)
        assert all(m.header.frame_id == 'tracker' for m in poses.messages)
        stamps = np.array([stamp_s(m) for m in poses.messages])
        assert np.all(np.diff(stamps) > 0)
        # The device's 240 Hz, from the stamps (device time), allowing for a few poses lost.
        span_s = stamps[-1] - stamps[0]
        rate = (len(stamps) - 1) / span_s
        lost = round(span_s / PERIOD_S) - (len(stamps) - 1)
        assert 240 * 0.95 < rate <= 240 * 1.01, f'{rate:.1f} Hz: {lost} poses lost'
        assert float(diagnostics(diag, 'polhemus_driver: station 1')['rate_hz']) > 100

        assert change_state(ros_node, Transition.TRANSITION_DEACTIVATE)
        assert lifecycle_state(ros_node) == 'inactive'
        assert sim.status()['streaming'] is False
        spin_for(ros_node, 0.3)
        count = len(poses.messages)
        spin_for(ros_node, 0.5)
        assert len(poses.messages) == count

        assert change_state(ros_node, Transition.TRANSITION_CLEANUP)
        assert lifecycle_state(ros_node) == 'unconfigured'
        assert driver.stop() == 0
    assert 'Traceback' not in driver.log_path.read_text()


def test_every_fault_is_survived_and_reported(domain_id, ros_node, tmp_path):
    with Sim(domain_id, tmp_path, stations='1') as sim, RosProcess(
            'polhemus_driver', domain_id, tmp_path,
            params={'port': str(sim.link), 'autostart': True, **DRIVER}) as driver:
        poses = TopicCollector(ros_node, PoseStamped, 'tracker/pose_1', SENSOR_QOS)
        diag = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
        device, station = 'polhemus_driver: device', 'polhemus_driver: station 1'
        wait_for(ros_node, lambda: len(poses.messages) > 50 and diagnostics(diag, station),
                 15.0, 'poses and diagnostics after autostart', [driver, sim.process])

        def inject(fault, name, key, resume_within=5.0):
            before = diag_int(diag, name, key)
            sim.command(fault)
            sent = time.monotonic()
            wait_for(ros_node, lambda: diag_int(diag, name, key) > before, 10.0,
                     f'diagnostics {key} to report {fault!r}', [driver])
            wait_for(ros_node, lambda: poses.stamps[-1] > sent + 0.2, resume_within,
                     f'poses again after {fault!r}', [driver, sim.process])

        inject('garbage 500', device, 'dropped_bytes')
        inject('truncate 20', station, 'rejected')
        inject('error 1', station, 'error_records')
        assert diagnostics(diag, station)['last_error'].startswith("'E'")
        inject('reset 0.5', device, 'recoveries')

        sim.command('hangup 1.0 same')
        back = time.monotonic() + 1.0
        wait_for(ros_node, lambda: diagnostics(diag, device).get('device_state')
                 == 'disconnected', 5.0, 'the hang-up on /diagnostics', [driver])
        wait_for(ros_node, lambda: poses.stamps[-1] > back, 6.0, 'poses after the hang-up',
                 [driver, sim.process])
        first_after = next(t for t in poses.stamps if t > back)
        assert first_after - back < 2.0
        assert driver.alive()
        assert_all_poses_were_sent(poses.messages, sim.log)
        assert driver.stop() == 0
    assert 'Traceback' not in driver.log_path.read_text()


def test_new_device_path_through_the_port_parameter_fastrak_ascii(domain_id, ros_node,
                                                                  tmp_path):
    with Sim(domain_id, tmp_path, model='fastrak', stations='1,2') as sim, RosProcess(
            'polhemus_driver', domain_id, tmp_path, params={
                'port': str(sim.link), 'autostart': True, 'model': 'fastrak',
                'stations': [1, 2], 'output_format': 'ascii', 'units': 'centimeters',
                'frame_id': 'transmitter', **DRIVER}) as driver:
        poses = TopicCollector(ros_node, PoseStamped, 'tracker/pose_1', SENSOR_QOS)
        other = TopicCollector(ros_node, PoseStamped, 'tracker/pose_2', SENSOR_QOS)
        wait_for(ros_node, lambda: len(poses.messages) > 30 and len(other.messages) > 30, 15.0,
                 'FASTRAK poses of both stations', [driver, sim.process])
        # ASCII: 0.01 cm and 0.01 deg resolution.
        assert_all_poses_were_sent(poses.messages, sim.log, atol=1e-4)
        assert other.messages[-1].header.frame_id == 'transmitter'

        new_path = sim.command('hangup 0.2 new').split()[-1]
        spin_for(ros_node, 0.5)
        assert pathlib.Path(new_path).exists() and not sim.link.exists()
        request = SetParameters.Request(parameters=[Parameter(name='port', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=new_path))])
        result = call_service(ros_node, SetParameters, '/polhemus_driver/set_parameters',
                              request)
        assert result.results[0].successful
        moved = time.monotonic()
        wait_for(ros_node, lambda: poses.stamps[-1] > moved, 5.0, 'poses on the new path',
                 [driver, sim.process])
        # Device parameters cannot change under a configured driver.
        request = SetParameters.Request(parameters=[Parameter(name='model', value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value='liberty'))])
        result = call_service(ros_node, SetParameters, '/polhemus_driver/set_parameters',
                              request)
        assert not result.results[0].successful
        assert 'unconfigured' in result.results[0].reason


def test_autostart_waits_for_a_device_that_appears_later(domain_id, ros_node, tmp_path):
    link = tmp_path / 'tracker'
    with RosProcess('polhemus_driver', domain_id, tmp_path,
                    params={'port': str(link), 'autostart': True, **DRIVER}) as driver:
        poses = TopicCollector(ros_node, PoseStamped, 'tracker/pose_1', SENSOR_QOS)
        diag = TopicCollector(ros_node, DiagnosticArray, '/diagnostics')
        wait_for(ros_node, lambda: 'configure failed' in diagnostics(
            diag, 'polhemus_driver: device').get('message', ''), 10.0,
            'diagnostics saying why configure fails', [driver])
        status = diagnostics(diag, 'polhemus_driver: device')
        assert status['level'] == 2 and str(link) in status['configure_error']
        with Sim(domain_id, tmp_path) as sim:
            wait_for(ros_node, lambda: len(poses.messages) > 20, 10.0,
                     'poses once the device exists', [driver, sim.process])
        assert driver.stop() == 0
    assert 'Traceback' not in driver.log_path.read_text()
