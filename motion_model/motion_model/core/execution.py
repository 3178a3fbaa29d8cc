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
  training conditions; the free conditions move to the point closest to the training
  distribution, and with ``duration`` among them the plan takes the duration chosen there.

Each phase is sampled once, at the setpoint rate, when it starts (the basis is evaluated on the
whole grid then, :class:`~motion_model.core.phase_plan.PhasePlan`), so
:meth:`TaskExecutor.step` only picks a precomputed row, and a node can send the whole plan
(:meth:`TaskExecutor.plan`) to an arm that executes trajectories, with its predictive band
(:meth:`TaskExecutor.plan_band`, computed once per plan when asked for).  A target change
(:meth:`TaskExecutor.on_target`) or a tracking error above a threshold
(:meth:`TaskExecutor.on_tracking_error`) replans the rest of the phase with eq. 10, with tau_1
at the hand-off: the last row handed out, or with ``handoff_lead_s`` > 0 the first row at least
that far ahead (the arm is executing the rows before it).  Rows before the hand-off never
change, and the rows after it follow the new plan.  A plan check
(:meth:`TaskExecutor.set_plan_check`, e.g. the arm's joint limits) sees every new plan before
it is used: it can have it re-timed slower or refuse it.  Before that, with ``max_velocity`` or
``max_acceleration`` set, every plan and replan is made to meet the hand's limits
(:func:`~motion_model.core.phase_plan.fit_limits`): the rest of the phase is re-timed longer
(at most ``max_time_scale`` times), or, in the phase whose end the world sets (a deadline), a
replan keeps the largest share of its change that fits and says so in its notice (a new plan
there: the share of its move from holding still at the start); a plan that cannot meet them is
refused like one the check refuses.  Nothing beyond them is handed out.
A target change starts from the planned state (no jump in position; with velocity
continuity, none in velocity); a tracking error restarts the plan from the arm's actual
position (a fresh pose is compared with the row planned for its own time, so a pose that
arrives late does not count the plan's progress meanwhile as error).  A target with a time
to reach it also re-times the rest of the phase (T changes so that tau = 1 falls on that time;
with velocity continuity the velocity at the hand-off is kept in m/s, not only in tau units).

Safe stop: a run stops by itself, unsuccessfully (:attr:`FinishedNotice.safe_stop`), and the arm
holds the last setpoint handed out with zero velocity, when the arm's pose, once heard in the
run, stays silent for ``pose_silence_stop_s`` (the ``pose_timeout_s`` fallback bridges shorter
gaps, so the stop must be at least twice as long), or when the tracking error stays above
``tracking_error_stop_m`` for ``tracking_error_stop_s``.  Nothing is replanned towards a pose
that did not arrive: the next run starts from the held setpoint.

Nothing here knows about ROS: times are seconds on any clock shared by all inputs, positions
``[x, y, z]`` [m].
"""

from __future__ import annotations

from dataclasses import replace
import math
from typing import Any, Dict, List, Tuple
import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .conditions import (check_compatible, demonstrated_final_velocity, draw_conditions,
                         execution_spec, ExecutionError)
from .constraints import ConstraintWarning
from .errors import ModelError
from .execution_types import (ExecutorConfig, FinishedNotice, Notice, PhaseNotice, PlanCheck,
                              PlanNotice, PlanVerdict, PlanView, RefusedNotice, Setpoint,
                              TargetNotice)
from .phase_model import PhaseModel
from .phase_plan import fit_limits, PhasePlan
from .replanning import Replanner
from .requests import outside_training
from .run_state import InputState, Run, WorldTarget
from .segmentation import Boundary, PhaseSpec, PhaseStateMachine, TaskSpec
from .segmentation.phases import COMPONENTS, FROM_DEMONSTRATIONS
from .task_model import TaskModel

__all__ = ['ExecutionError', 'ExecutorConfig', 'Setpoint', 'PhaseNotice', 'PlanNotice',
           'RefusedNotice', 'TargetNotice', 'FinishedNotice', 'Notice', 'PlanView',
           'PlanVerdict', 'PlanCheck', 'TaskExecutor',
           'check_compatible', 'demonstrated_final_velocity', 'draw_conditions',
           'execution_spec']

FloatArray = NDArray[np.float64]
_AXIS = {c: i for i, c in enumerate(COMPONENTS)}
# How far the world's catch target and its events ('toss', 'catch', 'drop') may overtake each
# other (two topics, no order between them) [s]: a target this much older than the 'toss' is
# not the new ball's catch point, and one this soon after a 'catch' or 'drop', or due this soon
# after it, is the landed ball's.
_TARGET_OVERTAKE_S = 0.2
# After a refused phase start the arm holds at least this long before the next cycle [s]: a
# cycle refused again at once (a start the arm cannot leave) is tried a few times a second,
# not at every sample.
_REFUSED_HOLD_S = 0.25
# ...and until no ball flies (the next toss needs the ball back in the hand), but no longer
# than this [s] when no 'catch' or 'drop' says so (an event lost).
_BALL_WAIT_S = 3.0
# The shortest phase the executor will plan [s]: a ball arriving sooner is not worth a plan
# that the arm cannot follow anyway, and T must stay well away from 0.
_MIN_DURATION_S = 0.05
# A condition farther outside its training range than this many range widths is reported.
_FAR_OUTSIDE = 1.0


def _held_conditions(names: Tuple[str, ...], q: FloatArray, kept: float) -> FloatArray:
    """Return the conditions of a plan that makes only ``kept`` of its move from the start.

    Each ``end.<c>`` moves from ``start.<c>`` by that share; the other conditions stay.
    """
    out = q.copy()
    index = {name: i for i, name in enumerate(names)}
    for i, name in enumerate(names):
        prefix, _, component = name.rpartition('.')
        start = index.get(f'start.{component}')
        if prefix == 'end' and start is not None:
            out[i] = q[start] + kept * (q[i] - q[start])
    return out


def _three(values: Any) -> Tuple[float, float, float]:
    """Return ``[x, y, z]`` (a sequence or an array) as floats (ValueError unless there are 3)."""
    try:
        x, y, z = values
        return float(x), float(y), float(z)
    except (TypeError, ValueError):
        a, b, c = np.asarray(values, dtype=float).reshape(3).tolist()
        return a, b, c


def _triple(p: FloatArray) -> Tuple[float, float, float]:
    return float(p[0]), float(p[1]), float(p[2])


def _rounded(p: FloatArray) -> List[float]:
    return [round(v, 4) for v in p.tolist()]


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
                 config: ExecutorConfig | None = None) -> None:
        self.spec = spec
        self.config = config if config is not None else ExecutorConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._world_phase = next((p.name for p in spec.phases if p.duration == 'world'), None)
        self._machine = PhaseStateMachine(execution_spec(spec), synchronise=False)
        self._model = model
        self._final_velocities: Dict[str, Dict[str, float]] = {}
        self.set_model(model)
        self._plan: PhasePlan | None = None
        self._run: Run | None = None
        self._state = InputState()
        self._hold: FloatArray | None = None
        self._zero = np.zeros(3)
        self._setpoint_time = -math.inf     # when the last setpoint handed out applies [s]
        self._zero.setflags(write=False)
        self._notices: List[Notice] = []
        self._phase_count = 0
        self._check: PlanCheck | None = None
        self._plan_message = ''
        self._constraint_note = ''     # the last plan's constraint far from the training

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
            demonstrated: FloatArray | None = None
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
    def phase(self) -> str | None:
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
    def hold(self) -> FloatArray | None:
        """Return where the arm holds between runs: the last setpoint handed out, shape (3,) [m].

        None before a run has handed out a setpoint.  Read-only; it changes when a run ends.
        """
        return self._hold

    @property
    def replans(self) -> int:
        """Replans of the current (or last) run."""
        return 0 if self._run is None else self._run.replans

    @property
    def ball_flying(self) -> bool:
        """Whether a 'toss' was seen and no 'catch' or 'drop' since."""
        return self._state.ball_flying

    def plan(self) -> PlanView | None:
        """Return the running phase's plan as read-only views, or None."""
        plan = self._plan
        if plan is None:
            return None
        return plan.view()

    def plan_band(self, level: float = 0.95) -> FloatArray | None:
        """Return the half-width of the running plan's predictive band [m], or None.

        Row for row with :meth:`plan`: a new demonstration for the conditions the phase was
        planned for lies within ``positions +- band`` with probability ``level`` at each row
        (:meth:`PhasePlan.band <motion_model.core.phase_plan.PhasePlan.band>`).  Computed once
        per plan, when first asked for; a replan keeps the band's width of the plan it corrects.

        Parameters
        ----------
        level : float
            Coverage in (0, 1).

        Returns
        -------
        ndarray, shape (k, 3), or None
            Read-only; None while no phase runs.

        Raises
        ------
        motion_model.core.errors.NotFittedError
            When the phase model has no residual covariance (a model file without it).
        """
        plan = self._plan
        if plan is None:
            return None
        return plan.band(level)

    def set_plan_check(self, check: PlanCheck | None) -> None:
        """Check every new plan before it is used (None: no check).

        A plan that fails is re-timed ``verdict.scale`` times slower and checked again, except
        in the phase whose end time the world sets; one that still fails (or cannot be
        re-timed) is refused: at a phase start the run ends (unsuccessfully, with the reason),
        a refused replan leaves the plan as it was (a :class:`PlanNotice` with cause
        ``'refused'`` says why).  A re-timed plan's notice carries the reason too.
        """
        self._check = check

    def drain(self) -> List[Notice]:
        """Return what happened since the last call, in order."""
        out, self._notices = self._notices, []
        return out

    # -- control ----------------------------------------------------------------------------
    def start(self, t: float, phase: str | None = None, cycles: int = 1) -> None:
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
        # Once an arm has reported, no run goes on without it (a run that starts while it is
        # silent stops at once); an arm that never reported runs on its setpoints.
        self._run = Run(single_phase=phase, cycles=cycles,
                        pose_heard=self._state.pose is not None)

    def stop(self, t: float, message: str = 'stopped') -> None:
        """Stop the run; the arm holds the last setpoint.

        Parameters
        ----------
        t : float
            Now [s].
        message : str
            Why (reported in the :class:`FinishedNotice`).
        """
        self._halt(t, message, False)

    def _halt(self, t: float, message: str, safe_stop: bool) -> None:
        if self._run is None:
            return
        self._follow_clock(t)
        if self._plan is not None and self._run.phase_started:
            self._notices.append(PhaseNotice('end', self._plan.phase.name, self._phase_count - 1,
                                             t, 'stopped', self._plan.phase.conditions,
                                             self._plan.conditions.copy()))
        self._finish(t, False, message, safe_stop)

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
        x, y, z = _three(position)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise ExecutionError(f'pose: expected a finite [x, y, z], got {[x, y, z]}')
        p = np.array((x, y, z))
        self._state.pose = p
        self._state.pose_time = float(t)
        if self._run is not None:
            self._run.pose_heard = True
            self._follow_clock(float(t))
            self._feed(float(t), p)

    def on_event(self, t: float, name: str, stamp: float | None = None) -> None:
        """Take a world event ('toss', 'catch', 'drop', ...) for the end criteria.

        Parameters
        ----------
        t : float
            Now [s].
        name : str
            Event name.
        stamp : float, optional
            When the world says it happened [s] (default `t`): a 'catch' or 'drop' stamped
            earlier than it arrives makes the targets for that flight stale from then on.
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
            state.landed_time = float(t)
            state.landed_stamp = float(t if stamp is None else min(stamp, t))
            state.stale_said = False
        if self._run is not None:
            state.events.append(name)

    def on_target(self, t: float, point: ArrayLike, reach_time: float | None = None) -> bool:
        """Take a new end point for the running phase, or the world's catch point.

        While the ball flies (after a 'toss' event, before 'catch' or 'drop') a target is the
        point the phase with the ``world`` duration rule must reach: it is kept for that phase's
        start and replans it when it is running.  Otherwise it replans the running phase;
        except, in a task with a world-timed phase, a target that arrives within
        ``_TARGET_OVERTAKE_S`` after a 'catch' or 'drop', or is due no later than that after
        it: the world's catch target for the ball that just landed, overtaken by the event
        (two topics), is dropped (a :class:`TargetNotice` with ``stale`` says so, once per
        landing).  A target that is not finite, or outside the workspace
        (``workspace_min``..``workspace_max``), is refused: a :class:`TargetNotice` says why,
        and nothing is planned toward it.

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
        refusal = self._outside_workspace(p)
        if refusal:
            self._notices.append(TargetNotice(float(t), _triple(p), refusal))
            return False
        state = self._state
        if not state.ball_flying and self._world_phase is not None and (
                t - state.landed_time <= _TARGET_OVERTAKE_S
                or (reach_time is not None
                    and reach_time <= state.landed_stamp + _TARGET_OVERTAKE_S)):
            if not state.stale_said:
                state.stale_said = True
                due = ('' if reach_time is None
                       else f', due {reach_time - state.landed_stamp:+.3f} s from it')
                self._notices.append(TargetNotice(
                    float(t), _triple(p), f'target {_rounded(p)} m came '
                    f'{t - state.landed_time:.3f} s after the catch or drop{due}: the landed '
                    "ball's catch point, overtaken by the event: dropped, as the later ones for "
                    'that ball will be', stale=True))
            return False
        when = None if reach_time is None or not reach_time > t else float(reach_time)
        running = self.phase
        if state.ball_flying and self._world_phase is not None:
            state.world_target = WorldTarget(p, when)
            if running != self._world_phase:
                return False
        elif self._world_phase is not None:
            state.recent_target = WorldTarget(p, when)
            state.recent_target_time = float(t)
        if self._plan is None or self._run is None or not self._run.phase_started:
            return False
        self._follow_clock(float(t))
        return self._replan_target(self._plan, t, p, when)

    def _outside_workspace(self, p: FloatArray) -> str:
        """Say why target `p` is refused: not finite, or outside the workspace ('' if not)."""
        if not np.all(np.isfinite(p)):
            return f'target {p.tolist()} is not finite'
        low, high = self.config.workspace_min, self.config.workspace_max
        out = [f'{axis} {v:.4g} {"below" if v < lo else "above"} {lo if v < lo else hi:g}'
               for axis, v, lo, hi in zip('xyz', p.tolist(), low, high) if not lo <= v <= hi]
        if not out:
            return ''
        box = ', '.join(f'{axis} {lo:g}..{hi:g}' for axis, lo, hi in zip('xyz', low, high))
        return (f'target {_rounded(p)} m is outside the workspace ({box} m): '
                + ', '.join(out))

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
            Whether the plan was restarted from the actual state, or the run stopped: above
            ``tracking_error_stop_m`` for ``tracking_error_stop_s`` it ends with a safe stop.
        """
        run = self._run
        if run is None:
            return False
        components = _three(error)
        if not all(math.isfinite(c) for c in components):
            return False
        plan = self._plan
        config = self.config
        # Per sample at the arm's rate, usually below every threshold: in floats, not numpy.
        size = math.sqrt(sum(c * c for c in components) if plan is None
                         else sum(components[axis] ** 2 for axis in plan.axes))
        if config.tracking_error_stop_m > 0.0:
            if size <= config.tracking_error_stop_m:
                run.error_above_since = None
            else:
                if run.error_above_since is None:
                    run.error_above_since = float(t)
                if t - run.error_above_since >= config.tracking_error_stop_s:
                    self._halt(t, f'safe stop: tracking error {size:.3f} m above '
                               f'tracking_error_stop_m ({config.tracking_error_stop_m:g} m) for '
                               f'{t - run.error_above_since:.3f} s (tracking_error_stop_s '
                               f'{config.tracking_error_stop_s:g} s)', True)
                    return True
        if plan is None or size <= config.tracking_error_threshold_m:
            return False
        if t - self._state.last_tracking_replan < config.replan_min_interval_s:
            return False
        anchor = plan.anchor(t, config.handoff_lead_s)
        if not plan.can_replan(anchor, config.min_replan_horizon_s):
            return False
        # The deviation carried to the hand-off: the arm's pose against the row planned for
        # the pose's own time (a pose that arrives late must not count the plan's progress
        # since it was measured as error), else the error against the row sent now.
        self._follow_clock(float(t))
        now = max(plan.sent, 0)
        pose = self._state.pose
        if pose is not None and self._pose_fresh(t):
            at = int(np.searchsorted(plan.times, self._state.pose_time
                                     + 0.5 / self.config.rate_hz, side='right')) - 1
            row = min(max(at, 0), now)
            deviation = pose[plan.axes] - plan.positions[row, plan.axes]
        else:
            deviation = -np.array(components)[plan.axes]
        self._state.last_tracking_replan = t
        return self._replan(plan, t, 'tracking_error', anchor, deviation, None, None)

    # -- the tick ---------------------------------------------------------------------------
    def step(self, t: float) -> Setpoint | None:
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
        run = self._run
        stop_after = self.config.pose_silence_stop_s
        if run is not None and run.pose_heard and stop_after > 0.0 \
                and t - self._state.pose_time > stop_after:
            # Checked before the plan moves on: the hold is the last setpoint handed out.
            self._halt(t, f'safe stop: no ee_pose for {t - self._state.pose_time:.3f} s '
                       f'(pose_silence_stop_s {stop_after:g} s)', True)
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
            return Setpoint(self._hold, self._zero, '', 1.0, self.cycle, self._applies(t))
        k = plan.sent = self._row_at(plan, t)
        last = plan.times.shape[0] - 1
        # Past the end (waiting for an end criterion such as a catch): hold still.
        holding = k == last and t > plan.end_time + 1.0 / self.config.rate_hz
        velocity = self._zero if holding else plan.velocities[k]
        setpoint = Setpoint(plan.positions[k], velocity, plan.phase.name, float(plan.taus[k]),
                            self._run.cycle,
                            self._applies(t if holding else float(plan.times[k])))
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
    def _applies(self, t: float) -> float:
        # A new phase's grid starts at its boundary sample, up to a row off the last one's.
        self._setpoint_time = max(self._setpoint_time, t)
        return self._setpoint_time

    def _row_at(self, plan: PhasePlan, t: float) -> int:
        """Return the row due at `t`: the nearest on the grid, never before one handed out."""
        k = int(np.searchsorted(plan.times, t + 0.5 / self.config.rate_hz, side='right')) - 1
        return min(max(k, plan.sent, 0), len(plan.times) - 1)

    def _follow_clock(self, t: float) -> None:
        """When the arm executes whole trajectories, count the row it executes at `t` as sent.

        Such an arm has every row of the plan, whenever :meth:`step` last ran: what reads
        ``sent`` (a tracking error's deviation, the hold at a phase's end, a stop) then reads
        the clock's row, not a tick's, however seldom or late the ticks come.  A setpoint
        stream has only the rows the ticks handed out.
        """
        plan = self._plan
        if (self.config.executes_trajectories and plan is not None and self._run is not None
                and self._run.phase_started):
            plan.sent = self._row_at(plan, t)

    def _pose_fresh(self, t: float) -> bool:
        return t - self._state.pose_time <= self.config.pose_timeout_s

    def _current_position(self) -> FloatArray | None:
        plan = self._plan
        if plan is not None and self._run is not None and self._run.phase_started:
            row: FloatArray = plan.positions[max(plan.sent, 0)]   # numpy types a row as Any
            return row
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
        run = self._run
        if run is not None and run.held_since is not None:
            # Holding after a refused phase: the next cycle starts on the first sample once the
            # ball is down, from where the arm is (what happened meanwhile was the lost cycle's).
            held = t - run.held_since
            if held < _REFUSED_HOLD_S or (state.ball_flying and held < _BALL_WAIT_S):
                return
            run.held_since = None
            events = []
            self._machine.reset(phase=self.spec.phases[0].name)
        for output in self._machine.update(t, position, events):
            run = self._run
            if run is None:
                return
            if isinstance(output, Boundary):
                if output.kind == 'end':
                    self._phase_ended(run, output)
                else:
                    self._phase_started(run, output, t)

    def _phase_ended(self, run: Run, boundary: Boundary) -> None:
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
            self._cycle_done(run, boundary.time)

    def _cycle_done(self, run: Run, t: float) -> None:
        """Count the cycle; end the run when it was the last one asked for."""
        run.cycles_completed += 1
        if run.cycles and run.cycles_completed >= run.cycles:
            refused = len(run.refusals)
            self._finish(t, True, f'{run.cycles_completed} cycle(s) done' + (
                f', {refused} of them ended by a refused phase' if refused else ''))
            return
        run.cycle += 1

    def _phase_started(self, run: Run, boundary: Boundary, now: float) -> None:
        late = now - boundary.time
        if late > 1.5 / self.config.rate_hz and self._hold is not None:
            # An end criterion with a hold (speed_above, speed_below) is known only this much
            # after its boundary, and the arm went on with the phase before meanwhile: the new
            # phase is planned from now, where the arm was sent, not from the past (a
            # controller would skip into a trajectory stamped then, at any speed).
            boundary = replace(boundary, time=now, position=self._hold.copy())
        try:
            plan, refused = self._new_plan(boundary)
        except ModelError as error:
            # Infeasible (e.g. a constraint that no conditions meet): refused like a limit.
            refused = str(error)
        if refused is not None:
            # Nothing of it is sent: the arm holds where the phase would have started.
            self._plan = None
            if self._hold is None:
                self._hold = np.array(boundary.position, dtype=float)
            self._refused(run, boundary, refused)
            return
        self._plan = plan
        run.phase_started = True
        if late > 1.5 / self.config.rate_hz:
            # The machine's phase began at the boundary: its tau_complete at the plan's end.
            self._machine.set_duration(plan.end_time - (now - late))
        self._notices.append(PhaseNotice('start', boundary.phase, self._phase_count,
                                         boundary.time, '', plan.phase.conditions,
                                         plan.conditions.copy()))
        self._phase_count += 1
        far = tuple(outside_training(plan.model, plan.conditions, margin=_FAR_OUTSIDE))
        if self._constraint_note:
            far += (self._constraint_note,)
        self._notices.append(PlanNotice(boundary.phase, 'start', boundary.time, far,
                                        self._plan_message))

    def _refused(self, run: Run, boundary: Boundary, reason: str) -> None:
        """End a single-phase run whose start was refused; a whole-task run goes on.

        The cycle counts as done (its ball lost); the arm holds the last setpoint until the
        next cycle starts (see :meth:`_feed`).
        """
        message = f'phase {boundary.phase!r} refused: {reason}'
        if run.single_phase is not None:
            self._finish(boundary.time, False, message, refused=True)
            return
        run.refusals.append(f'cycle {run.cycle + 1}, {boundary.phase}: {reason}')
        run.phase_started = False
        self._notices.append(RefusedNotice(boundary.phase, boundary.time, run.cycle, reason))
        self._cycle_done(run, boundary.time)
        if self._run is run:
            run.held_since = boundary.time

    def _finish(self, t: float, success: bool, message: str, safe_stop: bool = False,
                refused: bool = False) -> None:
        run = self._run
        if run is None:
            return
        if self._plan is not None:
            self._hold = self._plan.positions[max(self._plan.sent, 0)].copy()
        self._notices.append(FinishedNotice(t, success, message, run.cycles_completed,
                                            run.replans, safe_stop, refused,
                                            tuple(run.refusals)))
        self._run = None
        self._plan = None

    # -- internals: planning ----------------------------------------------------------------
    def _replanner(self, model: PhaseModel, config: ExecutorConfig) -> Replanner:
        # A replan keeps the final velocity the task constrains (the toss's release).
        return model.replanner(config.replan_mode, config.velocity_continuity,
                               final_velocity=tuple(self._final_velocities.get(model.name, ())))

    def _new_plan(self, boundary: Boundary) -> Tuple[PhasePlan, str | None]:
        """Plan a phase that starts; return the plan and, when the check refused it, why."""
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
        self._constraint_note = ''
        if constraint:
            with warnings.catch_warnings():
                # Reported with the plan's notice (the server logs it), not on stderr.
                warnings.simplefilter('ignore', ConstraintWarning)
                result = model.constrain_final_velocity(q, duration, constraint,
                                                        free=spec.free_conditions)
            # With 'duration' among the free conditions the constraint chose T as well, and
            # the coefficients meet the final velocity only at that T.
            q, p, duration = result.conditions, result.coefficients, result.duration
            if result.far_from_training:
                self._constraint_note = (
                    f'final-velocity constraint at Mahalanobis distance '
                    f'{result.mahalanobis:.2f} from the training (beyond '
                    f'{result.mahalanobis_threshold:.2f})')
        else:
            p = model.coefficients(q)
        axes = [_AXIS[v] for v in spec.variables]
        world_timed = spec.duration == 'world'
        ends = tuple(spec.variables.index(v) for v in constraint)

        def build(length: float) -> PhasePlan:
            return PhasePlan.build(spec, model, axes, start, boundary.time, length, p, q,
                                   self.config.rate_hz, self._replanner(model, self.config),
                                   world_timed, ends)

        messages: List[str] = []
        limits = self.config.limits
        if limits is not None:
            # The hand's limits first: a fresh plan may start slower (it starts from the
            # demonstrations' start velocity, not a hand-off), and keeps a constrained release.
            # At a deadline it goes as far as they allow from holding still at the start.
            hold = np.zeros_like(p)
            hold[0] = start[axes]
            fitted = fit_limits(p, duration, limits, 0.0, self.config.max_time_scale,
                                world_timed, False, ends, base=hold)
            if not fitted.feasible:
                return build(duration), fitted.reason
            if fitted.kept < 1.0:
                q = _held_conditions(names, q, fitted.kept)
            p, duration = fitted.coefficients, fitted.duration
            if fitted.reason:
                messages.append(fitted.reason)
        plan = build(duration)
        verdict = self._verdict(plan)
        if not verdict.ok and verdict.scale > 1.0 and not world_timed:
            messages.append(f're-timed {verdict.scale:.3g} times slower ({duration:.3f} s -> '
                            f'{duration * verdict.scale:.3f} s): {verdict.reason}')
            plan = build(duration * verdict.scale)
            verdict = self._verdict(plan)
        if not verdict.ok:
            return plan, verdict.reason
        self._machine.set_duration(plan.duration)
        self._set_machine_target(plan)
        self._plan_message = '; '.join(messages)
        return plan, None

    def _duration(self, spec: PhaseSpec, model: PhaseModel, q: FloatArray, t: float,
                  world: WorldTarget | None) -> float:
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

    def _set_machine_target(self, plan: PhasePlan) -> None:
        if not plan.phase.criteria('position_reached'):
            return
        end = plan.positions[-1].copy()
        self._machine.set_target(plan.phase.name, end)

    def _verdict(self, plan: PhasePlan) -> PlanVerdict:
        return PlanVerdict(True) if self._check is None else self._check(plan.view())

    def _replan_target(self, plan: PhasePlan, t: float, point: FloatArray,
                       reach_time: float | None) -> bool:
        config = self.config
        change = point[plan.axes] - plan.positions[-1, plan.axes]
        retime = (reach_time is not None
                  and abs(reach_time - plan.end_time) > 1.0 / config.rate_hz)
        if float(np.linalg.norm(change)) <= config.target_deadband_m and not retime:
            return False
        anchor = plan.anchor(t, config.handoff_lead_s)
        if not plan.can_replan(anchor, config.min_replan_horizon_s):
            return False
        if retime and reach_time is not None \
                and reach_time - plan.times[anchor] < config.min_replan_horizon_s:
            return False
        return self._replan(plan, t, 'target', anchor, None, change,
                            reach_time if retime else None)

    def _replan(self, plan: PhasePlan, t: float, cause: str, anchor: int,
                deviation: FloatArray | None, change: FloatArray | None,
                reach_time: float | None) -> bool:
        """Replan the running phase from row ``anchor`` on, checked; return whether it changed.

        The replan is made to meet the hand's limits first (:meth:`PhasePlan.correct`), then
        goes to the plan check.  A replan the check refuses is re-timed slower (the rest of the
        phase, from the hand-off) unless the world sets the phase's end; one still refused, or
        beyond the hand's limits however re-timed, leaves the plan as it was.
        """
        config = self.config
        before = plan.copy()
        done = plan.correct(anchor, deviation, change, reach_time, config.rate_hz,
                            config.velocity_continuity, config.limits, config.max_time_scale)
        verdict = self._verdict(plan) if done.ok else PlanVerdict(False, 1.0, done.message)
        messages: List[str] = [done.message] if done.message else []
        if not verdict.ok and verdict.scale > 1.0 and not plan.world_timed:
            t1 = float(plan.times[anchor])
            slower = t1 + verdict.scale * (plan.end_time - t1)
            joints = (f'rest of the phase re-timed {verdict.scale:.3g} times slower: '
                      f'{verdict.reason}')
            plan = before.copy()
            done = plan.correct(anchor, deviation, change, slower, config.rate_hz,
                                config.velocity_continuity, config.limits,
                                config.max_time_scale)
            verdict = self._verdict(plan) if done.ok else PlanVerdict(False, 1.0, done.message)
            messages = ([done.message] if done.message else []) + [joints]
        if not verdict.ok:
            # The arm keeps what it has: the plan before this replan.
            self._plan = before
            self._notices.append(PlanNotice(before.phase.name, 'refused', t, (),
                                            f'{cause} replan refused: {verdict.reason}'))
            return False
        self._plan = plan
        if plan.end_time != before.end_time:
            self._machine.set_duration(plan.end_time - float(plan.times[0]))
        self._set_machine_target(plan)
        if self._run is not None:
            self._run.replans += 1
        self._notices.append(PlanNotice(plan.phase.name, cause, t, (), '; '.join(messages)))
        return True
