"""`motion-model soak` (`make soak`): the simulated loop for a long while, with faults injected.

Runs the loop `motion-model demo` runs (juggling_world, arm_sim and trajectory_server as
separate processes, with the package's config YAML) next to the recording set-up of
record_demonstrations.launch.py (polhemus_driver on a simulated tracker, polhemus_sim, and
phase_segmenter; in the namespace ``/recording``, so that their ``phase`` and ``events`` stay
apart from the loop's). It keeps an ``~/execute_task`` goal running (a few cycles each; when one
ends, for whatever reason, the next is sent) and injects faults at seeded random times
(:mod:`~motion_model.testing.soak.faults`).

Every kind comes at least once (the first round is a shuffle of all of them), none in the
last `tail` of the run, which is left for the loop to show that it resumed. The report (a
table on stdout and a JSON file) has the crashes, the tracebacks in the nodes' logs, the
resident memory of each node after the warm-up and at the end, the joint trajectories sent
beyond the URDF's limits, the cycles and catches, and per fault kind the time from the fault's
end to the next catch of a ball tossed after it and to the next cycle (for the tracker, to its
next pose). The exit code is 1 when a target is missed (see
:data:`~motion_model.testing.soak.report.TARGETS`), 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import pathlib
import signal
import sys
import time
from typing import Any, Callable, Dict, List, TYPE_CHECKING

from motion_model.core.segmentation import TaskSpec
from motion_model.demo import loop_config
from motion_model.demo import run as demo
from motion_model.testing import records
from motion_model.testing.record_runs import MEASURES
from motion_model.testing.soak.faults import corrupt_copies, FaultInjector
from motion_model.testing.soak.processes import NODES, RECORDING_NS, SoakNodes
from motion_model.testing.soak.report import (fault_summary, record_figures, RESUME_DEADLINE_S,
                                              table_lines, targets)
from motion_model.testing.soak.schedule import (Fault, first_after, first_fresh_catch, schedule,
                                                SoakError)
import numpy as np

if TYPE_CHECKING:
    from motion_model.testing.soak.goals import Goals
    from motion_model.testing.soak.watcher import Watcher

__all__ = ['Soak', 'STALL_S', 'COMMAND', 'add_arguments', 'run']

# A goal that runs this long without a phase starting or ending is a stall: cancelled and
# forgotten, so that the rest of the soak goes on [s].
STALL_S = 30.0


class Soak:
    """The processes, the watcher, the faults: one soak run (see :func:`run`)."""

    def __init__(self, args: argparse.Namespace, out: pathlib.Path, model_path: pathlib.Path,
                 domain: int) -> None:
        self.args = args
        self.domain = domain
        self.log_dir = out / 'logs'
        self.rng = np.random.default_rng(args.seed)
        self.t0 = time.monotonic()
        self.nodes = SoakNodes(domain, self.log_dir,
                               loop_config.loop_overrides(model_path, args.seed, args.task),
                               (out / 'tracker', out / 'tracker.sock', args.seed), args.warmup,
                               self.clock)
        self.kinematics = loop_config.arm_kinematics()
        # The links' lengths from the chain's points: the annulus the planar arm reaches.
        points = self.kinematics.chain_points(np.zeros(self.kinematics.size))
        links = np.linalg.norm(np.diff(points, axis=0), axis=1)
        home = np.array(loop_config.yaml_parameters('arm_sim')['initial_position'], dtype=float)
        self.faults = FaultInjector(
            self, self.rng, model_path, corrupt_copies(model_path, out, args.seed), home[[0, 2]],
            (max(0.0, 2.0 * float(links.max()) - float(links.sum())), float(links.sum())))
        self.stalls: List[Dict[str, Any]] = []
        self._watcher: Watcher | None = None
        self._goals: Goals | None = None

    def clock(self) -> float:
        """Return the seconds since the run started."""
        return time.monotonic() - self.t0

    @property
    def watcher(self) -> Watcher:
        """Return the soak's node (once the processes are up)."""
        if self._watcher is None:
            raise SoakError('the soak has not started its watcher yet')
        return self._watcher

    @property
    def goals(self) -> Goals:
        """Return the goals kept running (once the run's clock runs)."""
        if self._goals is None:
            raise SoakError('the soak has not started its goals yet')
        return self._goals

    # -- spinning ----------------------------------------------------------------------------
    def maintain(self) -> None:
        """Between and during faults: watch the processes, keep a goal running, sample RSS."""
        demo.INTERRUPT.check()
        restarted = self.nodes.check_children()
        goals = self._goals
        if goals is None:       # the run has not started: its clock does not run yet
            return
        if 'trajectory_server' in restarted:
            goals.lost()        # its goal died with it: the next goes to the new one
        self.check_stall()
        goals.maintain(self.clock())
        self.nodes.sample_memory()

    def check_stall(self) -> None:
        """Cancel and forget a goal under which nothing happened for STALL_S."""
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
        end = time.monotonic() + seconds
        while True:
            self.maintain()
            left = end - time.monotonic()
            if left <= 0:
                return
            self.watcher.spin(min(0.02, left))

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Spin until `predicate()` or `timeout` seconds passed; return whether it held."""
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return False
            self.maintain()
            self.watcher.spin(0.02)
        return True

    # -- the whole run -----------------------------------------------------------------------
    def run(self) -> Dict[str, Any]:
        """Start everything, inject the faults, stop everything; return the report."""
        # Imported here, not above: the command imports this module, and fit, generate,
        # inspect, train and --help need no ROS runtime (see motion_model.demo.run).
        from motion_model.testing.soak.goals import Goals
        from motion_model.testing.soak.watcher import Watcher

        args = self.args
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for name in NODES:
            self.nodes.start(name)
        os.nice(demo.MONITOR_NICENESS)
        last = TaskSpec.load(args.task).phases[-1]
        server = loop_config.yaml_parameters('trajectory_server')
        hand_limits = (float(server.get('max_velocity', 0.0)),
                       float(server.get('max_acceleration', 0.0)))
        self._watcher = watcher = Watcher(
            self.domain, self.kinematics, self.clock, last.name,
            [criterion.reason for criterion in last.end], hand_limits,
            f'{RECORDING_NS}/tracker/pose_1')
        demo.INTERRUPT.deferred = True
        faults: List[Fault] = []
        try:
            if not self.wait(watcher.loop_ready, args.startup_timeout):
                raise SoakError(f'the loop did not connect within {args.startup_timeout:g} s; '
                                f'see the logs in {self.log_dir}')
            if not self.wait(lambda: watcher.tracker_poses > 0, args.startup_timeout):
                raise SoakError(f'no tracker pose within {args.startup_timeout:g} s; see '
                                f"{self.nodes.running('polhemus_driver').log_path}")
            self.spin_for(demo.SETTLE_S)
            print(f'soak: started the loop and the recording set-up on ROS_DOMAIN_ID '
                  f'{self.domain} in {self.clock():.1f} s (logs in {self.log_dir})', flush=True)
            # The run's clock starts with the first goal; the warm-up counts from there.
            self.t0 = time.monotonic()
            self.nodes.restart_clock()
            self._goals = goals = Goals(watcher, np.random.default_rng(args.seed + 1))
            duration = args.minutes * 60.0
            faults = schedule(self.rng, duration, args.warmup, args.tail, args.fault_interval)
            for fault in faults:
                self.spin_for(max(0.0, fault.at_s - self.clock()))
                self.faults.inject(fault)
            self.spin_for(max(0.0, duration - self.clock()))
            self.nodes.sample_end()
            goals.paused = True
            if goals.active is not None:
                future = goals.active.cancel_goal_async()
                self.wait(future.done, 5.0)
            self.spin_for(0.5)
            run_s = self.clock()
        finally:
            demo.INTERRUPT.deferred = False
            self.nodes.resume()
            watcher.close()
            self.nodes.close()
        return self.report(faults, run_s)

    def report(self, faults: List[Fault], run_s: float) -> Dict[str, Any]:
        """Return the JSON report of a finished run."""
        watcher, goals = self.watcher, self.goals
        for fault in faults:
            if fault.injected:
                fault.resume_catch_s = first_fresh_catch(watcher.tosses, watcher.catches,
                                                         fault.ended_s)
                fault.resume_cycle_s = first_after(watcher.cycles, fault.ended_s)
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
            'goals': dict(goals.stats), 'goal_results': goals.results,
            'stalls': self.stalls, **self.nodes.report(), 'limits': watcher.limits,
            'faults': [dataclasses.asdict(f) for f in faults],
            'fault_summary': fault_summary(faults),
        }
        report['targets'] = targets(report)
        return report


# -- command line ----------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the soak's own options to `parser` (the shared ones: :data:`COMMAND`)."""
    parser.add_argument('--minutes', type=float, default=30.0,
                        help='length of the run from the first goal [min]')
    parser.add_argument('--seed', type=int, default=0,
                        help="seed of the fault schedule, the server's targets and the goals")
    parser.add_argument('--out', default='out/soak',
                        help='output directory (the report, the logs, the broken models)')
    parser.add_argument('--report', default=None,
                        help='JSON report file (default: OUT/soak_report.json)')
    parser.add_argument('--record', default=None, metavar='RECORD.json',
                        help='also write the record of the figures (docs/results/, stamped '
                        'with the commit, the CPU and the load) that the README quotes')
    parser.add_argument('--warmup', type=float, default=20.0,
                        help="seconds after its start before a node's first memory sample and "
                        'before the first fault')
    parser.add_argument('--tail', type=float, default=20.0,
                        help='seconds at the end without faults, for the loop to resume')
    parser.add_argument('--fault-interval', type=float, default=15.0,
                        help='mean seconds between faults (shorter when needed to fit every '
                        'kind once)')


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if not args.minutes > 0:
        parser.error('--minutes must be positive')
    if args.warmup < 0 or args.tail < 0 or not args.fault_interval > 0:
        parser.error('--warmup and --tail must be >= 0, --fault-interval > 0')
    if args.tail < RESUME_DEADLINE_S:
        # The last fault must have the time the loop is given to resume.
        parser.error(f'--tail must be at least the resume deadline, {RESUME_DEADLINE_S:g} s')


def run(args: argparse.Namespace) -> int:
    """Run the soak with the parsed options; return the exit code."""
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report_path = pathlib.Path(args.report) if args.report else out / 'soak_report.json'
    signal.signal(signal.SIGINT, demo.INTERRUPT.handle)
    signal.signal(signal.SIGTERM, demo.INTERRUPT.handle)
    started = records.stamp(pathlib.Path.cwd(), MEASURES) if args.record else None
    try:
        schedule(np.random.default_rng(0), args.minutes * 60.0, args.warmup, args.tail,
                 args.fault_interval)   # too short a run fails here, before anything starts
        if args.model is None:
            model_path, _, _ = demo.train(args, out, report=False)
        else:
            model_path = pathlib.Path(args.model)
        report = Soak(args, out, model_path, args.domain_id).run()
    except (SoakError, demo.DemoError) as error:
        print(f'soak: FAILED: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('soak: interrupted; the child processes were stopped', file=sys.stderr)
        return 130
    report_path.write_text(json.dumps(report, indent=1, default=str))
    for line in table_lines(report):
        print(line)
    print(f'soak: report in {report_path}')
    if args.record:
        _write_record(args, report, started)
    missed = [name for name, entry in report['targets'].items() if not entry['met']]
    if missed:
        print(f"soak: targets missed: {', '.join(missed)}", file=sys.stderr)
        return 1
    return 0


def _write_record(args: argparse.Namespace, report: Dict[str, Any],
                  started: Dict[str, Any] | None) -> None:
    """Write the soak's record: its figures, and the report as the data they come from."""
    bag = getattr(args, 'bag', None)
    command = (f'motion-model soak --minutes {args.minutes:g} --seed {args.seed} '
               + (f'--bag {bag} ' if bag and not os.path.isabs(bag) else '')
               + f'--record {args.record}')
    # The report as its JSON file has it, without the paths of this machine.
    data = records.without_paths(json.loads(json.dumps(report, default=str)))
    records.write(pathlib.Path(args.record), pathlib.Path.cwd(), command, MEASURES,
                  record_figures(report), data, started)
    print(f'soak: record in {args.record}')


#: ``motion-model soak``: ``COMMAND.register(subparsers)``, ``COMMAND.main(argv)``.
COMMAND = loop_config.LoopCommand(
    'soak', 'run the simulated loop with faults injected, report what held', __doc__ or '',
    add_arguments, _check, run, startup_timeout_s=60.0)

if __name__ == '__main__':
    sys.exit(COMMAND.main())
