"""The motion-model command: fit, generate and inspect on CSV files, errors, its subcommands."""

import csv
import io
import json
import subprocess
import sys

from motion_model.cli import commands as cli
from motion_model.core import basis_derivative, TaskModel
import numpy as np
from numpy.testing import assert_allclose
import pytest


def write_demos(directory, n=10, seed=0):
    rng = np.random.default_rng(seed)
    paths = []
    for i in range(n):
        duration = rng.uniform(0.8, 1.2)
        t = np.sort(np.concatenate([[0.0, duration], rng.uniform(0, duration, 118)]))
        start, end = rng.normal([0.0, 1.0], 0.1), rng.normal([0.4, 0.5], 0.1)
        tau = t / duration
        y = start + np.outer(tau, end - start) + np.outer(np.sin(np.pi * tau),
                                                          0.1 * (end - start))
        path = directory / f'demo{i:02d}.csv'
        np.savetxt(path, np.column_stack([t + 5.0, y]), delimiter=',', header='time,x,z',
                   comments='')
        paths.append(str(path))
    return paths


@pytest.fixture()
def model_file(tmp_path):
    demos = write_demos(tmp_path)
    out = tmp_path / 'model.json'
    assert cli.main(['fit', *demos, '-o', str(out), '--phase', 'reach', '--n-harmonics', '6']) \
        == 0
    return out


def test_fit_writes_a_one_phase_model(model_file, capsys):
    task = TaskModel.load(model_file)
    assert task.phase_names == ('reach',)
    model = task['reach']
    assert model.variable_names == ('x', 'z')
    assert model.condition_names == ('start.x', 'start.z', 'end.x', 'end.z')
    assert model.n_harmonics == 6 and model.training.n == 10
    assert model.training.coefficients is not None
    assert 'demo00.csv' in task.source


def test_fit_with_a_conditions_file(tmp_path):
    demos = write_demos(tmp_path, n=8)
    rows = np.random.default_rng(1).normal(size=(8, 2))
    cond = tmp_path / 'cond.csv'
    np.savetxt(cond, rows, delimiter=',', header='target.x,target.z', comments='')
    out = tmp_path / 'm.json'
    assert cli.main(['fit', *demos, '--conditions', str(cond), '-o', str(out), '--ridge',
                     'auto', '--duration-regression', '--no-training']) == 0
    model = TaskModel.load(out)['phase']
    assert model.condition_names == ('target.x', 'target.z')
    assert_allclose(model.training.conditions, rows)
    assert model.duration_coefficients is not None
    assert model.training.coefficients is None


def read_csv(text):
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], np.array(rows[1:], dtype=float)


def test_generate_prints_csv(model_file, capsys):
    assert cli.main(['generate', str(model_file), '--conditions', '0,1,0.4,0.5', '--duration',
                     '1.0', '--rate', '10']) == 0
    header, data = read_csv(capsys.readouterr().out)
    assert header == ['t', 'x', 'z', 'v_x', 'v_z', 'a_x', 'a_z']
    assert data.shape == (11, 7)
    assert_allclose(data[0, 1:3], [0.0, 1.0], atol=1e-15)
    assert_allclose(data[-1, 1:3], [0.4, 0.5], atol=1e-12)
    assert_allclose(data[:, 0], np.linspace(0, 1, 11))


def test_generate_with_a_final_velocity_constraint_as_json(model_file, tmp_path):
    out = tmp_path / 'traj.json'
    assert cli.main(['generate', str(model_file), '--condition', 'end.z=0.45',
                     '--final-velocity', 'z=0', '--free', 'end.x,end.z', '--duration', '0.9',
                     '-o', str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc['constraint']['satisfied'] is True
    assert abs(np.array(doc['velocities'])[-1, 1]) <= 1e-9
    p = np.array(doc['coefficients'])
    assert abs(basis_derivative(1.0, 6)[0] @ p[:, 1] / 0.9) <= 1e-9
    model = TaskModel.load(model_file)['reach']
    start = model.training.conditions_mean[:2]
    assert_allclose(doc['conditions'][:2], start, rtol=0, atol=0)
    assert_allclose(np.array(doc['positions'])[0], start, atol=1e-15)


def test_inspect_prints_summary_and_statistics(model_file, capsys):
    assert cli.main(['inspect', str(model_file)]) == 0
    out = capsys.readouterr().out
    assert "phase 'reach': n = 10 demonstrations, N = 6, M = 200" in out
    assert 'condition end.z' in out
    assert 'Lilliefors' in out or 'Lillie' in out
    assert 'leave-one-out' in out
    assert cli.main(['inspect', str(model_file), '--summary']) == 0
    assert 'Lillie' not in capsys.readouterr().out


@pytest.mark.parametrize('argv, match', [
    (['generate', '{model}', '--conditions', '1,2'], '--conditions: 2 values, the model needs 4'),
    (['generate', '{model}', '--condition', 'end.q=1'], "unknown condition 'end.q'"),
    (['generate', '{model}', '--condition', 'end.x'], 'expected NAME=VALUE'),
    (['generate', '{model}', '--duration', '-1'], 'duration must be a finite number > 0'),
    (['generate', '{model}', '--final-velocity', 'z=0', '--free', 'start.z'],
     "'start.z' cannot be free"),
    (['generate', '{model}', '--free', 'end.x'], '--free and --relaxed need --final-velocity'),
    (['generate', '{model}', '--phase', 'toss'], "unknown phase 'toss'"),
    (['generate', '{tmp}/missing.json'], 'cannot read model file'),
    (['inspect', '{tmp}/bad.json'], 'not valid JSON'),
    (['fit', '{tmp}/bad.json', '-o', '{tmp}/x.json'], "line 2, column 'x': 'oops' is not"),
    (['fit', '{tmp}/short.csv', '-o', '{tmp}/x.json'], '2 samples, need at least 3'),
])
def test_user_errors_print_one_line_and_exit_1(model_file, tmp_path, capsys, argv, match):
    (tmp_path / 'bad.json').write_text('t,x\n0.0,oops\n')
    (tmp_path / 'short.csv').write_text('t,x\n0.0,1.0\n0.1,1.1\n')
    argv = [a.format(model=model_file, tmp=tmp_path) for a in argv]
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith(f'motion-model {argv[0]}: error: ')
    assert match in err
    assert 'Traceback' not in err and err.count('\n') == 1


def test_too_few_demonstrations_from_the_command_line(tmp_path, capsys):
    demos = write_demos(tmp_path, n=4)
    out = tmp_path / 'm.json'
    # The paper's plain regression needs conditions + 1 demonstrations ...
    assert cli.main(['fit', *demos, '-o', str(out), '--phase', 'catch', '--ridge', '0']) == 1
    assert "phase 'catch': 4 demonstrations, need at least 5 (conditions + 1)" in \
        capsys.readouterr().err
    # ... the default, 'auto', fits from them (shrunk toward the shifted mean demonstration).
    assert cli.main(['fit', *demos, '-o', str(out), '--phase', 'catch']) == 0
    assert TaskModel.load(out)['catch'].training.n == 4


@pytest.mark.parametrize('command', [[], ['fit'], ['generate'], ['inspect'], ['retarget'],
                                     ['calibrate'], ['record']])
def test_help_on_every_subcommand(command, capsys):
    with pytest.raises(SystemExit) as info:
        cli.main([*command, '--help'])
    assert info.value.code == 0
    assert 'usage: motion-model' in capsys.readouterr().out


def test_every_subcommand_is_a_plain_import_in_the_help_order(capsys):
    names = ['fit', 'generate', 'inspect', 'train', 'learn-segmentation', 'retarget',
             'calibrate', 'demo', 'soak', 'record']
    assert [name for name, _ in cli.SUBCOMMANDS] == names
    with pytest.raises(SystemExit):
        cli.main(['--help'])
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines()
              if line.startswith('    ') and not line.startswith('     ')]
    assert listed == names


def _loaded(statements, prefixes):
    """Return the modules under `prefixes` a fresh interpreter has after `statements`."""
    code = (f'import sys\n{statements}\n'
            f'print(sorted(m for m in sys.modules if m.startswith({tuple(prefixes)!r})))\n')
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


def test_the_command_loads_no_ros_runtime_and_nothing_imports_it_back():
    """--help (and fit, generate, inspect, train) need neither rclpy nor matplotlib.

    And the demo, the soak and the training import no part of the command line: it sits above
    them, not in a circle with them.
    """
    assert _loaded('import motion_model.cli.commands as cli\ncli.build_parser()',
                   ('rclpy', 'matplotlib')) == '[]'
    assert _loaded('import motion_model.demo.run, motion_model.testing.soak.run, '
                   'motion_model.training.train_task', ('motion_model.cli',)) == '[]'


def test_console_entry_point_runs_as_a_process(model_file):
    result = subprocess.run(
        [sys.executable, '-m', 'motion_model.cli', 'generate', str(model_file), '--rate', '5',
         '--duration', '1.0', '--format', 'json'],
        capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)['variable_names'] == ['x', 'z']
    bad = subprocess.run([sys.executable, '-m', 'motion_model.cli', 'inspect', 'nope.json'],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and 'Traceback' not in bad.stderr
