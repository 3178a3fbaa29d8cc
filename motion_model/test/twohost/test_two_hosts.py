"""The juggling loop across two hosts: a sensing PC and a robot PC, joined by a network link.

The hosts are network namespaces (:mod:`netns_hosts`), the nodes real processes on them:

- the sensing PC: the tracker (``polhemus_sim`` on a pseudo-terminal, ``polhemus_driver`` and
  ``phase_segmenter``, its phases on ``recording/phase``) and ``juggling_world``, which
  stands in for the ball's camera: a lab's cameras and tracker hang off one PC;
- the robot PC: ``trajectory_server`` and ``arm_sim``, the controller beside its arm.

So the control loop crosses the link twice: the world's catch ``target`` and ``events`` go to
the server, the arm's ``ee_pose`` goes back to the world, which needs it to release and catch
the ball; the server's ``phase`` goes to the world too, and the tracker's poses to the robot
PC. The test measures what crosses: the latency from the world's writing a target to the
server's writing the corrected trajectory (DDS timestamps, seen by a probe on the robot PC),
the link's share of it, and the traffic on the link, first over a veth pair, then over a link
with 5 ms of delay and 1 % loss each way and no multicast (discovery through
``ROS_STATIC_PEERS``). Every cycle must catch, and the latency stay within bounds wide enough
for a shared machine.
"""

import json
import math
import os
import pathlib
import sys
import time

from motion_model.core import TaskModel
from netns_hosts import DISCOVERY_SERVER, NetnsError, REQUIRE_VARIABLE, ROBOT, SENSING
from netns_hosts import TwoHosts
import numpy as np
import pytest
from ros_harness import config_file, executable, robot_parameters, RosProcess

CYCLES = 4
#: The phase whose end the world times (juggling_task.yaml): its targets replan it.
WORLD_PHASE = 'catch'
PROBE = pathlib.Path(__file__).with_name('twohost_probe.py')


def _make_hosts(tag, link, tmp_path, **link_options):
    """Return entered :class:`TwoHosts`; skip (fail with MOTION_MODEL_REQUIRE_NETNS=1) if not."""
    try:
        return TwoHosts(tag, link, tmp_path, **link_options).__enter__()
    except NetnsError as error:
        if os.environ.get(REQUIRE_VARIABLE) == '1':
            pytest.fail(f'{REQUIRE_VARIABLE}=1 and the two hosts cannot be made: {error}')
        pytest.skip(f'the two hosts cannot be made here: {error}')


@pytest.fixture
def veth_hosts(tmp_path):
    """Yield the two hosts joined by a veth pair; deleted after the test, failed or not."""
    hosts = _make_hosts('v', 'veth', tmp_path)
    try:
        yield hosts
    finally:
        hosts.close()


@pytest.fixture
def netem_hosts(tmp_path):
    """Yield the two hosts joined by a 5 ms, 1 % loss link without multicast; then delete them.

    Discovery as docs/two-hosts.md recommends: LOCALHOST with the other host as static peer.
    """
    hosts = _make_hosts('n', 'netem', tmp_path, delay_s=0.005, loss=0.01, seed=0,
                        discovery='LOCALHOST')
    try:
        yield hosts
    finally:
        hosts.close()


@pytest.fixture
def server_hosts(tmp_path):
    """Yield the two hosts joined by a link without multicast, to find each other by a server."""
    hosts = _make_hosts('d', 'netem', tmp_path, discovery='server')
    try:
        yield hosts
    finally:
        hosts.close()


def _mean_condition(model_file, phase, name):
    model = TaskModel.load(model_file)[phase]
    return float(model.training.conditions_mean[list(model.condition_names).index(name)])


def _processes(hosts, domain, log_dir, model_file):
    """Return the nodes of both hosts (not started), the tracker simulator first."""
    def node(host, name, **options):
        env = dict(hosts.ros_env(host), **options.pop('env', {}))
        return RosProcess(name, domain, log_dir, prefix=hosts.prefix(host), env=env, **options)

    link = str(log_dir / 'tracker')
    x, z = (_mean_condition(model_file, 'toss', name) for name in ('start.x', 'start.z'))
    home = [x, 0.0, z]
    # The segmenter's phases are the performer's: the world must hear only the server's. (A
    # namespace would do it too, but then the package's YAML, keyed by /phase_segmenter, would
    # not apply.)
    recording = {name: f'recording/{name}' for name in ('phase', 'segment', 'events')}
    return [
        node(SENSING, 'polhemus_sim', command=[executable('polhemus_sim'), '--link', link]),
        node(SENSING, 'polhemus_driver', params_file=config_file('polhemus_driver.yaml'),
             params={'port': link, 'autostart': True}),
        node(SENSING, 'phase_segmenter', params_file=config_file('phase_segmenter.yaml'),
             remaps=recording),
        node(SENSING, 'juggling_world', params_file=config_file('juggling_world.yaml'),
             params={'catch_height': _mean_condition(model_file, 'catch', 'end.z')}),
        node(ROBOT, 'arm_sim', params_file=config_file('arm_sim.yaml'),
             params={'initial_position': home}),
        node(ROBOT, 'trajectory_server', params_file=config_file('trajectory_server.yaml'),
             params={**robot_parameters('trajectory_server'), 'model_file': model_file}),
    ]


def _wait(predicate, timeout, what, processes):
    end = time.monotonic() + timeout
    while not predicate():
        for proc in processes:
            if not proc.alive():
                pytest.fail(f'{proc.name} exited ({proc.proc.returncode}) while waiting for '
                            f'{what}:\n{proc.tail(40)}')
        if time.monotonic() > end:
            logs = '\n'.join(f'--- {p.name}\n{p.tail(15)}' for p in processes)
            pytest.fail(f'timed out after {timeout:.0f} s waiting for {what}\n{logs}')
        time.sleep(0.05)


def run_loop(hosts, domain, log_dir, model_file):
    """Run CYCLES cycles across `hosts`; return the robot PC's record and the link's traffic."""
    nodes = _processes(hosts, domain, log_dir, model_file)
    out = log_dir / 'probe.json'
    probe = RosProcess('probe', domain, log_dir, prefix=hosts.prefix(ROBOT),
                       env=hosts.ros_env(ROBOT), command=[
                           sys.executable, str(PROBE), '--out', str(out), '--cycles',
                           str(CYCLES), '--timeout', '70'])
    before = {host: hosts.counters(host) for host in (SENSING, ROBOT)}
    started = []
    try:
        for proc in nodes:
            started.append(proc.start())
            if proc.name == 'polhemus_sim':
                _wait(lambda: os.path.exists(log_dir / 'tracker'), 20.0, 'the tracker link',
                      started)
        started.append(probe.start())
        _wait(lambda: not probe.alive(), 100.0, f'{CYCLES} cycles across the link', nodes)
        after = {host: hosts.counters(host) for host in (SENSING, ROBOT)}
    finally:
        for proc in reversed(started):
            proc.stop()
    logs = '\n'.join(f'--- {p.name}\n{p.tail(20)}' for p in started)
    assert out.exists(), f'the probe wrote no record\n{logs}'
    record = json.loads(out.read_text())
    assert record['exit'] == 0, f'{record.get("error")}\n{logs}'
    traffic = {host: {key: after[host][key] - before[host][key] for key in after[host]}
               for host in after}
    return record, traffic, logs


def _windows(phases, name):
    """Return (start, end) of each run of phase `name`: the server's stamps [ns].

    The stamps are the server's clock, as the DDS timestamps of what it writes are: a plan
    written between a phase's start and end belongs to it, whichever message the probe got
    first.
    """
    windows, opened = [], None
    for _, kind, phase, stamp in phases:
        if phase != name:
            continue
        if kind == 'start':
            opened = stamp
        elif opened is not None:
            windows.append((opened, stamp))
            opened = None
    return windows


def _replans(record, phases):
    """Yield (phase, window index, cartesian record) of each replan sent in one of `phases`.

    A phase's first plan is stamped at its start; a replan from its hand-off, later.
    """
    for phase in phases:
        windows = _windows(record['phase'], phase)
        for cart in record['cartesian']:
            stamp, written = cart[1], cart[6]
            window = next((i for i, (t0, t1) in enumerate(windows)
                           if t0 <= written <= t1 and stamp != t0), None)
            if window is not None:
                yield phase, window, cart


def _ends_at(target, cart):
    """Whether the plan `cart` ends at `target`, in x and z (a replan ends at its target)."""
    return abs(target[1] - cart[3]) < 1e-6 and abs(target[3] - cart[5]) < 1e-6


def latencies(record):
    """Pair each corrected trajectory with the target that caused it; return the delays [s].

    A corrected trajectory is a ``cartesian_trajectory`` the server wrote while the world's
    phase ran, other than the phase's first plan, ending at a target of this cycle that DDS
    had received on the robot PC before it. The first arrival of that target is the cause (the
    world republishes a target that did not move). The ``joint_trajectory`` of the same stamp
    is what the arm executes. The delays are differences of DDS timestamps: when the world
    wrote the target (sensing PC), when DDS received it on the robot PC, and when the server
    wrote the joint trajectory.

    Returns
    -------
    dict
        ``total`` (the world's target to the server's joint trajectory), ``link`` (the
        target's crossing), ``server`` (its reception to the joint trajectory), arrays (k,)
        [s]; ``corrected``, how many corrected trajectories there were, paired or not.
    """
    written = {}
    for _, stamp, _, source, _ in record['joint']:
        written.setdefault(stamp, source)
    windows = _windows(record['phase'], WORLD_PHASE)
    total, link, server, corrected = [], [], [], 0
    for _, window, cart in _replans(record, (WORLD_PHASE,)):
        corrected += 1
        # This cycle's targets only: the previous catch ended before this toss.
        after = windows[window - 1][1] if window else -math.inf
        cause = next((r for r in record['target']
                      if after < r[6] <= cart[6] and _ends_at(r, cart)), None)
        if cause is None or cart[1] not in written:
            continue
        source, received, done = cause[5], cause[6], written[cart[1]]
        total.append((done - source) * 1e-9)
        link.append((received - source) * 1e-9)
        server.append((done - received) * 1e-9)
    return {'total': np.array(total), 'link': np.array(link), 'server': np.array(server),
            'corrected': corrected}


def retargeted_elsewhere(record):
    """Return (phase, cycle) of each replan of another phase than the world's toward a target.

    The world's targets are meant for the phase it times. One the server handles after the
    catch event (its queue behind, on a loaded machine) replans the running phase, the return,
    toward the catch point instead of home, and the next toss starts from there.
    """
    return [(phase, window + 1) for phase, window, cart in _replans(
        record, ('toss', 'down', 'return'))
        if any(_ends_at(r, cart) for r in record['target'])]


def check_loop(robot, logs):
    """Assert the run juggled every cycle across the link; return its latencies and figures."""
    outcome = robot['outcome']
    assert outcome['success'], outcome['message'] + logs
    assert outcome['cycles_completed'] == CYCLES, logs
    names = [name for _, name, _ in robot['events']]
    timeline = [(round(t - robot['run_started'], 3), name) for t, name, _ in robot['events']]
    # The world (sensing PC) saw the arm (robot PC) toss and catch: ee_pose crossed the link,
    # and its events crossed back.
    assert names.count('toss') == CYCLES, timeline
    stale = retargeted_elsewhere(robot)
    assert names.count('catch') == CYCLES, (
        f'{timeline}; plans of other phases sent to a catch target (a stale target the server '
        f'handled after the catch): {stale}\n{logs}')
    delays = latencies(robot)
    # The moving catch target replans the catch in every cycle, across the link.
    assert delays['total'].size >= CYCLES, (delays, outcome, logs)
    error = np.array(robot['tracking_error'])
    assert error.size > 100
    count, first, last = robot['tracker']
    run_s = robot['run_ended'] - robot['run_started']
    figures = {
        'catches': names.count('catch'), 'replans': outcome['replans'],
        'retargeted_elsewhere': len(stale),
        'corrected': delays['corrected'], 'paired': int(delays['total'].size),
        'total_ms': _quantiles(delays['total']), 'link_ms': _quantiles(delays['link']),
        'server_ms': _quantiles(delays['server']),
        'tracking_rms_mm': round(float(np.sqrt(np.mean(error ** 2))) * 1e3, 2),
        'ee_pose': robot['ee_pose'], 'run_s': round(run_s, 2),
        'connected_s': round(robot['connected_s'], 2),
        'tracker_hz': round((count - 1) / (last - first), 1) if count > 1 else 0.0,
        'cpu': f'{_cpu()}, load average {os.getloadavg()[0]:.1f}',
        'load': round(os.getloadavg()[0], 2)}
    # The tracker's stream reached the robot PC as well.
    assert count > 100, figures
    return delays, figures


def _quantiles(values):
    if not values.size:
        return None
    return {name: round(float(np.quantile(values, q)) * 1e3, 1)
            for name, q in (('median', 0.5), ('p90', 0.9), ('max', 1.0))}


def _cpu():
    for line in pathlib.Path('/proc/cpuinfo').read_text().splitlines():
        if line.startswith('model name'):
            return line.split(':', 1)[1].strip()
    return 'unknown CPU'


#: A file the tests append their figures to, one JSON line a loop test
#: (``scripts/record_two_hosts.py`` sets it and makes docs/results/two_hosts.json of them).
FIGURES_VARIABLE = 'MOTION_MODEL_TWOHOST_FIGURES'


def _report(title, figures, traffic, link=None):
    print(f'\n{title}: {json.dumps(figures)}\n  traffic: {json.dumps(traffic)}'
          + (f'\n  link: {json.dumps(link)}' if link else ''))
    out = os.environ.get(FIGURES_VARIABLE)
    if out:
        with open(out, 'a', encoding='utf-8') as lines:
            lines.write(json.dumps({'link': title, 'figures': figures, 'traffic': traffic,
                                    'netem': link}) + '\n')


@pytest.mark.timeout(150)
def test_the_loop_juggles_across_a_veth_link(veth_hosts, domain_id, tmp_path, model_file):
    robot, traffic, logs = run_loop(veth_hosts, domain_id, tmp_path, model_file)
    delays, figures = check_loop(robot, logs)
    _report('veth', figures, traffic)
    # DDS crossed the veth, not the loopback or shared memory: every hand pose the arm sent
    # went over it to the world (an RTPS packet of at least 100 bytes each).
    assert traffic[ROBOT]['tx_bytes'] > 100 * robot['ee_pose'] > 100 * 1000, traffic
    # A quiet link: under a millisecond when DDS's receiving thread gets a core at once, up to
    # 13 ms at the median when the loaded machine makes it wait; 50 ms, as for the impaired
    # link, would be a link's fault.
    assert np.median(delays['link']) < 0.05, figures
    # The target reaches the arm's plan while the catch can still use it. The bound leaves
    # room for a loaded machine, where the server's queue, not the link, sets the delay
    # (30-110 ms at load averages of 4-10 on 2 cores; docs/two-hosts.md).
    assert np.median(delays['total']) < 0.25, figures


@pytest.mark.timeout(150)
def test_the_loop_juggles_across_a_link_with_delay_and_loss(netem_hosts, domain_id, tmp_path,
                                                            model_file):
    robot, traffic, logs = run_loop(netem_hosts, domain_id, tmp_path, model_file)
    delays, figures = check_loop(robot, logs)
    netem_hosts.close()     # the link's statistics are written when it stops
    link = netem_hosts.link_stats()
    _report('netem 5 ms, 1 %', figures, traffic, link)
    assert link is not None, 'the user-space link wrote no statistics'
    sent = sum(d['packets'] for d in link['directions'].values())
    lost = sum(d['lost'] for d in link['directions'].values())
    multicast = sum(d['multicast_dropped'] for d in link['directions'].values())
    # The link did what it was asked: about 1 % lost of the thousands of packets it carried.
    # LOCALHOST with a static peer sends no multicast at all: the hosts found each other by
    # unicast, and asked nothing of the rest of the network.
    assert sent > 5000, link
    assert 0.003 < lost / sent < 0.03, link
    assert multicast == 0, link
    # Every target went through the link's delay: DDS took the link, nothing else. A lost
    # packet costs a retransmission, but the typical crossing stays near the delay.
    assert delays['link'].min() >= 0.005, figures
    assert np.median(delays['link']) < 0.05, figures
    # The loop holds: the same bound as over the quiet link.
    assert np.median(delays['total']) < 0.25, figures


# Counts the arm's poses that reach this host within SECONDS; prints the count.
_LISTENER = """
import sys, time, rclpy
from geometry_msgs.msg import PoseStamped
from motion_model.nodes._common import SENSOR
seconds, enough = float(sys.argv[1]), int(sys.argv[2])
rclpy.init()
node = rclpy.create_node('pose_listener')
poses = []
node.create_subscription(PoseStamped, 'ee_pose', poses.append, SENSOR)
end = time.monotonic() + seconds
while time.monotonic() < end and len(poses) < enough:
    rclpy.spin_once(node, timeout_sec=0.05)
print(len(poses), flush=True)
"""


@pytest.mark.timeout(90)
def test_a_discovery_server_connects_hosts_where_multicast_does_not_pass(
        server_hosts, domain_id, tmp_path):
    import shutil

    fastdds = shutil.which('fastdds')
    assert fastdds, 'the fastdds tool (Fast DDS CLI) is not on PATH: the wheels install it'
    hosts = server_hosts
    address, port = DISCOVERY_SERVER.split(':')
    started = []

    def start(name, host, command, env):
        proc = RosProcess(name, domain_id, tmp_path, prefix=hosts.prefix(host), env=env,
                          command=command)
        started.append(proc.start())
        return proc

    try:
        start('discovery_server', SENSING, [fastdds, 'discovery', '-l', address, '-p', port],
              hosts.ros_env(SENSING))
        start('arm_sim', ROBOT, [executable('arm_sim'), '--ros-args', '--params-file',
                                 config_file('arm_sim.yaml')], hosts.ros_env(ROBOT))
        # Told of the server, a node on the sensing PC gets the arm's poses; one that relies on
        # multicast (the same ROS settings without the server) does not: the link drops it.
        told = start('told', SENSING, [sys.executable, '-c', _LISTENER, '20', '200'],
                     hosts.ros_env(SENSING))
        untold = start('untold', SENSING, [sys.executable, '-c', _LISTENER, '5', '1'],
                       {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
        _wait(lambda: not told.alive() and not untold.alive(), 40.0, 'the two listeners',
              started[:2])
    finally:
        for proc in reversed(started):
            proc.stop()
    logs = '\n'.join(f'--- {p.name}\n{p.tail(10)}' for p in started)
    assert told.output().split()[-1:] == ['200'], logs
    assert untold.output().split()[-1:] == ['0'], logs
    hosts.close()   # the link writes its statistics when it stops
    link = hosts.link_stats()
    assert link is not None and sum(
        d['multicast_dropped'] for d in link['directions'].values()) > 0, link
