"""The package's launch files, run for real: `launch_test` on each, `ros2 launch --show-args`.

Each launch_*.py here is a launch_testing file (run by `launch_test`, not collected by pytest:
the launch_testing pytest plugin is disabled in pytest.ini, it does not load under pytest 9).
This wrapper runs it in a process of its own on the test's ROS_DOMAIN_ID and fails with its
output when any of its tests fail. Together they check what the old static checker did: every
package, executable and parameter file the launch files name exists (the nodes start), and
every YAML parameter is one the node declares, holding the YAML's value.
"""

import os
import pathlib
import subprocess

import pytest
from ros_harness import ros_env

pytestmark = pytest.mark.timeout(300)

HERE = pathlib.Path(__file__).resolve().parent
LAUNCH_DIR = HERE.parents[1] / 'launch'
LAUNCH_FILES = sorted(p.name for p in LAUNCH_DIR.glob('*.launch.py'))
# Each launch file's arguments as `--show-args` must list them.
ARGUMENTS = {
    'juggling_sim.launch.py': ['model_file', 'robot', 'task_file', 'autostart', 'cycles',
                               'world_params', 'arm_params', 'server_params'],
    'robot.launch.py': ['model_file', 'robot_description_file', 'base_link', 'tip_link',
                        'controller', 'use_action', 'server_params', 'output_mode', 'activate',
                        'use_tracker', 'port',
                        'tracker_params', 'joint_trajectory_topic', 'cartesian_trajectory_topic',
                        'joint_states_topic', 'setpoint_topic', 'setpoint_velocity_topic',
                        'ee_pose_topic',
                        'tracking_error_topic', 'target_topic', 'events_topic'],
    'record_demonstrations.launch.py': ['port', 'pose_topic', 'task_file', 'tracker_params',
                                        'segmenter_params'],
}


def test_every_launch_file_has_a_launch_test():
    assert LAUNCH_FILES == sorted(ARGUMENTS)
    for name in LAUNCH_FILES:
        test = HERE / f'launch_{name.removesuffix(".launch.py")}.py'
        assert test.exists(), f'{name} has no launch test {test.name}'


def _launch_test(name, domain_id, tmp_path, timeout, **arguments):
    command = ['launch_test', str(HERE / name), *(f'{k}:={v}' for k, v in arguments.items())]
    # The launch tests import their helpers (launch_common.py) from this folder.
    path = os.pathsep.join(filter(None, [str(HERE), os.environ.get('PYTHONPATH')]))
    run = subprocess.run(command, cwd=tmp_path, env=ros_env(domain_id, PYTHONPATH=path),
                         capture_output=True, text=True, timeout=timeout)
    output = run.stdout + run.stderr
    (tmp_path / f'{name}.log').write_text(output)
    assert run.returncode == 0, f'{" ".join(command)} exited {run.returncode}:\n{output[-12000:]}'
    return output


def test_juggling_sim_launch_juggles(ros_tools, bundled_model, domain_id, tmp_path):
    output = _launch_test('launch_juggling_sim.py', domain_id, tmp_path, 240,
                          model_file=bundled_model)
    print(next(line for line in output.splitlines() if 'catches' in line))


def test_robot_launch_runs_server_and_driver(ros_tools, bundled_model, domain_id, tmp_path):
    _launch_test('launch_robot.py', domain_id, tmp_path, 180, model_file=bundled_model,
                 tracker_link=tmp_path / 'tracker')


def _write_performance(path, cycles, lead_s=3.0):
    """Write the virtual performer's hand as polhemus_sim's trajectory file (t,x,y,z; s, m).

    The simulator starts playing when it starts and loops the file: the hand first holds its
    first position for `lead_s` (the driver configures meanwhile), and last its last for an
    hour.
    """
    from motion_model.sim.demonstrator import VirtualDemonstrator
    import numpy as np

    recording = VirtualDemonstrator(seed=0).juggle(cycles)
    t = recording.times - recording.times[0] + lead_s
    times = np.concatenate(([0.0], t, [t[-1] + 3600.0]))
    positions = np.vstack((recording.positions[:1], recording.positions,
                           recording.positions[-1:]))
    with open(path, 'w') as out:
        out.write('t,x,y,z\n')
        out.writelines(f'{t!r},{x!r},{y!r},{z!r}\n'
                       for t, (x, y, z) in zip(times.tolist(), positions.tolist()))


def test_record_demonstrations_launch_segments(ros_tools, domain_id, tmp_path):
    # The performance plays once, from polhemus_sim's start: its lead must outlast the
    # segmenter's start-up, which took 8 s at load 9.
    _write_performance(tmp_path / 'hand.csv', cycles=3, lead_s=20.0)  # the launch test's CYCLES
    _launch_test('launch_record_demonstrations.py', domain_id, tmp_path, 180,
                 tracker_link=tmp_path / 'tracker', trajectory=tmp_path / 'hand.csv')


def _show_args(text):
    """Return {argument: (description lines, default or None)} from `--show-args` output."""
    blocks, name = {}, None
    for line in text.splitlines():
        if line.startswith("    '") and line.rstrip().endswith("':"):
            name = line.strip()[1:-2]
            blocks[name] = ([], None)
        elif name and line.startswith('        '):
            lines, default = blocks[name]
            if line.strip().startswith('(default: '):
                default = line.strip()[len('(default: '):-1]
            else:
                lines.append(line.strip())
            blocks[name] = (lines, default)
    return blocks


@pytest.mark.parametrize('name', LAUNCH_FILES)
def test_show_args(ros_tools, name, domain_id):
    run = subprocess.run(['ros2', 'launch', 'motion_model', name, '--show-args'],
                         env=ros_env(domain_id), capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    blocks = _show_args(run.stdout)
    assert list(blocks) == ARGUMENTS[name], run.stdout
    for argument, (description, default) in blocks.items():
        assert len(' '.join(description)) > 10, f'{name}: {argument} needs a description'
        # Only the model and the arm's tip link have no default: `ros2 launch` then refuses
        # to start without them.
        assert (default is None) == (argument in ('model_file', 'tip_link')), run.stdout
