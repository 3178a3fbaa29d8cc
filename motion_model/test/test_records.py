"""The results files: every figure a page quotes from a record is the record's, stamped.

A page quotes a figure as ``[text](docs/results/<record>.json#<key>)``
(:mod:`motion_model.testing.records`); these tests read every page of the README and docs/.
"""

import json
import math
import os
import pathlib
import subprocess
import sys

from motion_model.demo import reaching
from motion_model.testing import record_runs, records
import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
RESULTS = REPO / 'docs' / 'results'
PAGES = [REPO / 'README.md', *sorted((REPO / 'docs').glob('*.md'))]
#: The records of demo runs (their data: each run's demo_summary.json).
RUN_RECORDS = sorted(RESULTS.glob('demo_*.json')) + sorted(RESULTS.glob('reaching_*.json'))
REACHING_RECORDS = ('reaching_panda.json', 'reaching_ur5.json', 'reaching_planar.json')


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


def _reach(number, jumped, end_error, pass_error, end_speed, peak, latency=math.nan,
           compute=math.nan, rmse=math.nan, correlation=math.nan):
    t = np.linspace(0.0, 1.0, 11)
    return reaching.ReachResult(number, jumped, end_error, end_speed, pass_error, latency,
                                compute, peak, rmse, correlation,
                                peak / 0.9 if jumped else math.nan, t, np.zeros(11),
                                np.zeros(11) if jumped else None)


#: Four reaches, the second and the fourth with a target jump.
REACHES = [_reach(1, False, 0.010, 0.0004, 0.05, 0.80),
           _reach(2, True, 0.030, 0.0010, 0.20, 1.00, 0.000, 0.020, 0.015, 0.90),
           _reach(3, False, 0.020, 0.0002, 0.10, 0.90),
           _reach(4, True, 0.040, 0.0006, 0.30, 1.10, 0.004, 0.030, 0.025, 0.50)]
DEMO_PEAKS = np.array([1.0, 1.2, 1.1])


def _reaching_run(results=REACHES, wall=0.0, **common):
    """Return a reaching run's summary as the demo writes it (demo.run._save_summary)."""
    shifted = [r._replace(compute_s=r.compute_s + wall) for r in results]
    return {'task': 'reaching', 'task_name': 'reaching', 'robot': 'panda', 'seed': 0,
            'mode': 'trajectory', 'lockstep': True, 'cycles': 4, 'refused_phases': 0,
            'simulated_time': 20.0, **reaching.run_figures(shifted, DEMO_PEAKS),
            'cpu_seconds': {'lockstep loop': 12.0 + 100 * wall, 'demo': 30.0},
            'run_time': 20.0, 'load_average': 1.5, 'success': True, **common}


def test_a_reaching_runs_figures_are_its_reaches_medians_and_extremes():
    figures = reaching.run_figures(REACHES, DEMO_PEAKS)
    assert figures['reaches'] == 4 and figures['jumps'] == 2
    assert figures['end_error'] == pytest.approx({'median': 0.025, 'max': 0.040})
    assert figures['reach_end'] == pytest.approx({'error_median': 0.0005, 'error_max': 0.0010,
                                                  'speed_median': 0.15, 'speed_max': 0.30})
    # The peak speed only of the reaches without a jump: 0.80 and 0.90 against 1.1.
    assert figures['peak_speed'] == pytest.approx({'reaches': 2, 'median': 0.85,
                                                   'demonstrated': 1.1, 'ratio': 0.85 / 1.1})
    assert figures['jump_latency'] == pytest.approx({
        'simulated_median': 0.002, 'simulated_max': 0.004, 'wall_median': 0.025,
        'wall_max': 0.030})
    assert figures['person'] == pytest.approx({'rmse_median': 0.020, 'rmse_max': 0.025,
                                               'correlation_median': 0.70,
                                               'correlation_min': 0.50})
    lines = reaching.summary_lines(figures)
    assert 'median 25.0 mm, max 40.0 mm over 4 reaches' in lines[0]
    assert 'over 2 reaches without a jump, the demonstrations 1.10 m/s: ratio 0.77' in lines[1]
    assert lines[2].startswith('target jumps: 2; corrected plan after median 2 ms')
    assert 'rmse median 20.0 mm (max 25.0), speed profiles r median 0.70 (min 0.50)' in lines[2]


def test_a_reaching_run_without_jumps_or_a_replan_has_none_of_their_figures():
    plain = reaching.run_figures([REACHES[0], REACHES[2]], DEMO_PEAKS)
    assert plain['jumps'] == 0 and plain['jump_latency'] is None and plain['person'] is None
    assert not any(line.startswith('target jumps') for line in reaching.summary_lines(plain))
    # A jump never replanned: its latency is no number, and the file keeps no NaN.
    lost = reaching.run_figures([REACHES[1]._replace(latency_s=math.nan)], np.array([]))
    assert lost['jump_latency']['simulated_median'] is None and lost['peak_speed'] is None
    json.dumps(lost, allow_nan=False)
    assert reaching.run_figures([], DEMO_PEAKS) == {'reaches': 0, 'jumps': 0}
    assert reaching.summary_lines({'reaches': 0, 'jumps': 0}) == ['reaching: no reach finished']


def test_figures_of_reaching_runs_are_their_spread_and_no_juggling_figure():
    quoted = record_runs.figures([_reaching_run(), _reaching_run(wall=0.010, load_average=2.5),
                                  {'failed': 'exit 1: boom'}])
    assert quoted['runs'] == '3' and quoted['failed-runs'] == '1'
    assert quoted['reaches'] == '4/4 in each' and quoted['jumps'] == '2'
    # What the lockstep loop measures in simulated time: one value over runs of one seed.
    assert quoted['end-error'] == '25.0 mm' and quoted['end-error-max'] == '40.0 mm'
    assert quoted['reach-end-error'] == '0.5 mm' and quoted['reach-end-speed'] == '0.15 m/s'
    assert quoted['peak-speed'] == '0.85 m/s' and quoted['peak-speed-ratio'] == '0.77'
    assert quoted['jump-latency'] == '2 ms' and quoted['person-rmse'] == '20.0 mm'
    assert quoted['speed-correlation'] == '0.70' and quoted['speed-correlation-min'] == '0.50'
    # What the wall clock measures spreads with the load.
    assert quoted['replan-time'] == '25.0-35.0 ms' and quoted['replan-time-max'] == '30.0-40.0 ms'
    assert quoted['load'] == '1.5-2.5' and quoted['cpu-lockstep'] == '12.0-13.0 s'
    assert quoted['cpu-share-lockstep'] == '60-65 %'
    assert not {'catches', 'targets', 'tracking-rms'} & set(quoted)
    fewer = record_runs.figures([_reaching_run(), _reaching_run(reaches=3)])
    assert fewer['reaches'] == '4/4, 3/4'
    # Without a jump in one run, no jump figure: a spread over some runs only would mislead.
    unjumped = _reaching_run([REACHES[0], REACHES[2]])
    assert 'person-rmse' not in record_runs.figures([_reaching_run(), unjumped])
    juggling = {'catches': 20, 'cycles': 20, 'tracking_rms': 0.0017, 'load_average': 1.0}
    with pytest.raises(records.RecordError, match='runs of juggling and reaching'):
        record_runs.figures([_reaching_run(), juggling])
    assert record_runs.said(_reaching_run()) == ('4/4 reaches, 2 jumps, end error median '
                                                 '25.0 mm, load 1.5')


@pytest.mark.parametrize('path', RUN_RECORDS, ids=lambda p: p.name)
def test_a_record_of_runs_holds_the_figures_of_its_runs(path):
    record = records.read(path)
    measured = {k: v for k, v in record['figures'].items() if not k.startswith('stamp-')}
    assert measured == record_runs.figures(record['data']['runs'])


@pytest.mark.parametrize('name', REACHING_RECORDS)
def test_a_reaching_records_runs_are_alike_and_say_what_their_summaries_hold(name):
    record = records.read(RESULTS / name)
    runs = record['data']['runs']
    assert len(runs) >= 2 and all('failed' not in r and r['task'] == 'reaching' for r in runs)
    for run in runs:
        last = [line for line in run['output_tail'] if line.startswith('demo: reaches')]
        assert last == [f'demo: reaches {run["reaches"]}/{run["cycles"]}, jumps {run["jumps"]}'
                        f', refused phases {run["refused_phases"]}, server success'], name
    # In lockstep, runs of one seed are the same in simulated time (on one machine).
    simulated = [{key: run[key] for key in ('reaches', 'jumps', 'end_error', 'reach_end',
                                            'peak_speed', 'person', 'simulated_time')}
                 for run in runs]
    assert all(s == simulated[0] for s in simulated), name
    assert len({r['jump_latency']['simulated_median'] for r in runs}) == 1


def test_the_readmes_reaching_figures_are_quoted_from_the_reaching_records():
    text = (REPO / 'README.md').read_text(encoding='utf-8')
    _, _, section = text.partition('## Reaching, with target jumps')
    section = section.split('\n## ', 1)[0]
    quoted = {quote.record for quote in records.quoted(section)}
    assert quoted == set(REACHING_RECORDS)
    assert 'measured by hand' not in section.lower()


def test_the_reaching_demo_writes_the_summary_its_output_says(tmp_path, domain_id):
    """Two runs of one seed: the summary holds what each printed, and the runs are alike."""
    from motion_model.training.train_task import train_task
    task = REPO / 'motion_model' / 'config' / 'reaching_task_xz.yaml'
    bag = REPO / 'data' / 'reaching_demonstrations'
    model = tmp_path / 'model.json'
    train_task([str(bag)], str(task), model, progress=False)
    runs = []
    for k in range(2):
        out = tmp_path / f'run{k}'
        done = subprocess.run(
            [sys.executable, '-m', 'motion_model.cli', 'demo', '--task', str(task), '--bag',
             str(bag), '--model', str(model), '--cycles', '3', '--out', str(out),
             '--no-pictures', '--domain-id', str(domain_id)],
            capture_output=True, text=True, timeout=250, env=dict(os.environ))
        assert done.returncode == 0, (done.stdout + done.stderr)[-4000:]
        summary = json.loads((out / 'demo_summary.json').read_text(encoding='utf-8'))
        assert summary['task'] == 'reaching' and summary['task_name'] == 'reaching_xz'
        assert summary['robot'] == 'planar' and summary['lockstep'] and summary['success']
        # The figures printed are the summary's, rounded.
        printed = reaching.summary_lines(summary)
        assert all(line in done.stdout.splitlines() for line in printed), done.stdout
        assert (f'demo: reaches {summary["reaches"]}/3, jumps {summary["jumps"]}, refused '
                f'phases {summary["refused_phases"]}') in done.stdout
        lines = [line for line in done.stdout.splitlines() if line.startswith('reach ')]
        assert len(lines) == summary['reaches'] == 3
        assert sum('target jumped' in line for line in lines) == summary['jumps']
        assert summary['cpu_seconds']['lockstep loop'] > 0.0 and summary['run_time'] > 0.0
        runs.append(summary)
    quoted = record_runs.figures(runs)
    assert quoted['reaches'] == '3/3 in each'
    # Deterministic in simulated time: each such figure is one value over the two runs.
    for key in ('end-error', 'end-error-max', 'reach-end-error', 'reach-end-speed', 'jumps'):
        assert key in quoted and '-' not in quoted[key].split()[0], (key, quoted[key])


def test_what_runs_beside_the_runs_starts_from_the_root_and_stops_with_all_it_started(
        tmp_path):
    import os
    import sys
    import time

    from motion_model.testing.record_runs import _start_beside, _stop

    # A shell that starts a grandchild in the background, and one in a session of its own (as
    # a `make demo` beside starts its nodes), and loops: all three must be gone after.
    session = (f'{sys.executable} -c "import os, time; os.setsid(); '
               "open('session.pid', 'w').write(str(os.getpid())); time.sleep(300)\" &")
    beside = _start_beside(f'sleep 300 & echo $! > child.pid; {session} pwd > where.txt; '
                           'while true; do sleep 0.05; done', tmp_path, tmp_path / 'out.txt')
    files = [tmp_path / name for name in ('child.pid', 'session.pid', 'where.txt')]
    for _ in range(200):
        if all(path.is_file() and path.read_text() for path in files):
            break
        time.sleep(0.05)
    children = [int(path.read_text()) for path in files[:2]]
    assert files[2].read_text().strip() == str(tmp_path)
    assert beside.poll() is None
    assert os.getsid(children[1]) != os.getsid(beside.pid)
    _stop(beside)
    assert beside.poll() is not None
    for child in children:
        for _ in range(100):
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            raise AssertionError(f'the background child {child} outlived _stop')
    _stop(None)         # nothing beside: nothing to stop


def test_without_paths_cuts_each_absolute_path_to_its_last_part_and_nothing_else():
    data = {'log': 'at /var/tmp/run7/logs/arm_sim.log: a traceback', 'n': 3,
            'lines': ['urdf=/opt/venv/share/planar_arm.urdf', '20/20 catches, 3.5 m/s',
                      'a fraction 1/2', '/etc/'], 'none': None}
    assert records.without_paths(data) == {
        'log': 'at arm_sim.log: a traceback', 'n': 3,
        'lines': ['urdf=planar_arm.urdf', '20/20 catches, 3.5 m/s', 'a fraction 1/2', ''],
        'none': None}


def test_the_cpu_is_named_with_its_family_model_and_avx512(tmp_path):
    info = tmp_path / 'cpuinfo'
    info.write_text('processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\n'
                    'model\t\t: 17\nmodel name\t: AMD EPYC\nflags\t\t: fpu avx2 avx512f\n\n'
                    'processor\t: 1\nmodel name\t: other\n')
    assert records.cpu_model(str(info)) == 'AMD EPYC (family 25, model 17, AVX-512)'
    info.write_text('model name\t: Intel(R) Xeon(R) CPU @ 2.00GHz\ncpu family\t: 6\n'
                    'model\t\t: 85\nflags\t\t: fpu avx2\n')
    assert records.cpu_model(str(info)) == 'Intel(R) Xeon(R) CPU @ 2.00GHz (family 6, model 85)'
    assert records.cpu_model(str(tmp_path / 'missing'))    # the platform's name


def test_a_ci_record_reads_each_distributions_time_counts_and_set_up_from_the_log():
    import importlib.util

    spec = importlib.util.spec_from_file_location('record_ci', REPO / 'scripts' / 'record_ci.py')
    record_ci = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(record_ci)
    log = ['=== ROS 2 Kilted', 'motion_model/test/core/test_x.py ....  [100%]',
           '2057 passed, 5 warnings in 1065.12s (0:17:45)', '=== ROS 2 Kilted: 1341 s',
           '=== ROS 2 Jazzy', '==== 2 failed, 194 passed in 300.5s (0:05:00) ====',
           '=== both distributions: 1755 s']
    parsed = record_ci.parse(log)
    assert parsed['total_s'] == 1755
    kilted, jazzy = parsed['distributions']
    assert (kilted['name'], kilted['wall_s'], kilted['counts']) == ('Kilted', 1341,
                                                                    {'passed': 2057})
    assert (jazzy['name'], jazzy['wall_s'], jazzy['counts']) == ('Jazzy', 414,
                                                                 {'failed': 2, 'passed': 194})
    quoted = record_ci.figures(parsed, 1)
    assert quoted['result'] == 'failed (exit 1)'
    assert quoted['total'] == '29.2 min'
    assert (quoted['kilted'], quoted['kilted-setup'], quoted['kilted-test-time']) == (
        '22.4 min', '4.6 min', '17.8 min')
    assert (quoted['jazzy-tests'], quoted['jazzy-failed']) == ('194', '2')
    # A run cut off before its summary has no figures it did not print.
    assert record_ci.figures(record_ci.parse(log[:3]), 2) == {
        'result': 'failed (exit 2)', 'kilted-tests': '2057', 'kilted-test-time': '17.8 min',
        'kilted-failed': '0'}
