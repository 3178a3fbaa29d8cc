"""Every `ros2 ...` command README.md shows, run as written against running nodes.

The commands are read from README.md's code blocks (a command that is not handled here, nor
listed in NOT_RUN with the reason, fails the test: a new README command needs its check). In a
directory holding the model `make demo` trains as model.json, `ros2 launch` starts the simulated
loop and polhemus_sim / polhemus_driver the tracker, as the README's "The ros2 command line"
section does; each command then runs in bash there, on the test's ROS_DOMAIN_ID, and its output
is checked. The launch is stopped as the README says: one SIGINT to the launch process (and
`ros2 run` with SIGINT to its process group, as Ctrl-C would).
"""

import os
import pathlib
import re
import shlex
import shutil
import subprocess
import time

from launch_processes import start, stop
import pytest
from ros_harness import ros_env

pytestmark = pytest.mark.timeout(400)

README = pathlib.Path(__file__).resolve().parents[3] / 'README.md'
# Commands of README.md this test does not run, and why.
NOT_RUN = {
    'ros2 bag record': 'rosbag2 (C++) is neither in the wheels nor in the vendored bundle; the '
                       'record tests write the bag with rosbags',
    'ros2 launch motion_model record_demonstrations.launch.py port:=/dev/serial/by-id/...':
        'needs a tracker; test_launch_files.py runs it on the simulated one',
    'ros2 run motion_model motion-model train <bag>': 'a placeholder; `motion-model train` is '
                                                      'tested in test/training',
    'ros2 launch motion_model juggling_sim.launch.py model_file:=$PWD/model.json': 'in the apt '
        'section; the loop runs here with autostart:=false, and test_launch_files.py runs it',
    'ros2 launch motion_model juggling_sim.launch.py robot:=panda':
        "needs the Panda's model (`motion-model demo --robot panda` trains it); the Panda's "
        'loop runs in test_lockstep.py with the parameters the launch file takes from the same '
        'robot definition (loop_config), and the robot argument is in test_launch_files.py',
    'ros2 launch motion_model robot.launch.py model_file:=$PWD/model.json '
    'base_link:=panda_link0 tip_link:=panda_hand_tcp controller:=panda_arm_controller':
        'needs an arm; test_launch_files.py runs it with the planar arm on the simulated '
        'tracker',
}


def readme_commands():
    """Return every `ros2 ...` command in README.md's code blocks, continuation lines joined."""
    commands, block, pending = [], False, ''
    for line in README.read_text().splitlines():
        if line.startswith('```'):
            block, pending = not block, ''
            continue
        if not block:
            continue
        line = re.sub(r'\s{2,}#.*$', '', line)     # a trailing comment
        text = f'{pending}\n{line}' if pending else line.strip()
        try:
            complete = not text.endswith('\\') and shlex.split(text) is not None
        except ValueError:                          # a quote still open
            complete = False
        if not complete:
            pending = text
            continue
        pending = ''
        if text.startswith('ros2 '):
            commands.append(text)
    return commands


def _key(command):
    return ' '.join(command.replace('\\\n', ' ').split())


def _run(command, cwd, domain_id, timeout=90.0):
    run = subprocess.run(['bash', '-c', command], cwd=cwd, env=ros_env(domain_id),
                         capture_output=True, text=True, timeout=timeout)
    return run.returncode, run.stdout + run.stderr


def _wait_for_text(path, text, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if text in path.read_text(errors='replace'):
            return
        time.sleep(0.2)
    raise AssertionError(f'{text!r} not in {path} within {timeout:.0f} s:\n'
                         f'{path.read_text(errors="replace")[-3000:]}')


def _check_node_list(output):
    for node in ('/juggling_world', '/arm_sim', '/trajectory_server', '/polhemus_driver'):
        if node not in output.split():
            return f'{node} not listed'


def _check_generate(output):
    if 'success=True' not in output:
        return 'no success=True'
    if 'extrapolating' in output:
        return 'the README asks for conditions outside the training range'
    used = re.search(r'conditions_used=\[([^\]]*)\]', output)
    if not used or not 0.1672 <= float(used.group(1).split(',')[3]) <= 0.2561:
        return "the solved end.z is outside the bundled model's toss end.z range"


def _check_send_goal(output):
    for text in ('Goal accepted', 'Feedback:', 'Goal finished with status: SUCCEEDED',
                 'cycles_completed: 3'):
        if text not in output:
            return f'{text!r} missing'


# README command (its start, whitespace collapsed) -> check of its output (None: passed,
# else what is wrong). Run in this order, after the launch and the tracker are up.
CHECKS = {
    'ros2 node list': _check_node_list,
    'ros2 interface show motion_model_interfaces/action/ExecuteTask':
        lambda out: None if 'string phase' in out and 'uint32 cycles' in out else 'fields',
    'ros2 param list /trajectory_server':
        lambda out: None if all(f'  {p}\n' in out for p in ('model_file', 'seed', 'rate_hz'))
        else 'parameters missing',
    'ros2 param get /juggling_world catch_height':
        lambda out: None if 'Double value is: -0.1312' in out else 'not the YAML value',
    'ros2 service call /trajectory_server/generate_trajectory': _check_generate,
    'ros2 action send_goal /trajectory_server/execute_task': _check_send_goal,
    'ros2 topic echo --once /target':
        lambda out: None if 'frame_id: world' in out and 'point:' in out else 'no target',
    'ros2 lifecycle nodes': lambda out: None if '/polhemus_driver' in out else 'no driver',
    'ros2 lifecycle get /polhemus_driver':
        lambda out: None if out.startswith('active [3]') else 'not active',
    'ros2 lifecycle set /polhemus_driver deactivate':
        lambda out: None if 'Transitioning successful' in out else 'not deactivated',
}
# Started in the background (the README's `... &` lines), with the line they print when up.
BACKGROUND = {
    'ros2 launch motion_model juggling_sim.launch.py model_file:=$PWD/model.json autostart:=false':
        "trajectory_server]: task 'juggling'",
    'ros2 run motion_model polhemus_driver': 'configured liberty',
}
SERVER_RUN = 'ros2 run motion_model trajectory_server'
# How long a command's check may keep failing while the daemon discovers the nodes [s].
DISCOVERY_S = 30.0


def _find(table, command):
    return next((key for key in table if _key(command).startswith(key)), None)


def test_every_readme_command_is_checked():
    commands = readme_commands()
    assert len(commands) >= len(CHECKS), commands
    for command in commands:
        assert any(_find(t, command) for t in (CHECKS, BACKGROUND, NOT_RUN)) or \
            _key(command).startswith(SERVER_RUN), f'README command without a check: {command}'
    for key in [*CHECKS, *BACKGROUND]:
        assert any(_key(c).startswith(key) for c in commands), f'{key!r} not in README.md'


def test_readme_commands_against_running_nodes(ros_tools, bundled_model, domain_id, tmp_path):
    commands = readme_commands()
    shutil.copy(bundled_model, tmp_path / 'model.json')
    tracker = start(['polhemus_sim', '--link', str(tmp_path / 'tracker')], domain_id,
                    tmp_path / 'polhemus_sim.log')
    background = []
    try:
        _wait_for_text(tmp_path / 'polhemus_sim.log', 'LINK', 30.0)
        for i, key in enumerate(BACKGROUND):
            command = next(c for c in commands if _key(c).startswith(key)).rstrip(' &')
            log = tmp_path / f'background-{i}.log'
            background.append(start(['bash', '-c', f'cd {shlex.quote(str(tmp_path))} && exec '
                                     f'{command}'], domain_id, log))
            _wait_for_text(log, BACKGROUND[key], 60.0)
        failures = []
        for key, check in CHECKS.items():
            command = next(c for c in commands if _key(c).startswith(key))
            # The daemon's first answers may miss a node it has not discovered yet (on a loaded
            # host, for longer than three tries a second apart: CI once saw that).
            deadline = time.monotonic() + DISCOVERY_S
            while True:
                code, output = _run(command, tmp_path, domain_id)
                problem = f'exit code {code}' if code else check(output)
                if problem is None or time.monotonic() > deadline:
                    break
                time.sleep(1.0)
            if problem:
                failures.append(f'$ {command}\n{problem}:\n{output[-2000:]}')
        assert not failures, '\n\n'.join(failures)
    finally:
        # As the README says: one SIGINT to ros2 launch, Ctrl-C to the ros2 run job.
        codes = [stop(process, group=key.startswith('ros2 run'))
                 for key, process in zip(BACKGROUND, background)]
        stop(tracker, group=True)
        subprocess.run(['ros2', 'daemon', 'stop'], env=ros_env(domain_id), capture_output=True,
                       timeout=30)
    logs = '\n'.join(p.read_text(errors='replace')[-2000:] for p in tmp_path.glob('back*.log'))
    assert codes == [0] * len(background), logs
    assert 'process has finished cleanly' in (tmp_path / 'background-0.log').read_text(), logs


def test_readme_trajectory_server_run(ros_tools, bundled_model, domain_id, tmp_path):
    command = next(c for c in readme_commands() if _key(c).startswith(SERVER_RUN))
    shutil.copy(bundled_model, tmp_path / 'model.json')
    log = tmp_path / 'server.log'
    server = start(['bash', '-c', f'cd {shlex.quote(str(tmp_path))} && exec {command}'],
                   domain_id, log)
    try:
        # No arm on this domain: the run starts after start_wait_s, with a warning.
        _wait_for_text(log, 'run 1: 5 cycle(s)', 60.0)
        assert "loaded 'model.json'" in log.read_text(), log.read_text()
    finally:
        code = stop(server, group=True)   # Ctrl-C to `ros2 run`
    assert code == 0, log.read_text()[-3000:]
    assert os.path.exists(tmp_path / 'model.json')
