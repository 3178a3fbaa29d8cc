"""The benchmarks and scripts import what the package has: names that moved are caught here.

They run by hand (``make bench``, the record scripts), not under ``make test``, and import
inside their functions, so a moved name broke them only when someone ran them (``bag._split``
in bench_train, ``run_node`` in bench_executor). Each ``from motion_model... import name``
they hold, at any depth, must name something the module has.
"""

import ast
import importlib
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
FILES = sorted([*(REPO / 'bench').glob('*.py'), *(REPO / 'scripts').glob('*.py')])


def _package_imports(path):
    for node in ast.walk(ast.parse(path.read_text(encoding='utf-8'))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module == 'motion_model' or node.module.startswith('motion_model.')):
            yield node.lineno, node.module, [alias.name for alias in node.names]


@pytest.mark.parametrize('path', FILES, ids=lambda p: f'{p.parent.name}/{p.name}')
def test_every_package_name_a_bench_or_script_imports_exists(path):
    missing = []
    for line, module_name, names in _package_imports(path):
        module = importlib.import_module(module_name)
        for name in names:
            if not hasattr(module, name):
                try:
                    importlib.import_module(f'{module_name}.{name}')     # a submodule
                except ImportError:
                    missing.append(f'line {line}: {name} from {module_name}')
    assert not missing, f'{path.name}: ' + '; '.join(missing)


def test_the_check_finds_a_name_the_package_lacks(tmp_path):
    probe = tmp_path / 'probe.py'
    probe.write_text('def f():\n    from motion_model.nodes._common import run_node\n')
    assert [names for _, _, names in _package_imports(probe)] == [['run_node']]
    assert not hasattr(importlib.import_module('motion_model.nodes._common'), 'run_node')
