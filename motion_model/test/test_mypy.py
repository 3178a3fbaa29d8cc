"""mypy over the ROS-free parts: the core, the tracker protocol, the simulators, run metrics."""

import pathlib
import subprocess
import sys

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / 'motion_model'


def test_mypy_on_ros_free_code():
    # The demo's run log and metrics, ROS-free, were checked in sim/ before they moved.
    targets = [str(PACKAGE / name) for name in (
        'core', 'tracker', 'sim', 'demo/run_log.py', 'demo/shape.py', 'demo/metrics.py',
        'demo/report_text.py')]
    result = subprocess.run(
        [sys.executable, '-m', 'mypy', '--ignore-missing-imports', '--no-error-summary',
         *targets],
        capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
