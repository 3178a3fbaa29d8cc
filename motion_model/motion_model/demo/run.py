"""`motion-model demo` (`make demo`): train from the bundled bag, juggle in the simulated loop.

1. Trains the task model from the bundled demonstrations as
   `motion-model train BAG --task TASK -o out/model.json --report out/report` does
   (:func:`motion_model.training.train_task.train_task`).
2. Starts `juggling_world`, `arm_sim` and `trajectory_server` as separate processes on a
   private ROS_DOMAIN_ID (DDS confined to this machine), each with the package's config YAML;
   the demo's own overrides go on the command line as `-p name:=value`. With `--lockstep` the
   three run as nodes of this process in simulated time instead
   (:mod:`motion_model.demo.lockstep`): the figures are the same for a seed on any machine.
3. Asks the server (action `~/execute_task`) for N juggling cycles with random targets and
   durations drawn from the demonstrations, records what it reports from a node of its own
   (:mod:`motion_model.demo.monitor`), prints a line per cycle, a line per quality target
   (:func:`motion_model.demo.metrics.quality_targets`: release speed, catch x, shape distance,
   each with its target and ``met`` or ``NOT met``), the phase starts the server refused
   (`refused phases: 0`, or their count and reasons: a refused phase costs its cycle's ball,
   the server goes on with the next cycle), and a summary whose last line reads
   `demo: catches 19/20, tosses 20/20, tracking rms 4.1 mm, replans 37, shape distance 2.3 mm`.
4. Writes out/demo_trajectories.png (the robot's paths over the demonstrations, like the paper's
   Fig. 3) and out/demo_juggling.gif.

Exits non-zero with a message when a process dies or nothing happens within a timeout, and
always stops the child processes (SIGINT, then SIGKILL), Ctrl-C included.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import signal
import sys
import time
from typing import Any, Dict, List, Sequence, Tuple, TYPE_CHECKING

from motion_model.core import ModelError, TaskModel
from motion_model.core.execution import ExecutionError, TaskExecutor
from motion_model.core.segmentation import (EventCriterion, PositionReached, retargeted,
                                            segment_recording, TaskSpec)
from motion_model.demo import loop_config, pictures, reaching
from motion_model.demo.metrics import (cycle_metrics, demonstrated_catch_range,
                                       min_toss_speed, quality_targets, summarize)
from motion_model.demo.processes import cpu_seconds, NodeProcess
from motion_model.demo.report_text import cycle_line, refusal_line, summary_line, target_lines
from motion_model.demo.robots import load_robot, RobotDefinition, RobotError
from motion_model.demo.run_log import longest_gaps, save_log
from motion_model.demo.shape import ShapeTemplate
from motion_model.robot.joint_space import base_transform
from motion_model.training.pipeline import load_recordings, retargeted_recording
from motion_model.training.train_task import train_task, TRAINING_ERRORS
import numpy as np
import yaml

if TYPE_CHECKING:
    from motion_model.demo.monitor import Recorder

__all__ = ['COMMAND', 'run', 'train', 'DemoError']

# Wait this long after every node is seen before the run starts [s].
SETTLE_S = 1.5
# Niceness added to the demo's own process while it monitors the run.
MONITOR_NICENESS = 5


class DemoError(Exception):
    """The demo cannot go on; the message says why."""


def _override(text: str) -> Tuple[str, str, Any]:
    key, sep, value = text.partition('=')
    node, dot, name = key.partition('.')
    if not (sep and dot and node and name):
        raise argparse.ArgumentTypeError(f'expected NODE.NAME=VALUE, got {text!r}')
    parsed = yaml.safe_load(value)
    # A ROS parameter array has one type: [15, 7.5] is a double array, not a mixed list
    # (rclpy and the YAML parameter files refuse those).
    if (isinstance(parsed, list) and parsed
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in parsed)
            and any(isinstance(v, float) for v in parsed)):
        parsed = [float(v) for v in parsed]
    return node, name, parsed


def _apply_sets(sets: Sequence[Tuple[str, str, Any]], nodes: Dict[str, Dict[str, Any]]) -> None:
    """Apply the ``--set`` overrides to the nodes' parameters; an unknown node is an error.

    A whole number given for a parameter whose YAML default is a float is that float: rclpy
    refuses an integer for a double parameter (``rate=200`` means 200.0).
    """
    for node, name, value in sets:
        if node not in nodes:
            raise DemoError(f'--set {node}.{name}: no such node; expected one of '
                            f'{", ".join(nodes)}')
        default = loop_config.yaml_parameters(node).get(name)
        if (isinstance(default, float) and isinstance(value, int)
                and not isinstance(value, bool)):
            value = float(value)
        nodes[node][name] = value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the demo's own options to `parser` (the shared ones: :data:`COMMAND`)."""
    parser.add_argument('--out', default='out', help='output directory')
    parser.add_argument('--cycles', type=int, default=20, help='juggling cycles')
    parser.add_argument('--seed', type=int, default=0,
                        help="seed of the server's random targets and durations")
    parser.add_argument('--robot', default='planar',
                        help='the arm: a name of config/robots/ (planar, panda, ur5) or a '
                        'robot definition YAML; a retargeted one juggles the task scaled onto '
                        'it')
    parser.add_argument('--mode', choices=('trajectory', 'stream'), default='trajectory',
                        help='how the server sends the plan and the arm takes it: whole '
                        'phases (JointTrajectory) or the 200 Hz setpoint stream')
    parser.add_argument('--lockstep', action='store_true',
                        help='run the loop in one process in simulated time: deterministic for '
                        "a seed, independent of the machine's load")
    parser.add_argument('--gif-cycles', type=int, default=3, help='cycles shown in the GIF')
    parser.add_argument('--fps', type=int, default=12, help='frames per second of the GIF')
    parser.add_argument('--stall-timeout', type=float, default=15.0,
                        help='fail when no phase starts or ends for this long [s]')
    parser.add_argument('--no-pictures', action='store_true', help='skip the PNG and the GIF')
    parser.add_argument('--set', metavar='NODE.NAME=VALUE', action='append', default=[],
                        type=_override,
                        help='override a parameter of juggling_world, arm_sim or '
                        'trajectory_server (VALUE in YAML), e.g. juggling_world.catch_radius=0.06')
    parser.add_argument('--nice', type=int, default=0,
                        help='niceness of the three loop processes (negative: ahead of other '
                        'work on a busy machine; needs the permission to raise priority)')


def _check(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.cycles < 1:
        parser.error('--cycles must be at least 1')
    try:
        load_robot(args.robot)
    except RobotError as error:
        parser.error(f'--robot: {error}')


def robot_task(args: argparse.Namespace, out: pathlib.Path) -> RobotDefinition:
    """Point ``args.task`` at the task the robot runs: the demonstrated one, or retargeted.

    A retargeted robot's task file is written to ``out/<robot>_task.yaml``: the demonstrated
    task with every number scaled by its unit and the mapping recorded, which training applies
    to the recording (:mod:`motion_model.core.retarget`).
    """
    definition = load_robot(args.robot)
    if definition.retarget is not None:
        spec = TaskSpec.load(args.task)
        scaled = retargeted(spec, definition.retarget, name=f'{spec.name}_{definition.name}')
        path = out / f'{definition.name}_task.yaml'
        path.write_text(yaml.safe_dump(scaled.to_dict(), sort_keys=False))
        r = definition.retarget
        print(f'{definition.name}: the task retargeted ({path}): lengths x{r.scale:.3g}, '
              f'durations x{r.time_scale:.3g}, speeds x{r.velocity_scale:.3g}, accelerations '
              f'and gravity x{r.acceleration_scale:.3g}')
        args.task = str(path)
    return definition


# -- 1. training -----------------------------------------------------------------------------
def train(args: argparse.Namespace, out: pathlib.Path, report: bool = True
          ) -> Tuple[pathlib.Path, Dict[str, Any], Tuple[str, ...]]:
    """Train from the bag as `motion-model train` does; return the model file, demos, phases.

    Writes ``out/model.json`` and, with `report`, ``out/report``: the fit takes seconds, the
    report's figures half a minute on a busy machine (what `motion-model soak` skips). The
    demonstrations returned are the ones each phase was fitted on, per phase in task order.
    """
    try:
        trained = train_task([args.bag], args.task, out / 'model.json',
                             report=out / 'report' if report else None, progress=False)
    except TRAINING_ERRORS as error:
        raise DemoError(f'training from {args.bag} failed: {error}') from None
    for line in trained.summary_lines():
        print(line)
    phases = trained.result.phases
    demos = {name: [phase.demos[i] for i in phase.kept] for name, phase in phases.items()}
    return trained.model_path, demos, tuple(phases)


def demonstrations_from_bag(args: argparse.Namespace) -> Tuple[Dict[str, Any], Tuple[str, ...]]:
    """Segment the bag (no fit) for the pictures when a model file is given."""
    spec = TaskSpec.load(args.task)
    demos: Dict[str, List[Any]] = {p.name: [] for p in spec.phases}
    for rec in load_recordings([args.bag], pose_topic=spec.pose_topic,
                               events_topic=spec.events_topic, progress=False):
        if spec.retarget is not None:
            rec = retargeted_recording(rec, spec.retarget)       # as training maps it
        for segment in segment_recording(spec, rec.times, rec.positions, rec.events):
            if segment.valid:
                demos[segment.phase].append((segment.times - segment.times[0],
                                             segment.positions))
    return demos, tuple(spec.phase_names)


# -- 2. the processes ------------------------------------------------------------------------
def start_child(name: str, domain: int, log_dir: pathlib.Path, params: Dict[str, Any],
                nice: int = 0) -> NodeProcess:
    """Start node executable `name` with the package's YAML and `params` on `domain`."""
    config = loop_config.config_dir() / f'{name}.yaml'
    if not config.exists():
        raise DemoError(f'{config} not found: run `make env` first')
    try:
        child = NodeProcess(name, domain, log_dir, params_file=str(config), params=params,
                            nice=nice)
    except FileNotFoundError as error:
        raise DemoError(str(error)) from None
    return child.start()


class Interrupt:
    """A signal stops the demo: at once, or at the next check while rclpy is waiting.

    An exception raised inside rclpy's C++ code would come out as an unrelated error, so while
    the monitor spins the handler only sets a flag that :func:`check_children` turns into a
    KeyboardInterrupt.
    """

    def __init__(self) -> None:
        self.deferred = False
        self.requested = False

    def handle(self, signum: int, frame: Any) -> None:
        """Signal handler."""
        self.requested = True
        if not self.deferred:
            raise KeyboardInterrupt

    def check(self) -> None:
        """Raise KeyboardInterrupt if a signal arrived."""
        if self.requested:
            raise KeyboardInterrupt


INTERRUPT = Interrupt()


def check_children(children: Sequence[NodeProcess]) -> None:
    """Raise :class:`DemoError` with the process's last output if one has died."""
    INTERRUPT.check()
    for child in children:
        if not child.alive():
            code = child.proc.returncode if child.proc is not None else None
            raise DemoError(f'{child.name} exited with code {code}; its last '
                            f'output ({child.log_path}):\n{child.tail()}')


# -- 3. the run ------------------------------------------------------------------------------
def _wait(monitor: Any, children: Sequence[NodeProcess], predicate: Any, timeout: float,
          what: str) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        check_children(children)
        if time.monotonic() > end:
            raise DemoError(f'nothing happened: {what} not within {timeout:.0f} s')
        monitor.spin()


def _print_cycles(recorder: Recorder, args: argparse.Namespace, phase_order: Tuple[str, ...],
                  templates: Dict[str, ShapeTemplate], printed: int) -> int:
    """Print the line of every cycle finished since `printed`; return the new count."""
    starts = [t for t, p, k, _ in recorder.phases if p == phase_order[0] and k == 'start']
    # A cycle is over when its last phase ends, or when the next one starts (a cycle whose
    # phase the server refused has no last phase).
    finished = len(starts) - 1 if starts else 0
    if starts and any(p == phase_order[-1] and k == 'end' and t >= starts[-1]
                      for t, p, k, _ in recorder.phases):
        finished = len(starts)
    while printed < finished:
        # Only the finished cycle's window: the monitor must stay quick to keep up.
        window = recorder.log(since=starts[printed])
        metrics = cycle_metrics(window, phase_order[0], templates,
                                min_toss_speed(TaskSpec.load(args.task)))
        printed += 1
        if metrics:
            print(cycle_line(dataclasses.replace(metrics[0], index=printed), args.cycles,
                             phase_order), flush=True)
    return printed


def _run_lockstep(args: argparse.Namespace, overrides: Dict[str, Dict[str, Any]],
                  domain: int, phase_order: Tuple[str, ...],
                  templates: Dict[str, Any]) -> Tuple[Any, Any, float, Dict[str, Any], int]:
    """Juggle in lockstep in this process; return log, result, run time, cpu, lines printed."""
    # Imported here, not above: the command imports this module, and fit, generate, inspect,
    # train and --help need no ROS runtime (rclpy, its DDS libraries, the messages and the
    # nodes: 0.25 s of --help's 3 s on a busy 2-core EPYC).
    from motion_model.demo.lockstep import LockstepError, LockstepLoop

    t0 = time.monotonic()
    cpu0 = cpu_seconds(os.getpid())
    loop = LockstepLoop(loop_config.config_dir(), overrides, domain, mode=args.mode)
    # A signal only sets a flag while rclpy runs the callbacks; the loop checks it per step.
    INTERRUPT.deferred = True
    try:
        print(f'started juggling_world, arm_sim, trajectory_server in lockstep (one process, '
              f'simulated time) in {time.monotonic() - t0:.1f} s')
        run_started = time.monotonic()
        printed = 0
        recorder = loop.recorder

        def done_or_print() -> bool:
            nonlocal printed
            printed = _print_cycles(recorder, args, phase_order, templates, printed)
            INTERRUPT.check()
            return False

        loop.run_until(recorder.ready, 10.0)
        sent = recorder.action.send_goal_async(recorder.goal_type(phase='', cycles=args.cycles))
        loop.run_until(sent.done, 5.0)
        handle = sent.result()
        if handle is None or not handle.accepted:
            raise DemoError('trajectory_server rejected the execute_task goal')
        future = handle.get_result_async()
        sim_started = loop.now
        loop.run_until(lambda: future.done() or done_or_print(), 60.0 * args.cycles)
        loop.drain()
        wrapped = future.result()
        if wrapped is None:
            raise DemoError('trajectory_server sent no result for the execute_task goal')
        run_time = time.monotonic() - run_started
        simulated = loop.now - sim_started
        used = cpu_seconds(os.getpid())
        cpu: Dict[str, Any] = {'lockstep loop': _used(cpu0, used)}
        print(f'lockstep: {simulated:.1f} simulated s in {run_time:.1f} wall s '
              f'({simulated / run_time:.2f} simulated s per wall s)')
        return recorder.log(), wrapped.result, run_time, cpu, printed
    except LockstepError as error:
        raise DemoError(f'lockstep: {error}') from None
    finally:
        INTERRUPT.deferred = False
        loop.close()


def _run_reaching(args: argparse.Namespace, out: pathlib.Path,
                  overrides: Dict[str, Dict[str, Any]], demos: Dict[str, Any], spec: TaskSpec,
                  domain: int, started: float) -> int:
    """Run the reaching task in lockstep with reaching_world; print and draw it (see reaching)."""
    from motion_model.demo.lockstep import LockstepError, LockstepLoop

    definition = load_robot(args.robot)
    kinematics = loop_config.arm_kinematics(args.robot)
    planar = kinematics.size < 3
    if planar and any('y' in p.variables for p in spec.phases):
        raise DemoError(f'the task {spec.name!r} moves the hand in x, y and z: the '
                        f'{args.robot} arm ({kinematics.size} joints) cannot; use --robot '
                        'panda or ur5, or the x-z task config/reaching_task_xz.yaml')
    if not args.lockstep:
        print('reaching: runs in lockstep (one process, simulated time)')
    world = {**loop_config.yaml_parameters('reaching_world'), 'seed': args.seed}
    if planar:
        # Targets in the arm's plane.
        world['target_min'] = [*world['target_min'][:1], 0.0, world['target_min'][2]]
        world['target_max'] = [*world['target_max'][:1], 0.0, world['target_max'][2]]
    scaled = reaching.reaching_world_parameters(world, overrides['trajectory_server'],
                                                definition.retarget)
    nodes = {'reaching_world': {**world, **scaled['reaching_world']},
             'arm_sim': overrides['arm_sim'], 'trajectory_server': scaled['trajectory_server']}
    _apply_sets(args.set, nodes)
    t0 = time.monotonic()
    cpu0 = cpu_seconds(os.getpid())
    try:
        loop = LockstepLoop(loop_config.config_dir(), nodes, domain, world='reaching_world')
    except LockstepError as error:
        raise DemoError(f'lockstep: {error}') from None
    INTERRUPT.deferred = True
    try:
        print(f'started reaching_world, arm_sim, trajectory_server in lockstep in '
              f'{time.monotonic() - t0:.1f} s')
        sim_started, run_started = loop.now, time.monotonic()
        result = loop.execute(args.cycles, timeout_s=30.0)
        run_time, simulated = time.monotonic() - run_started, loop.now - sim_started
        used = cpu_seconds(os.getpid())
        trials = list(loop.world.trials)
    except LockstepError as error:
        raise DemoError(f'lockstep: {error}') from None
    finally:
        INTERRUPT.deferred = False
        loop.close()
    results = reaching.reach_results(trials, definition.retarget)
    for r in results:
        print(reaching.reach_line(r, args.cycles))
    peaks = reaching.demonstrated_peak_speeds(demos.get('reach', []))
    figures = reaching.run_figures(results, peaks)
    lines = reaching.summary_lines(figures)
    for line in lines:
        print(line)
    if not args.no_pictures and results:
        png = out / 'reaching_speed_profiles.png'
        reaching.plot_speed_profiles(png, results, demos.get('reach', [])[:20],
                                     f'{args.robot}: {len(results)} reaches, '
                                     f'{sum(r.jumped for r in results)} target jumps; '
                                     + lines[0].split(';')[0])
        print(f'wrote {png}')
    print(f'lockstep: {simulated:.1f} simulated s in {run_time:.1f} wall s; total '
          f'{time.monotonic() - started:.1f} s')
    refused = int(getattr(result, 'phases_refused', 0))
    # The one process's CPU while the loop ran (the nodes' callbacks and the simulated
    # clock's steps), then in all, with the training before it; as _run_lockstep counts it.
    cpu = {'lockstep loop': _used(cpu0, used), 'demo': used}
    load = os.getloadavg()[0]
    print(f'cpu time: lockstep loop {_seconds(cpu["lockstep loop"])}, demo '
          f'{_seconds(cpu["demo"])} (run {run_time:.1f} s on {os.cpu_count()} cores; load '
          f'average {load:.1f})')
    mode = {**loop_config.yaml_parameters('trajectory_server'),
            **nodes['trajectory_server']}.get('output_mode', 'trajectory')
    _save_summary(out / 'demo_summary.json', args, 'reaching', spec.name, {
        'mode': mode, 'lockstep': True, 'cycles': args.cycles, 'refused_phases': refused,
        'simulated_time': simulated, **figures}, cpu, run_time, load, result)
    print(f'demo: reaches {len(results)}/{args.cycles}, jumps '
          f'{sum(r.jumped for r in results)}, refused phases {refused}, server '
          f'{"success" if result.success else "FAILED: " + result.message}')
    return 0 if result.success and len(results) == args.cycles else 1


def _run_processes(args: argparse.Namespace, overrides: Dict[str, Dict[str, Any]],
                   domain: int, log_dir: pathlib.Path, phase_order: Tuple[str, ...],
                   templates: Dict[str, Any], children: List[NodeProcess]
                   ) -> Tuple[Any, Any, float, Dict[str, Any], int]:
    """Juggle with the nodes as processes; return log, result, run time, cpu, lines printed."""
    # Imported here, not above: as the lockstep loop, in _run_lockstep.
    from motion_model.demo.monitor import Monitor

    t0 = time.monotonic()
    for node in ('juggling_world', 'arm_sim', 'trajectory_server'):
        children.append(start_child(node, domain, log_dir, overrides[node], args.nice))
    # The monitor only watches: on a busy machine it yields to the loop (the children, already
    # started, keep their priority).
    os.nice(MONITOR_NICENESS)
    monitor = Monitor(domain, args.mode)
    INTERRUPT.deferred = True
    try:
        _wait(monitor, children, monitor.recorder.ready, args.startup_timeout,
              'juggling_world, arm_sim and trajectory_server connected')
        # The monitor sees every endpoint; the nodes' own pairwise matches (the server's
        # setpoints reaching the arm) may take a moment longer on a busy machine.
        settle = time.monotonic() + SETTLE_S
        _wait(monitor, children, lambda: time.monotonic() > settle, SETTLE_S + 5.0,
              'the connections to settle')
        shown = '; '.join(f'{node} ' + ', '.join(f'{k}={v}' for k, v in params.items()
                                                 if k not in ('model_file', 'task_file'))
                          for node, params in overrides.items())
        print(f'started juggling_world, arm_sim, trajectory_server on ROS_DOMAIN_ID {domain} '
              f'in {time.monotonic() - t0:.1f} s (logs in {log_dir}); overrides: {shown}')
        goal = monitor.recorder.goal_type(phase='', cycles=args.cycles)
        sent = monitor.recorder.action.send_goal_async(goal)
        _wait(monitor, children, sent.done, 10.0, 'the execute_task goal answered')
        handle = sent.result()
        if handle is None or not handle.accepted:
            raise DemoError('trajectory_server rejected the execute_task goal; see '
                            f'{children[-1].log_path}')
        result_future = handle.get_result_async()
        run_started = time.monotonic()
        # Each process's CPU during the run alone: not its start-up (imports, the URDF, the
        # model, discovery), which would read as a share of the run.
        children_cpu0 = {child.name: child.cpu_seconds() for child in children}
        monitor_cpu0 = cpu_seconds(os.getpid())
        monitor.recorder.last_mark = run_started
        printed = 0
        while not result_future.done():
            monitor.spin()
            check_children(children)
            if time.monotonic() - monitor.recorder.last_mark > args.stall_timeout:
                phases = monitor.recorder.phases
                raise DemoError(f'nothing happened: no phase started or ended for '
                                f'{args.stall_timeout:.0f} s (last: '
                                f'{phases[-1] if phases else "none"}); '
                                f'see the logs in {log_dir}')
            printed = _print_cycles(monitor.recorder, args, phase_order, templates, printed)
        cpu = {child.name: _used(children_cpu0[child.name], child.cpu_seconds())
               for child in children}
        demo_cpu = cpu_seconds(os.getpid())
        # This process during the run (the monitor's share of the loop), then in all (with the
        # training and the report before it).
        cpu['monitor'] = _used(monitor_cpu0, demo_cpu)
        cpu['demo'] = demo_cpu
        wrapped = result_future.result()
        if wrapped is None:
            raise DemoError('trajectory_server sent no result for the execute_task goal')
        result = wrapped.result
        run_time = time.monotonic() - run_started
        # The last samples and events still in flight.
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            monitor.spin()
        log = monitor.recorder.log()
    finally:
        INTERRUPT.deferred = False
        monitor.close()
        for child in children:
            child.stop()
    return log, result, run_time, cpu, printed


def _used(before: float | None, after: float | None) -> float | None:
    """Return the CPU seconds between two readings (None where /proc gave none)."""
    return None if before is None or after is None else after - before


def run_loop(args: argparse.Namespace, out: pathlib.Path, model_path: pathlib.Path,
             demos: Dict[str, Any], phase_order: Tuple[str, ...],
             children: List[NodeProcess], started: float) -> int:
    """Juggle (processes or lockstep), print and draw what happened; return the exit code."""
    domain = args.domain_id
    spec = TaskSpec.load(args.task)
    if reaching.is_reaching_task(spec):
        return _run_reaching(args, out, loop_config.loop_overrides(
            model_path, args.seed, args.task, args.robot), demos, spec, domain, started)
    templates = {}
    for name, phase_demos in demos.items():
        if phase_demos:
            # Cut as the robot's phase is cut (see demo.shape: one shape distance for both).
            templates[name] = ShapeTemplate.from_demonstrations(
                name, phase_demos, end_radius=_end_radius(spec, name))
    overrides = loop_config.loop_overrides(model_path, args.seed, args.task, args.robot)
    overrides['trajectory_server']['output_mode'] = args.mode
    overrides['arm_sim']['input_mode'] = args.mode
    _apply_sets(args.set, overrides)
    if args.lockstep:
        log, result, run_time, cpu, printed = _run_lockstep(args, overrides, domain,
                                                            phase_order, templates)
    else:
        log, result, run_time, cpu, printed = _run_processes(
            args, overrides, domain, out / 'logs', phase_order, templates, children)
    INTERRUPT.check()
    save_log(out / 'demo_log.json', log)
    metrics = cycle_metrics(log, phase_order[0], templates,
                            min_toss_speed(TaskSpec.load(args.task)))
    for m in metrics[printed:]:
        print(cycle_line(m, args.cycles, phase_order))
    summary = summarize(log, metrics, args.cycles, replans=int(result.replans),
                        refusals=result.refusals)
    t_pictures = time.monotonic()
    if not args.no_pictures and metrics:
        png = out / 'demo_trajectories.png'
        pictures.plot_trajectories(png, demos, log, phase_order, title=(
            f'{summary.catches}/{summary.cycles} catches; tracking rms '
            f'{summary.tracking_rms * 1e3:.1f} mm; shape distance '
            f'{summary.shape_distance * 1e3:.1f} mm'))
        shown = metrics[:max(1, args.gif_cycles)]
        gif = out / 'demo_juggling.gif'
        frames = pictures.animate_run(gif, log, _chain(args.robot, overrides['arm_sim']),
                                      shown[0].start, shown[-1].end, fps=args.fps,
                                      phase_order=phase_order)
        print(f'wrote {png} and {gif} ({frames} frames, {gif.stat().st_size / 1e3:.0f} kB) in '
              f'{time.monotonic() - t_pictures:.1f} s')
    targets, target_text = _targets(spec, model_path, demos, templates, metrics, summary,
                                    args.cycles)
    for line in target_text:
        print(line)
    peak = _joint_speed(log, args.robot)
    print(_joint_speed_line(peak))
    # In trajectory mode the desired path is a plan, not a stream: only the hand's gaps count.
    gaps = longest_gaps(log, ('setpoint', 'ee') if args.mode == 'stream' else ('ee',))
    print('longest gap between samples: ' + ', '.join(
        f'{name} {gap * 1e3:.0f} ms' for name, gap in gaps.items()))
    load = os.getloadavg()[0]
    if cpu and all(v is not None for v in cpu.values()):
        print('cpu time: ' + ', '.join(f'{name} {value:.1f} s' for name, value in cpu.items())
              + f' (run {run_time:.1f} s on {os.cpu_count()} cores; load average '
              f'{load:.1f})')
    _save_summary(out / 'demo_summary.json', args, 'juggling', spec.name,
                  _juggling_figures(args, summary, targets, peak, gaps), cpu, run_time, load,
                  result)
    status = 'success' if result.success else 'FAILED'
    print(f'server: {status}: {result.message}; {result.cycles_completed} cycles completed; '
          f'run {run_time:.1f} s, total {time.monotonic() - started:.1f} s')
    # A refused phase costs its cycle's ball, not the run: the server went on (exit 0).
    print(refusal_line(summary))
    print(summary_line(summary))
    if not result.success:
        print(f'demo: the server did not complete the run: {result.message}', file=sys.stderr)
        return 1
    return 0


def _joint_speed(log: Any, robot: str) -> Dict[str, Any] | None:
    """Return the joint that came closest to its speed limit in the arm's joint_states.

    None without joint_states of the arm.  Else ``joint``, ``speed`` [rad/s], ``limit``
    [rad/s] and ``ratio`` (speed over the URDF's limit).
    """
    kinematics = loop_config.arm_kinematics(robot)
    times, q = log.joints.times, log.joints.values
    if times.size < 3 or q.shape[1] != kinematics.size:
        return None
    speed = np.abs(np.gradient(q, times, axis=0))
    ratio = speed / kinematics.limits.velocity
    k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    return {'joint': kinematics.joint_names[j], 'speed': float(speed[k, j]),
            'limit': float(kinematics.limits.velocity[j]), 'ratio': float(ratio[k, j])}


def _joint_speed_line(peak: Dict[str, Any] | None) -> str:
    """Say how close the arm's joints came to their speed limits, from its joint_states."""
    if peak is None:
        return 'joint speeds: not measured (no joint_states of the arm)'
    return (f'joint speeds: at most {peak["ratio"]:.2f} of the URDF limits ('
            f'{peak["joint"]} {peak["speed"]:.3g} rad/s, limit {peak["limit"]:.4g} rad/s), '
            'from the joint_states of the arm')


def _number(value: Any) -> Any:
    value = float(value)
    return value if np.isfinite(value) else None


def _seconds(value: float | None) -> str:
    return 'not measured' if value is None else f'{value:.1f} s'


def _juggling_figures(args: argparse.Namespace, summary: Any, targets: Any,
                      peak: Dict[str, Any] | None, gaps: Dict[str, float]) -> Dict[str, Any]:
    """Return a juggling run's own figures for its summary file (see :func:`_save_summary`)."""
    return {
        'mode': args.mode, 'lockstep': bool(args.lockstep),
        'cycles': summary.cycles, 'catches': summary.catches,
        'tosses': summary.tosses, 'drops': summary.drops, 'replans': summary.replans,
        'refused_phases': len(summary.refusals),
        'tracking_rms': _number(summary.tracking_rms),
        'shape_distance': _number(summary.shape_distance),
        'targets': None if targets is None else {
            'release_error': _number(targets.release.error),
            'release_met': bool(targets.release.met),
            'catch_inside': targets.catch.inside, 'catch_met': bool(targets.catch.met),
            'shape_ratio': _number(targets.shape.ratio), 'shape_met': bool(targets.shape.met),
            'met': int(targets.release.met) + int(targets.catch.met) + int(targets.shape.met)},
        'joint_speed': peak,
        'longest_gaps': {name: _number(gap) for name, gap in gaps.items()}}


def _save_summary(path: pathlib.Path, args: argparse.Namespace, task: str, task_name: str,
                  figures: Dict[str, Any], cpu: Dict[str, Any], run_time: float, load: float,
                  result: Any) -> None:
    """Write the run's figures as JSON (what ``motion-model record`` collects from runs).

    One format for both tasks: ``task`` (``'juggling'`` or ``'reaching'``) says which
    figures follow (:func:`_juggling_figures`, :func:`motion_model.demo.reaching.run_figures`
    with the run's counts), ``task_name`` is the task file's name; the robot, the seed, the
    CPU seconds per process, the run's wall time, the load average as it ended and the
    server's success are common to both. The same numbers the run prints, unrounded, in SI
    units (m, s, m/s).
    """
    document = {
        'task': task, 'task_name': task_name, 'robot': args.robot, 'seed': args.seed,
        **figures,
        'cpu_seconds': {name: None if value is None else _number(value)
                        for name, value in (cpu or {}).items()},
        'run_time': _number(run_time), 'load_average': round(load, 2),
        'success': bool(result.success),
    }
    path.write_text(json.dumps(document, indent=1) + '\n', encoding='utf-8')


def _chain(robot: str, arm: Dict[str, Any]) -> Any:
    """Return the arm's points in the task frame from its joints, for the GIF."""
    kinematics = loop_config.arm_kinematics(robot)
    rotation, translation = base_transform(arm.get('base_pose', [0.0] * 6))
    return lambda q: kinematics.chain_points(q) @ rotation.T + translation


def _end_radius(spec: TaskSpec, phase: str) -> float | None:
    """Return the radius [m] of a phase's position_reached end criterion (None without one)."""
    reached = [c for c in spec.phase(phase).end if isinstance(c, PositionReached)]
    return float(reached[0].radius) if reached else None


def _targets(spec: TaskSpec, model_path: pathlib.Path, demos: Dict[str, Any],
             templates: Dict[str, ShapeTemplate], metrics: Sequence[Any], summary: Any,
             cycles: int) -> Tuple[Any, List[str]]:
    """Return the quality targets (release speed, catch x, shape distance) and their lines.

    The targets are None, and the one line says why, when they cannot be measured.
    """
    toss = spec.phases[0].name
    catch = next((p.name for p in spec.phases for c in p.end
                  if isinstance(c, EventCriterion) and c.name == 'catch'), None)
    try:
        # What the server imposes on the toss's end: the plan's release velocity.
        planned = TaskExecutor(TaskModel.load(model_path), spec).final_velocity(toss)
    except (ModelError, ExecutionError) as error:
        return None, [f'targets: not measured: {error}']
    if catch is None or not demos.get(catch):
        return None, ['targets: not measured: no catch demonstrations (a phase ending on the '
                      "world's catch event)"]
    own = [d for template in templates.values() for d in template.own_distances]
    targets = quality_targets(
        metrics, cycles, planned, demonstrated_catch_range(demos[catch]),
        summary.shape_distance, sum(own) / len(own) if own else float('nan'))
    return targets, target_lines(targets)


def run(args: argparse.Namespace) -> int:
    """Run the demo with the parsed options; return the exit code."""
    out = pathlib.Path(args.out)
    (out / 'logs').mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    children: List[NodeProcess] = []

    # SIGINT (Ctrl-C, also when started in the background, where the shell makes Python ignore
    # it) and SIGTERM (make, CI) stop the run and the children.
    signal.signal(signal.SIGINT, INTERRUPT.handle)
    signal.signal(signal.SIGTERM, INTERRUPT.handle)
    try:
        robot_task(args, out)
        if args.model is None:
            model_path, demos, phase_order = train(args, out)
        else:
            model_path = pathlib.Path(args.model)
            demos, phase_order = demonstrations_from_bag(args)
        return run_loop(args, out, model_path, demos, phase_order, children, started)
    except DemoError as error:
        print(f'demo: FAILED: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('demo: interrupted; the child processes were stopped', file=sys.stderr)
        return 130
    finally:
        for child in children:
            child.stop()


#: ``motion-model demo``: ``COMMAND.register(subparsers)``, ``COMMAND.main(argv)``.
COMMAND = loop_config.LoopCommand(
    'demo', 'train from the bundled bag, then juggle in the simulated loop', __doc__ or '',
    add_arguments, _check, run, startup_timeout_s=30.0)

if __name__ == '__main__':
    sys.exit(COMMAND.main())
