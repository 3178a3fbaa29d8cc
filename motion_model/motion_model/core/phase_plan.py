"""One phase's plan on the setpoint grid, and its replanning hand-off (eq. 10).

A :class:`PhasePlan` holds the phase's samples (positions, velocities, accelerations) with the
basis rows kept, so that a replan recomputes only the rows after the hand-off.  The hand-off is
where the new plan takes over: the last row handed out to a setpoint stream, or, when the arm
executes whole trajectories, the first row at least ``lead`` seconds ahead (the rows before it
are what the arm is executing, and do not change).

:func:`fit_limits` makes a plan, or the rest of a replanned one, meet the hand's velocity and
acceleration limits (:mod:`~motion_model.core.limits`): the rest of the phase is re-timed
longer, or, in a phase whose end the world sets (a deadline), the largest share of the change
that fits is kept.  Nothing beyond the limits leaves a :class:`PhasePlan`.

:meth:`PhasePlan.band` is the plan's pointwise predictive band (the phase model's
:meth:`~motion_model.core.phase_model.PhaseModel.predict` at the conditions it was planned for),
computed once per plan when first asked for.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import List, NamedTuple, Sequence, Tuple

import numpy as np
from numpy.typing import NDArray

from .basis import basis, basis_all, basis_derivative
from .execution_types import PlanView
from .limits import Limits, retime, Retimed
from .phase_model import band_factor, PhaseModel, Prediction
from .replanning import Replanner
from .segmentation import PhaseSpec
from .trajectory import sample_times

__all__ = ['PhasePlan', 'Correction', 'fit_limits', 'velocity_correction']

FloatArray = NDArray[np.float64]


class Correction(NamedTuple):
    """What :meth:`PhasePlan.correct` did."""

    #: False: the replan breaks the limits however it is re-timed; the plan did not change.
    ok: bool
    #: Why the plan was re-timed, cut short or refused ('' when it met the limits as planned).
    message: str = ''


def fit_limits(coefficients: FloatArray, duration: float, limits: Limits, tau1: float,
               max_scale: float, deadline: bool, keep_velocity: bool,
               final_velocity: Sequence[int] = (),
               base: FloatArray | None = None) -> Retimed:
    """Make a plan meet the limits from tau_1 on: longer, or at a deadline a smaller change.

    Parameters
    ----------
    coefficients : ndarray, shape (N + 2, d)
        The plan (a fresh one with tau_1 = 0, or a replan's corrected coefficients) [m].
    duration : float
        Its duration T [s].
    limits : Limits
        The hand's limits [m/s], [m/s^2].
    tau1 : float
        The hand-off, 0 <= tau_1 < 1; nothing before it changes.
    max_scale : float
        Without a deadline, the rest of the phase may take up to this many times longer.
    deadline : bool
        The world sets when the phase ends: no re-timing; with ``base``, the largest share of
        the change from ``base`` that meets the limits is kept.
    keep_velocity : bool
        Keep the velocity [m/s] at tau_1 when re-timing (a replan's hand-off); False lets it
        scale with the rest (the start of a fresh plan).
    final_velocity : sequence of int
        Variables whose final velocity [m/s] is kept (those the task constrains).
    base : ndarray, shape (N + 2, d), optional
        The plan before the change, at the same duration (a replan's).

    Returns
    -------
    Retimed
        ``feasible`` False: the plan must be refused (nothing of it sent).
    """
    longest = duration if deadline else max_scale * duration
    return retime(coefficients, duration, limits, tau1, max_duration=longest,
                  keep_velocity=keep_velocity, final_velocity=final_velocity,
                  base=base if deadline else None)


@dataclass
class PhasePlan:
    """One phase's samples on the setpoint grid, with the basis rows kept for replans.

    Attributes
    ----------
    times : ndarray, shape (k,)
        [s], from the phase's start.
    positions, velocities, accelerations : ndarray, shape (k, 3)
        [m], [m/s], [m/s^2]; the axes the phase does not plan hold the start position.
    sent : int
        Index of the last row handed out (-1: none).
    handoff : int
        First row of the latest (re)plan (0 after a start).
    """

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
    ddphi: FloatArray
    positions: FloatArray
    velocities: FloatArray
    accelerations: FloatArray
    replanner: Replanner
    world_timed: bool = False
    sent: int = -1
    handoff: int = 0
    #: Variables (indices into the phase's) whose final velocity the task constrains: a
    #: re-timing keeps it in m/s.
    final_velocity: Tuple[int, ...] = ()
    #: The conditions the plan was made for, shape (q,): its band's (``conditions`` follows a
    #: replan's change, this does not).
    planned_conditions: FloatArray | None = None
    # The band's cache (see band()): the predictive distribution at planned_conditions, and
    # the positions' std on the current rows (dropped when a re-timing changes the rows).
    _prediction: Prediction | None = field(default=None, repr=False)
    _std: FloatArray | None = field(default=None, repr=False)

    @classmethod
    def build(cls, phase: PhaseSpec, model: PhaseModel, axes: List[int], start: FloatArray,
              t0: float, duration: float, coefficients: FloatArray, conditions: FloatArray,
              rate_hz: float, replanner: Replanner, world_timed: bool,
              final_velocity: Sequence[int] = ()) -> PhasePlan:
        """Sample a phase starting at ``t0`` [s] from ``start`` (3,) [m] for ``duration`` [s]."""
        times = t0 + sample_times(duration, rate_hz)
        taus = (times - t0) / duration
        taus[-1] = 1.0
        phi, dphi, ddphi = basis_all(taus, model.n_harmonics)
        positions = np.tile(start, (times.shape[0], 1))
        plan = cls(phase, model, axes, duration, coefficients, conditions, times, taus, phi,
                   dphi, ddphi, positions, np.zeros_like(positions), np.zeros_like(positions),
                   replanner, world_timed, final_velocity=tuple(final_velocity),
                   planned_conditions=np.array(conditions, dtype=float))
        plan.fill(0)
        return plan

    @property
    def end_time(self) -> float:
        """Return the time of the last row [s]."""
        return float(self.times[-1])

    def copy(self) -> PhasePlan:
        """Return a copy whose arrays can change without changing this plan's."""
        return replace(self, times=self.times.copy(), taus=self.taus.copy(),
                       phi=self.phi.copy(), dphi=self.dphi.copy(), ddphi=self.ddphi.copy(),
                       positions=self.positions.copy(), velocities=self.velocities.copy(),
                       accelerations=self.accelerations.copy())

    def fill(self, first: int) -> None:
        """Recompute positions, velocities and accelerations from row ``first`` on."""
        p = self.coefficients
        self.positions[first:, self.axes] = self.phi[first:] @ p
        self.velocities[first:, self.axes] = self.dphi[first:] @ p / self.duration
        self.accelerations[first:, self.axes] = \
            self.ddphi[first:] @ p / (self.duration * self.duration)

    def view(self) -> PlanView:
        """Return the plan as read-only views."""
        views = []
        for array in (self.times, self.positions, self.velocities, self.taus,
                      self.coefficients, self.conditions, self.accelerations):
            view = array.view()
            view.setflags(write=False)
            views.append(view)
        return PlanView(self.phase.name, views[0], views[1], views[2], views[3], self.sent + 1,
                        self.duration, views[4], views[5], views[6], self.handoff,
                        self.world_timed)

    # -- the band ---------------------------------------------------------------------------
    def positions_std(self) -> FloatArray:
        """Return the pointwise standard deviation of the plan's positions [m], shape (k, 3).

        That of the phase model's predictive distribution of P
        (:meth:`~motion_model.core.phase_model.PhaseModel.predict`) at
        :attr:`planned_conditions`, through Phi(tau) at each row's tau
        (:meth:`~motion_model.core.phase_model.PhaseModel.positions_std`); 0 on the axes the
        phase does not plan.  Computed once per plan: the covariance when first asked for, the
        rows again only after a re-timing changed them.

        A replan keeps the band of the plan it corrects: the corrected tail is centred on the
        new plan (the band follows :attr:`positions`), but its width is still the predictive
        distribution's for the conditions the phase was planned for, at the new rows' tau.  A
        correction through a hand-off is no draw from the model's distribution for any
        conditions, so there is no better width to give it.

        Raises
        ------
        motion_model.core.errors.NotFittedError
            When the phase model has no residual covariance (see ``PhaseModel.predict``).
        """
        if self._std is None:
            std = np.zeros_like(self.positions)
            std[:, self.axes] = self.model.positions_std(self._predicted().covariance,
                                                         self.taus)
            std.setflags(write=False)
            self._std = std
        return self._std

    def band(self, level: float = 0.95) -> FloatArray:
        """Return the half-width of the plan's pointwise predictive band [m], shape (k, 3).

        ``t_{(1 + level) / 2, dof} * std`` (:func:`~motion_model.core.phase_model.band_factor`
        with the smallest residual degrees of freedom of the coefficients, as the training
        report's band): the rows' ``positions +- band`` hold a new demonstration for the
        planned conditions with probability ``level`` at each row (:meth:`positions_std`
        says which distribution, and what a replan keeps).

        Parameters
        ----------
        level : float
            Coverage in (0, 1).

        Returns
        -------
        ndarray, shape (k, 3)
            Read-only; 0 on the axes the phase does not plan and where the conditions set the
            position exactly (the start, an end given as a condition).

        Raises
        ------
        motion_model.core.errors.NotFittedError
            When the phase model has no residual covariance.
        motion_model.core.errors.InputError
            When ``level`` is not in (0, 1).
        """
        factor = band_factor(level, float(np.min(self._predicted().dof)))
        half = factor * self.positions_std()
        half.setflags(write=False)
        return half

    def _predicted(self) -> Prediction:
        """Return the predictive distribution of P at the planned conditions (cached)."""
        if self._prediction is None:
            conditions = (self.conditions if self.planned_conditions is None
                          else self.planned_conditions)
            self._prediction = self.model.predict(conditions)
        return self._prediction

    # -- the hand-off -----------------------------------------------------------------------
    def anchor(self, t: float, lead: float) -> int:
        """Return the row a replan at ``t`` [s] hands off at (see the module docstring)."""
        sent = max(self.sent, 0)
        if lead <= 0.0:
            return sent
        # A nanosecond of slack: a row exactly the lead ahead, up to rounding, is the one.
        ahead = int(np.searchsorted(self.times, t + lead - 1e-9, side='left'))
        last: int = self.times.shape[0] - 1
        return min(max(ahead, sent), last)

    def can_replan(self, anchor: int, min_horizon_s: float) -> bool:
        """Tell whether a replan handing off at row ``anchor`` leaves enough of the phase."""
        return bool(anchor + 1 < self.times.shape[0] and self.taus[anchor] < 1.0
                    and self.end_time - self.times[anchor] >= min_horizon_s)

    def correct(self, anchor: int, deviation: FloatArray | None,
                change: FloatArray | None, reach_time: float | None, rate_hz: float,
                velocity_continuity: bool, limits: Limits | None = None,
                max_scale: float = 1.0) -> Correction:
        """Replan the rows after the hand-off (eq. 10), re-timed when ``reach_time`` is given.

        The new plan starts at row ``anchor`` (tau_1 there): it passes through that row's
        position plus ``deviation``, with its velocity when continuity is on.  An anchor row that
        was handed out stays as it was, and the very next row follows the new plan; one that was
        not (a hand-off ahead of now) is the new plan's first row.  Before anything was sent,
        tau_1 = 0.  With ``limits``, the new rest of the phase is made to meet them
        (:func:`fit_limits`): re-timed longer, or in a world-timed phase only the share of the
        change that fits; when nothing fits, the plan stays as it was.

        Parameters
        ----------
        anchor : int
            The hand-off row (:meth:`anchor`).
        deviation : ndarray, shape (d,), optional
            Actual minus planned state at the hand-off [m] (a tracking error).
        change : ndarray, shape (d,), optional
            New minus planned end point [m] (a moved target).
        reach_time : float, optional
            When the phase must now end [s]; None: at the planned end.
        rate_hz : float
            The grid's rate [Hz].
        velocity_continuity : bool
            Keep the velocity in m/s at the hand-off when re-timing.
        limits : Limits, optional
            The hand's limits [m/s], [m/s^2]; None: none.
        max_scale : float
            The rest of the phase may take at most this many times longer to meet them.

        Returns
        -------
        Correction
        """
        first = anchor if anchor > self.sent else self.sent + 1
        tau1 = float(self.taus[anchor])
        t1 = float(self.times[anchor])
        result = self.replanner.correct(self.coefficients, tau1, deviation, change,
                                        self.conditions)
        p = result.coefficients
        conditions = result.conditions
        base = self.coefficients
        duration = self.duration
        if reach_time is not None:
            duration = (reach_time - t1) / (1.0 - tau1)
            if velocity_continuity:
                # Same velocity in m/s at the hand-off: y'(tau_1) / T' = y'(tau_1) / T; the plan
                # before the change gets the same re-timing, as the deadline's fallback.
                p = p + self._slope_kept(tau1, p, duration)
                base = base + self._slope_kept(tau1, base, duration)
        message = ''
        if limits is not None:
            fitted = fit_limits(p, duration, limits, tau1, max_scale, self.world_timed,
                                velocity_continuity, self.final_velocity, base)
            if not fitted.feasible:
                return Correction(False, fitted.reason)
            if fitted.kept < 1.0 and conditions is not None:
                # The share kept of a change of P is the share of the change of Q for the
                # hyperplane (linear) and a good summary of where the plan now goes otherwise.
                conditions = self.conditions + fitted.kept * (conditions - self.conditions)
            p, duration, message = fitted.coefficients, fitted.duration, fitted.reason
        if conditions is not None:
            self.conditions = conditions
        self.handoff = anchor
        if duration == self.duration:
            self.coefficients = p
            self.fill(first)
            return Correction(True, message)
        end = t1 + (1.0 - tau1) * duration
        # New rows: the band's std is evaluated again at their tau (same covariance).
        self._std = None
        rest = t1 + sample_times(end - t1, rate_hz)
        taus = tau1 + (rest - t1) / duration
        taus[-1] = 1.0
        # The anchor row (rest[0] = t1) stays as it was sent, unless it was not sent.
        rest, taus = rest[first - anchor:], taus[first - anchor:]
        phi, dphi, ddphi = basis_all(taus, self.model.n_harmonics)
        self.times = np.concatenate([self.times[:first], rest])
        self.taus = np.concatenate([self.taus[:first], taus])
        self.phi = np.concatenate([self.phi[:first], phi])
        self.dphi = np.concatenate([self.dphi[:first], dphi])
        self.ddphi = np.concatenate([self.ddphi[:first], ddphi])
        start = self.positions[anchor]
        self.positions = np.concatenate([self.positions[:first],
                                         np.tile(start, (rest.shape[0], 1))])
        self.velocities = np.concatenate([self.velocities[:first],
                                          np.zeros((rest.shape[0], 3))])
        self.accelerations = np.concatenate([self.accelerations[:first],
                                             np.zeros((rest.shape[0], 3))])
        self.duration = duration
        self.coefficients = p
        self.fill(first)
        return Correction(True, message)

    def _slope_kept(self, tau1: float, p: FloatArray, duration: float) -> FloatArray:
        """Delta P keeping the velocity [m/s] at tau_1 when T becomes ``duration``."""
        slope = basis_derivative(tau1, self.model.n_harmonics)[0] @ p
        return velocity_correction(tau1, self.model.n_harmonics,
                                   slope * (duration / self.duration - 1.0))


def velocity_correction(tau1: float, n_harmonics: int, slope_change: FloatArray) -> FloatArray:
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
