"""The task file, the causal differentiator and the phase state machine (online and offline)."""

import copy
import pathlib

from motion_model.core.segmentation import (AccelerationBelow, CausalDifferentiator, FilterSpec,
                                            PhaseStateMachine, PositionReached, SampleError,
                                            Segment, segment_recording, SpeedAbove, SpeedBelow,
                                            TaskSpec, TaskSpecError, VelocitySignChange)
from motion_model.sim.demonstrator import PHASES, VirtualDemonstrator
from motion_model.sim.world import WorldParams
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
import yaml

TASK_FILE = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'juggling_task.yaml'
RATE = 240.0
DT = 1.0 / RATE


@pytest.fixture(scope='module')
def spec():
    return TaskSpec.load(TASK_FILE)


@pytest.fixture(scope='module')
def raw():
    return yaml.safe_load(TASK_FILE.read_text())


@pytest.fixture(scope='module')
def recording():
    return VirtualDemonstrator(seed=0).juggle(50)


@pytest.fixture(scope='module')
def segments(spec, recording):
    return segment_recording(spec, recording.times, recording.positions, recording.events)


def one_phase(end, min_duration_s=0.0, targets=None, filter_settings=None, conditions=None):
    """Return a non-cyclic task of one phase 'p' over x and z."""
    data = {
        'format_version': 1, 'task': 'synthetic', 'cyclic': False,
        'targets': targets or {},
        'phases': [{'name': 'p', 'variables': ['x', 'z'],
                    'conditions': conditions or ['start.x', 'start.z', 'end.x', 'end.z'],
                    'n_harmonics': 5, 'duration': 'given', 'min_duration_s': min_duration_s,
                    'end': end}],
    }
    if filter_settings is not None:
        data['filter'] = filter_settings
    return TaskSpec.from_dict(data)


def run(spec, times, positions, events=None, before=None):
    """Feed samples online; return the outputs, each with the index of its sample."""
    machine = PhaseStateMachine(spec, synchronise=False)
    outputs = []
    for i, (t, p) in enumerate(zip(times, positions)):
        if before is not None:
            before(machine, i)
        for output in machine.update(t, p, (events or {}).get(i, ())):
            outputs.append((i, output))
    return machine, outputs


def ends(outputs):
    return [(i, o) for i, o in outputs if isinstance(o, Segment)]


def xz_path(times, x, z):
    return np.stack([x, np.zeros_like(times), z], axis=1)


# -- the task file ---------------------------------------------------------------------------
def test_juggling_task_has_the_papers_four_phases(spec):
    assert spec.phase_names == ('toss', 'down', 'catch', 'return')
    assert spec.frame == 'world' and spec.cyclic
    for phase in spec.phases:
        assert phase.variables == ('x', 'z')
        assert phase.conditions == ('start.x', 'start.z', 'end.x', 'end.z')
        assert isinstance(phase.n_harmonics, int) and phase.n_harmonics >= 1
        assert phase.min_duration_s > 0.0
        assert phase.criteria('timeout'), f'{phase.name} has no timeout'
    toss = spec.phase('toss')
    assert isinstance(toss.end[0], AccelerationBelow) and toss.end[0].component == 'z'
    assert toss.end[0].threshold < 0.0
    assert toss.final_velocity == {'x': 'from_demonstrations', 'z': 'from_demonstrations'}
    assert toss.free_conditions == ('end.x', 'end.z', 'duration')
    down = spec.phase('down')
    assert isinstance(down.end[0], PositionReached) and down.end[0].target == 'bottom'
    assert isinstance(down.end[1], VelocitySignChange)
    assert down.end[1].direction == 'negative_to_positive'
    assert spec.phase('catch').end[0].reason == 'event:catch'
    assert spec.phase('catch').duration == 'world'
    assert spec.phase('return').end[0].target == 'home'


def test_juggling_task_matches_the_world_and_the_demonstrator(spec):
    # The world releases the ball by the same rule the segmenter ends the toss with.
    toss = spec.phase('toss').end[0]
    world = WorldParams()
    assert toss.threshold == world.toss_acceleration_threshold
    assert toss.min_velocity == world.min_release_velocity_z
    assert spec.filter_spec == FilterSpec()


def test_spec_round_trips_through_plain_data(spec):
    again = TaskSpec.from_dict(copy.deepcopy(spec.to_dict()), source=spec.source)
    assert again == spec
    text = yaml.safe_dump(spec.to_dict())
    assert TaskSpec.from_yaml(text, source=spec.source) == spec


def test_inline_target_round_trips():
    spec = one_phase([{'criterion': 'position_reached', 'target': {'x': 0.5, 'z': 0.1},
                       'radius': 0.02}])
    criterion = spec.phase('p').end[0]
    assert criterion.target == 'p' and criterion.point[0] == 0.5 and criterion.point[2] == 0.1
    assert TaskSpec.from_dict(spec.to_dict()) == spec


def _mutate(raw, path, value):
    data = copy.deepcopy(raw)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize('path, value, message', [
    (('phases', 0, 'end', 0, 'criterion'), 'accel_below',
     r"phase 'toss': end\[0\]: unknown criterion 'accel_below'; expected one of"),
    (('phases', 1, 'variables'), KeyError, r"phase 'down': missing required key 'variables'"),
    (('phases', 0, 'end', 0, 'threshold'), 'steep',
     r"phase 'toss': end\[0\]: acceleration_below: threshold: expected a finite number"),
    (('phases', 0, 'end', 0, 'threshold'), True, r'threshold: expected a finite number'),
    (('phases', 2, 'min_duration'), 0.1, r"phase 'catch': unknown key 'min_duration'"),
    (('phases', 3, 'conditions'), ['start.x', 'start.y'],
     r"phase 'return': conditions\[1\]: 'start.y': 'y' is not a variable"),
    (('phases', 3, 'conditions'), ['start.x', 'goal.x'],
     r"'goal' is neither start, end nor a declared target"),
    (('phases', 0, 'constraints', 'free_conditions'), ['start.x'],
     r"'start.x' cannot be free"),
    (('phases', 0, 'constraints', 'free_conditions'), ['end.x', 'durations'],
     r"'durations' is not one of the phase's conditions"),
    (('phases', 0, 'constraints', 'free_conditions'), ['duration'],
     r"'duration' alone: name a condition that may change too"),
    (('phases', 2, 'constraints'), {'final_velocity': {'z': 0.0},
                                    'free_conditions': ['end.z', 'duration']},
     r"phase 'catch': constraints: free_conditions\[1\]: 'duration' cannot be free: "
     r"'duration: world'"),
    (('phases', 0, 'constraints', 'final_velocity'), {'y': 1.0},
     r"final_velocity: unknown key 'y'"),
    (('phases', 1, 'end', 0, 'target'), 'nowhere', r"unknown target 'nowhere'"),
    (('phases', 1, 'end', 1, 'direction'), 'up', r'direction: expected one of'),
    (('phases', 1, 'end', 3, 'after_s'), 0.1, r'after_s 0.1 is shorter than min_duration_s'),
    (('phases', 1, 'n_harmonics'), 0, r"phase 'down': n_harmonics: expected an integer >= 1"),
    (('phases', 1, 'duration'), 'forever', r'duration: expected one of given, regressed'),
    (('phases', 1, 'name'), 'toss', r'repeated phase names: toss'),
    (('phases',), [], r'phases: expected a non-empty list'),
    (('format_version',), 2, r'format_version: this version reads format_version 1'),
    (('filter', 'order'), 5, r'filter: order: expected 2 or 3'),
    (('targets', 'start'), None, r'targets: start: start and end name the phase boundaries'),
    (('targets', 'toss'), None, r'toss: a target may not share a name with a phase'),
    (('colour',), 'blue', r"unknown key 'colour'"),
])
def test_bad_task_files_raise_clear_errors(raw, path, value, message):
    with pytest.raises(TaskSpecError, match=message):
        TaskSpec.from_dict(_mutate(raw, path, value), source='bad.yaml')


def test_a_free_duration_is_read_and_written_back(raw):
    data = _mutate(raw, ('phases', 3, 'duration'), 'regressed')
    data['phases'][3]['constraints'] = {'final_velocity': {'z': 0.0},
                                        'free_conditions': ['duration', 'end.z']}
    spec = TaskSpec.from_dict(data)
    assert spec.phase('return').free_conditions == ('duration', 'end.z')
    assert TaskSpec.from_dict(spec.to_dict()) == spec


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(TaskSpecError, match="task file '.*missing.yaml': cannot read it"):
        TaskSpec.load(tmp_path / 'missing.yaml')
    broken = tmp_path / 'broken.yaml'
    broken.write_text('phases: [toss\n')
    with pytest.raises(TaskSpecError, match='not valid YAML'):
        TaskSpec.load(broken)
    listed = tmp_path / 'list.yaml'
    listed.write_text('- 1\n- 2\n')
    with pytest.raises(TaskSpecError, match='expected a mapping, got list'):
        TaskSpec.load(listed)


# -- the causal differentiator ---------------------------------------------------------------
def test_filter_is_exact_for_a_quadratic_even_with_jittered_stamps():
    rng = np.random.default_rng(0)
    times = np.arange(100) * DT + rng.uniform(-0.4e-3, 0.4e-3, 100)
    f = CausalDifferentiator(FilterSpec())
    for t in times:
        estimate = f.update(t, [0.3 + 0.5 * t - 2.0 * t * t, 0.0, 1.5 * t * t])
    assert estimate.ready and not estimate.rejected
    t = times[-1]
    assert_allclose(estimate.position, [0.3 + 0.5 * t - 2.0 * t * t, 0.0, 1.5 * t * t],
                    atol=1e-9)
    assert_allclose(estimate.velocity, [0.5 - 4.0 * t, 0.0, 3.0 * t], atol=1e-7)
    assert_allclose(estimate.acceleration, [-4.0, 0.0, 3.0], atol=1e-5)


def test_filter_noise_is_as_documented():
    rng = np.random.default_rng(0)
    f = CausalDifferentiator(FilterSpec(outlier_gate_m=None))
    estimates = [f.update(i * DT, [0.0, 0.0, z]) for i, z in
                 enumerate(rng.normal(0.0, 0.0005, 3000))]
    velocity = np.array([e.velocity[2] for e in estimates[100:]])
    acceleration = np.array([e.acceleration[2] for e in estimates[100:]])
    assert 0.025 < velocity.std() < 0.04
    assert 1.0 < acceleration.std() < 1.6


def test_filter_gates_a_glitch_and_accepts_a_persistent_jump():
    f = CausalDifferentiator(FilterSpec())
    for i in range(40):
        f.update(i * DT, [0.4 + 0.2 * i * DT, 0.0, 0.0])
    spike = f.update(40 * DT, [0.4 + 0.2 * 40 * DT + 0.05, 0.0, 0.0])
    assert spike.rejected
    assert spike.position[0] == pytest.approx(0.4 + 0.2 * 40 * DT, abs=1e-9)
    assert spike.velocity[0] == pytest.approx(0.2, abs=1e-6)
    rejected = [f.update(i * DT, [0.45 + 0.2 * i * DT, 0.0, 0.0]).rejected
                for i in range(41, 60)]
    # max_rejected (5) in a row, then the new level is taken as real.
    assert rejected[:4] == [True] * 4 and not any(rejected[4:])


def test_filter_rejects_bad_samples():
    f = CausalDifferentiator(FilterSpec())
    f.update(0.0, [0.0, 0.0, 0.0])
    with pytest.raises(SampleError, match='increasing time'):
        f.update(0.0, [0.0, 0.0, 0.0])
    with pytest.raises(SampleError, match=r'shape \(3,\)'):
        f.update(1.0, [0.0, 0.0])
    with pytest.raises(SampleError, match='finite'):
        f.update(1.0, [0.0, np.nan, 0.0])


# -- each criterion on synthetic signals -----------------------------------------------------
def _toss_signal(deceleration):
    """Rise at 3 m/s, then decelerate at ``deceleration`` [m/s^2] from t = 0.4 s."""
    times = np.arange(int(0.6 * RATE)) * DT
    late = np.clip(times - 0.4, 0.0, None)
    z = 3.0 * times + 0.5 * deceleration * late ** 2
    return times, xz_path(times, np.full_like(times, 0.5), z)


@pytest.mark.parametrize('deceleration, fires', [(-40.0, True), (-8.0, False)])
def test_acceleration_below(deceleration, fires):
    spec = one_phase([{'criterion': 'acceleration_below', 'component': 'z', 'threshold': -12.0,
                       'min_velocity': 0.3}])
    times, positions = _toss_signal(deceleration)
    _, outputs = run(spec, times, positions)
    done = ends(outputs)
    assert bool(done) == fires
    if fires:
        sample, segment = done[0]
        # The same sample at which the filter's acceleration first falls below the threshold.
        f = CausalDifferentiator(spec.filter_spec)
        crossing = next(i for i, (t, p) in enumerate(zip(times, positions))
                        if f.update(t, p).acceleration[2] < -12.0)
        assert sample == crossing
        assert 0.4 < times[sample] < 0.4 + spec.filter_spec.window_s
        assert segment.reason == 'acceleration_below' and segment.valid
        assert segment.end_sample == sample and segment.start_sample == 0


def test_acceleration_below_needs_the_minimum_velocity():
    spec = one_phase([{'criterion': 'acceleration_below', 'component': 'z', 'threshold': -12.0,
                       'min_velocity': 0.3}])
    times, positions = _toss_signal(-40.0)
    # The same sharp acceleration downwards while the hand moves down: no toss.
    positions[:, 2] = -0.2 * times - 20.0 * np.clip(times - 0.4, 0.0, None) ** 2
    assert not ends(run(spec, times, positions)[1])


def test_velocity_sign_change_fires_at_the_turn_after_arming():
    spec = one_phase([{'criterion': 'velocity_sign_change', 'component': 'z',
                       'direction': 'negative_to_positive', 'min_speed': 0.1}])
    times = np.arange(int(1.2 * RATE)) * DT
    positions = xz_path(times, np.full_like(times, 0.4), 0.1 * np.cos(2 * np.pi * times))
    (sample, segment), = ends(run(spec, times, positions)[1])
    assert abs(times[sample] - 0.5) <= 2 * DT
    assert segment.reason == 'velocity_sign_change'
    # The other direction waits for the other turn, at t = 1 s.
    spec_down = one_phase([{'criterion': 'velocity_sign_change', 'component': 'z',
                            'direction': 'positive_to_negative', 'min_speed': 0.1}])
    (sample, _), = ends(run(spec_down, times, positions)[1])
    assert abs(times[sample] - 1.0) <= 2 * DT


def test_velocity_sign_change_is_not_armed_by_small_motion():
    # The default min_speed, 0.2 m/s, is six times the velocity noise of 0.5 mm at 240 Hz.
    spec = one_phase([{'criterion': 'velocity_sign_change', 'component': 'z',
                       'direction': 'negative_to_positive'}])
    times = np.arange(int(2.0 * RATE)) * DT
    rng = np.random.default_rng(0)
    z = 0.005 * np.cos(2 * np.pi * times) + rng.normal(0.0, 0.0005, times.shape)
    assert not ends(run(spec, times, xz_path(times, np.full_like(times, 0.4), z))[1])


def test_position_reached_fixed_and_runtime_targets():
    times = np.arange(int(1.0 * RATE)) * DT
    positions = xz_path(times, 0.3 + 0.3 * times, np.zeros_like(times))
    fixed = one_phase([{'criterion': 'position_reached', 'target': {'x': 0.5, 'z': 0.0},
                        'radius': 0.01}])
    (sample, segment), = ends(run(fixed, times, positions)[1])
    assert positions[sample, 0] == pytest.approx(0.49, abs=0.3 * DT + 1e-9)
    assert segment.reason == 'position_reached'
    runtime = one_phase([{'criterion': 'position_reached', 'target': 'goal', 'radius': 0.01}],
                        targets={'goal': None},
                        conditions=['start.x', 'start.z', 'end.x', 'goal.x'])
    assert not ends(run(runtime, times, positions)[1])

    def aim(machine, i):
        if i == 0:
            machine.set_target('p', [0.5, 0.0, 0.0])    # by phase name
    (sample_p, segment), = ends(run(runtime, times, positions, before=aim)[1])
    assert sample_p == sample
    assert segment.conditions[3] == 0.5                  # the goal.x condition

    def aim_by_name(machine, i):
        if i == 0:
            machine.set_target('goal', {'x': 0.5, 'z': 0.0})
    assert ends(run(runtime, times, positions, before=aim_by_name)[1])[0][0] == sample


def test_event_fires_on_its_sample_or_once_the_minimum_duration_is_over():
    spec = one_phase([{'criterion': 'event', 'name': 'catch'}], min_duration_s=0.1)
    times = np.arange(100) * DT
    positions = xz_path(times, np.full_like(times, 0.4), np.zeros_like(times))
    (sample, segment), = ends(run(spec, times, positions, events={50: ('drop', 'catch')})[1])
    assert sample == 50 and segment.reason == 'event:catch'
    # A catch before the phase has lasted min_duration_s is not lost: the phase ends on the
    # first sample after that (0.1 s at 240 Hz: sample 24), not on a later event.
    (sample, segment), = ends(run(spec, times, positions,
                                  events={10: ('catch',), 50: ('catch',)})[1])
    assert sample == 24 and segment.reason == 'event:catch'
    assert not ends(run(spec, times, positions, events={10: ('toss',), 40: ('toss',)})[1])


def test_an_event_counts_only_for_the_phase_it_arrives_in():
    data = one_phase([{'criterion': 'timeout', 'after_s': 0.2}]).to_dict()
    second = copy.deepcopy(data['phases'][0])
    second.update(name='second', min_duration_s=0.05,
                  end=[{'criterion': 'event', 'name': 'catch'},
                       {'criterion': 'timeout', 'after_s': 0.3}])
    data['phases'].append(second)
    spec = TaskSpec.from_dict(data)
    times = np.arange(200) * DT
    positions = xz_path(times, np.full_like(times, 0.4), np.zeros_like(times))
    # The catch came in 'first' (which has no use for it): 'second' waits for its own.
    found = ends(run(spec, times, positions, events={10: ('catch',)})[1])
    assert [segment.reason for _, segment in found] == ['timeout', 'timeout']


def test_tau_complete_needs_a_duration():
    spec = one_phase([{'criterion': 'tau_complete'}])
    times = np.arange(200) * DT
    positions = xz_path(times, np.full_like(times, 0.4), np.zeros_like(times))
    assert not ends(run(spec, times, positions)[1])
    taus = []

    def give_duration(machine, i):
        if i == 1:
            machine.set_duration(0.5)
        if i > 1:
            taus.append(machine.tau)
    (sample, segment), = ends(run(spec, times, positions, before=give_duration)[1])
    assert sample == 120 and segment.reason == 'tau_complete'
    assert taus[0] == pytest.approx(DT / 0.5)


def test_timeout_ends_an_invalid_segment_even_before_the_minimum_duration():
    spec = one_phase([{'criterion': 'event', 'name': 'catch'},
                      {'criterion': 'timeout', 'after_s': 0.4}], min_duration_s=0.4)
    times = np.arange(200) * DT
    positions = xz_path(times, np.full_like(times, 0.4), np.zeros_like(times))
    (sample, segment), = ends(run(spec, times, positions)[1])
    assert sample == 96 and segment.reason == 'timeout' and not segment.valid
    assert segment.duration == pytest.approx(0.4)


def test_minimum_duration_debounces():
    # Velocity turns from down to up at t = 0.25 s and stays up until 0.5 s.
    times = np.arange(int(1.0 * RATE)) * DT
    positions = xz_path(times, np.full_like(times, 0.4), 0.1 * np.cos(4 * np.pi * times))
    criterion = {'criterion': 'velocity_sign_change', 'component': 'z',
                 'direction': 'negative_to_positive', 'min_speed': 0.1}
    (early, _), = ends(run(one_phase([criterion]), times, positions)[1])
    assert abs(times[early] - 0.25) <= 2 * DT
    (late, _), = ends(run(one_phase([criterion], min_duration_s=0.3), times, positions)[1])
    assert late == 72     # the first sample at 0.3 s; the turn at 0.25 s was too early


def test_a_glitch_does_not_fire_a_criterion_and_is_reported():
    times = np.arange(200) * DT
    positions = xz_path(times, np.full_like(times, 0.4), 0.2 * times)
    positions[100, 2] -= 0.04
    criterion = [{'criterion': 'acceleration_below', 'component': 'z', 'threshold': -12.0},
                 {'criterion': 'timeout', 'after_s': 0.8}]
    (_, segment), = ends(run(one_phase(criterion), times, positions)[1])
    assert segment.reason == 'timeout' and segment.outliers == (100,)
    assert segment.positions[100, 1] == positions[100, 2]       # the samples stay as measured
    ungated = one_phase(criterion, filter_settings={'outlier_gate_m': None})
    (sample, segment), = ends(run(ungated, times, positions)[1])
    assert segment.reason == 'acceleration_below' and 100 <= sample < 110


# -- the machine -----------------------------------------------------------------------------
def test_boundaries_share_the_sample_and_conditions(spec, segments):
    for before, after in zip(segments, segments[1:]):
        assert after.start_sample == before.end_sample
        assert_array_equal(after.conditions[:2], before.conditions[2:])
        assert after.index == before.index + 1
        assert PHASES.index(after.phase) == (PHASES.index(before.phase) + 1) % 4
    for segment in segments:
        last = len(segment.times) - 1
        assert segment.positions.shape == (segment.times.shape[0], 2)
        # As measured, unless the boundary sample is a gated glitch.
        if 0 not in segment.outliers:
            assert_array_equal(segment.conditions[[0, 1]], segment.positions[0])
        if last not in segment.outliers:
            assert_array_equal(segment.conditions[[2, 3]], segment.positions[-1])


def test_online_and_offline_give_identical_segments(spec, recording, segments):
    per_sample = {}
    for t, name, _, _ in recording.events:
        per_sample.setdefault(int(np.searchsorted(recording.times, t - 1e-9)), []).append(name)
    machine = PhaseStateMachine(spec)
    online = []
    boundaries = []
    for i, (t, p) in enumerate(zip(recording.times, recording.positions)):
        for output in machine.update(t, p, per_sample.get(i, ())):
            (online if isinstance(output, Segment) else boundaries).append(output)
    assert len(online) == len(segments) == 200
    for a, b in zip(online, segments):
        assert (a.phase, a.index, a.reason, a.start_sample, a.end_sample, a.outliers) == \
            (b.phase, b.index, b.reason, b.start_sample, b.end_sample, b.outliers)
        assert_array_equal(a.times, b.times)
        assert_array_equal(a.positions, b.positions)
        assert_array_equal(a.conditions, b.conditions)
    ends_ = [b for b in boundaries if b.kind == 'end']
    assert [(b.phase, b.sample) for b in ends_] == [(s.phase, s.end_sample) for s in online]


def test_demonstrations_are_segmented_at_the_ground_truth(recording, segments):
    event_sample = {name: [int(np.searchsorted(recording.times, t - 1e-9))
                           for t, n, _, _ in recording.events if n == name]
                    for name in ('toss', 'catch')}
    for phase in PHASES:
        found = [s for s in segments if s.phase == phase]
        truth = recording.phase_truth(phase)
        assert len(found) == len(truth) == 50, phase
        assert all(s.valid for s in found)
        start_error = [s.start_sample - t.start_sample for s, t in zip(found, truth)]
        end_error = [s.end_sample - t.end_sample for s, t in zip(found, truth)]
        assert max(map(abs, start_error)) <= 4, (phase, start_error)
        assert max(map(abs, end_error)) <= 4, (phase, end_error)
    # The toss ends exactly when the world released the ball, the catch when it was caught.
    assert [s.end_sample for s in segments if s.phase == 'toss'] == event_sample['toss']
    assert [s.end_sample for s in segments if s.phase == 'catch'] == event_sample['catch']
    reasons = {s.reason for s in segments}
    assert reasons == {'acceleration_below', 'velocity_sign_change', 'event:catch'}


def test_glitches_are_gated_and_listed(recording, segments):
    listed = {s.start_sample + i for s in segments for i in s.outliers}
    inside = {g for g in recording.glitch_samples
              if segments[0].start_sample <= g <= segments[-1].end_sample}
    assert inside and inside <= listed


def test_synchronising_skips_the_lead_in(spec, recording, segments):
    assert segments[0].phase == 'toss'
    assert abs(segments[0].start_sample - recording.truth[0].start_sample) <= 4
    # Without synchronising, the lead-in becomes a (partial) first toss.
    head = 1500
    unsynchronised = segment_recording(spec, recording.times[:head],
                                       recording.positions[:head], recording.events,
                                       synchronise=False)
    assert unsynchronised[0].phase == 'toss' and unsynchronised[0].start_sample == 0


def test_machine_state_and_reset(spec):
    machine = PhaseStateMachine(spec, synchronise=False, start_phase='catch')
    assert machine.state == 'running' and machine.phase == 'catch' and machine.tau is None
    outputs = machine.update(0.0, [0.4, 0.0, 0.0])
    assert [(o.phase, o.kind) for o in outputs] == [('catch', 'start')]
    assert np.isnan(outputs[0].conditions[2])
    machine.set_duration(0.5)
    machine.update(0.25, [0.4, 0.0, 0.0])
    assert machine.tau == pytest.approx(0.5)
    outputs = machine.update(0.3, [0.4, 0.0, 0.0], events=('catch',))
    assert [(o.phase, getattr(o, 'kind', 'segment')) for o in outputs] == [
        ('catch', 'end'), ('catch', 'segment'), ('return', 'start')]
    assert machine.phase == 'return' and machine.duration is None
    assert machine.reason_counts['catch'] == {'event:catch': 1}
    machine.set_target('return', [0.5, 0.0, 0.0])
    assert_array_equal(machine.target('home'), [0.5, 0.0, 0.0])
    machine.reset(phase='down')
    assert machine.phase == 'down' and machine.target('home') is None
    synchronising = PhaseStateMachine(spec)
    assert synchronising.state == 'synchronising' and synchronising.phase is None
    assert synchronising.update(0.0, [0.4, 0.0, 0.0]) == []


def test_a_non_cyclic_task_finishes():
    spec = one_phase([{'criterion': 'timeout', 'after_s': 0.1}])
    with pytest.raises(TaskSpecError, match='not cyclic'):
        PhaseStateMachine(spec, synchronise=True)
    machine = PhaseStateMachine(spec)
    for i in range(50):
        machine.update(i * DT, [0.4, 0.0, 0.0])
    assert machine.state == 'finished' and machine.phase is None
    assert machine.update(1.0, [0.4, 0.0, 0.0]) == []


def test_machine_input_errors(spec):
    machine = PhaseStateMachine(spec, synchronise=False)
    with pytest.raises(TaskSpecError, match="no target or phase named 'moon'"):
        machine.set_target('moon', [0.0, 0.0, 0.0])
    with pytest.raises(TaskSpecError, match="phase 'catch' has no position_reached"):
        machine.set_target('catch', [0.0, 0.0, 0.0])
    with pytest.raises(SampleError, match='finite'):
        machine.set_target('home', [0.0, np.inf, 0.0])
    with pytest.raises(SampleError, match='unknown components w'):
        machine.set_target('home', {'w': 1.0})
    with pytest.raises(SampleError, match='duration > 0'):
        machine.set_duration(0.0)
    with pytest.raises(TaskSpecError, match="no phase named 'juggle'"):
        machine.reset(phase='juggle')
    machine.update(1.0, [0.0, 0.0, 0.0])
    with pytest.raises(SampleError, match='increasing time'):
        machine.update(0.5, [0.0, 0.0, 0.0])
    with pytest.raises(SampleError, match=r'positions: expected shape \(3, 3\)'):
        segment_recording(spec, [0.0, 1.0, 2.0], np.zeros((3, 2)))
    with pytest.raises(SampleError, match=r'events\[0\]: expected \(time, name'):
        segment_recording(spec, [0.0, 1.0], np.zeros((2, 3)), [(0.5,)])


# -- segmentation by speed (the reaching task) -----------------------------------------------
REACHING_FILE = TASK_FILE.parent / 'reaching_task.yaml'
SPEED_FILTER = {'window_s': 0.1, 'max_acceleration': 20.0}


def xyz_path(times, start, end, t0, duration):
    """Return a minimum-jerk reach from ``start`` to ``end`` over [t0, t0 + duration]."""
    s = np.clip((times - t0) / duration, 0.0, 1.0)
    progress = s ** 3 * (10 - 15 * s + 6 * s * s)
    return np.asarray(start) + np.outer(progress, np.subtract(end, start))


def minimum_jerk_speed(times, distance, t0, duration):
    s = np.clip((times - t0) / duration, 0.0, 1.0)
    return distance / duration * 30 * s ** 2 * (1 - s) ** 2


def reach_phases(rest_end, reach_end, min_duration_s=0.1):
    """Return a task of two phases, 'rest' then 'reach', cut by speed."""
    data = {'format_version': 1, 'task': 'speed', 'cyclic': False, 'filter': SPEED_FILTER,
            'phases': []}
    for name, end in (('rest', rest_end), ('reach', reach_end)):
        data['phases'].append({'name': name, 'variables': ['x', 'y', 'z'],
                               'conditions': ['start.x', 'end.x'], 'n_harmonics': 5,
                               'duration': 'given', 'min_duration_s': min_duration_s,
                               'end': end})
    return TaskSpec.from_dict(data)


ONSET = {'criterion': 'speed_above', 'threshold': 0.05, 'hold_s': 0.05}
OFFSET = {'criterion': 'speed_below', 'peak_fraction': 0.05, 'threshold': 0.03,
          'min_peak': 0.2, 'hold_s': 0.05}


def _reach_signal(seed=0, distance=0.3, duration=0.7, noise_m=0.0005):
    rng = np.random.default_rng(seed)
    times = np.arange(int(2.0 * RATE)) * DT
    clean = xyz_path(times, [0.3, 0.0, -0.2], [0.3 + distance, 0.1, -0.2], 0.5, duration)
    return times, clean + rng.normal(0.0, noise_m, clean.shape)


def test_reaching_task_file():
    spec = TaskSpec.load(REACHING_FILE)
    assert spec.phase_names == ('rest', 'reach', 'hold', 'return') and spec.cyclic
    assert spec.target_topics == {'goal': 'target'} and spec.targets == {'goal': None}
    for phase in spec.phases:
        assert phase.variables == ('x', 'y', 'z')
        assert phase.conditions == ('start.x', 'start.y', 'start.z', 'end.x', 'end.y', 'end.z')
        assert phase.criteria('timeout') and phase.criteria('tau_complete')
    for name in ('rest', 'hold'):
        onset = spec.phase(name).end[0]
        assert isinstance(onset, SpeedAbove) and onset.threshold == 0.05
        assert onset.components == ('x', 'y', 'z')
    for name in ('reach', 'return'):
        offset = spec.phase(name).end[0]
        assert isinstance(offset, SpeedBelow) and offset.peak_fraction == 0.05
        assert offset.level(1.0) == 0.05 and offset.level(0.2) == 0.03
    assert spec.phase('reach').invalid_if_moved == ('goal',)
    assert spec.phase('return').invalid_if_moved == ()
    assert TaskSpec.from_dict(spec.to_dict(), source=spec.source) == spec
    assert TaskSpec.from_yaml(yaml.safe_dump(spec.to_dict()), source=spec.source) == spec


@pytest.mark.parametrize('end, message', [
    ([{'criterion': 'speed_below', 'hold_s': 0.05}],
     r"phase 'p': end\[0\]: speed_below: give threshold \[m/s\], peak_fraction, or both"),
    ([{'criterion': 'speed_below', 'peak_fraction': 1.5}],
     r'speed_below: peak_fraction: expected a number <= 1.0'),
    ([{'criterion': 'speed_below', 'peak_fraction': 0.0}],
     r'speed_below: peak_fraction: expected a number > 0.0'),
    ([{'criterion': 'speed_above', 'hold_s': 0.05}],
     r"speed_above: missing required key 'threshold'"),
    ([{'criterion': 'speed_above', 'threshold': 0.05, 'hold_s': -0.1}],
     r'speed_above: hold_s: expected a number >= 0.0'),
    ([{'criterion': 'speed_above', 'threshold': 0.05, 'peak_fraction': 0.05}],
     r"speed_above: unknown key 'peak_fraction'"),
    ([{'criterion': 'speed_above', 'threshold': 0.05, 'components': ['w']}],
     r'speed_above: components: \[0\]: expected one of x, y, z'),
])
def test_bad_speed_criteria_raise_clear_errors(end, message):
    with pytest.raises(TaskSpecError, match=message):
        one_phase(end)


@pytest.mark.parametrize('change, message', [
    ({'invalid_if_moved': ['moon']}, r"invalid_if_moved\[0\]: unknown target 'moon'"),
    ({'topics': {'targets': {'moon': 'target'}}},
     r"topics: targets: moon: unknown target 'moon'; declare it in targets"),
    ({'topics': {'targets': {'fixed': 'target'}}},
     r"target 'fixed' is fixed in targets; only a runtime \(null\) target"),
    ({'topics': {'targets': ['target']}}, r'topics: targets: expected a mapping'),
])
def test_bad_target_topics_and_moves_raise_clear_errors(change, message):
    data = one_phase([{'criterion': 'timeout', 'after_s': 1.0}],
                     targets={'goal': None, 'fixed': {'x': 0.1}}).to_dict()
    for key, value in change.items():
        (data['phases'][0] if key == 'invalid_if_moved' else data)[key] = value
    with pytest.raises(TaskSpecError, match=message):
        TaskSpec.from_dict(data)


def test_filter_centre_velocity_is_the_middle_samples_and_does_not_overshoot_a_stop():
    spec = FilterSpec(window_s=0.1, max_acceleration=20.0)
    times = np.arange(int(1.5 * RATE)) * DT
    assert CausalDifferentiator(spec).update(0.0, [0.0, 0.0, 0.0]).centre_time is None
    # Exact for a quadratic, at the window's middle sample.
    f = CausalDifferentiator(spec, centre=True)
    for t in times[:60]:
        estimate = f.update(t, [0.1 + 0.2 * t + 0.5 * t * t, 0.0, 0.0])
    assert estimate.centre_time == pytest.approx(times[59] - 12 * DT)
    assert estimate.centre_velocity[0] == pytest.approx(0.2 + estimate.centre_time, abs=1e-9)
    # After a brisk minimum-jerk stop (0.35 m in 0.5 s), the newest sample's speed swings back
    # up by several cm/s; the middle sample's stays below a few mm/s.
    positions = xyz_path(times, [0.3, 0.0, 0.0], [0.65, 0.0, 0.0], 0.2, 0.5)
    f = CausalDifferentiator(spec, centre=True)
    newest, centre = [], []
    for t, p in zip(times, positions):
        estimate = f.update(t, p)
        newest.append((t, abs(estimate.velocity[0])))
        centre.append((estimate.centre_time, abs(estimate.centre_velocity[0])))
    after = 0.7 + 0.02
    assert max(v for t, v in newest if t > after) > 0.04
    assert max(v for t, v in centre if t > after) < 0.005


def test_speed_onset_and_offset_fire_near_the_true_crossings_online_and_offline():
    spec = reach_phases([ONSET], [OFFSET, {'criterion': 'timeout', 'after_s': 5.0}])
    truth_speed = minimum_jerk_speed(np.arange(int(2.0 * RATE)) * DT, np.hypot(0.3, 0.1),
                                     0.5, 0.7)
    onset_truth = int(np.flatnonzero(truth_speed > 0.05)[0])
    offset_truth = int(np.flatnonzero(truth_speed >= 0.05 * truth_speed.max())[-1]) + 1
    for seed in range(5):
        times, positions = _reach_signal(seed)
        machine, outputs = run(spec, times, positions)
        (_, rest), (_, reach) = ends(outputs)
        assert rest.reason == 'speed_above' and reach.reason == 'speed_below'
        assert abs(rest.end_sample - onset_truth) <= 3, (seed, rest.end_sample, onset_truth)
        assert abs(reach.end_sample - offset_truth) <= 3, (seed, reach.end_sample, offset_truth)
        assert reach.start_sample == rest.end_sample
        # Offline (segment_recording) cuts the same samples, with the same data.
        offline = segment_recording(spec, times, positions, synchronise=False)
        assert [(s.phase, s.start_sample, s.end_sample, s.reason) for s in offline] == \
            [(s.phase, s.start_sample, s.end_sample, s.reason) for s in (rest, reach)]
        for a, b in zip(offline, (rest, reach)):
            assert_array_equal(a.times, b.times)
            assert_array_equal(a.positions, b.positions)
            assert_array_equal(a.conditions, b.conditions)


def test_a_hold_ends_the_phase_on_its_first_sample_known_later():
    spec = reach_phases([ONSET], [OFFSET])
    times, positions = _reach_signal(0)
    _, outputs = run(spec, times, positions)
    (announced, rest), (_, reach) = ends(outputs)
    # Announced half a window (the filter's middle sample) plus the hold after its sample.
    delay = (announced - rest.end_sample) * DT
    assert 0.1 - 2 * DT <= delay <= 0.1 + 2 * DT
    boundaries = [o for i, o in outputs if not isinstance(o, Segment)]
    start = next(b for b in boundaries if b.phase == 'reach' and b.kind == 'start')
    assert start.sample == rest.end_sample and start.time == times[rest.end_sample]
    # The samples between the boundary and the announcement belong to the reach.
    assert reach.times[0] == times[rest.end_sample]
    assert rest.times[-1] == times[rest.end_sample]
    # Without a hold the onset is known half a window after its sample.
    spec = reach_phases([{**ONSET, 'hold_s': 0.0}], [OFFSET])
    (announced, rest_now), _ = ends(run(spec, times, positions)[1])
    assert (announced - rest_now.end_sample) * DT == pytest.approx(0.05, abs=DT)
    assert abs(rest_now.end_sample - rest.end_sample) <= 1


def test_a_short_burst_of_speed_is_held_off():
    times = np.arange(int(1.5 * RATE)) * DT
    # A 5 mm shift in 0.1 s: the filtered speed is above 0.05 m/s for 11 samples (46 ms),
    # peaking at 0.063 m/s: short of the 50 ms hold.
    positions = xyz_path(times, [0.3, 0.0, 0.0], [0.305, 0.0, 0.0], 0.6, 0.1)
    assert not ends(run(reach_phases([ONSET], [OFFSET]), times, positions)[1])
    (_, rest), = ends(run(reach_phases([{**ONSET, 'hold_s': 0.0}], [OFFSET]), times,
                          positions)[1])
    assert 0.6 < times[rest.end_sample] < 0.65
    # A hold of 40 ms is shorter than the burst: it fires, on the same sample.
    (_, held), = ends(run(reach_phases([{**ONSET, 'hold_s': 0.04}], [OFFSET]), times,
                          positions)[1])
    assert held.end_sample == rest.end_sample


def test_the_offset_follows_the_running_peak_and_waits_for_min_peak():
    # The same shape at two speeds: 5 % of each one's own peak.
    for distance in (0.15, 0.45):
        times, positions = _reach_signal(0, distance=distance, noise_m=0.0)
        relative = {**OFFSET, 'threshold': None}
        _, outputs = run(reach_phases([ONSET], [relative]), times, positions)
        (_, rest), (_, reach) = ends(outputs)
        speed = minimum_jerk_speed(times, np.hypot(distance, 0.1), 0.5, 0.7)
        truth = int(np.flatnonzero(speed >= 0.05 * speed.max())[-1]) + 1
        assert abs(reach.end_sample - truth) <= 2, (distance, reach.end_sample, truth)
    # Never armed below min_peak: a slow drift ends nothing.
    slow = {**OFFSET, 'min_peak': 1.0}
    times, positions = _reach_signal(0)
    found = ends(run(reach_phases([ONSET], [slow]), times, positions)[1])
    assert [s.phase for _, s in found] == ['rest']


def test_targets_are_read_at_the_boundary_and_their_moves_spoil_a_phase():
    data = reach_phases([ONSET], [OFFSET, {'criterion': 'timeout', 'after_s': 3.0}]).to_dict()
    data['targets'] = {'goal': None}
    data['cyclic'] = True
    for phase in data['phases']:
        phase['conditions'] = ['start.x', 'end.x', 'goal.x', 'goal.y']
    data['phases'][1]['invalid_if_moved'] = ['goal']
    spec = TaskSpec.from_dict(data)
    times, positions = _reach_signal(0)

    def feed(moves):
        machine = PhaseStateMachine(spec, synchronise=False)
        outputs = []
        for i, (t, p) in enumerate(zip(times, positions)):
            if i in moves:
                machine.set_target('goal', moves[i])
            outputs += machine.update(t, p)
        return [o for o in outputs if isinstance(o, Segment)]

    rest, reach = feed({10: [0.6, 0.1, -0.2]})[:2]
    assert reach.valid and reach.reason == 'speed_below'
    assert_array_equal(reach.conditions[2:], [0.6, 0.1])
    # Set again to the same point: no move.
    assert feed({10: [0.6, 0.1, -0.2], 200: [0.6, 0.1, -0.2]})[1].valid
    # A jump during the reach: not a demonstration, and the conditions have the new target.
    rest, reach = feed({10: [0.6, 0.1, -0.2], 200: [0.6, -0.1, -0.2]})[:2]
    assert rest.valid and not reach.valid
    assert reach.reason == 'speed_below+target_moved:goal'
    assert_array_equal(reach.conditions[2:], [0.6, -0.1])
    # A move after the rest's boundary sample but before it was known (the hold) belongs to
    # the reach: the rest keeps the old target, the reach is spoiled.
    boundary = rest.end_sample
    rest, reach = feed({10: [0.6, 0.1, -0.2], boundary + 5: [0.6, -0.1, -0.2]})[:2]
    assert rest.end_sample == boundary and rest.valid
    assert_array_equal(rest.conditions[2:], [0.6, 0.1])
    assert not reach.valid
    # The same online as offline, where targets come as (time, name, point).
    offline = segment_recording(spec, times, positions, synchronise=False, targets=[
        (times[10], 'goal', [0.6, 0.1, -0.2]), (times[boundary + 5], 'goal', [0.6, -0.1, -0.2])])
    assert [(s.end_sample, s.valid) for s in offline[:2]] == [
        (boundary, True), (reach.end_sample, False)]
    with pytest.raises(SampleError, match=r'targets\[0\]: expected \(time, name, point\)'):
        segment_recording(spec, times, positions, synchronise=False, targets=[(0.1, 'goal')])


@pytest.fixture(scope='module')
def reaching():
    from motion_model.sim.reaching import ReachingDemonstrator
    return ReachingDemonstrator(seed=3).reach(15)


def test_reaching_online_and_offline_identical_and_at_the_ground_truth(reaching):
    spec = TaskSpec.load(REACHING_FILE)
    targets = [(t, 'goal', p) for t, p in reaching.targets]
    offline = segment_recording(spec, reaching.times, reaching.positions, targets=targets)
    # Online, as a node does: a target message before the first pose stamped at or after it.
    machine = PhaseStateMachine(spec)
    online = []
    pending = list(targets)
    for t, p in zip(reaching.times, reaching.positions):
        while pending and pending[0][0] <= t + 1e-9:
            machine.set_target('goal', pending.pop(0)[2])
        online += [o for o in machine.update(t, p) if isinstance(o, Segment)]
    assert len(online) == len(offline) == len(reaching.truth) == 60
    for a, b in zip(online, offline):
        assert (a.phase, a.index, a.reason, a.valid, a.start_sample, a.end_sample) == \
            (b.phase, b.index, b.reason, b.valid, b.start_sample, b.end_sample)
        assert_array_equal(a.positions, b.positions)
        assert_array_equal(a.conditions, b.conditions)
    for segment, truth in zip(offline, reaching.truth):
        assert segment.phase == truth.phase
        assert abs(segment.start_sample - truth.start_sample) <= 4, (segment, truth)
        assert abs(segment.end_sample - truth.end_sample) <= 4, (segment, truth)
    # Exactly the reaches whose target jumped are not demonstrations.
    spoiled = [s.index // 4 for s in offline if s.phase == 'reach' and not s.valid]
    assert spoiled == [t.trial for t in reaching.trials if t.jumped] and spoiled
    assert all(s.valid for s in offline if s.phase != 'reach')


def test_synchronising_keeps_only_a_window_of_samples():
    spec = TaskSpec.load(REACHING_FILE)
    machine = PhaseStateMachine(spec)
    rng = np.random.default_rng(0)
    for i in range(int(60 * RATE)):      # a minute at rest, never synchronised
        machine.update(i * DT, [0.3, 0.0, -0.2] + rng.normal(0.0, 0.0005, 3))
    assert machine.state == 'synchronising'
    assert len(machine._samples) <= spec.filter_spec.window_s * RATE + 2
