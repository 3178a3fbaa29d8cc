"""The vectorised offline segmentation against the sample-by-sample filter and machine.

Offline, ``estimate_recording`` and ``segment_recording`` compute over a whole recording what
``CausalDifferentiator`` and ``PhaseStateMachine`` compute sample by sample; these tests hold
them to the same bits on random recordings (glitches, jumps, dropouts, jittered stamps, events,
targets) and random task files (every criterion kind). The bundled bags are checked in
``test/training``.
"""

import dataclasses
import math

from hypothesis import given, HealthCheck, settings
from hypothesis import strategies as st
from motion_model.core.segmentation import (CausalDifferentiator, estimate_recording,
                                            FilterSpec, PhaseStateMachine, SampleError,
                                            segment_recording, SpeedBelow, TaskSpec,
                                            TaskSpecError, Timeout)
from motion_model.core.segmentation import filter as filter_module
from motion_model.core.segmentation import offline
import numpy as np
from numpy.testing import assert_allclose
import pytest

COMPONENTS = ('x', 'y', 'z')


def bits(array):
    """Return the float array's bits, so that -0.0 and 0.0 (or NaN payloads) differ."""
    return np.ascontiguousarray(array, dtype=np.float64).view(np.int64)


def assert_same_bits(a, b, what):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    assert a.shape == b.shape, what
    same = bits(a) == bits(b)
    assert same.all(), f'{what}: first difference at {np.argwhere(~same)[0]}'


# -- random recordings -----------------------------------------------------------------------
def _minimum_jerk(tau):
    return tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def synthetic(seed, seconds=4.0, rate=240.0, jitter=False, dropouts=0, glitches=0,
              jumps=0, offset=0.0):
    """Return (times, positions): minimum-jerk moves between rests, tracker noise, glitches."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate)
    t = np.arange(n) / rate
    if jitter:
        t = t + rng.uniform(-0.3, 0.3, n) / rate
    positions = np.empty((n, 3))
    point = rng.uniform(-0.3, 0.3, 3)
    now = 0.0
    while now < t[-1] + 1.0:
        rest, move = rng.uniform(0.05, 0.6), rng.uniform(0.15, 0.8)
        target = point + rng.normal(0.0, 0.2, 3)
        inside = (t >= now) & (t < now + rest + move)
        tau = np.clip((t[inside] - now - rest) / move, 0.0, 1.0)
        positions[inside] = point + np.outer(_minimum_jerk(tau), target - point)
        point, now = target, now + rest + move
    positions += rng.normal(0.0, 0.0005, positions.shape)
    for _ in range(glitches):
        at, length = int(rng.integers(0, n)), int(rng.integers(1, 9))
        positions[at:at + length] += rng.normal(0.0, 0.05, 3)
    for _ in range(jumps):
        positions[int(rng.integers(0, n)):] += rng.normal(0.0, 0.05, 3)
    keep = np.ones(n, dtype=bool)
    for _ in range(dropouts):
        at = int(rng.integers(0, n))
        keep[at:at + int(rng.integers(1, int(0.2 * rate)))] = False
    return t[keep] + offset, positions[keep]


recordings = st.builds(
    synthetic, seed=st.integers(0, 2 ** 31 - 1), seconds=st.floats(0.5, 6.0),
    rate=st.sampled_from([100.0, 240.0, 1000.0]), jitter=st.booleans(),
    dropouts=st.integers(0, 4), glitches=st.integers(0, 12), jumps=st.integers(0, 2),
    offset=st.sampled_from([0.0, 12.345, 86400.0]))

filter_specs = st.builds(
    FilterSpec, order=st.sampled_from([2, 3]), window_s=st.floats(0.02, 0.15),
    outlier_gate_m=st.one_of(st.none(), st.floats(0.002, 0.03)),
    max_rejected=st.integers(0, 6), max_acceleration=st.floats(0.0, 100.0))


# -- the filter ------------------------------------------------------------------------------
def online_estimates(spec, times, positions, centre):
    differentiator = CausalDifferentiator(spec, centre=centre)
    return [differentiator.update(t, p) for t, p in zip(times, positions)]


def assert_estimates_equal(spec, times, positions, centre):
    online = online_estimates(spec, times, positions, centre)
    offline_ = estimate_recording(spec, times, positions, centre=centre)
    for name in ('position', 'velocity', 'acceleration'):
        assert_same_bits(np.array([getattr(e, name) for e in online]),
                         getattr(offline_, name), name)
    assert np.array_equal([e.ready for e in online], offline_.ready)
    assert np.array_equal([e.rejected for e in online], offline_.rejected)
    if centre:
        assert_same_bits(np.array([e.centre_velocity for e in online]),
                         offline_.centre_velocity, 'centre_velocity')
        assert_same_bits(np.array([e.centre_time for e in online]),
                         np.asarray(times)[offline_.centre_index], 'centre_time')
    else:
        assert offline_.centre_velocity is None and np.all(offline_.centre_index == -1)
    return offline_


@settings(max_examples=120, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(spec=filter_specs, recording=recordings, centre=st.booleans())
def test_the_vectorised_filter_gives_the_sample_by_sample_filters_bits(spec, recording, centre):
    times, positions = recording
    assert_estimates_equal(spec, times, positions, centre)


def test_the_gate_s_sequence_is_followed_through_glitches_and_restarts():
    spec = FilterSpec(max_rejected=3)
    times, positions = synthetic(5, seconds=8.0, glitches=40, jumps=3)
    estimates = assert_estimates_equal(spec, times, positions, centre=True)
    # Glitches were gated, persistent jumps restarted the fit; the sample-by-sample filter ran
    # only around them.
    assert 50 < estimates.rejected.sum() < 400
    assert 0 < estimates.n_sequential < len(times) / 2


def test_the_fit_is_the_least_squares_polynomial():
    rng = np.random.default_rng(1)
    for order in (1, 2, 3):
        for n in (order + 1, order + 3, 25):
            u = np.sort(rng.uniform(-1.0, 0.0, n))
            u[-1] = 0.0
            values = rng.normal(0.0, 0.3, (n, 3))
            rows = filter_module._fit_window(u.tolist(), values.T.tolist(), order)
            expected = np.linalg.lstsq(np.vander(u, order + 1, increasing=True), values,
                                       rcond=None)[0]
            assert_allclose(np.array(rows), expected, rtol=1e-9, atol=1e-9 * np.abs(
                expected).max())


def test_the_vectorised_filter_refuses_what_the_filter_refuses():
    spec = FilterSpec()
    with pytest.raises(SampleError, match='increasing time'):
        estimate_recording(spec, [0.0, 0.0], np.zeros((2, 3)))
    with pytest.raises(SampleError, match='finite'):
        estimate_recording(spec, [0.0, 1.0], [[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]])
    with pytest.raises(SampleError, match=r'\(m, 3\)'):
        estimate_recording(spec, [0.0, 1.0], np.zeros((2, 2)))


# -- random task files -----------------------------------------------------------------------
def _point(draw):
    return {c: draw(st.floats(-0.5, 0.5)) for c in COMPONENTS}


@st.composite
def criteria(draw, variables, min_duration_s):
    kind = draw(st.sampled_from(['acceleration_below', 'position_reached', 'event',
                                 'velocity_sign_change', 'speed_above', 'speed_below',
                                 'tau_complete', 'timeout']))
    out = {'criterion': kind}
    if draw(st.booleans()):
        out['valid'] = draw(st.booleans())
    some = st.lists(st.sampled_from(COMPONENTS), min_size=1, max_size=3, unique=True)
    if kind == 'acceleration_below':
        out.update(component=draw(st.sampled_from(COMPONENTS)),
                   threshold=draw(st.floats(-20.0, 5.0)))
        if draw(st.booleans()):
            out['min_velocity'] = draw(st.floats(-0.5, 0.5))
    elif kind == 'position_reached':
        out.update(target=draw(st.sampled_from(['goal', 'home'])) if draw(st.booleans())
                   else _point(draw), radius=draw(st.floats(0.01, 0.2)))
        if draw(st.booleans()):
            out['components'] = draw(some)
    elif kind == 'event':
        out['name'] = draw(st.sampled_from(['catch', 'drop']))
    elif kind == 'velocity_sign_change':
        out.update(component=draw(st.sampled_from(COMPONENTS)),
                   direction=draw(st.sampled_from(['negative_to_positive',
                                                   'positive_to_negative'])),
                   min_speed=draw(st.floats(0.0, 0.5)))
    elif kind == 'speed_above':
        out.update(threshold=draw(st.floats(0.01, 0.6)), hold_s=draw(st.floats(0.0, 0.1)))
        if draw(st.booleans()):
            out['components'] = draw(some)
    elif kind == 'speed_below':
        threshold = draw(st.one_of(st.none(), st.floats(0.01, 0.2)))
        fraction = draw(st.floats(0.01, 0.6)) if threshold is None or draw(st.booleans()) \
            else None
        out.update(threshold=threshold, peak_fraction=fraction,
                   min_peak=draw(st.floats(0.0, 0.6)), hold_s=draw(st.floats(0.0, 0.1)))
    elif kind == 'timeout':
        out['after_s'] = min_duration_s + draw(st.floats(0.05, 2.0))
    return out


@st.composite
def tasks(draw):
    cyclic = draw(st.booleans())
    phases = []
    for number in range(draw(st.integers(1, 4))):
        variables = draw(st.sampled_from([['x', 'z'], ['x', 'y', 'z'], ['z']]))
        conditions = [f'{side}.{v}' for side in ('start', 'end') for v in variables]
        if draw(st.booleans()):
            conditions.append('goal.' + draw(st.sampled_from(COMPONENTS)))
        min_duration_s = draw(st.floats(0.0, 0.3))
        phases.append({
            'name': f'p{number}', 'variables': variables, 'conditions': conditions,
            'n_harmonics': 3, 'duration': 'given', 'min_duration_s': min_duration_s,
            'invalid_if_moved': draw(st.sampled_from([[], ['goal']])),
            'end': draw(st.lists(criteria(variables, min_duration_s), min_size=1,
                                 max_size=4))})
    return TaskSpec.from_dict({
        'format_version': 1, 'task': 'random', 'cyclic': cyclic,
        'filter': {'order': draw(st.sampled_from([2, 3])),
                   'window_s': draw(st.floats(0.03, 0.12)),
                   'outlier_gate_m': draw(st.one_of(st.none(), st.floats(0.005, 0.03))),
                   'max_rejected': draw(st.integers(0, 6)),
                   'max_acceleration': draw(st.floats(5.0, 100.0))},
        'targets': {'goal': None, 'home': draw(st.one_of(st.none(), st.builds(
            lambda x, y, z: {'x': x, 'y': y, 'z': z}, *[st.floats(-0.5, 0.5)] * 3)))},
        'phases': phases})


@st.composite
def world(draw, times):
    """Events (time, name) and target messages (time, name, point) during the recording."""
    span = (float(times[0]) - 0.1, float(times[-1]) + 0.1)
    moment = st.floats(*span)
    events = draw(st.lists(st.tuples(moment, st.sampled_from(['catch', 'drop', 'other'])),
                           max_size=12))
    point = st.one_of(
        st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
        st.dictionaries(st.sampled_from(COMPONENTS), st.floats(-0.5, 0.5), max_size=3))
    targets = draw(st.lists(st.tuples(moment, st.sampled_from(['goal', 'home']), point),
                            max_size=8))
    return events, targets


def assert_same_segments(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.phase, x.index, x.reason, x.valid, x.start_sample, x.end_sample, x.outliers,
                x.variable_names, x.condition_names) == \
            (y.phase, y.index, y.reason, y.valid, y.start_sample, y.end_sample, y.outliers,
             y.variable_names, y.condition_names)
        assert_same_bits(x.times, y.times, 'times')
        assert_same_bits(x.positions, y.positions, 'positions')
        assert_same_bits(x.conditions, y.conditions, 'conditions')


def both(spec, times, positions, events=(), targets=(), synchronise=None):
    vectorised = segment_recording(spec, times, positions, events, synchronise, targets)
    by_sample = segment_recording(spec, times, positions, events, synchronise, targets,
                                  sample_by_sample=True)
    assert_same_segments(vectorised, by_sample)
    return vectorised


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(spec=tasks(), recording=recordings, data=st.data(),
       synchronise=st.sampled_from([None, False, True]))
def test_vectorised_segments_are_the_machine_s(spec, recording, data, synchronise):
    times, positions = recording
    events, targets = data.draw(world(times))
    if synchronise and not spec.cyclic:
        with pytest.raises(TaskSpecError, match='not cyclic'):
            segment_recording(spec, times, positions, events, synchronise, targets)
        return
    both(spec, times, positions, events, targets, synchronise)


# -- tasks that fire often: every criterion kind on realistic signals ---------------------
REACHING = TaskSpec.from_dict({
    'format_version': 1, 'task': 'reach', 'cyclic': True,
    'filter': {'window_s': 0.1, 'max_acceleration': 20.0},
    'targets': {'goal': None},
    'phases': [
        {'name': 'rest', 'variables': ['x', 'y', 'z'], 'conditions': ['start.x', 'end.x'],
         'n_harmonics': 3, 'duration': 'given', 'min_duration_s': 0.05,
         'end': [{'criterion': 'speed_above', 'threshold': 0.05, 'hold_s': 0.05},
                 {'criterion': 'timeout', 'after_s': 3.0}]},
        {'name': 'move', 'variables': ['x', 'y', 'z'],
         'conditions': ['start.x', 'end.x', 'goal.y'], 'n_harmonics': 3, 'duration': 'given',
         'min_duration_s': 0.1, 'invalid_if_moved': ['goal'],
         'end': [{'criterion': 'speed_below', 'peak_fraction': 0.05, 'threshold': 0.03,
                  'min_peak': 0.2, 'hold_s': 0.05},
                 {'criterion': 'position_reached', 'target': 'goal', 'radius': 0.02},
                 {'criterion': 'timeout', 'after_s': 2.0}]}]})

SWINGING = TaskSpec.from_dict({
    'format_version': 1, 'task': 'swing', 'cyclic': True,
    'filter': {'outlier_gate_m': 0.01, 'max_rejected': 3},
    'targets': {'home': {'x': 0.0, 'y': 0.0, 'z': 0.0}},
    'phases': [
        {'name': 'up', 'variables': ['x', 'z'], 'conditions': ['start.z', 'end.z'],
         'n_harmonics': 3, 'duration': 'given', 'min_duration_s': 0.1,
         'end': [{'criterion': 'acceleration_below', 'component': 'z', 'threshold': -2.0,
                  'min_velocity': 0.05},
                 {'criterion': 'event', 'name': 'catch'},
                 {'criterion': 'timeout', 'after_s': 1.5}]},
        {'name': 'down', 'variables': ['x', 'z'], 'conditions': ['start.z', 'end.z'],
         'n_harmonics': 3, 'duration': 'given', 'min_duration_s': 0.1,
         'end': [{'criterion': 'velocity_sign_change', 'component': 'z',
                  'direction': 'negative_to_positive', 'min_speed': 0.1},
                 {'criterion': 'position_reached', 'target': 'home', 'radius': 0.05},
                 {'criterion': 'event', 'name': 'drop', 'valid': False}]}]})


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 31 - 1), jitter=st.booleans(), glitches=st.integers(0, 20),
       synchronise=st.booleans())
def test_speed_position_and_sign_criteria_fire_alike(seed, jitter, glitches, synchronise):
    times, positions = synthetic(seed, seconds=12.0, jitter=jitter, glitches=glitches)
    rng = np.random.default_rng(seed)
    moves = [(float(t), rng.uniform(-0.4, 0.4, 3)) for t in
             np.sort(rng.uniform(times[0], times[-1], 10))]
    events = [(float(t), str(rng.choice(['catch', 'drop']))) for t in
              rng.uniform(times[0], times[-1], 10)]
    for spec in (REACHING, SWINGING):
        # Each task's own target moves (a name the task does not know is refused).
        name, = spec.targets
        targets = [(t, name, point) for t, point in moves]
        segments = both(spec, times, positions, events, targets, synchronise)
        assert len(segments) > 4, spec.name


# -- what only the machine covers ------------------------------------------------------------
def test_recordings_the_vectorised_path_does_not_cover_go_through_the_machine(monkeypatch):
    times, positions = synthetic(3, seconds=3.0)
    # Samples a few nanoseconds apart: the machine's time slack would merge them.
    close = times.copy()
    close[100] = close[99] + 2e-9
    assert offline._segment_vectorised(REACHING, close, positions, {}, {}, True) is None
    both(REACHING, close, positions)
    # A criterion of a kind the vectorised path does not know.

    @dataclasses.dataclass(frozen=True, kw_only=True)
    class Later(Timeout):
        pass

    phases = list(REACHING.phases)
    phases[0] = dataclasses.replace(phases[0], end=(Later(after_s=0.5),))
    spec = dataclasses.replace(REACHING, phases=tuple(phases))
    assert offline._segment_vectorised(spec, times, positions, {}, {}, True) is None
    assert both(spec, times, positions)


@pytest.mark.parametrize('change, message', [
    (lambda t, p: (t[::-1], p), 'increasing time'),
    (lambda t, p: (t, np.where(np.arange(len(t))[:, None] == 50, np.nan, p)), 'finite'),
])
def test_bad_samples_raise_the_machine_s_error(change, message):
    times, positions = change(*synthetic(3, seconds=1.0))
    errors = []
    for by_sample in (False, True):
        with pytest.raises(SampleError, match=message) as raised:
            segment_recording(REACHING, times, positions, sample_by_sample=by_sample)
        errors.append(str(raised.value))
    assert errors[0] == errors[1]


def test_bad_targets_raise_the_machine_s_error():
    times, positions = synthetic(3, seconds=1.0)
    for targets, error in (([(0.5, 'nowhere', [0, 0, 0])], TaskSpecError),
                           ([(0.5, 'goal', [0, math.inf, 0])], SampleError),
                           ([(0.5, 'goal', {'w': 1.0})], SampleError)):
        messages = []
        for by_sample in (False, True):
            with pytest.raises(error) as raised:
                segment_recording(REACHING, times, positions, targets=targets,
                                  sample_by_sample=by_sample)
            messages.append(str(raised.value))
        assert messages[0] == messages[1]


def test_the_level_of_speed_below_is_the_criterion_s():
    peaks = np.concatenate([[0.0, 0.03, 0.6, 1.0], np.random.default_rng(0).uniform(0, 2, 50)])
    for threshold, fraction in ((0.03, 0.05), (None, 0.05), (0.03, None), (0.1, 0.5)):
        criterion = SpeedBelow(threshold=threshold, peak_fraction=fraction)
        assert_same_bits(offline._level(criterion, peaks),
                         [criterion.level(float(p)) for p in peaks], 'level')


def test_an_empty_and_a_one_sample_recording():
    assert segment_recording(REACHING, np.zeros(0), np.zeros((0, 3))) == []
    assert both(REACHING, [0.0], [[0.0, 0.0, 0.0]], synchronise=False) == []


def test_a_live_machine_cuts_where_segment_recording_does():
    """The machine fed live still cuts where the vectorised path does (the node's view)."""
    times, positions = synthetic(11, seconds=10.0, glitches=5)
    machine = PhaseStateMachine(REACHING)
    live = [o for t, p in zip(times, positions) for o in machine.update(t, p)
            if hasattr(o, 'outliers')]
    assert_same_segments(live, segment_recording(REACHING, times, positions))


def test_a_speed_hold_never_begins_on_the_phase_s_first_sample():
    """Without a minimum duration the phase would end where it began, and the next begin there.

    Cyclic, that went on without end (the machine never returned from the sample).
    """
    spec = TaskSpec.from_dict({
        'format_version': 1, 'task': 'moving', 'cyclic': True, 'filter': {'window_s': 0.05},
        'phases': [{'name': 'a', 'variables': ['x'], 'conditions': ['start.x'],
                    'n_harmonics': 3, 'duration': 'given',
                    'end': [{'criterion': 'speed_above', 'threshold': 0.05}]}]})
    times = np.arange(200) / 240.0
    positions = np.outer(0.5 * times, [1.0, 0.0, 0.0])     # 0.5 m/s from the start
    segments = both(spec, times, positions, synchronise=False)
    assert len(segments) > 100
    # The first ends on the first window middle judged (the filter is ready 0.8 window in);
    # every later one on the sample after its first.
    assert 0 < segments[0].end_sample < 0.05 * 240
    assert all(s.end_sample == s.start_sample + 1 for s in segments[1:])
