"""What goes into and out of the task executor: its settings, setpoints, notices, plan views.

Nothing here knows about ROS: times are seconds on any clock shared by all inputs, positions
``[x, y, z]`` [m].
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Callable, NamedTuple, Sequence, Tuple

import numpy as np
from numpy.typing import NDArray

from .conditions import ExecutionError
from .limits import Limits
from .replanning import DEFAULT_REPLAN_MODE, REPLAN_MODES

__all__ = ['ExecutorConfig', 'Setpoint', 'PhaseNotice', 'PlanNotice', 'RefusedNotice',
           'TargetNotice', 'FinishedNotice', 'Notice', 'PlanView', 'PlanVerdict', 'PlanCheck']

FloatArray = NDArray[np.float64]
# The corners of no workspace.
_NO_MIN = (-math.inf, -math.inf, -math.inf)
_NO_MAX = (math.inf, math.inf, math.inf)


@dataclass(frozen=True)
class ExecutorConfig:
    """Settings of a :class:`TaskExecutor` (the trajectory server's parameters).

    Attributes
    ----------
    rate_hz : float
        Setpoint rate [Hz]; the grid each phase is sampled on.
    replan_mode : str
        ``'smooth'`` (the least acceleration energy of the change; the default), ``'minimal'``
        (eq. 10 as printed) or ``'hyperplane'`` (Delta P = F Delta Q).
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
    pose_silence_stop_s : float
        Safe stop: a run whose arm pose, once heard, stays silent this long [s] is stopped and
        the arm held at the last setpoint (0: off).  Shorter gaps are bridged by the
        ``pose_timeout_s`` fallback, so it must be at least twice ``pose_timeout_s``.
    tracking_error_stop_m : float
        Safe stop: a tracking error above this [m] (norm over the phase's variables) for
        ``tracking_error_stop_s`` stops the run (0: off); above ``tracking_error_threshold_m``
        (which replans from the arm).
    tracking_error_stop_s : float
        How long the tracking error must stay above ``tracking_error_stop_m`` [s].
    handoff_lead_s : float
        How far ahead of now a replan takes over [s].  0: at the last row handed out by
        :meth:`~motion_model.core.execution.TaskExecutor.step` (a setpoint stream, where
        nothing later was sent).  When the arm executes whole trajectories, it is already
        executing the rows after that: the new plan then starts at the first row at least this
        far in the future, the rows before it stay as they were sent, and the node sends the
        plan from that row on (long enough ahead for the message to arrive).
    max_velocity : float
        Largest speed of the hand [m/s] (the norm over the phase's variables) a plan may have;
        0: no limit.
    max_acceleration : float
        Largest acceleration of the hand [m/s^2]; 0: no limit.
    max_time_scale : float
        A plan or replan beyond ``max_velocity`` or ``max_acceleration`` is re-timed, the rest
        of its phase at most this many times longer (>= 1), before it is refused.  Not in the
        phase whose end the world sets: there a replan keeps the largest share of its change
        that meets the limits (see :func:`~motion_model.core.phase_plan.fit_limits`).
    executes_trajectories : bool
        The arm executes whole trajectories (the server's trajectory output), not a stream of
        the setpoints :meth:`~motion_model.core.execution.TaskExecutor.step` hands out: it has
        every row of the plan, so the row due at a time counts as handed out then, however
        seldom the ticks come (a tracking error's deviation, the hold at a phase's end or a
        stop read it).
    workspace_min, workspace_max : tuple of 3 floats
        The corners ``[x, y, z]`` [m] of the box a target must lie in (faces included), in the
        frame of the positions; a target outside it is refused and nothing is planned toward
        it (:meth:`TaskExecutor.on_target <motion_model.core.execution.TaskExecutor.on_target>`).
        ``-inf`` / ``inf``: no bound on that axis (the default: no workspace).
    """

    rate_hz: float = 200.0
    replan_mode: str = DEFAULT_REPLAN_MODE
    velocity_continuity: bool = True
    tracking_error_threshold_m: float = 0.1
    pose_timeout_s: float = 0.1
    replan_min_interval_s: float = 0.1
    min_replan_horizon_s: float = 0.05
    target_deadband_m: float = 1e-4
    seed: int = 0
    handoff_lead_s: float = 0.0
    pose_silence_stop_s: float = 0.0
    tracking_error_stop_m: float = 0.0
    tracking_error_stop_s: float = 0.2
    max_velocity: float = 0.0
    max_acceleration: float = 0.0
    max_time_scale: float = 4.0
    executes_trajectories: bool = False
    workspace_min: Tuple[float, float, float] = _NO_MIN
    workspace_max: Tuple[float, float, float] = _NO_MAX

    @property
    def limits(self) -> Limits | None:
        """Return the hand's limits, ``inf`` for one that is off; None when both are off."""
        if self.max_velocity <= 0.0 and self.max_acceleration <= 0.0:
            return None
        return Limits(self.max_velocity if self.max_velocity > 0.0 else math.inf,
                      self.max_acceleration if self.max_acceleration > 0.0 else math.inf)

    def __post_init__(self) -> None:
        """Check every field; :class:`ExecutionError` names the first bad one."""
        checks: Sequence[Tuple[str, float, float, float]] = (
            ('rate_hz', self.rate_hz, 1.0, 10_000.0),
            ('tracking_error_threshold_m', self.tracking_error_threshold_m, 1e-6, 10.0),
            ('pose_timeout_s', self.pose_timeout_s, 1e-4, 3600.0),
            ('replan_min_interval_s', self.replan_min_interval_s, 0.0, 3600.0),
            ('min_replan_horizon_s', self.min_replan_horizon_s, 0.0, 3600.0),
            ('target_deadband_m', self.target_deadband_m, 0.0, 10.0),
            ('handoff_lead_s', self.handoff_lead_s, 0.0, 10.0),
            ('pose_silence_stop_s', self.pose_silence_stop_s, 0.0, 3600.0),
            ('tracking_error_stop_m', self.tracking_error_stop_m, 0.0, 10.0),
            ('tracking_error_stop_s', self.tracking_error_stop_s, 0.0, 3600.0),
            ('max_velocity', self.max_velocity, 0.0, 1e3),
            ('max_acceleration', self.max_acceleration, 0.0, 1e5),
            ('max_time_scale', self.max_time_scale, 1.0, 100.0),
        )
        for name, value, low, high in checks:
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or not low <= value <= high:
                raise ExecutionError(f'{name} must be a number in [{low:g}, {high:g}], got '
                                     f'{value!r}')
        if 0.0 < self.pose_silence_stop_s < 2.0 * self.pose_timeout_s:
            # Between the two the criteria would see the plan for most of the silence: the
            # fallback is for short gaps, the stop for an arm that is gone.
            raise ExecutionError(f'pose_silence_stop_s ({self.pose_silence_stop_s:g} s) must be '
                                 f'0 (off) or at least twice pose_timeout_s '
                                 f'({self.pose_timeout_s:g} s)')
        if 0.0 < self.tracking_error_stop_m <= self.tracking_error_threshold_m:
            raise ExecutionError(f'tracking_error_stop_m ({self.tracking_error_stop_m:g} m) must '
                                 f'be 0 (off) or above tracking_error_threshold_m '
                                 f'({self.tracking_error_threshold_m:g} m)')
        for name in ('workspace_min', 'workspace_max'):
            # Stored as floats: a ROS parameter hands over a list (an array.array of doubles).
            object.__setattr__(self, name, _corner(name, getattr(self, name)))
        corners = zip(self.workspace_min, self.workspace_max)
        if any(a > b or a == math.inf or b == -math.inf for a, b in corners):
            raise ExecutionError(f'workspace_min {list(self.workspace_min)} must not exceed '
                                 f'workspace_max {list(self.workspace_max)} on any axis (and is '
                                 'finite or -inf, workspace_max finite or inf)')
        if self.replan_mode not in REPLAN_MODES:
            raise ExecutionError(f'replan_mode must be one of {", ".join(REPLAN_MODES)}, got '
                                 f'{self.replan_mode!r}')


def _corner(name: str, value: Any) -> Tuple[float, float, float]:
    """Return a workspace corner as 3 floats; ExecutionError naming `name` if it is not."""
    try:
        values: Tuple[Any, ...] = tuple(value)
    except TypeError:
        values = ()
    if len(values) != 3 or any(isinstance(v, bool) or not isinstance(v, (int, float))
                               or math.isnan(v) for v in values):
        raise ExecutionError(f'{name} must be 3 numbers [x, y, z] [m] (-inf / inf: no bound), '
                             f'got {value!r}')
    return float(values[0]), float(values[1]), float(values[2])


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
    time : float
        When it applies [s]: its plan row's time (the row nearest to the tick, so a late tick
        does not put the row's position at the tick's time), the tick's while holding; never
        earlier than the setpoint before.
    """

    position: FloatArray
    velocity: FloatArray
    phase: str
    tau: float
    cycle: int
    time: float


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
    """The plan of the running phase changed (it started, or a replan), or a replan was refused."""

    phase: str
    #: 'start', 'target' or 'tracking_error'; 'refused': a replan that the plan check refused
    #: (the plan before it stays, ``message`` says why).
    cause: str
    time: float
    #: At a start: the conditions farther outside the training range than its width, as
    #: ``'<name>=<value> (training <min>..<max>)'``: there the model extrapolates, and a plan
    #: can be far from anything demonstrated (a target out of reach, an ill-conditioned
    #: final-velocity constraint).
    far_outside: Tuple[str, ...] = ()
    #: What the plan check said: why a plan was re-timed or refused ('' when it passed).
    message: str = ''


class RefusedNotice(NamedTuple):
    """A phase of a whole-task run could not start: its plan was refused, the run goes on.

    Nothing of the phase was sent; the arm holds the last setpoint (:attr:`TaskExecutor.hold
    <motion_model.core.execution.TaskExecutor.hold>`), the cycle counts as done (its ball lost),
    and the next cycle starts from where the arm is once no ball flies.
    """

    phase: str
    time: float
    #: The cycle it belonged to (0-based).
    cycle: int
    #: Why: the limit, the joint, or what else made the plan infeasible.
    reason: str


class TargetNotice(NamedTuple):
    """A target was refused, or dropped as stale: nothing was planned toward it."""

    time: float
    #: The target as given, ``[x, y, z]`` [m].
    point: Tuple[float, float, float]
    reason: str
    #: False: refused (outside the workspace, or not finite).  True: the world's catch target
    #: for a ball that already landed, overtaken by the event (said once per landing).
    stale: bool = False


class FinishedNotice(NamedTuple):
    """The run ended: all cycles done, the single phase done, or stopped."""

    time: float
    success: bool
    message: str
    cycles_completed: int
    replans: int
    #: Stopped by the executor itself (the arm's pose silent, or a sustained tracking error):
    #: the arm holds the last setpoint with zero velocity.
    safe_stop: bool = False
    #: A single-phase run whose phase the plan check refused (a limit): nothing was sent.
    refused: bool = False
    #: The phase starts refused in a whole-task run (which went on), each as
    #: ``'cycle <n>, <phase>: <reason>'`` (n 1-based).
    refusals: Tuple[str, ...] = ()


Notice = PhaseNotice | PlanNotice | RefusedNotice | TargetNotice | FinishedNotice


class PlanView(NamedTuple):
    """The running phase's plan as read-only views.

    Rows before ``handed_out`` are what :meth:`~motion_model.core.execution.TaskExecutor.step`
    handed out; rows from ``handoff`` on are the latest (re)plan's (0 at a phase start): what a
    trajectory output sends, the rows before it being what the arm already has.
    """

    phase: str
    times: FloatArray           # (k,) [s]
    positions: FloatArray       # (k, 3) [m]
    velocities: FloatArray      # (k, 3) [m/s]
    taus: FloatArray            # (k,)
    handed_out: int
    duration: float
    coefficients: FloatArray
    conditions: FloatArray
    accelerations: FloatArray   # (k, 3) [m/s^2]
    handoff: int
    #: Whether the world sets the phase's end time (its duration rule is ``world``): such a
    #: plan cannot be re-timed.
    world_timed: bool


class PlanVerdict(NamedTuple):
    """What a plan check says about a plan (see :meth:`TaskExecutor.set_plan_check`).

    Attributes
    ----------
    ok : bool
        The plan may be sent.
    scale : float
        When not ok: a plan this many times slower (> 1) would pass; 1 (or less): none would,
        or the check cannot tell.
    reason : str
        When not ok: what is wrong, naming the limit (for the log and the run's end message).
    """

    ok: bool
    scale: float = 1.0
    reason: str = ''


#: A plan check: called with every new plan before it is used; see :class:`PlanVerdict`.
PlanCheck = Callable[[PlanView], PlanVerdict]
