"""The reaching demo: the reaching model on the Panda and the planar arm, to targets that jump.

The model trained on the bundled reaching recording (retargeted onto the Panda as the demo
does; in the x-z plane for the planar arm), ``motion-model demo --task ...`` in lockstep with
every target jumping: each
reach must end at its final target, each jump must be followed by a corrected plan, and the
report must hold the figures the README quotes. The metrics themselves are checked on a
reach built by hand: a robot that moves exactly as the person would matches it.
"""

import math
import os
import pathlib
import subprocess
import sys

from motion_model.demo.reaching import reach_results
from motion_model.nodes.reaching_world import ReachTrial
from motion_model.sim.reaching import double_step_path
import numpy as np
import pytest
from ros_harness import config_file

pytestmark = pytest.mark.timeout(600)
ROOT = pathlib.Path(__file__).resolve().parents[3]
BAG = str(ROOT / 'data' / 'reaching_demonstrations')


def test_a_robot_that_moves_as_the_person_matches_the_persons_correction():
    start, target, new_target = np.zeros(3), np.array([0.3, 0.0, 0.0]), np.array([0.3, 0.1, 0])
    t = np.arange(0.0, 1.2, 0.004)
    path, _ = double_step_path(t, start, target, new_target, 0.2)
    assert np.allclose(path[0], start) and np.allclose(path[-1], new_target, atol=1e-9)
    trial = ReachTrial(10.0, start, target, jump_time=10.2, new_target=new_target,
                       planned_after_jump=10.25, jump_wall=5.0, planned_wall=5.004, ended=11.0,
                       end=path[-1], held=11.2, rest=path[-1] + [0.002, 0, 0],
                       path=[(10.0 + ti, *p) for ti, p in zip(t, path)])
    result, = reach_results([trial])
    assert result.jumped and result.person_rmse_m < 1e-9
    assert result.speed_correlation == pytest.approx(1.0)
    assert result.end_error_m == pytest.approx(0.002)
    assert result.latency_s == pytest.approx(0.05)
    assert result.compute_s == pytest.approx(0.004)
    # Without the correction (the robot ignores the jump) it does not match.
    first, _ = double_step_path(t, start, target, target, 0.2)
    trial.path = [(10.0 + ti, *p) for ti, p in zip(t, first)]
    assert reach_results([trial])[0].person_rmse_m > 0.02
    plain = ReachTrial(10.0, start, target, ended=11.0, end=target, held=11.2, rest=target,
                       path=trial.path)
    assert math.isnan(reach_results([plain])[0].latency_s)


@pytest.mark.parametrize('robot, task, rest_mm', [
    ('panda', 'reaching_task.yaml', 40.0),          # the README: at most 32 mm over 20 reaches
    ('planar', 'reaching_task_xz.yaml', 100.0),     # at most 69 mm
])
def test_the_reaching_demo_reaches_every_jumped_target(robot, task, rest_mm, tmp_path,
                                                       domain_id):
    from motion_model.core.segmentation import retargeted, TaskSpec
    from motion_model.demo.robots import load_robot
    from motion_model.training.train_task import train_task
    spec = TaskSpec.load(config_file(task))
    definition = load_robot(robot)
    if definition.retarget is not None:
        spec = retargeted(spec, definition.retarget, name=f'{spec.name}_{robot}')
    model = tmp_path / 'model.json'
    train_task([BAG], spec, model, progress=False)
    out = tmp_path / 'out'
    run = subprocess.run(
        [sys.executable, '-m', 'motion_model.cli', 'demo', '--task', config_file(task),
         '--bag', BAG, '--model', str(model), '--robot', robot, '--lockstep', '--cycles', '3',
         '--set', 'reaching_world.jump_fraction=1.0', '--out', str(out),
         '--domain-id', str(domain_id)],
        capture_output=True, text=True, timeout=500, env=dict(os.environ))
    output = run.stdout + run.stderr
    assert run.returncode == 0, output[-5000:]
    lines = [line for line in output.splitlines() if line.startswith('reach ')]
    assert len(lines) == 3 and all('target jumped: corrected plan after' in x for x in lines)
    # The replanned reach passes its final target within millimetres, still moving; after the
    # hold the hand is within centimetres of it (the README's figures).
    passing = [float(x.split('at the reach phase end ')[1].split(' mm')[0]) for x in lines]
    resting = [float(x.split('end error ')[1].split(' mm')[0]) for x in lines]
    assert max(passing) < 5.0 and max(resting) < rest_mm, lines
    assert 'demo: reaches 3/3, jumps 3, refused phases 0, server success' in output
    # A phase whose start is known late (an end criterion with a hold) is planned from then:
    # a trajectory stamped in the past made the controller skip into it beyond the limits.
    assert 'clamped' not in output
    assert (out / 'reaching_speed_profiles.png').stat().st_size > 10_000


def test_the_planar_arm_is_refused_for_a_3d_task(tmp_path, domain_id):
    run = subprocess.run(
        [sys.executable, '-m', 'motion_model.cli', 'demo', '--task',
         config_file('reaching_task.yaml'), '--bag', BAG,
         '--model', str(tmp_path / 'none.json'), '--lockstep', '--out', str(tmp_path),
         '--domain-id', str(domain_id)],
        capture_output=True, text=True, timeout=300, env=dict(os.environ))
    assert run.returncode == 1
    assert ('the planar arm (2 joints) cannot; use --robot panda or ur5, or the x-z task '
            'config/reaching_task_xz.yaml') in run.stderr
