"""Requests for one phase's trajectory: check them, then generate it (maybe constrained).

The ``~/generate_trajectory`` service of the trajectory server is a thin wrapper around
:func:`check_generate_request` and :func:`generate`: every way a request can be wrong raises a
:class:`RequestError` whose message names the offending field and says what was expected, so the
service can answer ``success = false`` with it instead of failing.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .constraints import FREE_DURATION
from .errors import InputError, ModelError, NotFittedError
from .phase_model import PhaseModel
from .task_model import TaskModel

__all__ = ['MAX_SAMPLES', 'RequestError', 'GenerateRequest', 'GenerateResult',
           'check_generate_request', 'generate', 'outside_training']

FloatArray = NDArray[np.float64]

#: The most samples one request may ask for (duration x rate + 1); more is taken as a mistake.
MAX_SAMPLES = 1_000_000


class RequestError(InputError):
    """A generation request is invalid: unknown phase, bad conditions, duration, rate, names."""


@dataclass(frozen=True)
class GenerateRequest:
    """A checked request.

    Attributes
    ----------
    phase : str
        Phase name, one of the model's.
    conditions : ndarray, shape (q,)
        Conditions Q in the model's order (finite).
    duration : float
        T [s] > 0 (the model's own when the request gave none).
    sample_rate : float
        Output rate [Hz] > 0.
    final_velocity : dict of str to float
        Constrained variable -> velocity at tau = 1 [m/s]; empty: no constraint.
    free_conditions : tuple of str
        Conditions the constraint may change (all non-start conditions when none were named);
        ``'duration'`` among them lets it choose the duration too (then ``duration`` is only
        where the search starts).
    """

    phase: str
    conditions: FloatArray
    duration: float
    sample_rate: float
    final_velocity: dict[str, float]
    free_conditions: tuple[str, ...]


@dataclass(frozen=True)
class GenerateResult:
    """A generated trajectory and what was done to get it.

    Attributes
    ----------
    variable_names : tuple of str, length d
    conditions : ndarray, shape (q,)
        Conditions after the constraint moved the free ones.
    duration : float
        T [s].
    time : ndarray, shape (k,)
        Sample times from 0 to T inclusive [s].
    positions, velocities : ndarray, shape (k, d)
        [m], [m/s].
    positions_std : ndarray, shape (k, d), or shape (0,)
        Pointwise standard deviation of the positions under the model's predictive
        distribution for the conditions used [m]; empty when the model has none (an old model
        file without training coefficients).
    coefficients : ndarray, shape (N + 2, d)
        P of the trajectory.
    message : str
        What was done: the constraint residual, conditions outside the training range.
    """

    variable_names: tuple[str, ...]
    conditions: FloatArray
    duration: float
    time: FloatArray
    positions: FloatArray
    velocities: FloatArray
    positions_std: FloatArray
    coefficients: FloatArray
    message: str


def _finite(value: float) -> bool:
    return isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value)


def check_generate_request(models: TaskModel | Mapping[str, PhaseModel], phase: str,
                           conditions: ArrayLike, duration: float, sample_rate: float,
                           final_velocity_names: Sequence[str] = (),
                           final_velocity_values: ArrayLike = (),
                           free_conditions: Sequence[str] = ()) -> GenerateRequest:
    """Check a request field by field and resolve its defaults.

    Parameters
    ----------
    models : TaskModel or mapping of str to PhaseModel
        The task's phase models.
    phase : str
        Phase name.
    conditions : array_like, shape (q,)
        Conditions in the model's declared order.
    duration : float
        T [s]; <= 0 uses the model's own (its duration regression or the training mean).
    sample_rate : float
        Output rate [Hz], > 0.
    final_velocity_names : sequence of str, length c
        Variables whose velocity at tau = 1 is constrained.
    final_velocity_values : array_like, shape (c,)
        Their required velocities [m/s].
    free_conditions : sequence of str
        Conditions the constraint may change; empty with a constraint: every condition that
        is not a ``start.`` one.  ``'duration'`` frees the duration too (the answer has the
        duration the constraint chose), as in a task file.

    Returns
    -------
    GenerateRequest

    Raises
    ------
    RequestError
        Naming the field that is wrong and what was expected.
    """
    if phase not in models:
        raise RequestError(f'unknown phase {phase!r}; the model has phases '
                           f'{", ".join(models) or "(none)"}')
    model = models[phase]
    names = model.condition_names
    q = np.asarray(conditions, dtype=float).ravel()
    if q.shape[0] != len(names):
        raise RequestError(f'phase {phase!r}: {q.shape[0]} conditions given, expected '
                           f'{len(names)} ({", ".join(names)})')
    bad = [names[k] for k in np.flatnonzero(~np.isfinite(q))]
    if bad:
        raise RequestError(f'phase {phase!r}: condition(s) {", ".join(bad)} NaN or inf')
    if not _finite(duration):
        raise RequestError(f'duration {duration!r} is not a finite number of seconds '
                           "(<= 0 asks for the model's own)")
    try:
        duration_s = float(duration) if duration > 0.0 else model.duration_for(q)
    except ModelError as error:
        raise RequestError(str(error)) from None
    if not _finite(sample_rate) or sample_rate <= 0.0:
        raise RequestError(f'sample_rate must be a finite number > 0 Hz, got {sample_rate!r}')
    n_samples = math.floor(duration_s * float(sample_rate)) + 2
    if n_samples > MAX_SAMPLES:
        raise RequestError(f'{duration_s:.6g} s at {sample_rate:.6g} Hz is {n_samples} samples; '
                           f'at most {MAX_SAMPLES} per request')
    fv_names = list(final_velocity_names)
    fv_values = np.asarray(final_velocity_values, dtype=float).ravel()
    if len(fv_names) != fv_values.shape[0]:
        raise RequestError(f'{len(fv_names)} final velocity names but {fv_values.shape[0]} '
                           'values: give one value per name')
    variables = model.variable_names
    final_velocity: dict[str, float] = {}
    for name, value in zip(fv_names, fv_values):
        if name not in variables:
            raise RequestError(f'final velocity for unknown variable {name!r}; phase {phase!r} '
                               f'has variables {", ".join(variables)}')
        if name in final_velocity:
            raise RequestError(f'final velocity of {name!r} given twice')
        if not math.isfinite(value):
            raise RequestError(f'final velocity of {name!r} is {value}, need a finite m/s')
        final_velocity[name] = float(value)
    free = tuple(free_conditions)
    for name in free:
        if name == FREE_DURATION and name not in names:
            continue
        if name not in names:
            raise RequestError(f'unknown free condition {name!r}; phase {phase!r} has '
                               f'conditions {", ".join(names)}')
        if name.startswith('start.'):
            raise RequestError(f'free condition {name!r} cannot move: the start is where the '
                               'arm is')
    if len(set(free)) != len(free):
        raise RequestError(f'free conditions repeated: {", ".join(free)}')
    if free and not final_velocity:
        raise RequestError('free conditions given without a final velocity: they only say what '
                           'a constraint may change')
    if final_velocity and not free:
        free = tuple(n for n in names if not n.startswith('start.'))
        if not free:
            raise RequestError(f'phase {phase!r} has no condition a final-velocity constraint '
                               'could change (all are start conditions)')
    return GenerateRequest(phase, q, duration_s, float(sample_rate), final_velocity, free)


def outside_training(model: PhaseModel, conditions: ArrayLike,
                     margin: float = 0.0) -> list[str]:
    """Name the conditions outside the range seen in training.

    Parameters
    ----------
    model : PhaseModel
        A fitted phase.
    conditions : array_like, shape (q,)
        In the model's order.
    margin : float
        Widen each condition's range by this many times its width on either side first
        (0: the range itself; 1: only what lies farther out than the training spread).

    Returns
    -------
    list of str
        ``'<name>=<value> (training <min>..<max>)'`` for each condition out of range.
    """
    q = np.asarray(conditions, dtype=float)
    low, high = model.training.conditions_min, model.training.conditions_max
    pad = margin * (high - low)
    return [f'{name}={value:.4g} (training {lo:.4g}..{hi:.4g})'
            for name, value, lo, hi, d in zip(model.condition_names, q, low, high, pad)
            if value < lo - d or value > hi + d]


def generate(models: TaskModel | Mapping[str, PhaseModel],
             request: GenerateRequest) -> GenerateResult:
    """Generate the trajectory of a checked request, constrained when it asks.

    Parameters
    ----------
    models : TaskModel or mapping of str to PhaseModel
        The task's phase models.
    request : GenerateRequest
        From :func:`check_generate_request`.

    Returns
    -------
    GenerateResult

    Raises
    ------
    RequestError
        If the model refuses (e.g. a constraint that no free condition can influence).
    """
    model = models[request.phase]
    notes = []
    q = request.conditions
    coefficients: FloatArray | None = None
    duration = request.duration
    try:
        if request.final_velocity:
            result = model.constrain_final_velocity(q, request.duration, request.final_velocity,
                                                    free=request.free_conditions)
            # The coefficients meet the final velocity at the result's duration (the chosen
            # one when 'duration' is free).
            q, coefficients, duration = result.conditions, result.coefficients, result.duration
            residual = float(np.max(np.abs(result.residual)))
            notes.append(('final velocity met' if result.satisfied
                          else 'final velocity not reachable by the free conditions')
                         + f' (residual {residual:.3g} m/s)')
        n_samples = math.floor(duration * request.sample_rate) + 2
        if n_samples > MAX_SAMPLES:
            raise RequestError(f'the constraint chose {duration:.6g} s: at '
                               f'{request.sample_rate:.6g} Hz that is {n_samples} samples; at '
                               f'most {MAX_SAMPLES} per request')
        traj = model.generate(q, duration, rate_hz=request.sample_rate,
                              coefficients=coefficients)
    except ModelError as error:
        raise RequestError(f'phase {request.phase!r}: {error}') from None
    try:
        std = model.positions_std(model.predict(traj.conditions).covariance, traj.tau)
    except NotFittedError as error:
        # The trajectory is still good; only its band is unknown.
        std = np.zeros(0)
        notes.append(f'no positions_std: {error}')
    outside = outside_training(model, q)
    if outside:
        notes.append('extrapolating: ' + ', '.join(outside))
    return GenerateResult(model.variable_names, np.array(traj.conditions), traj.duration,
                          np.array(traj.time), np.array(traj.positions),
                          np.array(traj.velocities), std, np.array(traj.coefficients),
                          '; '.join(notes) or 'ok')
