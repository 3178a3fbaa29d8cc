"""`motion-model learn-segmentation` on the bundled recordings, with the simulators' labels.

The labels (data/segmentation_labels/, scripts/make_segmentation_labels.py) are five clean
cycles of each recording; the truth files hold every cycle. The bounds below are the ones
docs/learned-segmentation.md states.
"""

import importlib.util
import pathlib

from motion_model.cli.commands import main
from motion_model.core.segmentation import TaskSpec
from motion_model.core.segmentation.labels import Labels
from motion_model.core.segmentation.template import TaskTemplate
from motion_model.training.learn_task import learn_segmentation
from motion_model.training.report import _img
from motion_model.training.report_learned import learned_section
from motion_model.training.train_task import train_task
import pytest
import yaml

REPO = pathlib.Path(__file__).resolve().parents[3]
LABELS = REPO / 'data' / 'segmentation_labels'
CONFIG = REPO / 'motion_model' / 'config'
CASES = {
    'juggling': (REPO / 'data' / 'juggling_demonstrations', LABELS / 'juggling_labels.yaml',
                 CONFIG / 'juggling_template.yaml', LABELS / 'juggling_truth.yaml'),
    'reaching': (REPO / 'data' / 'reaching_demonstrations', LABELS / 'reaching_labels.csv',
                 CONFIG / 'reaching_template.yaml', LABELS / 'reaching_truth.yaml'),
}
#: Bounds on the cycles not labelled [ms]: median, worst (4 and 7 samples at 240 Hz).
UNLABELLED_BOUNDS = {'juggling': (4.2, 16.7), 'reaching': (8.4, 29.2)}
#: The worst labelled boundary [ms]: the kinds of criterion cannot do better on these phases
#: (a velocity's sign turns where the filter's noise puts it: docs/learned-segmentation.md).
LABELLED_WORST = {'juggling': 12.5, 'reaching': 20.9}


def _script():
    spec = importlib.util.spec_from_file_location(
        'make_segmentation_labels', REPO / 'scripts' / 'make_segmentation_labels.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize('name', sorted(CASES))
def test_the_labels_are_the_simulators_truth(name):
    """The committed labels are what the script derives from the bag (juggling: replayed)."""
    script = _script()
    truth, bad = (script.juggling_truth if name == 'juggling' else
                  script.reaching_truth)(CASES[name][0])
    phases = TaskTemplate.load(CASES[name][2]).spec.phase_names
    committed = Labels.load(CASES[name][3], phases)
    assert [(s.phase, s.cycle) for s in committed.segments] == \
        [(s.phase, s.cycle) for s in truth.segments]
    assert [s.end_s for s in committed.segments] == pytest.approx(
        [s.end_s for s in truth.segments], abs=1e-6)
    labels = Labels.load(CASES[name][1], phases)
    assert [s.to_dict() for s in labels.segments] == \
        [s.to_dict() for s in Labels.from_yaml(script.first_clean(truth, bad).to_yaml(),
                                               phases).segments]
    assert len({s.cycle for s in labels.segments}) == 5 and not set(bad) & {
        s.cycle for s in labels.segments}


@pytest.fixture(scope='module', params=sorted(CASES))
def learned(request, tmp_path_factory):
    recording, labels, template, truth = CASES[request.param]
    out = tmp_path_factory.mktemp(request.param) / 'learned.yaml'
    return request.param, learn_segmentation(recording, labels, template, out, truth=truth,
                                             progress=False)


def test_the_learned_file_fills_every_slot_and_keeps_the_rest(learned):
    name, result = learned
    spec = TaskSpec.load(result.path)
    template = yaml.safe_load(CASES[name][2].read_text())
    assert spec.learned['labels'] == str(CASES[name][1])
    assert len(spec.learned['labelled']) == 20
    for phase, raw in zip(spec.phases, template['phases']):
        kept = [c for c in raw['end'] if 'learn' not in c]
        assert len(phase.end) == len(raw['end']), phase.name
        position = spec.learned['phases'][phase.name]['position']
        others = [c for i, c in enumerate(phase.end) if i != position]
        assert [c.kind for c in others] == [c['criterion'] for c in kept], phase.name
    if name == 'juggling':
        # What the robot's executor ends phases by stays as written.
        assert spec.phase('down').end[0].kind == 'position_reached'
        assert spec.phase('catch').criteria('event')[1].name == 'drop'


def test_the_machine_ends_the_labelled_segments_where_the_search_said(learned):
    name, result = learned
    by_phase = {phase: list(p.chosen.errors) for phase, p in result.learned.phases.items()}
    for score in result.score.labelled:
        assert score.found_end - score.end == by_phase[score.phase].pop(0), score
    summary = result.score.summary('labelled')
    assert summary['missed'] == 0 and summary['worst_ms'] <= LABELLED_WORST[name]
    if name == 'juggling':
        # The release and the catch the world made are reproduced to the sample.
        for phase in ('toss', 'catch'):
            assert result.score.summary('labelled', phase)['exact'] == 5, phase


def test_the_cycles_not_labelled_are_within_the_stated_bounds(learned):
    name, result = learned
    summary = result.score.summary('unlabelled')
    median, worst = UNLABELLED_BOUNDS[name]
    assert summary['boundaries'] == (180 if name == 'juggling' else 124)
    assert summary['missed'] == 0
    assert summary['median_ms'] <= median and summary['worst_ms'] <= worst, summary
    for rule in result.spec.learned['phases'].values():
        counts = rule['segments']
        assert sum(c['accepted'] for c in counts.values()) >= (24 if name == 'reaching' else 50)


def test_the_learned_file_trains_and_the_report_shows_its_rules(learned, tmp_path):
    name, result = learned
    recording = CASES[name][0]
    trained = train_task([recording], result.path, tmp_path / 'model.json', progress=False)
    for phase in trained.result.phases.values():
        assert len(phase.kept) >= 20, phase.name
    extra = trained.result.task_model.extra
    assert extra['segmentation_learned']['labels'] == str(CASES[name][1])
    text, images = learned_section(trained.result, tmp_path, 50, _img)
    assert [p.name for p in images] == ['learned_rules.png'] and images[0].stat().st_size > 5000
    assert 'Segmentation rules learned from labels' in text
    for rule in result.spec.learned['phases'].values():
        assert rule['rule'].split(' (')[0] in text


def test_the_command_prints_the_rules_and_refuses_bad_labels(tmp_path, capsys):
    recording, labels, template, truth = CASES['juggling']
    out = tmp_path / 'task.yaml'
    status = main(['learn-segmentation', str(recording), '--labels', str(labels), '--task',
                   str(template), '-o', str(out), '--no-progress'])
    printed = capsys.readouterr()
    assert (status, printed.err) == (0, '')
    lines = printed.out.splitlines()
    assert lines[0].startswith('toss: acceleration_below (z acceleration below ')
    assert any('no truth file given (--truth); left out one labelled cycle at a time' in line
               for line in lines)
    assert lines[-1].startswith(f'wrote {out} (search ')
    assert TaskSpec.load(out).learned['truth'] is None
    bad = tmp_path / 'bad.yaml'
    bad.write_text(labels.read_text().replace('phase: catch', 'phase: cath', 1))
    status = main(['learn-segmentation', str(recording), '--labels', str(bad), '--task',
                   str(template), '-o', str(tmp_path / 'other.yaml'), '--no-progress'])
    err = capsys.readouterr().err
    assert status == 1 and err.count('\n') == 1
    assert err.startswith(f"motion-model learn-segmentation: error: labels '{bad}': "
                          "segments[2]: unknown phase 'cath'")
    status = main(['learn-segmentation', str(recording), '--labels', str(labels), '--task',
                   str(CONFIG / 'juggling_task.yaml'), '-o', str(tmp_path / 'other.yaml')])
    assert status == 1 and 'no phase has a learn slot' in capsys.readouterr().err
    assert not (tmp_path / 'other.yaml').exists()
