"""The lockstep loop: the three real nodes in one process in simulated time, strict and exact.

juggling_world, arm_sim and trajectory_server (the package's node classes with their YAML) and
the demo's recorder run on one executor, the clock advanced to the next timer deadline and
every callback drained before time moves on. Nothing depends on the machine's load, so the
test asserts the run exactly: every cycle throws and catches, and a second run with the same
seed gives the same summary and the same log, sample for sample.
"""

import json
import os
import pathlib
import subprocess
import sys

from motion_model.core import TaskModel
from motion_model.demo.lockstep import LockstepLoop
from motion_model.demo.loop_config import loop_overrides
from motion_model.demo.metrics import cycle_metrics, summarize
from motion_model.demo.report_text import summary_line
from motion_model.demo.shape import ShapeTemplate
import numpy as np
import pytest
from ros_harness import config_file

pytestmark = pytest.mark.timeout(600)

CYCLES = 2
CONFIG = pathlib.Path(config_file('juggling_world.yaml')).parent


@pytest.fixture(scope='module')
def trained():
    """Return the training of a task model on 15 cycles of the virtual performer."""
    from motion_model.core.segmentation import TaskSpec
    from motion_model.sim.demonstrator import VirtualDemonstrator
    from motion_model.training import pipeline as training

    recording = VirtualDemonstrator(seed=0).juggle(15)
    spec = TaskSpec.load(config_file('juggling_task.yaml'))
    data = training.Recording('virtual performer, seed 0', recording.times,
                              recording.positions, tuple(tuple(e) for e in recording.events))
    return training.train([data], spec)


@pytest.fixture(scope='module')
def model_path(tmp_path_factory, trained):
    """Return the model file of `trained`."""
    path = tmp_path_factory.mktemp('model') / 'juggling_model.json'
    trained.task_model.save(path)
    return path


def _run(model_path, seed, domain, sweep=False):
    """Run CYCLES in lockstep; with `sweep`, taking from every subscription in every round."""
    overrides = loop_overrides(model_path, seed, config_file('juggling_task.yaml'))
    loop = LockstepLoop(CONFIG, overrides, domain)
    if sweep:
        # What a wait set would find ready, instead of the subscriptions a publish marked.
        direct = loop._direct
        marked_round = direct.run_round

        def every_one():
            direct.sweep()
            return marked_round()
        direct.run_round = every_one
    try:
        result = loop.execute(CYCLES)
        return result, loop.recorder.log()
    finally:
        loop.close()


def _check_targets(trained, model_path, log):
    """Check the demo's target lines for a run against its own events and the training."""
    from motion_model.core.segmentation import TaskSpec
    from motion_model.demo.run import _end_radius, _targets

    spec = TaskSpec.load(config_file('juggling_task.yaml'))
    demos = {name: [phase.demos[i] for i in phase.kept] for name, phase in trained.phases.items()}
    templates = {name: ShapeTemplate.from_demonstrations(
        name, d, end_radius=_end_radius(spec, name)) for name, d in demos.items()}
    assert templates['down'].end_radius == 0.01 and templates['toss'].end_radius is None
    metrics = cycle_metrics(log, 'toss', templates)
    summary = summarize(log, metrics, CYCLES)
    targets, (release, catch, shape) = _targets(spec, model_path, demos, templates, metrics,
                                                summary, CYCLES)
    assert targets is not None and targets.release.met == release.endswith(': met')
    speeds = [np.linalg.norm(e.velocity) for e in log.events if e.name == 'toss']
    # The model file's record of what the executor imposes on the toss (x and z).
    imposed = trained.task_model.extra['constraints']['toss']['final_velocity']
    assert set(imposed) == {'x', 'z'}
    planned = np.linalg.norm(list(imposed.values()))
    assert release.startswith(f'target: release speed: median |v| {np.median(speeds):.3f} m/s '
                              f'over {CYCLES} tosses')
    assert f'planned {planned:.3f} m/s' in release
    lo = min(d[1][-1, 0] for d in demos['catch'])
    hi = max(d[1][-1, 0] for d in demos['catch'])
    xs = [log.ee.at(e.time)[0] for e in log.events if e.name == 'catch']
    inside = sum(lo <= x <= hi for x in xs)
    assert catch.startswith(f'target: catch x: {inside}/{CYCLES} inside the demonstrated '
                            f'{lo:.2f}..{hi:.2f} m')
    own = np.mean([d for t in templates.values() for d in t.own_distances])
    assert shape.startswith(f'target: shape distance: {summary.shape_distance * 1e3:.1f} mm, '
                            f'{summary.shape_distance / own:.2f} x')
    # Two cycles of a model of 15: the lines' arithmetic, not the targets (the 20-cycle
    # runs below must meet them).
    assert all(line.endswith((': met', ': NOT met')) for line in (release, catch, shape))


def test_a_seeded_lockstep_run_is_exact_and_repeats(trained, model_path, domain_id):
    first = list(TaskModel.load(model_path).phases)[0]
    # The second run takes from every subscription in every round: taking only from those a
    # publish marked (an empty take was most of the loop's takes) must change nothing.
    runs = [_run(model_path, 3, domain_id),
            _run(model_path, 3, 1 + (domain_id + 100) % 200, sweep=True)]
    summaries = []
    for result, log in runs:
        assert result.success and result.cycles_completed == CYCLES, result.message
        metrics = cycle_metrics(log, first, {})
        summary = summarize(log, metrics, CYCLES, replans=int(result.replans))
        names = [e.name for e in log.events]
        # Counted from the world's own events: one toss and one catch per cycle, no drop.
        assert names == ['toss', 'catch'] * CYCLES
        assert (summary.completed, summary.tosses, summary.catches, summary.drops) == (
            CYCLES, names.count('toss'), names.count('catch'), 0)
        starts = [p.phase for p in log.phases if p.kind == 'start']
        assert len(starts) == 4 * CYCLES and starts[0] == first
        # The arm follows the plan to a few millimetres when nothing stalls.
        assert summary.tracking_rms < 0.01
        summaries.append(summary_line(summary))
    # Same seed, same run: the summary and every sample, stamp and event.
    assert summaries[0] == summaries[1]
    (_, a), (_, b) = runs
    for name in ('ee', 'setpoint', 'tracking_error', 'ball'):
        np.testing.assert_array_equal(getattr(a, name).times, getattr(b, name).times)
        np.testing.assert_array_equal(getattr(a, name).values, getattr(b, name).values)
    assert [(e.time, e.name) for e in a.events] == [(e.time, e.name) for e in b.events]
    assert [(p.time, p.phase, p.kind) for p in a.phases] == [
        (p.time, p.phase, p.kind) for p in b.phases]
    assert runs[0][0].replans == runs[1][0].replans
    _check_targets(trained, model_path, a)


@pytest.mark.parametrize('robot', ['panda', 'ur5'])
def test_a_real_arm_juggles_the_retargeted_task_in_lockstep(robot, tmp_path, domain_id):
    # As `motion-model demo --robot <robot> --lockstep` does it: the task scaled onto the arm,
    # the recording mapped by it in training, the world's gravity and the server's workspace
    # scaled with it; the arm from its real URDF, its orientation held.
    import yaml

    from motion_model.core.segmentation import retargeted, TaskSpec
    from motion_model.demo.robots import load_robot
    from motion_model.sim.demonstrator import VirtualDemonstrator
    from motion_model.training import pipeline as training

    definition = load_robot(robot)
    spec = retargeted(TaskSpec.load(config_file('juggling_task.yaml')), definition.retarget,
                      name=f'juggling_{robot}')
    task = tmp_path / 'task.yaml'
    task.write_text(yaml.safe_dump(spec.to_dict(), sort_keys=False))
    recording = VirtualDemonstrator(seed=0).juggle(15)
    # In the demonstration's units: training maps it by the task's retargeting.
    data = training.Recording('virtual performer, seed 0', recording.times,
                              recording.positions, tuple(tuple(e) for e in recording.events))
    model = tmp_path / 'model.json'
    training.train([data], spec).task_model.save(model)
    overrides = loop_overrides(model, 0, str(task), robot)
    loop = LockstepLoop(CONFIG, overrides, domain_id)
    try:
        result = loop.execute(CYCLES)
        log = loop.recorder.log()
        arm = loop.nodes[2]._arm
    finally:
        loop.close()
    assert result.success and result.cycles_completed == CYCLES, result.message
    assert int(result.phases_refused) == 0, result.refusals
    assert [e.name for e in log.events] == ['toss', 'catch'] * CYCLES
    summary = summarize(log, cycle_metrics(log, 'toss', {}), CYCLES)
    assert summary.tracking_rms < 0.005
    assert arm.kinematics.size == (7 if robot == 'panda' else 6)


ROOT = pathlib.Path(__file__).resolve().parents[3]


@pytest.fixture(scope='module')
def bundled_model(tmp_path_factory):
    """Return the model the demo trains on the bundled recording (without its report)."""
    from motion_model.training.train_task import train_task
    path = tmp_path_factory.mktemp('bundled') / 'model.json'
    train_task([str(ROOT / 'data' / 'juggling_demonstrations')],
               config_file('juggling_task.yaml'), path, progress=False)
    return path


@pytest.mark.parametrize('seed', [0, 1])
def test_the_demo_in_lockstep_catches_every_ball_and_meets_its_targets_as_recorded(
        seed, bundled_model, tmp_path, domain_id):
    # `motion-model demo --lockstep --seed K` on the bundled recording, its 20 cycles: strict,
    # as the README quotes it from docs/results/lockstep_planar_seed<K>.json.  Lockstep is
    # the same for a seed on one machine; numpy's last bits differ between CPUs and ball
    # flights amplify them, so the continuous figures are held to the record within a margin
    # and the counts exactly.
    record = json.loads((ROOT / 'docs' / 'results' / f'lockstep_planar_seed{seed}.json')
                        .read_text())
    recorded = record['data']['runs']
    assert recorded and all(r['lockstep'] and r['seed'] == seed for r in recorded)
    run = subprocess.run(
        [sys.executable, '-m', 'motion_model.cli', 'demo', '--lockstep', '--seed', str(seed),
         '--model', str(bundled_model), '--no-pictures', '--out', str(tmp_path),
         '--domain-id', str(domain_id)],
        capture_output=True, text=True, timeout=500, env=dict(os.environ))
    assert run.returncode == 0, (run.stdout + run.stderr)[-4000:]
    summary = json.loads((tmp_path / 'demo_summary.json').read_text())
    assert (summary['catches'], summary['tosses'], summary['drops']) == (20, 20, 0)
    assert summary['refused_phases'] == 0 and summary['success']
    assert summary['targets']['met'] == 3, summary['targets']
    for before in recorded:
        assert (before['catches'], before['targets']['met']) == (20, 3)
        assert summary['tracking_rms'] == pytest.approx(before['tracking_rms'], abs=3e-4)
        assert summary['replans'] == pytest.approx(before['replans'], rel=0.1)
        assert summary['targets']['release_error'] == pytest.approx(
            before['targets']['release_error'], abs=0.01)
