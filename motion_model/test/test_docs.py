"""docs/ against the code: the generated pages and the diagram's one description.

The generated pages must be what `make docs` writes today, and motion_model.nodes.graph must be
what the nodes really create.
"""

import json
import pathlib
import re
import shlex
import subprocess
import sys

from motion_model.core.segmentation import spec
from motion_model.nodes.graph import NODE_GRAPH, TOPIC_TYPES
import pytest
from ros_harness import ros_env

REPO = pathlib.Path(__file__).resolve().parents[2]
DOCS = REPO / 'docs'


@pytest.fixture(scope='module')
def generated(tmp_path_factory):
    """Run scripts/make_docs.py into a temporary directory, as `make docs` runs it."""
    from ros_harness import _unique_domain_id

    out = tmp_path_factory.mktemp('docs')
    endpoints = out / 'endpoints.json'
    result = subprocess.run(
        [sys.executable, str(REPO / 'scripts' / 'make_docs.py'), '--out', str(out),
         '--endpoints', str(endpoints)],
        env=ros_env(_unique_domain_id()), capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    return out, json.loads(endpoints.read_text(encoding='utf-8'))


def _pages(root):
    found = [*root.glob('nodes/*.md'), *root.glob('task-file.md'), *root.glob('cli.md')]
    return sorted(str(p.relative_to(root)) for p in found)


def test_generated_pages_equal_docs(generated):
    out, _ = generated
    assert _pages(out) == _pages(DOCS), 'docs/ has other generated pages: run `make docs`'
    stale = [page for page in _pages(out)
             if (out / page).read_text(encoding='utf-8')
             != (DOCS / page).read_text(encoding='utf-8')]
    assert not stale, f'docs/ differs from the code in {stale}: run `make docs`'
    # A default computed from this checkout (an installed file's path) would name this machine.
    for page in _pages(out):
        assert str(REPO) not in (out / page).read_text(encoding='utf-8'), page


def test_cli_page_has_every_subcommand(generated):
    from motion_model.cli.commands import build_parser

    out, _ = generated
    page = (out / 'cli.md').read_text(encoding='utf-8')
    parser = build_parser()
    subcommands = next(a for a in parser._actions if hasattr(a, 'choices') and a.choices)
    assert subcommands.choices
    for name in subcommands.choices:
        assert f'## `motion-model {name}`' in page and f'usage: motion-model {name}' in page


def test_every_node_has_a_page_with_every_parameter(generated):
    out, infos = generated
    assert {i['executable'] for i in infos} == set(NODE_GRAPH)
    for info in infos:
        page = (out / 'nodes' / f'{info["executable"]}.md').read_text(encoding='utf-8')
        assert info['parameters'], info['executable']
        for parameter in info['parameters']:
            assert f'| `{parameter["name"]}` | {parameter["kind"]} |' in page


def _resolved(name):
    return name if name.startswith('/') else '/' + name


@pytest.mark.parametrize('executable', sorted(NODE_GRAPH))
def test_graph_description_matches_the_nodes(generated, executable):
    _, infos = generated
    info = next(i for i in infos if i['executable'] == executable)
    described = NODE_GRAPH[executable]
    for direction, endpoints in (('publishes', info['publishers']),
                                 ('subscribes', info['subscriptions'])):
        real = {e['name']: e['type_name'] for e in endpoints}
        listed = {_resolved(t): TOPIC_TYPES[t] for t in getattr(described, direction)}
        assert listed == real, (
            f'{executable} {direction} {sorted(real.items())}, but motion_model/nodes/graph.py '
            f'says {sorted(listed.items())}: update NODE_GRAPH / TOPIC_TYPES')


def test_graph_topics_all_typed_and_used():
    used = {t for e in NODE_GRAPH.values() for t in (*e.publishes, *e.subscribes)}
    assert used == set(TOPIC_TYPES)


def test_task_file_page_lists_every_key_of_the_checker(generated):
    out, _ = generated
    page = (out / 'task-file.md').read_text(encoding='utf-8')
    tables = (spec.TASK_KEYS, spec.TOPIC_KEYS, spec.FILTER_KEYS, spec.PHASE_KEYS,
              spec.CONSTRAINT_KEYS, *spec.CRITERION_KEYS.values())
    for keys in tables:
        for key in keys:
            assert f'| `{key.name}` |' in page
    for kind in spec.CRITERIA:
        assert f'### `{kind}`' in page


def test_checker_refuses_what_its_table_does_not_list():
    """The tables are the checker's: a key they do not list is refused, naming the listed."""
    data = spec.TaskSpec.load(REPO / 'motion_model' / 'config' / 'juggling_task.yaml').to_dict()
    data['filter']['bogus'] = 1
    allowed = ', '.join(k.name for k in spec.FILTER_KEYS)
    with pytest.raises(spec.TaskSpecError, match=f'unknown key .bogus.; expected one of: '
                                                 f'{allowed}$'):
        spec.TaskSpec.from_dict(data)
    del data['filter']['bogus']
    del data['filter']['order']
    assert spec.TaskSpec.from_dict(data).filter_spec.order == \
        next(k.default for k in spec.FILTER_KEYS if k.name == 'order')


# -- the README's commands ------------------------------------------------------------------
def _readme_blocks(language):
    text = (REPO / 'README.md').read_text(encoding='utf-8')
    return re.findall(rf'^```{language}\n(.*?)^```', text, flags=re.S | re.M)


def test_readme_library_lines_run():
    blocks = _readme_blocks('python')
    assert blocks, 'the README shows the library'
    for block in blocks:
        exec(compile(block, 'README.md', 'exec'), {})   # its own asserts check the results


def test_readme_motion_model_commands_run(tmp_path):
    """Run the README's `motion-model ...` lines as shown, from a copy of the repository root.

    A demo runs two cycles instead of its twenty.
    """
    from ros_harness import executable

    lines = [line for block in _readme_blocks('bash') for line in block.splitlines()
             if line.startswith('motion-model ')]
    assert any(' train ' in line for line in lines) and any(' inspect ' in line for line in lines)
    for name in ('data', 'motion_model'):
        (tmp_path / name).symlink_to(REPO / name)
    for line in lines:
        argv = shlex.split(line.split('#', 1)[0])
        if argv[1] == 'demo':
            # As shown, but for two cycles (the last --cycles wins): the whole command runs,
            # training and pictures included; the 20-cycle figures are the README's tables.
            argv += ['--cycles', '2']
        result = subprocess.run([executable('motion-model'), *argv[1:]], cwd=tmp_path,
                                capture_output=True, text=True, timeout=240)
        assert result.returncode == 0, f'{line}\n{result.stdout}\n{result.stderr}'
    assert (tmp_path / 'out' / 'model.json').is_file()
    assert (tmp_path / 'out' / 'report' / 'report.html').is_file()


# -- the benchmark page's writer ------------------------------------------------------------
def test_bench_writer_replaces_only_the_results_section(tmp_path):
    sys.path.insert(0, str(REPO / 'bench'))
    try:
        import run_all
        from benchlib import Row
    finally:
        sys.path.pop(0)
    page = tmp_path / 'benchmarks.md'
    original = (DOCS / 'benchmarks.md').read_text(encoding='utf-8')
    page.write_text(original, encoding='utf-8')
    rows = [Row('speed', 'fit | twice', 1.5, 'ms', '< 2'),
            Row('size', 'file', 120.0, 'kB', '< 100')]
    section = run_all.markdown(rows, run_all.records.machine(), '2026-01-02T03:04:05+00:00',
                               {'bench_core': 1.0}, [])
    run_all.write_docs(page, section)
    written = page.read_text(encoding='utf-8')
    before, _, rest = original.partition(run_all.RESULTS_BEGIN)
    _, _, after = rest.partition(run_all.RESULTS_END)
    assert written.startswith(before + run_all.RESULTS_BEGIN) and written.endswith(
        run_all.RESULTS_END + after)
    assert '| fit \\| twice | 1.5 | ms | < 2 | yes |' in written
    assert '| file | 120 | kB | < 100 | NO |' in written
    assert 'Targets missed: size/file.' in written
    run_all.write_docs(page, section)
    assert page.read_text(encoding='utf-8') == written


def test_relative_links_point_at_files():
    # docs/src/ holds parts of generated pages: their links resolve where they are appended.
    pages = [REPO / 'README.md',
             *(p for p in DOCS.rglob('*.md') if p.relative_to(DOCS).parts[0] != 'src')]
    broken = []
    for page in pages:
        for target in re.findall(r'\]\(([^)#\s]+)(?:#[^)]*)?\)', page.read_text(encoding='utf-8')):
            if '://' not in target and not (page.parent / target).exists():
                broken.append(f'{page.relative_to(REPO)}: {target}')
    assert not broken


def test_model_file_page_names_the_versions_the_code_writes_and_reads():
    from motion_model.core import task_model

    page = (DOCS / 'model-file.md').read_text(encoding='utf-8')
    readable = ', '.join(str(v) for v in task_model.READABLE_VERSIONS)
    assert f'"format": "{task_model.FORMAT_NAME}"' in page
    assert (f'"format_version": {task_model.FORMAT_VERSION},' in page
            and f'versions read: {readable}' in page), 'docs/model-file.md: update the versions'
