"""The trajectory server over DDS: setpoint rate and jitter, replanning latency, service, memory.

``trajectory_server`` runs as a separate process on a ROS domain of its own, with a model
fitted from synthetic demonstrations of the juggling task (``test/server/server_fixtures.py``)
and a copy of the task in which every phase ends when its plan is over, so the phases follow
each other at a steady pace whatever the load. A node in this process listens.

- Rate and jitter, at 200, 500 and 1000 Hz: an endless run, 4 s of setpoints after a
  warm-up. The rate counts setpoints per second of the server's own stamps (the tick times);
  the jitter is |stamp period - 1 / rate| (median and p99) [ms].
- Latency at 200 Hz: 110-115 ms into each phase (uniformly between two ticks), a target 3 cm
  from the planned end is published; the latency runs from the publication to the arrival
  here of the first setpoint that differs from the plan published before (the first row of
  the new plan after the hand-off), on the system clock both processes share. Target
  (issue 4): p99 < one period + 2 ms = 7 ms.
- Service: round trip of ``~/generate_trajectory`` for a 200-sample trajectory of the toss
  with a final vertical velocity (median of 200 calls, each awaited before the next).
- Memory: the server's resident set (VmRSS) after the rate runs [MB], and its CPU use at each
  rate (user + system time over the measured window / wall time) [%].
"""

import os
import pathlib
import sys
import tempfile
import time
from typing import Any, Callable

from benchlib import Row
from motion_model.demo.processes import cpu_seconds
from motion_model.demo.robots import load_robot
import numpy as np
import yaml

REPO = pathlib.Path(__file__).resolve().parents[1]
TESTS = REPO / 'motion_model' / 'test'
sys.path.insert(0, str(TESTS))
sys.path.insert(0, str(TESTS / 'server'))

from ros_harness import config_file, RosProcess  # noqa: E402, I100 (after the path)
from server_fixtures import load_spec, synthetic_model  # noqa: E402, I100

GROUP = 'server'
RATES = (200.0, 500.0, 1000.0)
MEASURE_S = 4.0
N_TARGETS = 40


def _domain() -> int:
    return 1 + (os.getpid() * 53 + 7) % 200


class _Listener:
    """An rclpy node in a private context, with the server's topics and a spin helper."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node(f'bench_server_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise TimeoutError(f'timed out after {timeout} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.01)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def _stamp(msg: Any) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _rss_mb(pid: int) -> float:
    with open(f'/proc/{pid}/status', encoding='ascii') as status:
        for line in status:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f'no VmRSS for process {pid}')


def _files(directory: pathlib.Path) -> tuple[str, str]:
    """Write the model and the steady task file; return their paths."""
    spec = load_spec()
    model_path = directory / 'model.json'
    synthetic_model(spec).save(model_path)
    data = spec.to_dict()
    for phase in data['phases']:
        phase['end'] = [{'criterion': 'tau_complete'}]
    task_path = directory / 'task.yaml'
    task_path.write_text(yaml.safe_dump(data))
    return str(model_path), str(task_path)


def _server(directory: pathlib.Path, domain: int, **params: Any) -> RosProcess:
    model_file, task_file = _files(directory)
    # No arm here: the run_on_activate run must not wait for one (start_wait_s). The setpoint
    # stream is what is timed: the stream output mode (the default sends whole trajectories),
    # set up for a controller that follows the stream, which needs no hand-off lead (that is
    # for a controller executing a trajectory sent earlier: 50 ms of it stay as they were).
    return RosProcess('trajectory_server', domain, directory,
                      params_file=config_file('trajectory_server.yaml'),
                      params={**load_robot('planar').node_parameters('trajectory_server'),
                              'model_file': model_file, 'task_file': task_file,
                              'start_wait_s': 0.0, 'output_mode': 'stream',
                              'handoff_lead_s': 0.0, **params})


def rate_and_jitter(rate: float, directory: pathlib.Path) -> tuple[list[Row], float]:
    """Return the rate rows at one setpoint rate and the server's RSS [MB] after it."""
    from geometry_msgs.msg import PoseStamped

    domain = _domain()
    listener = _Listener(domain)
    stamps: list[float] = []
    listener.node.create_subscription(PoseStamped, 'setpoint',
                                      lambda msg: stamps.append(_stamp(msg)), 1000)
    try:
        with _server(directory, domain, rate_hz=rate, run_on_activate=True, cycles=0) as proc:
            assert proc.proc is not None
            listener.spin_until(lambda: len(stamps) > rate, 20.0, 'setpoints')
            listener.spin_for(0.5)
            stamps.clear()
            cpu0, wall0 = cpu_seconds(proc.proc.pid), time.monotonic()
            listener.spin_for(MEASURE_S)
            cpu = (cpu_seconds(proc.proc.pid) - cpu0) / (time.monotonic() - wall0)
            rss = _rss_mb(proc.proc.pid)
    finally:
        listener.close()
    t = np.array(stamps)
    achieved = (len(t) - 1) / (t[-1] - t[0])
    jitter_ms = np.abs(np.diff(t) - 1.0 / rate) * 1e3
    label = f'{rate:g} Hz'
    rows = [
        Row(GROUP, f'setpoint rate at {label}', achieved, 'Hz', f'> {0.99 * rate:g}'),
        Row(GROUP, f'period jitter median at {label}', float(np.median(jitter_ms)), 'ms',
            None),
        Row(GROUP, f'period jitter p99 at {label}', float(np.percentile(jitter_ms, 99)), 'ms',
            None),
        Row(GROUP, f'server CPU at {label}', 100.0 * cpu, '%', None),
    ]
    return rows, rss


def target_latency(directory: pathlib.Path) -> list[Row]:
    """Latency from a target message to the first setpoint of the replanned phase."""
    from geometry_msgs.msg import PointStamped, PoseStamped
    from motion_model_interfaces.msg import PhaseEvent
    from nav_msgs.msg import Path
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    domain = _domain()
    listener = _Listener(domain)
    node = listener.node
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    state: dict[str, Any] = {'starts': 0, 'path': None, 'old': None, 'sent': None,
                             'latencies': []}

    def on_phase(msg: PhaseEvent) -> None:
        if msg.kind == PhaseEvent.START:
            state['starts'] += 1

    def on_path(msg: Path) -> None:
        state['path'] = msg

    def on_setpoint(msg: PoseStamped) -> None:
        now = time.time()
        old, sent = state['old'], state['sent']
        if old is None or sent is None:
            return
        times, positions = old
        row = min(int(np.searchsorted(times, _stamp(msg) + 0.0025)) - 1, len(times) - 1)
        p = msg.pose.position
        if abs(p.x - positions[row, 0]) > 1e-7 or abs(p.z - positions[row, 1]) > 1e-7:
            state['latencies'].append(now - sent)
            state['old'] = state['sent'] = None

    node.create_subscription(PhaseEvent, 'phase', on_phase, latched)
    node.create_subscription(Path, 'planned_path', on_path, latched)
    node.create_subscription(PoseStamped, 'setpoint', on_setpoint, 1000)
    publisher = node.create_publisher(PointStamped, 'target', 10)
    rng = np.random.default_rng(0)
    try:
        with _server(directory, domain, rate_hz=200.0, run_on_activate=True, cycles=0,
                     target_deadband_m=0.0):
            listener.spin_until(lambda: state['starts'] > 1 and state['path'] is not None,
                                20.0, 'the first phases')
            while len(state['latencies']) < N_TARGETS:
                starts = state['starts']
                listener.spin_until(lambda: state['starts'] > starts, 10.0, 'a phase start')
                # The path timer (10 Hz) has published this phase's plan by then; the random
                # part puts the target anywhere between two ticks.
                listener.spin_for(0.11 + float(rng.uniform(0.0, 0.005)))
                path = state['path']
                times = np.array([_stamp(p) for p in path.poses])
                positions = np.array([[p.pose.position.x, p.pose.position.z]
                                      for p in path.poses])
                target = PointStamped()
                target.header.frame_id = 'world'
                target.point.x = float(positions[-1, 0] + 0.03)
                target.point.z = float(positions[-1, 1] - 0.02)
                state['old'] = (times, positions)
                state['sent'] = time.time()
                publisher.publish(target)
                listener.spin_until(lambda: state['sent'] is None, 2.0, 'the corrected setpoint')
    finally:
        listener.close()
    latencies = np.array(state['latencies']) * 1e3
    return [
        Row(GROUP, 'target -> corrected setpoint median at 200 Hz',
            float(np.median(latencies)), 'ms', None),
        Row(GROUP, 'target -> corrected setpoint p99 at 200 Hz',
            float(np.percentile(latencies, 99)), 'ms', '< 7'),
    ]


def service_round_trip(directory: pathlib.Path, calls: int = 200) -> list[Row]:
    """Median round trip of a 200-sample constrained generate_trajectory call."""
    from motion_model_interfaces.srv import GenerateTrajectory

    domain = _domain()
    listener = _Listener(domain)
    model = synthetic_model(load_spec())
    request = GenerateTrajectory.Request(
        phase='toss', conditions=model['toss'].training.conditions_mean.tolist(),
        duration=199 / 200.0, sample_rate=200.0, final_velocity_names=['z'],
        final_velocity_values=[1.0], free_conditions=['end.x', 'end.z'])
    client = listener.node.create_client(GenerateTrajectory,
                                         '/trajectory_server/generate_trajectory')
    samples = []
    try:
        with _server(directory, domain):
            if not client.wait_for_service(timeout_sec=20.0):
                raise TimeoutError('generate_trajectory did not come up')
            for i in range(calls + 10):
                start = time.perf_counter()
                future = client.call_async(request)
                listener.spin_until(future.done, 5.0, 'a service answer')
                elapsed = time.perf_counter() - start
                response = future.result()
                if not response.success or len(response.time) != 200:
                    raise RuntimeError(f'generate_trajectory failed: {response.message}')
                if i >= 10:
                    samples.append(elapsed)
    finally:
        listener.close()
    return [Row(GROUP, 'generate_trajectory round trip (200 samples, constrained)',
                float(np.median(samples)) * 1e3, 'ms', '< 10')]


def run() -> list[Row]:
    """Run the server benchmarks (about a minute)."""
    rows: list[Row] = []
    rss = []
    with tempfile.TemporaryDirectory(prefix='bench_server_') as tmp:
        directory = pathlib.Path(tmp)
        for rate in RATES:
            rate_rows, memory = rate_and_jitter(rate, directory)
            rows += rate_rows
            rss.append(memory)
        rows += target_latency(directory)
        rows += service_round_trip(directory)
    rows.append(Row(GROUP, 'server resident memory (RSS)', max(rss), 'MB', '< 200'))
    return rows


if __name__ == '__main__':
    for row in run():
        print(row)
