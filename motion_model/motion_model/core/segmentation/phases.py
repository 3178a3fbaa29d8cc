"""The parts of a task: the filter's settings, the end criteria and a phase.

What a task file (:mod:`.spec`) is made of, as frozen data: :class:`FilterSpec` for the causal
differentiator, one :class:`Criterion` subclass per end criterion (:data:`CRITERIA` by the
name a task file gives it), and :class:`PhaseSpec`. The task file's schema, its checks and the
task itself are :mod:`.spec`'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Dict, List, Tuple

__all__ = [
    'COMPONENTS', 'DURATION_RULES', 'DIRECTIONS', 'FROM_DEMONSTRATIONS', 'Point', 'CRITERIA',
    'FilterSpec', 'Criterion', 'AccelerationBelow', 'PositionReached', 'EventCriterion',
    'VelocitySignChange', 'SpeedAbove', 'SpeedBelow', 'TauComplete', 'Timeout', 'PhaseSpec',
]

#: The coordinates of a position sample, in column order.
COMPONENTS = ('x', 'y', 'z')
#: How a phase's duration is decided when it is generated.
DURATION_RULES = ('given', 'regressed', 'world')
DIRECTIONS = ('negative_to_positive', 'positive_to_negative')
FROM_DEMONSTRATIONS = 'from_demonstrations'

Point = Tuple[float, float, float]


@dataclass(frozen=True)
class FilterSpec:
    """
    Settings of the causal differentiator (:class:`~.filter.CausalDifferentiator`).

    Attributes
    ----------
    method : str
        ``'local_polynomial'``: a least-squares polynomial over the last ``window_s`` seconds,
        evaluated at the newest sample (a causal Savitzky-Golay filter on the time stamps).
    order : int
        Polynomial order, 2 or 3.
    window_s : float
        Length of the fitted window [s].
    outlier_gate_m : float or None
        A sample farther than this from the filter's prediction is treated as a tracker glitch
        and left out of the fit [m]; None disables the gate.
    max_rejected : int
        After this many consecutive gated samples the jump is taken as real and the filter
        restarts from the new samples.
    max_acceleration : float
        The largest acceleration of the tracked motion [m/s^2]: the gate widens by
        ``max_acceleration dt^2 / 2``, dt the time since the last sample used.

    """

    method: str = 'local_polynomial'
    order: int = 2
    window_s: float = 0.05
    outlier_gate_m: float | None = 0.01
    max_rejected: int = 5
    max_acceleration: float = 100.0


@dataclass(frozen=True, kw_only=True)
class Criterion:
    """
    Base of the end criteria of a phase.

    Attributes
    ----------
    valid : bool
        Whether a segment this criterion ends is a demonstration of the phase.

    """

    kind: ClassVar[str] = ''
    valid: bool = True

    @property
    def reason(self) -> str:
        """Return the reason string of a boundary this criterion makes."""
        return self.kind


@dataclass(frozen=True, kw_only=True)
class AccelerationBelow(Criterion):
    """
    Fires when the filtered acceleration of ``component`` falls below ``threshold`` [m/s^2].

    With ``min_velocity`` [m/s] set, only while the velocity of the same component is at least
    that (a toss releases the ball only from a hand moving up).
    """

    kind: ClassVar[str] = 'acceleration_below'
    component: str
    threshold: float
    min_velocity: float | None = None


@dataclass(frozen=True, kw_only=True)
class PositionReached(Criterion):
    """
    Fires when the filtered position is within ``radius`` [m] of the target.

    Attributes
    ----------
    target : str
        Name of the target: a name of the task's ``targets`` (set at runtime or fixed there) or,
        for a point given in the criterion itself, the phase's name.
    point : tuple of float or None
        The fixed target ``(x, y, z)`` [m] (NaN where not given); None: supplied at runtime.
    radius : float
        [m].
    components : tuple of str
        The coordinates the distance is measured on.

    """

    kind: ClassVar[str] = 'position_reached'
    target: str
    point: Point | None
    radius: float
    components: Tuple[str, ...]


@dataclass(frozen=True, kw_only=True)
class EventCriterion(Criterion):
    """Fires when the world event ``name`` arrives with a sample."""

    kind: ClassVar[str] = 'event'
    name: str

    @property
    def reason(self) -> str:
        """Return ``'event:<name>'``."""
        return f'event:{self.name}'


@dataclass(frozen=True, kw_only=True)
class VelocitySignChange(Criterion):
    """
    Fires when the filtered velocity of ``component`` changes sign in ``direction``.

    The criterion is armed once the velocity has been beyond ``min_speed`` [m/s] on the side it
    starts from during the phase, so noise around zero and an earlier turn the other way do not
    count.
    """

    kind: ClassVar[str] = 'velocity_sign_change'
    component: str
    direction: str
    min_speed: float = 0.2


@dataclass(frozen=True, kw_only=True)
class SpeedAbove(Criterion):
    """
    Fires once the filtered speed has stayed above ``threshold`` [m/s] for ``hold_s`` [s].

    Movement onset, as reaching studies detect it. The speed is the filter's at the middle of
    its window (half a window back: a symmetric estimate, without the overshoot the newest
    sample's has when the hand stops), and the boundary is the first sample of the stretch, so
    the criterion fires ``hold_s + window_s / 2`` after the sample it ends the phase on: the
    phase state machine ends the phase there, and the samples after it begin the next phase.
    Online the boundary is thus known that much late; offline it is the same sample. The
    threshold is absolute: a fraction of the movement's peak speed cannot be known at its
    onset, when the peak is still to come.

    Attributes
    ----------
    threshold : float
        [m/s].
    hold_s : float
        How long the speed must stay above [s]; 0: fires on the first sample above.
    components : tuple of str
        The coordinates of the velocity whose norm is the speed.

    """

    kind: ClassVar[str] = 'speed_above'
    threshold: float
    hold_s: float = 0.0
    components: Tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True)
class SpeedBelow(Criterion):
    """
    Fires once the filtered speed has stayed below a threshold for ``hold_s`` [s].

    Movement offset, judged as :class:`SpeedAbove` judges the onset. The threshold is
    ``threshold`` [m/s], or ``peak_fraction`` of the running peak speed of the phase (the
    highest speed since the phase began, which is known at every sample, so the criterion is
    causal), or with both the higher of the two (an absolute floor above the noise). It is
    armed once the running peak has reached ``min_peak`` [m/s], so a phase that begins slowly
    does not end at once. As with :class:`SpeedAbove`, the boundary is the first sample of the
    hold.

    Attributes
    ----------
    threshold : float or None
        Absolute threshold [m/s].
    peak_fraction : float or None
        Fraction of the running peak speed.
    min_peak : float
        [m/s].
    hold_s : float
        [s].
    components : tuple of str
        As in :class:`SpeedAbove`.

    """

    kind: ClassVar[str] = 'speed_below'
    threshold: float | None = None
    peak_fraction: float | None = None
    min_peak: float = 0.0
    hold_s: float = 0.0
    components: Tuple[str, ...] = ()

    def level(self, peak: float) -> float:
        """Return the threshold [m/s] for a running peak speed ``peak`` [m/s]."""
        absolute = self.threshold if self.threshold is not None else 0.0
        relative = self.peak_fraction * peak if self.peak_fraction is not None else 0.0
        return max(absolute, relative)


@dataclass(frozen=True, kw_only=True)
class TauComplete(Criterion):
    """Fires when tau = elapsed / duration reaches 1 (only when a duration has been set)."""

    kind: ClassVar[str] = 'tau_complete'


@dataclass(frozen=True, kw_only=True)
class Timeout(Criterion):
    """Fires ``after_s`` [s] after the phase started, regardless of ``min_duration_s``."""

    kind: ClassVar[str] = 'timeout'
    after_s: float
    valid: bool = False


#: Criterion name in the task file -> class.
CRITERIA: Dict[str, type] = {cls.kind: cls for cls in (
    AccelerationBelow, PositionReached, EventCriterion, VelocitySignChange, SpeedAbove,
    SpeedBelow, TauComplete, Timeout)}


@dataclass(frozen=True)
class PhaseSpec:
    """
    One phase of a task.

    Attributes
    ----------
    name : str
        Phase name, unique in the task.
    variables : tuple of str
        Modelled coordinates, a subset of ``('x', 'y', 'z')`` in model order.
    conditions : tuple of str
        Condition names Q in model order: ``start.<v>``, ``end.<v>`` or ``<target>.<c>``.
    n_harmonics : int or str
        N, or ``'auto'`` (chosen for ``reconstruction_tolerance_m``).
    reconstruction_tolerance_m : float
        [m], used with ``n_harmonics: auto``.
    duration : str
        ``'given'``, ``'regressed'`` or ``'world'``.
    final_velocity : dict
        Variable -> final velocity [m/s] or ``'from_demonstrations'``.
    free_conditions : tuple of str
        Conditions the final-velocity constraint may change; ``'duration'`` among them lets
        it choose the duration T too.
    end : tuple of Criterion
        End criteria in priority order.
    min_duration_s : float
        [s] before any criterion but a timeout may fire.
    invalid_if_moved : tuple of str
        Targets whose move during the phase makes its segment no demonstration (a reach
        whose target jumped was corrected on the way).

    """

    name: str
    variables: Tuple[str, ...]
    conditions: Tuple[str, ...]
    n_harmonics: int | str
    duration: str
    end: Tuple[Criterion, ...]
    min_duration_s: float = 0.0
    reconstruction_tolerance_m: float = 0.001
    final_velocity: Dict[str, float | str] = field(default_factory=dict, hash=False)
    free_conditions: Tuple[str, ...] = ()
    invalid_if_moved: Tuple[str, ...] = ()

    def criteria(self, kind: str) -> List[Criterion]:
        """Return the end criteria of type ``kind`` (a name of :data:`CRITERIA`)."""
        return [c for c in self.end if c.kind == kind]
