"""The task executor: a trained task model turned into a stream of setpoints, replanned live.

:class:`TaskExecutor` runs a task's phases in order with the same
:class:`~motion_model.core.segmentation.PhaseStateMachine` the segmenter uses, so a phase ends
on the robot exactly as it was cut from the demonstrations.  The machine is fed the arm's
reported position (:meth:`TaskExecutor.on_pose`) or, when no pose arrived for
``pose_timeout_s``, the executor's own setpoints.  At each phase's start its conditions are read
from the arm's state and the latest targets:

- ``start.<v>``: where the arm is (the machine's boundary sample);
- ``end.<v>`` and ``<target>.<c>``: a target given for the phase (the world's catch point for
  the phase whose duration rule is ``world``), else drawn from the training distribution of the
  phase's conditions (normal with the training mean and covariance, clipped to the observed
  range), as the paper drives its reaching phases;
- the duration: uniform over the observed training range (rule ``given``), the model's
  regression (``regressed``), or the ball's arrival time (``world``);
- a final-velocity constraint of the task file (eq. 9): a value [m/s], or
  ``from_demonstrations``: the velocity at tau = 1 of the trajectory generated for the mean
  training conditions.

Each phase is sampled once, at the setpoint rate, when it starts (the basis is evaluated on the
whole grid then), so :meth:`TaskExecutor.step` only picks a precomputed row.  A target change
(:meth:`TaskExecutor.on_target`) or a tracking error above a threshold
(:meth:`TaskExecutor.on_tracking_error`) replans the rest of the phase with eq. 10, with tau_1
at the last row handed out (the hand-off): rows already handed out never change, and the next
row follows the new plan.  A target change starts from the planned state (no jump in position;
with velocity continuity, none in velocity); a tracking error restarts the plan from the arm's
actual position.  A target with a time to reach it also
re-times the rest of the phase (T changes so that tau = 1 falls on that time; with velocity
continuity the velocity at the hand-off is kept in m/s, not only in tau units).

Nothing here knows about ROS: times are seconds on any clock shared by all inputs, positions
``[x, y, z]`` [m].
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import basis, basis_all, basis_derivative
from .errors import ModelError
from .phase_model import PhaseModel
from .replanning import REPLAN_MODES, Replanner
from .requests import outside_training
from .segmentation import Boundary, PhaseSpec, PhaseStateMachine, TaskSpec
from .segmentation.spec import COMPONENTS, FROM_DEMONSTRATIONS, PositionReached
from .segmentation.spec import VelocitySignChange
from .task_model import TaskModel
from .trajectory import sample_times

__all__ = ['ExecutionError', 'ExecutorConfig', 'Setpoint', 'PhaseNotice', 'PlanNotice',
           'FinishedNotice', 'Notice', 'PlanView', 'TaskExecutor', 'check_compatible',
           'demonstrated_final_velocity', 'draw_conditions', 'execution_spec']

FloatArray = NDArray[np.float64]
_AXIS = {c: i for i, c in enumerate(COMPONENTS)}
# A target this much older than the 'toss' event is not the new ball's catch point [s].
_TARGET_OVERTAKE_S = 0.2
# The shortest phase the executor will plan [s]: a ball arriving sooner is not worth a plan
# that the arm cannot follow anyway, and T must stay well away from 0.
_MIN_DURATION_S = 0.05
# A condition farther outside its training range than this many range widths is reported.
_FAR_OUTSIDE = 1.0


class ExecutionError(ModelError):
    """The executor cannot do what was asked: a model that does not fit the task, a bad input."""


@dataclass(frozen=True)
class ExecutorConfig:
    """Settings of a :class:`TaskExecutor` (the trajectory server's parameters).

    Attributes
    ----------
    rate_hz : float
        Setpoint rate [Hz]; the grid each phase is sampled on.
    replan_mode : str
        ``'minimal'`` (eq. 10 as printed) or ``'hyperplane'`` (Delta P = F Delta Q).
    velocity_continuity : bool
        Keep the velocity at the hand-off of a replan unchanged.
    tracking_error_threshold_m : float
        A tracking error larger than this (norm over the phase's variables) [m] replans.
    pose_timeout_s : float
        Without an arm pose for this long [s], the end criteria see the setpoints instead.
    replan_min_interval_s : float
        After a tracking-error replan, further tracking errors are ignored this long [s]: the
        arm needs time to respond to the new plan.
    min_replan_horizon_s : float
        No replan when less than this remains of the phase [s] (eq. 10 gets ill-conditioned as
        tau_1 approaches 1).
    target_deadband_m : float
        A target closer than this to the planned end [m] (and a reach time within one period of
        the planned one) changes nothing.
    seed : int
        Seed of the random targets and durations.
    """

    rate_hz: float = 200.0
    replan_mode: str = 'minimal'
    velocity_continuity: bool = True
    tracking_error_threshold_m: float = 0.1
    pose_timeout_s: float = 0.1
    replan_min_interval_s: float = 0.1
    min_replan_horizon_s: float = 0.05
    target_deadband_m: float = 1e-4
    seed: int = 0

    def __post_init__(self) -> None:
        """Check every field; :class:`ExecutionError` names the first bad one."""
        checks: Sequence[Tuple[str, float, float, float]] = (
            ('rate_hz', self.rate_hz, 1.0, 10_000.0),
            ('tracking_error_threshold_m', self.tracking_error_threshold_m, 1e-6, 10.0),
            ('pose_timeout_s', self.pose_timeout_s, 1e-4, 3600.0),
            ('replan_min_interval_s', self.replan_min_interval_s, 0.0, 3600.0),
            ('min_replan_horizon_s', self.min_replan_horizon_s, 0.0, 3600.0),
            ('target_deadband_m', self.target_deadband_m, 0.0, 10.0),
        )
        for name, value, low, high in checks:
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or not low <= value <= high:
                raise ExecutionError(f'{name} must be a number in [{low:g}, {high:g}], got '
                                     f'{value!r}')
        if self.replan_mode not in REPLAN_MODES:
            raise ExecutionError(f'replan_mode must be one of {", ".join(REPLAN_MODES)}, got '
                                 f'{self.replan_mode!r}')


class Setpoint(NamedTuple):
    """What the arm should do now.

    Attributes
    ----------
    position : ndarray, shape (3,)
        ``[x, y, z]`` [m] (a read-only row of the plan: copy it to keep it).
    velocity : ndarray, shape (3,)
        [m/s]; zero while holding.
    phase : str
        The running phase ('' once the task is over: the arm holds the last setpoint).
    tau : float
        Normalised time of the phase, 0..1.
    cycle : int
        Running cycle (0-based).
    """

    position: FloatArray
    velocity: FloatArray
    phase: str
    tau: float
    cycle: int


class PhaseNotice(NamedTuple):
    """A phase started or ended (for the ``phase`` topic).

    Attributes
    ----------
    kind : str
        ``'start'`` or ``'end'``.
    phase : str
        Phase name.
    segment_index : int
        Running count of phases executed since the executor was made.
    time : float
        [s].
    reason : str
        End criterion that fired; '' at a start, ``'stopped'`` when the run was stopped.
    condition_names : tuple of str
    conditions : ndarray, shape (q,)
        Start: the planned conditions; end: the measured ones (start and end of the phase as
        the state machine saw them).
    """

    kind: str
    phase: str
    segment_index: int
    time: float
    reason: str
    condition_names: Tuple[str, ...]
    conditions: FloatArray


class PlanNotice(NamedTuple):
    """The plan of the running phase changed (it started, or a replan)."""

    phase: str
    #: 'start', 'target' or 'tracking_error'.
    cause: str
    time: float
    #: At a start: the conditions farther outside the training range than its width, as
    #: ``'<name>=<value> (training <min>..<max>)'``: there the model extrapolates, and a plan
    #: can be far from anything demonstrated (a target out of reach, an ill-conditioned
    #: final-velocity constraint).
    far_outside: Tuple[str, ...] = ()


class FinishedNotice(NamedTuple):
    """The run ended: all cycles done, the single phase done, or stopped."""

    time: float
    success: bool
    message: str
    cycles_completed: int
    replans: int


Notice = Union[PhaseNotice, PlanNotice, FinishedNotice]


class PlanView(NamedTuple):
    """The running phase's plan: rows before ``handed_out`` are what was already sent."""

    phase: str
    times: FloatArray        # (k,) [s]
    positions: FloatArray    # (k, 3) [m]
    velocities: FloatArray   # (k, 3) [m/s]
    taus: FloatArray         # (k,)
    handed_out: int
    duration: float
    coefficients: FloatArray
    conditions: FloatArray


def execution_spec(spec: TaskSpec) -> TaskSpec:
    """Return `spec` as the robot runs it: without the criteria that only segment recordings.

    A phase that ends at a position the executor sets (``position_reached``) carries a
    ``velocity_sign_change`` criterion for recordings, where the target is not known.  On the
    robot the executor always sets the target, and an arm's lag or overshoot flips the
    velocity's sign early, which would end the phase short of its target.

    Parameters
    ----------
    spec : TaskSpec
        The task file as loaded (the segmenter's and the trainer's view).

    Returns
    -------
    TaskSpec
        The same task with those criteria left out.
    """
    phases = []
    for phase in spec.phases:
        if any(isinstance(c, PositionReached) for c in phase.end):
            phase = replace(phase, end=tuple(
                c for c in phase.end if not isinstance(c, VelocitySignChange)))
        phases.append(phase)
    return replace(spec, phases=tuple(phases))


def check_compatible(model: TaskModel, spec: TaskSpec) -> None:
    """Check that a task model has every phase of the task, with its variables and conditions.

    Raises
    ------
    ExecutionError
        Naming the first phase that is missing or differs.
    """
    for phase in spec.phases:
        if phase.name not in model:
            raise ExecutionError(f'the model has no phase {phase.name!r} of task '
                                 f'{spec.name!r} (it has {", ".join(model.phase_names)})')
        phase_model = model[phase.name]
        if tuple(phase_model.variable_names) != tuple(phase.variables):
            raise ExecutionError(f'phase {phase.name!r}: the model has variables '
                                 f'{phase_model.variable_names}, the task {phase.variables}')
        if tuple(phase_model.condition_names) != tuple(phase.conditions):
            raise ExecutionError(f'phase {phase.name!r}: the model has conditions '
                                 f'{phase_model.condition_names}, the task {phase.conditions}')


def demonstrated_final_velocity(model: PhaseModel) -> FloatArray:
    """Velocity at tau = 1 of the trajectory for the mean training conditions.

    Parameters
    ----------
    model : PhaseModel
        A fitted phase.

    Returns
    -------
    ndarray, shape (d,)
        [m/s], one per variable.
    """
    mean = model.training.conditions_mean
    duration = model.duration_for(mean)
    p = model.coefficients(mean)
    return np.asarray(basis_derivative(1.0, model.n_harmonics)[0] @ p / duration)


def draw_conditions(model: PhaseModel, rng: np.random.Generator,
                    names: Sequence[str]) -> Dict[str, float]:
    """Draw conditions like the training ones: normal, training mean and covariance, clipped.

    Parameters
    ----------
    model : PhaseModel
        A fitted phase (its training summary is used).
    rng : numpy.random.Generator
        Random source.
    names : sequence of str
        The conditions to draw (a subset of the model's).

    Returns
    -------
    dict of str to float
    """
    if not names:
        return {}
    summary = model.training
    index = [model.condition_names.index(n) for n in names]
    mean = summary.conditions_mean[index]
    cov = summary.conditions_cov[np.ix_(index, index)]
    values = rng.multivariate_normal(mean, cov, method='eigh', check_valid='ignore')
    values = np.clip(values, summary.conditions_min[index], summary.conditions_max[index])
    return {n: float(v) for n, v in zip(names, values)}


@dataclass
class _Plan:
    """One phase's samples on the setpoint grid, with the basis rows kept for replans."""

    phase: PhaseSpec
    model: PhaseModel
    axes: List[int]
    duration: float
    coefficients: FloatArray
    conditions: FloatArray
    times: FloatArray
    taus: FloatArray
    phi: FloatArray
    dphi: FloatArray
    positions: FloatArray
    velocities: FloatArray
    replanner: Replanner
    sent: int = -1                     # index of the last row handed out

    @property
    def end_time(self) -> float:
        return float(self.times[-1])

    def fill(self, first: int) -> None:
        """Recompute positions and velocities from row ``first`` on, from the coefficients."""
        p = self.coefficients
        self.positions[first:, self.axes] = self.phi[first:] @ p
        self.velocities[first:, self.axes] = self.dphi[first:] @ p / self.duration


def _grid(t0: float, duration: float, rate_hz: float) -> FloatArray:
    return t0 + sample_times(duration, rate_hz)


@dataclass
class _Run:
    """What one start() asked for and how far it got."""

    single_phase: Optional[str]
    cycles: int                         # 0: until stopped
    cycle: int = 0
    cycles_completed: int = 0
    replans: int = 0
    phase_started: bool = False


@dataclass
class _WorldTarget:
    point: FloatArray                   # (3,) [m]
    reach_time: Optional[float]         # [s]


@dataclass
class _State:
    pose: Optional[FloatArray] = None
    pose_time: float = -math.inf
    fed_time: float = -math.inf
    events: List[str] = field(default_factory=list)
    ball_flying: bool = False
    world_target: Optional[_WorldTarget] = None
    # The last target that came while no ball flew, with its arrival time [s]: the world's
    # catch point can overtake the 'toss' event that makes it one (two topics, no order).
    recent_target: Optional[_WorldTarget] = None
    recent_target_time: float = -math.inf
    last_tracking_replan: float = -math.inf


class TaskExecutor:
    """Runs a task's phases on a robot: setpoints at a fixed rate, replanned live.

    Parameters
    ----------
    model : TaskModel
        One fitted phase model per phase of ``spec`` (same variables and conditions).
    spec : TaskSpec
        The task: phase order, durations, constraints and end criteria.
    config : ExecutorConfig, optional

    Raises
    ------
    ExecutionError
        If the model does not fit the task.

    Notes
    -----
    Call :meth:`start`, then :meth:`step` at ``rate_hz`` and the ``on_*`` methods as inputs
    arrive, all with times on one clock; :meth:`drain` returns what happened since its last call
    (phase boundaries, plan changes, the end of the run).  Not thread-safe: one caller at a time.
    """

    def __init__(self, model: TaskModel, spec: TaskSpec,
                 config: Optional[ExecutorConfig] = None) -> None:
        self.spec = spec
        self.config = config if config is not None else ExecutorConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._world_phase = next((p.name for p in spec.phases if p.duration == 'world'), None)
        self._machine = PhaseStateMachine(execution_spec(spec), synchronise=False)
        self._model = model
        self._final_velocities: Dict[str, Dict[str, float]] = {}
        self.set_model(model)
        self._plan: Optional[_Plan] = None
        self._run: Optional[_Run] = None
        self._state = _State()
        self._hold: Optional[FloatArray] = None
        self._zero = np.zeros(3)
        self._zero.setflags(write=False)
        self._notices: List[Notice] = []
        self._phase_count = 0

    # -- configuration ----------------------------------------------------------------------
    @property
    def model(self) -> TaskModel:
        """Return the task model new phases are planned with."""
        return self._model

    def set_model(self, model: TaskModel) -> None:
        """Use another task model from the next phase on (the running plan is kept).

        Raises
        ------
        ExecutionError
            If it does not fit the task or a final velocity cannot be derived from it; the
            current model then stays in use.
        """
        check_compatible(model, self.spec)
        final: Dict[str, Dict[str, float]] = {}
        for phase in self.spec.phases:
            values: Dict[str, float] = {}
            demonstrated: Optional[FloatArray] = None
            for variable, value in phase.final_velocity.items():
                if value == FROM_DEMONSTRATIONS:
                    if demonstrated is None:
                        try:
                            demonstrated = demonstrated_final_velocity(model[phase.name])
                        except ModelError as error:
                            raise ExecutionError(f'phase {phase.name!r}: no final velocity '
                                                 f'from the demonstrations: {error}') from None
                    values[variable] = float(
                        demonstrated[phase.variables.index(variable)])
                else:
                    values[variable] = float(value)
            final[phase.name] = values
        self._model = model
        self._final_velocities = final

    def final_velocity(self, phase: str) -> Dict[str, float]:
        """Return the final-velocity constraint imposed on a phase [m/s] (may be empty)."""
        return dict(self._final_velocities[self.spec.phase(phase).name])

    def configure(self, **changes: object) -> None:
        """Change settings (fields of :class:`ExecutorConfig`); they apply at once.

        ``rate_hz`` applies from the next phase; ``seed`` restarts the random draws.
        """
        config = replace(self.config, **changes)  # type: ignore[arg-type]
        if 'seed' in changes:
            self._rng = np.random.default_rng(config.seed)
        if self._plan is not None and (config.replan_mode != self.config.replan_mode or
                                       config.velocity_continuity
                                       != self.config.velocity_continuity):
            self._plan.replanner = self._replanner(self._plan.model, config)
        self.config = config

    # -- state ------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        """Whether a run is in progress."""
        return self._run is not None

    @property
    def phase(self) -> Optional[str]:
        """Return the running phase, or None."""
        return None if self._plan is None or self._run is None else self._plan.phase.name

    @property
    def cycle(self) -> int:
        """Return the number of the running cycle, 0-based (0 when idle)."""
        return 0 if self._run is None else self._run.cycle

    @property
    def tau(self) -> float:
        """Normalised time of the last row handed out (0 before the first)."""
        plan = self._plan
        if plan is None or plan.sent < 0:
            return 0.0
        return float(plan.taus[plan.sent])

    @property
    def replans(self) -> int:
        """Replans of the current (or last) run."""
        return 0 if self._run is None else self._run.replans

    @property
    def ball_flying(self) -> bool:
        """Whether a 'toss' was seen and no 'catch' or 'drop' since."""
        return self._state.ball_flying

    def plan(self) -> Optional[PlanView]:
        """Return the running phase's plan as read-only views, or None."""
        plan = self._plan
        if plan is None:
            return None
        views = []
        for array in (plan.times, plan.positions, plan.velocities, plan.taus,
                      plan.coefficients, plan.conditions):
            view = array.view()
            view.setflags(write=False)
            views.append(view)
        return PlanView(plan.phase.name, views[0], views[1], views[2], views[3], plan.sent + 1,
                        plan.duration, views[4], views[5])

    def drain(self) -> List[Notice]:
        """Return what happened since the last call, in order."""
        out, self._notices = self._notices, []
        return out

    # -- control ----------------------------------------------------------------------------
    def start(self, t: float, phase: Optional[str] = None, cycles: int = 1) -> None:
        """Start running the task (or one phase); a running task is stopped first.

        Parameters
        ----------
        t : float
            Now [s].
        phase : str, optional
            Run only this phase, once; default: the whole task from its first phase.
        cycles : int
            Times to run the whole task; 0 runs until :meth:`stop` (ignored with ``phase``).

        Raises
        ------
        ExecutionError
            On an unknown phase or a negative number of cycles.
        """
        if phase is not None and phase not in self.spec.phase_names:
            raise ExecutionError(f'unknown phase {phase!r}; task {self.spec.name!r} has '
                                 f'{", ".join(self.spec.phase_names)}')
        if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 0:
            raise ExecutionError(f'cycles must be an integer >= 0, got {cycles!r}')
        if self._run is not None:
            self.stop(t, 'restarted')
        self._machine.reset(phase=phase if phase is not None else self.spec.phases[0].name)
        self._state.fed_time = -math.inf
        self._state.events = []
        self._run = _Run(single_phase=phase, cycles=cycles)

    def stop(self, t: float, message: str = 'stopped') -> None:
        """Stop the run; the arm holds the last setpoint.

        Parameters
        ----------
        t : float
            Now [s].
        message : str
            Why (reported in the :class:`FinishedNotice`).
        """
        if self._run is None:
            return
        if self._plan is not None and self._run.phase_started:
            self._notices.append(PhaseNotice('end', self._plan.phase.name, self._phase_count - 1,
                                             t, 'stopped', self._plan.phase.conditions,
                                             self._plan.conditions.copy()))
        self._finish(t, False, message)

    # -- inputs -----------------------------------------------------------------------------
    def on_pose(self, t: float, position: ArrayLike) -> None:
        """Take the arm's reported position: it feeds the end criteria.

        Parameters
        ----------
        t : float
            Time of the measurement [s].
        position : array_like, shape (3,)
            ``[x, y, z]`` [m].
        """
        p = np.asarray(position, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ExecutionError(f'pose: expected a finite [x, y, z], got {p.tolist()}')
        self._state.pose = p
        self._state.pose_time = float(t)
        if self._run is not None:
            self._feed(float(t), p)

    def on_event(self, t: float, name: str) -> None:
        """Take a world event ('toss', 'catch', 'drop', ...) for the end criteria.

        Parameters
        ----------
        t : float
            [s].
        name : str
            Event name.
        """
        state = self._state
        if name == 'toss':
            state.ball_flying = True
            state.world_target = None
            if t - state.recent_target_time <= _TARGET_OVERTAKE_S:
                state.world_target = state.recent_target
        elif name in ('catch', 'drop'):
            state.ball_flying = False
            state.world_target = None
        if self._run is not None:
            state.events.append(name)

    def on_target(self, t: float, point: ArrayLike, reach_time: Optional[float] = None) -> bool:
        """Take a new end point for the running phase, or the world's catch point.

        While the ball flies (after a 'toss' event, before 'catch' or 'drop') a target is the
        point the phase with the ``world`` duration rule must reach: it is kept for that phase's
        start and replans it when it is running.  Otherwise it replans the running phase.

        Parameters
        ----------
        t : float
            Now [s].
        point : array_like, shape (3,)
            ``[x, y, z]`` [m].
        reach_time : float, optional
            When the point should be reached [s]; None or not after ``t``: keep the planned
            end time.

        Returns
        -------
        bool
            Whether the running plan changed.
        """
        p = np.asarray(point, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ExecutionError(f'target: expected a finite [x, y, z], got {p.tolist()}')
        when = None if reach_time is None or not reach_time > t else float(reach_time)
        running = self.phase
        if self._state.ball_flying and self._world_phase is not None:
            self._state.world_target = _WorldTarget(p, when)
            if running != self._world_phase:
                return False
        elif self._world_phase is not None:
            self._state.recent_target = _WorldTarget(p, when)
            self._state.recent_target_time = float(t)
        if self._plan is None or self._run is None or not self._run.phase_started:
            return False
        return self._replan_target(self._plan, t, p, when)

    def on_tracking_error(self, t: float, error: ArrayLike) -> bool:
        """Take a tracking error (desired minus actual): above the threshold, replan from the arm.

        Parameters
        ----------
        t : float
            Now [s].
        error : array_like, shape (3,)
            [m].

        Returns
        -------
        bool
            Whether the plan was restarted from the actual state.
        """
        e = np.asarray(error, dtype=float).reshape(3)
        plan = self._plan
        config = self.config
        if plan is None or self._run is None or not np.all(np.isfinite(e)):
            return False
        if float(np.linalg.norm(e[plan.axes])) <= config.tracking_error_threshold_m:
            return False
        if t - self._state.last_tracking_replan < config.replan_min_interval_s:
            return False
        if not self._can_replan(plan):
            return False
        anchor = max(plan.sent, 0)
        pose = self._state.pose
        if pose is not None and self._pose_fresh(t):
            actual = pose
        else:
            actual = plan.positions[anchor] - e
        self._correct(plan, actual[plan.axes] - plan.positions[anchor, plan.axes], None, None)
        self._state.last_tracking_replan = t
        self._notices.append(PlanNotice(plan.phase.name, 'tracking_error', t))
        return True

    # -- the tick ---------------------------------------------------------------------------
    def step(self, t: float) -> Optional[Setpoint]:
        """Return the setpoint for now.

        Parameters
        ----------
        t : float
            Now [s], non-decreasing.

        Returns
        -------
        Setpoint or None
            None before the first phase has started (nothing to send yet).
        """
        fallback = self._run is not None and not self._pose_fresh(t)
        if fallback and self._run is not None and not self._run.phase_started:
            # The phase starts on this sample: where the arm is believed to be.
            start = self._current_position()
            if start is not None:
                self._feed(t, start)
        plan = self._plan
        if self._run is None or plan is None or not self._run.phase_started:
            if self._hold is None:
                return None
            return Setpoint(self._hold, self._zero, '', 1.0, self.cycle)
        k = int(np.searchsorted(plan.times, t + 0.5 / self.config.rate_hz, side='right')) - 1
        last = plan.times.shape[0] - 1
        k = min(max(k, plan.sent, 0), last)
        plan.sent = k
        # Past the end (waiting for an end criterion such as a catch): hold still.
        holding = k == last and t > plan.end_time + 1.0 / self.config.rate_hz
        velocity = self._zero if holding else plan.velocities[k]
        setpoint = Setpoint(plan.positions[k], velocity, plan.phase.name, float(plan.taus[k]),
                            self._run.cycle)
        if fallback:
            # The end criteria see the plan's rows up to the one sent now (so the row at
            # tau = 1 is always sent), each at its own time: the same uniform samples however
            # late the ticks come (the filter then also reuses its least-squares operator).
            first = int(np.searchsorted(plan.times, self._state.fed_time, side='right'))
            for row in range(first, k + 1):
                self._feed(float(plan.times[row]), plan.positions[row])
                if self._plan is not plan:
                    break       # the phase ended on this row
            else:
                if holding:
                    # Past the plan, time still runs for an event or a timeout.
                    self._feed(t, plan.positions[k])
        return setpoint

    # -- internals: feeding the state machine -----------------------------------------------
    def _pose_fresh(self, t: float) -> bool:
        return t - self._state.pose_time <= self.config.pose_timeout_s

    def _current_position(self) -> Optional[FloatArray]:
        plan = self._plan
        if plan is not None and self._run is not None and self._run.phase_started:
            return plan.positions[max(plan.sent, 0)]
        if self._hold is not None:
            return self._hold
        if self._state.pose is not None:
            return self._state.pose
        # Nothing known about the arm: start where the demonstrations started.
        first = self.spec.phase(self._machine.phase or self.spec.phases[0].name)
        model = self._model[first.name]
        start = np.zeros(3)
        for name, value in zip(model.condition_names, model.training.conditions_mean):
            prefix, _, component = name.rpartition('.')
            if prefix == 'start':
                start[_AXIS[component]] = value
        return start

    def _feed(self, t: float, position: FloatArray) -> None:
        state = self._state
        if not t > state.fed_time:
            return      # the machine only moves forward; a late or repeated sample is dropped
        state.fed_time = t
        events, state.events = state.events, []
        for output in self._machine.update(t, position, events):
            run = self._run
            if run is None:
                return
            if isinstance(output, Boundary):
                if output.kind == 'end':
                    self._phase_ended(run, output)
                else:
                    self._phase_started(run, output)

    def _phase_ended(self, run: _Run, boundary: Boundary) -> None:
        self._notices.append(PhaseNotice('end', boundary.phase, self._phase_count - 1,
                                         boundary.time, boundary.reason,
                                         boundary.condition_names,
                                         np.array(boundary.conditions)))
        if self._plan is not None:
            self._hold = self._plan.positions[max(self._plan.sent, 0)].copy()
        run.phase_started = False
        if run.single_phase is not None:
            run.cycles_completed = 1
            self._finish(boundary.time, True, f'phase {boundary.phase!r} done '
                         f'({boundary.reason})')
            return
        if boundary.phase == self.spec.phases[-1].name:
            run.cycles_completed += 1
            if run.cycles and run.cycles_completed >= run.cycles:
                self._finish(boundary.time, True, f'{run.cycles_completed} cycle(s) done')
                return
            run.cycle += 1

    def _phase_started(self, run: _Run, boundary: Boundary) -> None:
        plan = self._new_plan(boundary)
        self._plan = plan
        run.phase_started = True
        self._notices.append(PhaseNotice('start', boundary.phase, self._phase_count,
                                         boundary.time, '', plan.phase.conditions,
                                         plan.conditions.copy()))
        self._phase_count += 1
        far = tuple(outside_training(plan.model, plan.conditions, margin=_FAR_OUTSIDE))
        self._notices.append(PlanNotice(boundary.phase, 'start', boundary.time, far))

    def _finish(self, t: float, success: bool, message: str) -> None:
        run = self._run
        if run is None:
            return
        if self._plan is not None:
            self._hold = self._plan.positions[max(self._plan.sent, 0)].copy()
        self._notices.append(FinishedNotice(t, success, message, run.cycles_completed,
                                            run.replans))
        self._run = None
        self._plan = None

    # -- internals: planning ----------------------------------------------------------------
    def _replanner(self, model: PhaseModel, config: ExecutorConfig) -> Replanner:
        return model.replanner(config.replan_mode, config.velocity_continuity)

    def _new_plan(self, boundary: Boundary) -> _Plan:
        spec = self.spec.phase(boundary.phase)
        model = self._model[spec.name]
        names = model.condition_names
        start = np.array(boundary.position, dtype=float)
        hold = self._hold
        if hold is not None and (np.linalg.norm(start - hold)
                                 <= self.config.tracking_error_threshold_m):
            # The arm is where it was sent, up to its lag: go on from the last setpoint, so a
            # hand-off never makes the setpoint jump back by the lag.  A larger deviation is a
            # tracking error, and the phase starts from the arm.
            start = hold.copy()
        values: Dict[str, float] = {}
        world = self._state.world_target if spec.name == self._world_phase else None
        for name in names:
            prefix, _, component = name.rpartition('.')
            if prefix == 'start':
                values[name] = float(start[_AXIS[component]])
            elif prefix == 'end' and world is not None:
                values[name] = float(world.point[_AXIS[component]])
            elif prefix not in ('start', 'end'):
                known = self._machine.target(prefix)
                if known is not None and math.isfinite(known[_AXIS[component]]):
                    values[name] = float(known[_AXIS[component]])
        values.update(draw_conditions(model, self._rng, [n for n in names if n not in values]))
        q = np.array([values[n] for n in names])
        duration = self._duration(spec, model, q, boundary.time, world)
        constraint = self._final_velocities[spec.name]
        if constraint:
            result = model.constrain_final_velocity(q, duration, constraint,
                                                    free=spec.free_conditions)
            q, p = result.conditions, result.coefficients
        else:
            p = model.coefficients(q)
        times = _grid(boundary.time, duration, self.config.rate_hz)
        taus = (times - boundary.time) / duration
        taus[-1] = 1.0
        phi, dphi, _ = basis_all(taus, model.n_harmonics)
        axes = [_AXIS[v] for v in spec.variables]
        positions = np.tile(start, (times.shape[0], 1))
        velocities = np.zeros_like(positions)
        plan = _Plan(spec, model, axes, duration, p, q, times, taus, phi, dphi, positions,
                     velocities, self._replanner(model, self.config))
        plan.fill(0)
        self._machine.set_duration(duration)
        self._set_machine_target(plan)
        return plan

    def _duration(self, spec: PhaseSpec, model: PhaseModel, q: FloatArray, t: float,
                  world: Optional[_WorldTarget]) -> float:
        summary = model.training
        if spec.duration == 'world' and world is not None and world.reach_time is not None:
            return max(world.reach_time - t, _MIN_DURATION_S)
        if spec.duration == 'regressed':
            try:
                return max(model.duration_for(q), _MIN_DURATION_S)
            except ModelError:
                pass    # far outside the training: fall back to the observed range
        return max(float(self._rng.uniform(summary.durations_min, summary.durations_max)),
                   _MIN_DURATION_S)

    def _set_machine_target(self, plan: _Plan) -> None:
        if not plan.phase.criteria('position_reached'):
            return
        end = plan.positions[-1].copy()
        self._machine.set_target(plan.phase.name, end)

    def _can_replan(self, plan: _Plan) -> bool:
        anchor = max(plan.sent, 0)
        return (plan.sent + 1 < plan.times.shape[0] and plan.taus[anchor] < 1.0
                and plan.end_time - plan.times[anchor] >= self.config.min_replan_horizon_s)

    def _replan_target(self, plan: _Plan, t: float, point: FloatArray,
                       reach_time: Optional[float]) -> bool:
        config = self.config
        change = point[plan.axes] - plan.positions[-1, plan.axes]
        retime = (reach_time is not None
                  and abs(reach_time - plan.end_time) > 1.0 / config.rate_hz)
        if float(np.linalg.norm(change)) <= config.target_deadband_m and not retime:
            return False
        if not self._can_replan(plan):
            return False
        if retime and reach_time is not None \
                and reach_time - plan.times[max(plan.sent, 0)] < config.min_replan_horizon_s:
            return False
        self._correct(plan, None, change, reach_time if retime else None)
        self._set_machine_target(plan)
        self._notices.append(PlanNotice(plan.phase.name, 'target', t))
        return True

    def _correct(self, plan: _Plan, deviation: Optional[FloatArray],
                 change: Optional[FloatArray], reach_time: Optional[float]) -> None:
        """Replan the rows not sent yet (eq. 10), re-timing them when ``reach_time`` is given.

        The new plan starts at the last row sent (tau_1 there): it passes through that row's
        position plus ``deviation``, with its velocity when continuity is on, so the very next
        row already follows the new plan.  Before anything was sent, tau_1 = 0.
        """
        anchor = max(plan.sent, 0)
        first = plan.sent + 1
        tau1 = float(plan.taus[anchor])
        result = plan.replanner.correct(plan.coefficients, tau1, deviation, change,
                                        plan.conditions)
        p = result.coefficients
        if result.conditions is not None:
            plan.conditions = result.conditions
        if reach_time is None:
            plan.coefficients = p
            plan.fill(first)
        else:
            t1 = float(plan.times[anchor])
            duration = (reach_time - t1) / (1.0 - tau1)
            if self.config.velocity_continuity:
                # Same velocity in m/s at the hand-off: y'(tau_1) / T' = y'(tau_1) / T.
                slope = basis_derivative(tau1, plan.model.n_harmonics)[0] @ p
                p = p + _velocity_correction(tau1, plan.model.n_harmonics,
                                             slope * (duration / plan.duration - 1.0))
            rest = t1 + sample_times(reach_time - t1, self.config.rate_hz)
            taus = tau1 + (rest - t1) / duration
            taus[-1] = 1.0
            # The anchor row (rest[0] = t1) stays as it was sent, unless nothing was sent.
            rest, taus = rest[first - anchor:], taus[first - anchor:]
            phi, dphi, _ = basis_all(taus, plan.model.n_harmonics)
            plan.times = np.concatenate([plan.times[:first], rest])
            plan.taus = np.concatenate([plan.taus[:first], taus])
            plan.phi = np.concatenate([plan.phi[:first], phi])
            plan.dphi = np.concatenate([plan.dphi[:first], dphi])
            base = plan.positions[anchor]
            plan.positions = np.concatenate([plan.positions[:first],
                                             np.tile(base, (rest.shape[0], 1))])
            plan.velocities = np.concatenate([plan.velocities[:first],
                                              np.zeros((rest.shape[0], 3))])
            plan.duration = duration
            plan.coefficients = p
            plan.fill(first)
            self._machine.set_duration(plan.end_time - float(plan.times[0]))
        if self._run is not None:
            self._run.replans += 1


def _velocity_correction(tau1: float, n_harmonics: int, slope_change: FloatArray) -> FloatArray:
    """Minimum-norm Delta P changing only the tau-slope at tau_1, not y(tau_1) nor y(1).

    The replanner keeps the slope; re-timing a phase needs a given change of it instead.

    Parameters
    ----------
    tau1 : float
        Normalised time of the hand-off.
    n_harmonics : int
        N.
    slope_change : ndarray, shape (d,)
        Wanted change of dy/dtau at tau_1 [m].

    Returns
    -------
    ndarray, shape (N + 2, d)
    """
    rows = np.vstack([basis(tau1, n_harmonics), basis(1.0, n_harmonics),
                      basis_derivative(tau1, n_harmonics)])
    rhs = np.zeros((3, slope_change.shape[0]))
    rhs[2] = slope_change
    return np.asarray(np.linalg.lstsq(rows, rhs, rcond=None)[0])
