"""Learning end criteria from labels: the template form, the labels file, the search.

The search evaluates the criteria on arrays (:mod:`motion_model.core.segmentation.learning`);
here it is checked against the state machine itself on random criteria of every kind.
"""

import copy

from motion_model.core.segmentation import segment_recording, TaskSpec, TaskSpecError
from motion_model.core.segmentation.labels import LabelledSegment, Labels, LabelsError
from motion_model.core.segmentation.learning import (compute_signals, evaluate_phase, Instance,
                                                     instances_from_labels, learn_task,
                                                     LearningError, score_boundaries)
from motion_model.core.segmentation.template import TaskTemplate
from motion_model.sim.demonstrator import PHASES, VirtualDemonstrator
from motion_model.sim.reaching import ReachingDemonstrator
import numpy as np
import pytest

PHASE_NAMES = ('rest', 'move')


def template_data(end, min_duration_s=0.1):
    """Return a cyclic two-phase task over x and z whose 'move' phase ends as ``end`` says."""
    return {
        'format_version': 1, 'task': 'synthetic',
        'targets': {'goal': None},
        'phases': [
            {'name': 'rest', 'variables': ['x', 'z'],
             'conditions': ['start.x', 'start.z', 'end.x', 'end.z'], 'n_harmonics': 3,
             'duration': 'given', 'end': [{'criterion': 'timeout', 'after_s': 1.0}]},
            {'name': 'move', 'variables': ['x', 'z'],
             'conditions': ['start.x', 'start.z', 'end.x', 'end.z'], 'n_harmonics': 3,
             'duration': 'given', 'min_duration_s': min_duration_s, 'end': end}],
    }


def slot(*candidates, **keys):
    return {'learn': {'candidates': list(candidates), **keys}}


# -- the template form ----------------------------------------------------------------------
def test_a_template_reads_its_slots():
    data = template_data([{'criterion': 'position_reached', 'target': 'goal', 'radius': 0.01},
                          slot({'criterion': 'acceleration_below', 'component': 'z',
                                'threshold': [-30.0, -5.0], 'min_velocity': 0.2},
                               'velocity_sign_change', min_duration_s=[0.0, 0.3]),
                          {'criterion': 'timeout', 'after_s': 2.0}])
    template = TaskTemplate.from_dict(data, source='t.yaml')
    learn = template.slots['move']
    assert list(template.slots) == ['move']
    assert learn.position == 1 and learn.min_duration_s == (0.0, 0.3)
    # The slot is not among the phase's criteria; the others are, in their order.
    assert [c.kind for c in template.spec.phase('move').end] == ['position_reached', 'timeout']
    acceleration, sign = learn.candidates
    assert acceleration.ranges == {'threshold': (-30.0, -5.0)}
    assert acceleration.fixed['component'] == 'z' and acceleration.fixed['min_velocity'] == 0.2
    # A kind alone: every key at its default (components and directions searched).
    assert sign.choices == {'component': ('x', 'z'),
                            'direction': ('negative_to_positive', 'positive_to_negative')}
    assert sign.ranges == {'min_speed': (0.05, 1.0)}
    assert len(sign.assignments()) == 4


@pytest.mark.parametrize('end, message', [
    ([slot('accel')], r"phase 'move': end\[0\]: learn: candidates\[0\]: unknown criterion "
                      r"'accel'; a slot can try: acceleration_below, "),
    ([slot('tau_complete')], 'tau_complete cannot be learned: it never fires on a recording'),
    ([slot({'criterion': 'speed_above', 'threshold': [0.3, 0.1]})],
     r'speed_above: threshold: expected low < high in \[low, high\], got \[0.3, 0.1\]'),
    ([slot({'criterion': 'speed_above', 'threshold': [0.1, 0.2, 0.3]})],
     r'threshold: expected \[low, high\] \[m/s\] to search'),
    ([slot({'criterion': 'speed_above', 'threshold': [-0.1, 0.2]})],
     r'threshold: expected a number > 0.0 \[m/s\], got -0.1'),
    ([slot({'criterion': 'speed_above', 'thresh': 0.1})],
     "speed_above: unknown key 'thresh'; expected one of: criterion, threshold, hold_s"),
    ([slot({'criterion': 'velocity_sign_change', 'component': ['x', 'w']})],
     r"component: \[1\]: expected one of x, y, z; got 'w'"),
    ([slot({'criterion': 'position_reached'})], "missing required key 'target'"),
    ([slot({'criterion': 'position_reached', 'target': 'nowhere'})],
     "unknown target 'nowhere'; targets declared: goal"),
    ([slot({'criterion': 'speed_below', 'threshold': None, 'peak_fraction': None})],
     'threshold and peak_fraction are both null'),
    ([slot()], r'learn: candidates: expected a non-empty list of criteria to try'),
    ([slot('speed_above', min_duration_s=-0.1)], r'min_duration_s: expected a number >= 0.0'),
    ([slot('speed_above'), slot('speed_below')], r"end\[1\]: a second 'learn' slot"),
    ([{'learn': ['speed_above'], 'criterion': 'timeout'}],
     "a 'learn' slot is a mapping with that one key; got also 'criterion'"),
    ([{'learn': {'candidates': ['speed_above'], 'steps': 3}}],
     "learn: unknown key 'steps'; expected one of: candidates, min_duration_s"),
])
def test_a_malformed_template_is_refused_with_where_and_what(end, message):
    with pytest.raises(TaskSpecError, match=message) as caught:
        TaskTemplate.from_dict(template_data(end), source='t.yaml')
    assert str(caught.value).startswith("template 't.yaml': phase 'move': ")


def test_a_template_needs_a_slot_and_a_task_file_refuses_one():
    with pytest.raises(TaskSpecError, match='no phase has a learn slot'):
        TaskTemplate.from_dict(template_data([{'criterion': 'timeout', 'after_s': 1.0}]))
    with pytest.raises(TaskSpecError, match=r"task file 't.yaml': phase 'move': end\[0\]: a "
                                            r"'learn' slot belongs in a template"):
        TaskSpec.from_dict(template_data([slot('speed_above')]), source='t.yaml')


def test_a_learned_block_is_checked():
    data = template_data([{'criterion': 'timeout', 'after_s': 1.0}])
    data['learned'] = {'command': 'c', 'recording': 'r', 'labels': 'l', 'template': 't',
                       'labelled': [{'phase': 'move', 'start_s': 1.0, 'end_s': 2.0}],
                       'phases': {'move': {'rule': 'timeout'}}}
    spec = TaskSpec.from_dict(copy.deepcopy(data))
    assert spec.learned['labelled'][0]['phase'] == 'move'
    assert TaskSpec.from_dict(spec.to_dict()) == spec
    data['learned']['labelled'][0]['phase'] = 'jump'
    with pytest.raises(TaskSpecError, match=r'learned: labelled\[0\]: phase: expected one of '
                                            "rest, move; got 'jump'"):
        TaskSpec.from_dict(data)


# -- the labels file ------------------------------------------------------------------------
LABELS_YAML = """\
format_version: 1
task: synthetic
segments:
  - {phase: rest, start_s: 0.5, end_s: 1.25, cycle: 0}
  - {phase: move, start_s: 1.25, end_s: 1.875, cycle: 0}
  - {phase: move, start_s: 3.0, end_s: 3.5}
"""
LABELS_CSV = """\
# the same as LABELS_YAML
phase,start_s,end_s,cycle
rest,0.5,1.25,0
move,1.25,1.875,0
move,3.0,3.5,
"""


def test_yaml_and_csv_labels_read_the_same():
    one = Labels.from_yaml(LABELS_YAML, PHASE_NAMES, task='synthetic')
    two = Labels.from_csv(LABELS_CSV, PHASE_NAMES)
    assert [s.to_dict() for s in one.segments] == [s.to_dict() for s in two.segments]
    assert one.segments[2] == LabelledSegment('move', 3.0, 3.5, None, 'segments[2]')
    again = Labels.from_yaml(one.to_yaml('a header'), PHASE_NAMES)
    assert [s.to_dict() for s in again.segments] == [s.to_dict() for s in one.segments]
    times = np.arange(0.0, 4.0, 1.0 / 240.0)
    assert one.sample_indices(times).tolist() == [[120, 300], [300, 450], [720, 840]]


@pytest.mark.parametrize('edit, message', [
    (('rest, start_s: 0.5', 'walk, start_s: 0.5'),
     r"segments\[0\]: unknown phase 'walk'; the task's phases: rest, move"),
    (('end_s: 1.25, cycle', 'end_s: 0.5, cycle'),
     r'segments\[0\] \(rest\): end_s 0.5 s is not after start_s 0.5 s'),
    (('start_s: 3.0', 'start_s: 1.5'),
     r'segments\[2\] \(move\): starts at 1.5 s, before segments\[1\] \(move\) ends at 1.875 s'),
    (('format_version: 1', 'format_version: 2'), 'this version reads 1, got 2'),
    (('task: synthetic', 'task: juggling'), "the file labels 'juggling', the task is "
                                            "'synthetic'"),
    (('end_s: 3.5', 'end_s: .nan'), r'segments\[2\]: end_s: expected a finite time'),
    (('cycle: 0}', 'cycle: -1}'), r'cycle: expected an integer >= 0'),
    (('segments:', 'segment:'), "unknown key 'segment'"),
])
def test_bad_yaml_labels_are_refused(edit, message):
    with pytest.raises(LabelsError, match=message):
        Labels.from_yaml(LABELS_YAML.replace(*edit), PHASE_NAMES, task='synthetic',
                         source='l.yaml')


@pytest.mark.parametrize('edit, message', [
    (('phase,start_s', 'name,start_s'), r"line 2: the header is \['name', "),
    (('move,3.0', 'move,soon'), r"line 5: start_s: 'soon' is not a number"),
    (('move,3.0,3.5,', 'move,3.0,2.5,'), r'line 5 \(move\): end_s 2.5 s is not after start_s'),
    (('rest,0.5', 'rest0.5'), r'line 3: 3 values, the header has 4'),
])
def test_bad_csv_labels_are_refused(edit, message):
    with pytest.raises(LabelsError, match=message):
        Labels.from_csv(LABELS_CSV.replace(*edit), PHASE_NAMES, source='l.csv')


def test_labels_outside_the_recording_are_refused():
    labels = Labels.from_yaml(LABELS_YAML, PHASE_NAMES)
    with pytest.raises(LabelsError, match=r'segments\[2\] \(move\): start_s 3 s is outside the '
                                          r'recording \(0 to 1.99583 s\)'):
        labels.sample_indices(np.arange(0.0, 2.0, 1.0 / 240.0))


# -- the search against the machine ---------------------------------------------------------
JUGGLING_FILTER = {'window_s': 0.05}
REACHING_FILTER = {'window_s': 0.1, 'max_acceleration': 20.0}


@pytest.fixture(scope='module')
def juggling():
    recording = VirtualDemonstrator(seed=5).juggle(12)
    return recording.times, recording.positions, recording.events, ()


@pytest.fixture(scope='module')
def reaching():
    recording = ReachingDemonstrator(seed=6).reach(8)
    targets = [(t, 'goal', point) for t, point in recording.targets]
    return recording.times, recording.positions, (), targets


def _random_criterion(rng, kind, variables):
    component = str(rng.choice(variables))
    if kind == 'acceleration_below':
        return {'criterion': kind, 'component': component,
                'threshold': float(rng.uniform(-40.0, 30.0)),
                'min_velocity': None if rng.random() < 0.3 else float(rng.uniform(-1.0, 1.0))}
    if kind == 'velocity_sign_change':
        return {'criterion': kind, 'component': component,
                'direction': str(rng.choice(['negative_to_positive', 'positive_to_negative'])),
                'min_speed': float(rng.uniform(0.0, 1.0))}
    if kind == 'speed_above':
        return {'criterion': kind, 'threshold': float(rng.uniform(0.02, 1.5)),
                'hold_s': float(rng.choice([0.0, rng.uniform(0.0, 0.1)])),
                'components': list(variables) if rng.random() < 0.5 else [component]}
    if kind == 'speed_below':
        return {'criterion': kind, 'threshold': float(rng.uniform(0.01, 0.3)),
                'peak_fraction': None if rng.random() < 0.3 else float(rng.uniform(0.01, 0.5)),
                'min_peak': float(rng.uniform(0.0, 0.8)),
                'hold_s': float(rng.choice([0.0, rng.uniform(0.0, 0.1)]))}
    if kind == 'event':
        return {'criterion': kind, 'name': str(rng.choice(['toss', 'catch']))}
    if kind == 'position_reached':
        return {'criterion': kind, 'target': 'goal', 'radius': float(rng.uniform(0.005, 0.1))}
    return {'criterion': 'timeout', 'after_s': float(rng.uniform(0.2, 1.5)),
            'valid': bool(rng.random() < 0.5)}


def _random_task(rng, kinds, phases, variables, filter_settings, goal):
    out = []
    for name in phases:
        end = [_random_criterion(rng, str(rng.choice(kinds)), variables)
               for _ in range(int(rng.integers(1, 3)))]
        end.append({'criterion': 'timeout', 'after_s': float(rng.uniform(0.8, 2.0))})
        out.append({'name': name, 'variables': list(variables),
                    'conditions': [f'start.{v}' for v in variables], 'n_harmonics': 3,
                    'duration': 'given', 'min_duration_s': float(rng.uniform(0.0, 0.3)),
                    'end': end})
    return TaskSpec.from_dict({'format_version': 1, 'task': 'random', 'filter': filter_settings,
                               'targets': {'goal': goal}, 'topics': {'targets': {}},
                               'phases': out})


@pytest.mark.parametrize('data, kinds, variables, filter_settings, goal', [
    ('juggling', ['acceleration_below', 'velocity_sign_change', 'event', 'timeout',
                  'speed_above', 'speed_below', 'position_reached'], ['x', 'z'],
     JUGGLING_FILTER, {'x': 0.45, 'z': -0.25}),
    ('reaching', ['speed_above', 'speed_below', 'velocity_sign_change', 'acceleration_below',
                  'position_reached'], ['x', 'y', 'z'], REACHING_FILTER, None),
])
def test_the_search_ends_every_segment_where_the_machine_does(request, data, kinds, variables,
                                                              filter_settings, goal):
    """On random tasks of every criterion kind, from where the machine began each segment."""
    times, positions, events, targets = request.getfixturevalue(data)
    rng = np.random.default_rng(0)
    compared = 0
    signals = None
    for trial in range(8):
        spec = _random_task(rng, kinds, PHASES if data == 'juggling' else
                            ('rest', 'reach', 'hold', 'back'), variables, filter_settings, goal)
        segments = segment_recording(spec, times, positions, events, targets=targets)
        if signals is None:     # the filter does not depend on the criteria
            signals = compute_signals(spec.filter_spec, times, positions, events, targets)
        for segment in segments:
            phase = spec.phase(segment.phase)
            instance = Instance(segment.phase, segment.start_sample, segment.end_sample,
                                times.size - 1)
            boundary, which = evaluate_phase(signals, instance, phase, phase.end, {},
                                             np.array([phase.min_duration_s]))
            assert boundary[0] == segment.end_sample, (trial, segment.phase, phase.end)
            assert phase.end[which[0]].reason == segment.reason.split('+')[0]
            compared += 1
    assert compared > 100


def _labels_of(spec, segments, times, cycles):
    """Labels from the machine's own segments of ``cycles`` (whole cycles, in order)."""
    per_cycle = len(spec.phases)
    picked = [s for k, s in enumerate(segments) if k // per_cycle in cycles]
    return Labels(tuple(LabelledSegment(s.phase, float(times[s.start_sample]),
                                        float(times[s.end_sample]), k // per_cycle)
                        for k, s in enumerate(segments) if s in picked), 'juggling', 'machine')


JUGGLING_TEMPLATE = {
    'format_version': 1, 'task': 'juggling', 'targets': {'bottom': None},
    'phases': [
        {'name': 'toss', 'variables': ['x', 'z'], 'conditions': ['start.x', 'start.z'],
         'n_harmonics': 3, 'duration': 'given',
         'end': [slot({'criterion': 'acceleration_below', 'component': ['x', 'z'],
                       'threshold': [-40.0, -2.0], 'min_velocity': [-1.0, 1.0]},
                      {'criterion': 'velocity_sign_change', 'component': 'z'},
                      min_duration_s=[0.0, 0.4]),
                 {'criterion': 'timeout', 'after_s': 3.0}]},
        {'name': 'down', 'variables': ['x', 'z'], 'conditions': ['start.x', 'start.z'],
         'n_harmonics': 3, 'duration': 'given',
         'end': [{'criterion': 'position_reached', 'target': 'bottom', 'radius': 0.01},
                 slot({'criterion': 'velocity_sign_change', 'component': ['x', 'z']},
                      min_duration_s=[0.0, 0.3]),
                 {'criterion': 'timeout', 'after_s': 1.5}]},
        {'name': 'catch', 'variables': ['x', 'z'], 'conditions': ['start.x', 'start.z'],
         'n_harmonics': 3, 'duration': 'world',
         'end': [slot('event', min_duration_s=[0.0, 0.3]),
                 {'criterion': 'timeout', 'after_s': 1.5}]},
        {'name': 'return', 'variables': ['x', 'z'], 'conditions': ['start.x', 'start.z'],
         'n_harmonics': 3, 'duration': 'given',
         'end': [slot({'criterion': 'velocity_sign_change', 'component': 'z'},
                      {'criterion': 'speed_below', 'components': ['z'],
                       'threshold': [0.005, 0.2], 'peak_fraction': None},
                      min_duration_s=[0.0, 0.5]),
                 {'criterion': 'timeout', 'after_s': 3.0}]}],
}


def test_labels_a_rule_of_the_template_made_are_learned_back_to_the_sample(juggling):
    """Labels cut by a rule inside the search space: every one is reproduced exactly."""
    times, positions, events, _ = juggling
    truth = TaskSpec.from_dict({**copy.deepcopy(JUGGLING_TEMPLATE), 'phases': [
        {**p, 'min_duration_s': duration, 'end': end} for p, duration, end in zip(
            JUGGLING_TEMPLATE['phases'], (0.25, 0.15, 0.15, 0.3), (
                [{'criterion': 'acceleration_below', 'component': 'z', 'threshold': -12.0,
                  'min_velocity': 0.3}],
                [{'criterion': 'velocity_sign_change', 'component': 'z',
                  'direction': 'negative_to_positive', 'min_speed': 0.3}],
                [{'criterion': 'event', 'name': 'catch'}],
                [{'criterion': 'velocity_sign_change', 'component': 'z',
                  'direction': 'positive_to_negative', 'min_speed': 0.2}]))]})
    segments = segment_recording(truth, times, positions, events)
    assert len(segments) == 4 * 12
    labels = _labels_of(truth, segments, times, cycles=(1, 2, 4, 5, 7))
    template = TaskTemplate.from_dict(copy.deepcopy(JUGGLING_TEMPLATE))
    signals = compute_signals(template.spec.filter_spec, times, positions, events)
    learned = learn_task(template, signals, labels)
    found = segment_recording(learned.spec, times, positions, events)
    labelled = instances_from_labels(labels, times)
    scores = score_boundaries(found, times, labelled)
    assert [(s.found_start, s.found_end) for s in scores] == \
        [(i.start, i.end) for i in labelled]
    for name, learning in learned.phases.items():
        assert not np.any(learning.chosen.errors), name      # the search's own account
    # The other cycles: where the labelling rule cut them, within a sample.
    everything = _labels_of(truth, segments, times, cycles=range(12))
    rest = [i for i in instances_from_labels(everything, times)
            if i.cycle not in (1, 2, 4, 5, 7)]
    errors = [abs(s.end - s.found_end) if s.found_end >= 0 else 99
              for s in score_boundaries(found, times, rest)]
    assert max(errors) <= 1 and np.mean(np.equal(errors, 0)) >= 0.9, errors


def test_a_slot_without_labels_is_refused(juggling):
    times, positions, events, _ = juggling
    template = TaskTemplate.from_dict(copy.deepcopy(JUGGLING_TEMPLATE))
    labels = Labels((LabelledSegment('toss', float(times[300]), float(times[400])),),
                    'juggling', 'few.yaml')
    signals = compute_signals(template.spec.filter_spec, times, positions, events)
    with pytest.raises(LearningError, match="labels 'few.yaml': no segment of phase 'down', "
                                            'whose criterion the template'):
        learn_task(template, signals, labels)
