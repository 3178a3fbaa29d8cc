"""The results files: every figure a page quotes from a record is the record's, stamped.

A page quotes a figure as ``[text](docs/results/<record>.json#<key>)``
(:mod:`motion_model.testing.records`); these tests read every page of the README and docs/.
"""

import json
import pathlib
import subprocess

from motion_model.testing import record_runs, records
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
RESULTS = REPO / 'docs' / 'results'
PAGES = [REPO / 'README.md', *sorted((REPO / 'docs').glob('*.md'))]


def _quotes():
    return [(page, quote) for page in PAGES
            for quote in records.quoted(page.read_text(encoding='utf-8'))]


def test_pages_quote_figures_from_records():
    assert any(page.name == 'README.md' for page, _ in _quotes()), \
        'the README quotes no figure from docs/results/'
    assert sorted(RESULTS.glob('*.json')), 'no record in docs/results/'


@pytest.mark.parametrize('page, quote', _quotes(),
                         ids=lambda v: v.name if isinstance(v, pathlib.Path)
                         else f'{v.record}#{v.key}')
def test_a_quoted_figure_is_its_records(page, quote):
    record = records.read(RESULTS / quote.record)
    assert quote.key in record['figures'], \
        f'{page.name} line {quote.line}: {quote.record} has no figure {quote.key!r}'
    assert quote.text == record['figures'][quote.key], (
        f'{page.name} line {quote.line} quotes {quote.text!r}, {quote.record} measured '
        f'{record["figures"][quote.key]!r} (#{quote.key})')


@pytest.mark.parametrize('path', sorted(RESULTS.glob('*.json')), ids=lambda p: p.name)
def test_every_record_is_stamped_with_a_commit_of_this_history(path):
    record = records.read(path)
    assert record['machine']['cpu'] and len(record['load_average']) == 3
    assert record['command'] and record['measures']
    if (REPO / '.git').exists():
        kind = subprocess.run(['git', '-C', str(REPO), 'cat-file', '-t', record['commit']],
                              capture_output=True, text=True)
        assert kind.stdout.strip() == 'commit', f'{path.name}: {record["commit"]} is no commit'
        # Not necessarily current (make docs warns), but never from a later one.
        assert records.stale(record, REPO) >= 0


def test_quoted_finds_links_to_records_and_nothing_else():
    text = ('a [2.5 mm](docs/results/bench.json#lasa-x) and [3/3 met](results/demo.json#t)\n'
            'not [a page](docs/robot.md#frames), not [x](results/bench.json) (no key)\n'
            'and [20/20 in each](../results/r.json#catches), not `[1 mm](results/r.json#k)`\n'
            '```\n[1 mm](results/r.json#fenced)\n```\n')
    assert [(q.text, q.record, q.key, q.line) for q in records.quoted(text)] == [
        ('2.5 mm', 'bench.json', 'lasa-x', 1), ('3/3 met', 'demo.json', 't', 1),
        ('20/20 in each', 'r.json', 'catches', 3)]


def test_requote_writes_the_records_figures_and_leaves_code_alone():
    text = ('x [old](docs/results/a.json#k) `[old](results/a.json#k)`\n'
            '```\n[old](results/a.json#k)\n```\n[old](../results/b.json#j) end')
    new = records.requote(text, lambda name, key: f'{name}:{key}')
    assert new == ('x [a.json:k](docs/results/a.json#k) `[old](results/a.json#k)`\n'
                   '```\n[old](results/a.json#k)\n```\n[b.json:j](../results/b.json#j) end')
    assert [q.text for q in records.quoted(new)] == ['a.json:k', 'b.json:j']


def test_a_record_is_refused_when_it_lacks_a_stamp(tmp_path):
    path = tmp_path / 'r.json'
    path.write_text(json.dumps({'format': records.FORMAT, 'version': 1, 'figures': {}}))
    with pytest.raises(records.RecordError, match='no command, commit, dirty, date'):
        records.read(path)
    path.write_text('{')
    with pytest.raises(records.RecordError, match='not a readable JSON file'):
        records.read(path)


def test_write_stamps_the_commit_and_counts_later_commits_to_what_it_measures(tmp_path):
    def git(*args):
        subprocess.run(['git', '-C', str(tmp_path), *args], check=True, capture_output=True)
    git('init', '-q')
    git('config', 'user.email', 'a@b.c')
    git('config', 'user.name', 'a')
    (tmp_path / 'code.py').write_text('x = 1\n')
    (tmp_path / 'other.txt').write_text('a\n')
    git('add', '.')
    git('commit', '-qm', 'one')
    record = records.write(tmp_path / 'results' / 'r.json', tmp_path, 'cmd', ['code.py'],
                           {'speed': '1.5 mm'})
    read = records.read(tmp_path / 'results' / 'r.json')
    assert read['figures'] == {'stamp-date': record['date'][:10],
                               'stamp-cpu': record['machine']['cpu'],
                               'stamp-load': f'{record["load_average"][0]:.1f}',
                               'speed': '1.5 mm'}
    assert not record['dirty'] and records.stale(record, tmp_path) == 0
    (tmp_path / 'other.txt').write_text('b\n')
    git('commit', '-qam', 'elsewhere')
    assert records.stale(record, tmp_path) == 0
    (tmp_path / 'code.py').write_text('x = 2\n')
    assert records.write(tmp_path / 'r2.json', tmp_path, 'cmd', ['code.py'], {})['dirty']
    git('commit', '-qam', 'the code measured')
    assert records.stale(record, tmp_path) == 1
    # A measurement during which the checkout moved carries its first commit, as dirty.
    before = records.stamp(tmp_path, ['code.py'])
    (tmp_path / 'code.py').write_text('x = 3\n')
    git('commit', '-qam', 'during the measurement')
    moved = records.write(tmp_path / 'r4.json', tmp_path, 'cmd', ['code.py'], {}, None, before)
    assert moved['commit'] == before['commit'] and moved['dirty']
    with pytest.raises(records.RecordError, match='not quotable'):
        records.write(tmp_path / 'r3.json', tmp_path, 'cmd', ['code.py'], {'k': '[x]'})


def test_span_writes_the_spread_of_runs_as_the_pages_do():
    assert records.span([1.54, 2.0, 1.7], 1, 'mm') == '1.5-2.0 mm'
    assert records.span([1.71], 1, 'mm') == '1.7 mm'
    assert records.span([-0.31, 0.12], 1, '%') == '-0.3..+0.1 %'
    assert records.span([3.0, 3.04], 1) == '3.0'


def test_figures_of_runs_say_each_run_and_count_failed_ones():
    run = {'catches': 20, 'cycles': 20, 'tracking_rms': 0.0017, 'shape_distance': 0.0061,
           'refused_phases': 0, 'load_average': 2.7, 'run_time': 71.2,
           'targets': {'met': 3, 'release_error': 0.001, 'shape_ratio': 1.2},
           'joint_speed': {'ratio': 1.0}, 'longest_gaps': {'ee': 0.016},
           'cpu_seconds': {'juggling_world': 10.0, 'arm_sim': 15.0, 'trajectory_server': 14.2}}
    worse = dict(run, catches=19, tracking_rms=0.0021, targets=dict(run['targets'], met=2))
    quoted = record_runs.figures([run, worse, {'failed': 'exit 1: boom'}])
    assert quoted['runs'] == '3' and quoted['failed-runs'] == '1'
    assert quoted['catches'] == '20/20, 19/20' and quoted['targets'] == '2-3/3 met'
    assert quoted['tracking-rms'] == '1.7-2.1 mm' and quoted['cpu-trajectory_server'] == '14.2 s'
    assert quoted['cpu-share-trajectory_server'] == '20 %'
    same = record_runs.figures([run, run])
    assert same['catches'] == '20/20 in each' and same['targets'] == '3/3 met in each'


def test_the_readmes_sample_output_is_a_recorded_runs():
    text = (REPO / 'README.md').read_text(encoding='utf-8')
    _, _, after = text.partition("The end of a run's output")
    block = after.split('```\n', 2)[1].splitlines()
    record = records.read(RESULTS / 'demo_planar_4hogs.json')
    tail = record['data']['runs'][0]['output_tail']
    assert block == [line for line in tail if line.startswith(('target:', 'cpu time:', 'demo:'))]


def test_a_record_keeps_no_output_line_that_names_a_path_of_this_machine():
    lines = ['demo: catches 20/20, tracking rms 1.5 mm', 'started (logs in /tmp/x/run0/logs)',
             'robot_description_file=/opt/ros/panda.urdf, base_link=panda_link0',
             'target: shape distance: 2.6 mm (target: at most 1.5 x): met']
    assert record_runs.shown(lines) == [lines[0], lines[3]]
    for path in sorted(RESULTS.glob('*.json')):
        for run in records.read(path)['data'].get('runs', []):
            tail = run.get('output_tail', [])
            assert record_runs.shown(tail) == tail, path.name
