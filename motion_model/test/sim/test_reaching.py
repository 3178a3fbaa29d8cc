"""The virtual reaching person: human-like reaches, double-step corrections, known ground truth."""

import json

from motion_model.sim.errors import ParameterError
from motion_model.sim.reaching import (angles_to_quaternion, ONSET_FRACTION, PHASES,
                                       ReachingDemonstrator, ReachStyle, truth_to_dict)
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

RATE = 240.0
N_TRIALS = 30


@pytest.fixture(scope='module')
def recording():
    return ReachingDemonstrator(seed=0).reach(N_TRIALS)


def _plain(recording):
    return [trial for trial in recording.trials if not trial.jumped]


def _jumped(recording):
    return [trial for trial in recording.trials if trial.jumped]


def _speed(recording, trial, rate_hz=2000.0):
    """Return the reach's true speed [m/s] on a fine grid from its start to its end."""
    t = np.arange(trial.movement_start, trial.movement_end, 1.0 / rate_hz)
    return t, np.linalg.norm(recording.hand(t)[1], axis=1)


def _local_maxima(speed, floor):
    inside = speed[1:-1]
    return int(np.count_nonzero((inside > speed[:-2]) & (inside >= speed[2:])
                                & (inside > floor)))


def test_recording_layout(recording):
    m = recording.times.shape[0]
    assert recording.positions.shape == recording.clean_positions.shape == (m, 3)
    assert recording.orientations.shape == recording.clean_orientations.shape == (m, 4)
    assert np.allclose(np.diff(recording.times), 1.0 / RATE)
    assert recording.rate_hz == RATE and recording.seed == 0
    # Every phase, every trial, in order and without gaps.
    assert len(recording.truth) == 4 * N_TRIALS
    assert [t.phase for t in recording.truth] == list(PHASES) * N_TRIALS
    assert [t.trial for t in recording.truth] == [i // 4 for i in range(4 * N_TRIALS)]
    for before, after in zip(recording.truth, recording.truth[1:]):
        assert after.start_sample == before.end_sample
    assert recording.truth[-1].end_sample < m
    # One target message when each target appears, one more for each jump.
    assert len(recording.targets) == N_TRIALS + len(_jumped(recording))
    times = [t for t, _ in recording.targets]
    assert times == sorted(times)


def test_targets_are_in_front_of_the_body_in_3d(recording):
    targets = np.array([trial.target for trial in recording.trials])
    style = ReachStyle()
    assert np.all(targets >= np.array(style.workspace_low) - 1e-9)
    assert np.all(targets <= np.array(style.workspace_high) + 1e-9)
    # Spread over the workspace in all three coordinates, not along a line.
    assert np.all(np.ptp(targets, axis=0) > 0.1)
    assert np.linalg.matrix_rank(targets - targets.mean(axis=0), tol=0.01) == 3


def test_reaches_take_human_times_that_vary(recording):
    durations = np.array([t.movement_end - t.movement_start for t in _plain(recording)])
    assert np.all((durations >= 0.4) & (durations <= 1.2))
    assert np.std(durations) > 0.05
    # Longer reaches take longer (Fitts).
    distances = np.array([np.linalg.norm(t.end_point - t.path[0]) for t in _plain(recording)])
    assert np.corrcoef(distances, durations)[0, 1] > 0.5
    peaks = np.array([t.peak_speed for t in recording.trials])
    assert 0.3 < peaks.min() and peaks.max() < 2.0


def test_plain_reaches_have_bell_shaped_speed(recording):
    for trial in _plain(recording):
        t, speed = _speed(recording, trial)
        peak = speed.max()
        assert _local_maxima(speed, 0.1 * peak) == 1, trial.trial
        # Symmetric-ish: the peak between 40 and 60 % of the way from onset to offset,
        # and the halves take about the same time above half the peak.
        at_peak = t[np.argmax(speed)]
        share = (at_peak - trial.onset) / (trial.offset - trial.onset)
        assert 0.4 <= share <= 0.6, (trial.trial, share)
        above = t[speed >= 0.5 * peak]
        rise, fall = at_peak - above[0], above[-1] - at_peak
        assert 0.75 < rise / fall < 1.33, (trial.trial, rise, fall)
        assert peak == pytest.approx(trial.peak_speed, rel=1e-3)


def test_onset_and_offset_are_where_the_speed_passes_five_percent_of_its_peak(recording):
    for trial in recording.trials:
        t, speed = _speed(recording, trial, rate_hz=20000.0)
        level = ONSET_FRACTION * trial.peak_speed
        assert trial.peak_speed == pytest.approx(speed.max(), rel=1e-3)
        # A jump is timed from the first movement's onset: 5 % of that movement's own peak.
        first = (np.linalg.norm(recording.hand(t, uncorrected=trial.trial)[1], axis=1)
                 if trial.jumped else speed)
        onset_level = ONSET_FRACTION * first.max()
        assert np.all(speed[t < trial.onset - 1e-3] < onset_level)
        assert np.all(speed[t > trial.offset + 1e-3] < level)
        assert np.interp(trial.onset, t, speed) == pytest.approx(onset_level, rel=0.05)
        assert np.interp(trial.offset, t, speed) == pytest.approx(level, rel=0.05)
    # The phases' boundaries are those instants' samples.
    for truth in recording.phase_truth('reach'):
        trial = recording.trials[truth.trial]
        assert truth.start_time - 1.0 / RATE < trial.onset <= truth.start_time
        assert truth.end_time - 1.0 / RATE <= trial.offset < truth.end_time


def test_paths_are_slightly_curved_and_end_scattered_around_the_target(recording):
    bows = []
    for trial in _plain(recording):
        start, end = trial.path[0], trial.path[-1]
        direction = (end - start) / np.linalg.norm(end - start)
        offset = trial.path - start
        across = offset - np.outer(offset @ direction, direction)
        bows.append(np.linalg.norm(across, axis=1).max() / np.linalg.norm(end - start))
        assert_allclose(trial.path[-1], trial.end_point, atol=1e-4)
    # Max deviation from the straight line: a few percent of the reach, as people do.
    assert 0.02 < np.median(bows) < 0.1 and max(bows) < 0.15
    scatter = np.array([np.linalg.norm(t.end_point - t.final_target) for t in recording.trials])
    assert 0.003 < np.median(scatter) < 0.02 and scatter.max() < 0.05


def test_a_third_of_the_targets_jump_soon_after_the_onset(recording):
    jumped = _jumped(recording)
    assert len(jumped) == N_TRIALS // 3
    for trial in jumped:
        assert 0.1 - 1e-9 <= trial.jump_time - trial.onset <= 0.3 + 1e-9
        assert 0.10 - 1e-9 <= trial.latency <= 0.15 + 1e-9
        assert 0.05 < np.linalg.norm(trial.final_target - trial.target) < 0.2
        assert any(t == trial.jump_time and np.allclose(p, trial.final_target)
                   for t, p in recording.targets)
    for trial in _plain(recording):
        assert np.isnan(trial.jump_time) and np.isnan(trial.latency)
        assert_array_equal(trial.final_target, trial.target)


def test_a_correction_is_superimposed_on_the_first_movement(recording):
    for trial in _jumped(recording):
        c = trial.correction_start
        # The path is the first movement's until the correction starts, then leaves it.
        t = np.arange(trial.movement_start, trial.movement_end, 1e-3)
        corrected = recording.hand(t)[0]
        uncorrected = recording.hand(t, uncorrected=trial.trial)[0]
        gap = np.linalg.norm(corrected - uncorrected, axis=1)
        assert np.all(gap[t <= c] < 1e-12)
        assert gap[np.searchsorted(t, c + 0.05)] > 1e-4
        assert_allclose(corrected[-1], trial.end_point, atol=1e-6)
        assert_allclose(uncorrected[-1], trial.first_end_point, atol=1e-6)
        # Not an abort and restart: the hand is moving when the correction begins, and the
        # first movement carries on (its end point is not where the hand stopped).
        speed_at_correction = np.linalg.norm(recording.hand([c])[1])
        assert speed_at_correction > 0.2, trial.trial
        # Continuous in position, velocity and acceleration through the correction's start and
        # end, and through the first movement's end.
        for instant in (c, c + trial.correction_duration):
            p, v, a = recording.hand([instant - 1e-7, instant + 1e-7])
            assert np.linalg.norm(p[1] - p[0]) < 1e-6
            assert np.linalg.norm(v[1] - v[0]) < 1e-4
            assert np.linalg.norm(a[1] - a[0]) < 1e-3
        # ...and the whole path has no step in acceleration anywhere (finite jerk).
        fine = np.arange(trial.movement_start + 1e-4, trial.movement_end - 1e-4, 1e-4)
        acceleration = recording.hand(fine)[2]
        jerk = np.linalg.norm(np.diff(acceleration, axis=0), axis=1) / 1e-4
        assert jerk.max() < 1000.0
        # The path the ground truth keeps is the corrected one.
        assert_allclose(trial.path, recording.hand(trial.path_times)[0], atol=1e-12)


def test_the_hand_holds_with_tremor_and_drift_between_reaches(recording):
    for truth in recording.phase_truth('rest')[1:]:
        inner = slice(truth.start_sample + 30, truth.end_sample - 30)
        held = recording.clean_positions[inner]
        spread = np.ptp(held, axis=0)
        # Not frozen: tremor (0.1 mm, 8-12 Hz) and a slow drift (1 mm); not moving either.
        assert np.all(spread > 2e-5) and np.all(spread < 0.004), spread
        velocity = np.gradient(held, 1.0 / RATE, axis=0)
        assert np.linalg.norm(velocity, axis=1).max() < 0.03


def test_tracker_noise_and_glitches(recording):
    error = recording.positions - recording.clean_positions
    glitched = np.zeros(recording.times.shape[0], bool)
    glitched[list(recording.glitch_samples)] = True
    assert 1 <= glitched.sum() <= 30
    assert np.std(error[~glitched]) == pytest.approx(0.0005, rel=0.05)
    size = np.linalg.norm(error[glitched], axis=1)
    assert np.all((size > 0.02) & (size < 0.085))
    assert np.linalg.norm(error[~glitched], axis=1).max() < 0.005
    flagged = [t for t in recording.truth if 'glitch' in t.outliers]
    assert flagged
    for truth in flagged:
        assert any(truth.start_sample <= g <= truth.end_sample for g in recording.glitch_samples)
    for truth in recording.truth:
        if 'glitch' not in truth.outliers:
            assert not any(truth.start_sample <= g <= truth.end_sample
                           for g in recording.glitch_samples)


def test_the_hand_turns_smoothly_with_the_reach(recording):
    q = recording.clean_orientations
    assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(q[:, 3] > 0.0)
    assert_allclose(np.linalg.norm(recording.orientations, axis=1), 1.0, atol=1e-12)

    def angle(a, b):
        return np.degrees(2.0 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)))

    turns = []
    for truth in recording.phase_truth('reach'):
        turns.append(angle(q[truth.start_sample], q[truth.end_sample]))
        # No jump in the orientation from sample to sample: at most a few degrees per sample.
        steps = angle(q[truth.start_sample:truth.end_sample],
                      q[truth.start_sample + 1:truth.end_sample + 1])
        assert steps.max() < 1.0
    # A few tens of degrees, more for the farther-out targets; the rest pose is no identity.
    assert 5.0 < np.median(turns) < 60.0 and max(turns) > 20.0
    assert angle(q[0], np.array([0.0, 0.0, 0.0, 1.0])) > 5.0
    # The measured orientation is the true one plus a little tracker noise.
    assert 0.02 < np.median(angle(recording.orientations, q)) < 0.5


def test_angles_to_quaternion_composes_about_the_three_axes():
    angle = np.radians(30.0)
    for axis in range(3):
        angles = np.zeros(3)
        angles[axis] = angle
        expected = np.zeros(4)
        expected[axis] = np.sin(angle / 2)
        expected[3] = np.cos(angle / 2)
        assert_allclose(angles_to_quaternion(angles), expected, atol=1e-15)


def test_determinism_from_the_seed():
    one, two = (ReachingDemonstrator(seed=5).reach(4) for _ in range(2))
    assert_array_equal(one.positions, two.positions)
    assert_array_equal(one.orientations, two.orientations)
    assert json.dumps(truth_to_dict(one)) == json.dumps(truth_to_dict(two))
    other = ReachingDemonstrator(seed=6).reach(4)
    assert not np.array_equal(one.positions[:1000], other.positions[:1000])


def test_truth_to_dict_is_json_and_says_what_the_recording_holds(recording):
    data = json.loads(json.dumps(truth_to_dict(recording)))
    assert len(data['phases']) == len(recording.truth)
    assert data['onset_fraction'] == ONSET_FRACTION
    for item, trial in zip(data['trials'], recording.trials):
        assert item['onset_s'] == pytest.approx(trial.onset, abs=1e-6)
        assert item['jumped'] == trial.jumped
        if trial.jumped:
            path = np.array(item['path'])
            assert path.shape == trial.path.shape
            assert_allclose(path, trial.path, atol=1e-5)
            assert item['latency_s'] == pytest.approx(trial.latency, abs=2e-6)
        else:
            assert 'path' not in item


def test_without_jumps_or_glitches():
    recording = ReachingDemonstrator(seed=2, jump_fraction=0.0, glitch_rate_hz=0.0).reach(3)
    assert not any(t.jumped for t in recording.trials)
    assert recording.glitch_samples == () and len(recording.targets) == 3
    assert all(t.outliers == () for t in recording.truth)


@pytest.mark.parametrize('kwargs, message', [
    ({'rate_hz': 0.0}, 'rate_hz'), ({'noise_m': -1.0}, 'noise_m'),
    ({'glitch_rate_hz': float('nan')}, 'glitch_rate_hz'),
    ({'jump_fraction': 1.5}, 'jump_fraction'), ({'angle_noise_deg': -0.1}, 'angle_noise'),
])
def test_bad_parameters(kwargs, message):
    with pytest.raises(ParameterError, match=message):
        ReachingDemonstrator(**kwargs)


@pytest.mark.parametrize('n_trials', [0, -2, 1.5, True])
def test_bad_trial_count(n_trials):
    with pytest.raises(ParameterError, match='n_trials'):
        ReachingDemonstrator().reach(n_trials)


def test_hand_refuses_bad_times_and_trials(recording):
    with pytest.raises(ParameterError, match='increasing'):
        recording.hand([1.0, 0.5])
    with pytest.raises(ParameterError, match='no jump'):
        recording.hand([1.0], uncorrected=_plain(recording)[0].trial)
