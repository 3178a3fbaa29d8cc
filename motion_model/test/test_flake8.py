"""The ament flake8 linter (the ROS package template's, line length 99) over the package."""

import pathlib
import subprocess
import sys

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1]
REPO = PACKAGE.parent
# In a fresh interpreter: flake8 forks a pool of workers, and a fork of this test process,
# which earlier tests left with DDS threads running, crashed in its garbage collector.
RUN = ('import sys\n'
       'from ament_flake8.main import main_with_errors\n'
       'rc, errors = main_with_errors(argv=sys.argv[1:])\n'
       "print('\\n'.join(errors))\n"
       'sys.exit(rc)\n')


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    paths = [str(PACKAGE), str(REPO / 'bench'), str(REPO / 'scripts')]
    result = subprocess.run([sys.executable, '-c', RUN, '--linelength', '99', *paths],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, 'Found code style errors / warnings:\n' + result.stdout \
        + result.stderr
