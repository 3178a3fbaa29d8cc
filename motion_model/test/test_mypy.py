"""mypy over the whole package with its one configuration, ``motion_model/mypy.ini``."""

import hashlib
import pathlib
import re
import subprocess
import sys
import tempfile

PACKAGE = pathlib.Path(__file__).resolve().parents[1]
CONFIG = PACKAGE / 'mypy.ini'
# The incremental cache lives outside the source tree, one per checkout and interpreter (the
# two distributions' venvs install different rclpy): a warm run re-checks what changed only.
CACHE = pathlib.Path(tempfile.gettempdir()) / 'motion_model-mypy-{}'.format(
    hashlib.sha256(f'{PACKAGE}\0{sys.executable}'.encode()).hexdigest()[:16])
PROBE_CACHE = CACHE.with_name(CACHE.name + '-probe')


def _mypy(*arguments: str, cwd: pathlib.Path, cache: pathlib.Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, '-m', 'mypy', '--config-file', str(CONFIG), '--cache-dir', str(cache),
         *arguments],
        cwd=cwd, capture_output=True, text=True, timeout=600)


def test_mypy_on_the_whole_package():
    result = _mypy(cwd=PACKAGE, cache=CACHE)
    assert result.returncode == 0, result.stdout + result.stderr
    # Every module of every subpackage was checked: none is left out by the configuration.
    sources = list((PACKAGE / 'motion_model').rglob('*.py'))
    checked = re.search(r'no issues found in (\d+) source files', result.stdout)
    assert checked and int(checked.group(1)) == len(sources), result.stdout


PROBE = """
import geometry_msgs.msg
import motion_model_no_such_module


def untyped(x):
    return x


value: int = 'text'
"""


def test_the_configuration_is_strict_where_it_says(tmp_path):
    # The same file as a module of the core, of the robot layer and of the nodes (a package tree
    # of the real names in a folder of its own, so the real package is not re-checked).
    modules = ('core', 'robot', 'nodes')
    (tmp_path / 'motion_model').mkdir()
    (tmp_path / 'motion_model' / '__init__.py').write_text('')
    for name in modules:
        (tmp_path / 'motion_model' / name).mkdir()
        (tmp_path / 'motion_model' / name / '__init__.py').write_text('')
        (tmp_path / 'motion_model' / name / 'probe.py').write_text(PROBE)
    result = _mypy(*(f'motion_model/{name}/probe.py' for name in modules), cwd=tmp_path,
                   cache=PROBE_CACHE)
    assert result.returncode == 1, result.stdout + result.stderr
    errors = {(match['module'], match['code'])
              for match in re.finditer(r'^motion_model/(?P<module>\w+)/probe\.py:\d+: error: '
                                       r'.*\[(?P<code>[a-z-]+)\]$', result.stdout, re.M)}
    for name in modules:
        # Checked everywhere: a wrong type, and an import that is not listed in the file.
        assert (name, 'assignment') in errors, result.stdout
        assert (name, 'import-not-found') in errors, result.stdout
        # A ROS message package is listed: its missing types are no error.
        assert (name, 'import-untyped') not in errors, result.stdout
    # Strict on the core and the robot layer only.
    assert ('core', 'no-untyped-def') in errors, result.stdout
    assert ('robot', 'no-untyped-def') in errors, result.stdout
    assert ('nodes', 'no-untyped-def') not in errors, result.stdout
