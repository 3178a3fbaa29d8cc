"""The juggling world's behaviour rules around the phases, ROS-free: one copy for every loop.

:class:`JugglingWorld` is the ball's physics. How it reacts to the phases that a trajectory
server (or a segmenter) reports lives here, used by the ``juggling_world`` node and by the
closed-loop tests and simulations without ROS:

- fallback release: when the END of the toss phase arrives and the ball is still in the hand
  (the arm's tracked acceleration was smoother than the plan and never crossed the threshold),
  the ball is released at once with the hand's last velocity, as the paper's hand does "at the
  end of the toss" (``release_on_phase_end``);
- with ``criterion_only_in_toss_phase``, once phase events arrive the acceleration criterion is
  armed only from the START of the toss phase to its END or the first release, so a jerky catch
  or return does not throw the ball, nor a toss twice;
- the START of the toss phase puts a dropped ball back in the hand at once.

Hand poses and phase boundaries are queued and applied in the order of their times
(:meth:`WorldTimeline.advance`), so a boundary that arrives after later poses (a loaded
machine) still acts at its own time.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import heapq
import itertools
from typing import List, Tuple

from motion_model.core.segmentation import CausalDifferentiator, FilterSpec, SegmentationError
from motion_model.sim.errors import SimError
from motion_model.sim.world import BallState, JugglingWorld, WorldEvent
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['PhaseRules', 'Happening', 'WorldTimeline', 'hand_differentiator']

FloatArray = NDArray[np.float64]

# Kinds of items on the time line.
_HAND, _TOSS_START, _TOSS_END, _OTHER_PHASE_START = range(4)
_ZERO = np.zeros(2)


def hand_differentiator(spec: FilterSpec, outlier_gate: bool = False) -> CausalDifferentiator:
    """Return the estimator of the hand's motion the world judges a toss with.

    Parameters
    ----------
    spec : FilterSpec
        The task file's filter (``TaskSpec.filter_spec``): the segmenter and the trajectory
        server see the hand through the same one.
    outlier_gate : bool
        Keep the tracker-glitch gate (a tracked human hand). A simulated hand has no glitches,
        and at the toss's speed the gate would take a real sample for one and restart the fit
        (zero velocity).
    """
    if not outlier_gate:
        spec = dataclasses.replace(spec, outlier_gate_m=None)
    return CausalDifferentiator(spec)


@dataclass
class PhaseRules:
    """Settings of the rules (the ``juggling_world`` node's parameters of the same names).

    Attributes
    ----------
    toss_phase : str
        Name of the phase whose END releases the ball if the criterion has not fired.
    release_on_phase_end : bool
        Release the ball at the END of `toss_phase` when it is still in the hand.
    criterion_only_in_toss_phase : bool
        Once phase events arrive, the acceleration criterion releases the ball only once per
        `toss_phase`, between its START and its END.
    """

    toss_phase: str = 'toss'
    release_on_phase_end: bool = True
    criterion_only_in_toss_phase: bool = True


class Happening:
    """What applying the time line did, for the caller to publish and log.

    Attributes
    ----------
    event : WorldEvent or None
        A toss, catch or drop (None for a reset).
    fallback : bool
        The event is the fallback release at the toss phase's END.
    reset : bool
        The toss phase's START put the dropped ball back in the hand.
    error : str or None
        A hand pose was ignored: why (the world or the differentiator refused it).
    """

    __slots__ = ('event', 'fallback', 'reset', 'error')

    def __init__(self, event: WorldEvent | None, fallback: bool = False,
                 reset: bool = False, error: str | None = None) -> None:
        self.event = event
        self.fallback = fallback
        self.reset = reset
        self.error = error


class WorldTimeline:
    """A :class:`JugglingWorld` stepped by hand poses and phase boundaries in time order.

    Parameters
    ----------
    world : JugglingWorld
        The ball; its parameters may be replaced meanwhile (``world.params``).
    rules : PhaseRules, optional
        The phase rules (default: all on, toss phase ``toss``).
    differentiator : CausalDifferentiator, optional
        Estimates the hand's position, velocity and acceleration from the poses (the task
        file's filter); None: the world's own low-pass differences.
    """

    def __init__(self, world: JugglingWorld, rules: PhaseRules | None = None,
                 differentiator: CausalDifferentiator | None = None) -> None:
        self.world = world
        self.rules = rules if rules is not None else PhaseRules()
        self._filter = differentiator
        # (time [s], arrival order, kind, hand position [x, z] or [x, y, z] or None).
        self._queue: List[Tuple[float, int, int, FloatArray | None]] = []
        self._order = itertools.count()
        # Whether the toss criterion may fire; None until the first phase event: with no server
        # or segmenter around it always may, as in the paper's virtual world.
        self._armed: bool | None = None
        self.fallback_releases = 0

    @property
    def pending(self) -> int:
        """Return how many poses and boundaries wait to be applied."""
        return len(self._queue)

    @property
    def next_time(self) -> float | None:
        """Return the time of the earliest pose or boundary waiting [s] (None: none waits)."""
        return self._queue[0][0] if self._queue else None

    def add_hand(self, t: float, position: ArrayLike) -> None:
        """Queue a hand pose at time `t` [s], position [x, z] or [x, y, z] [m]."""
        heapq.heappush(self._queue, (t, next(self._order), _HAND,
                                     np.asarray(position, dtype=float)))

    def add_phase(self, t: float, phase: str, start: bool) -> None:
        """Queue a phase boundary at time `t` [s]: the START (`start`) or END of `phase`."""
        if phase != self.rules.toss_phase:
            if not start:
                return
            kind = _OTHER_PHASE_START
        else:
            kind = _TOSS_START if start else _TOSS_END
        heapq.heappush(self._queue, (t, next(self._order), kind, None))

    def advance(self, horizon: float) -> List[Happening]:
        """Apply the queued items up to time `horizon` [s] in time order; return what happened.

        A pose older than the world's time (late or duplicate) is dropped: the world only moves
        forward. A pose the world or the differentiator refuses (:class:`SimError`,
        :class:`SegmentationError`) is skipped and reported as a :class:`Happening` with its
        ``error``.
        """
        happened: List[Happening] = []
        while self._queue and self._queue[0][0] <= horizon:
            t, _, kind, position = heapq.heappop(self._queue)
            if position is not None:
                if self.world.time is None or t > self.world.time:
                    try:
                        happened += self.step(t, position)
                    except (SimError, SegmentationError) as exc:
                        happened.append(Happening(None, error=str(exc)))
            else:
                happened += self._apply_phase(kind)
        return happened

    def step(self, t: float, hand_position: ArrayLike, still: bool = False) -> List[Happening]:
        """Advance the world to `t` [s] with the hand at `hand_position` (now, not queued).

        With `still`, the hand is taken as standing (no velocity, no acceleration): the ball
        still flies when no poses arrive.
        """
        world = self.world
        if still:
            events = world.step(t, hand_position, _ZERO, _ZERO)
        elif self._filter is not None:
            estimate = self._filter.update(t, hand_position)
            acceleration = estimate.acceleration if self._criterion_armed() else _ZERO
            events = world.step(t, estimate.position, estimate.velocity, acceleration)
        elif not self._criterion_armed():
            # JugglingWorld reads the acceleration only for the toss criterion: a zero one
            # outside the toss phase keeps a jerky return or catch from throwing.
            events = world.step(t, hand_position, hand_acceleration=_ZERO)
        else:
            events = world.step(t, hand_position)
        for event in events:
            self._on_event(event)
        return [Happening(e) for e in events]

    def _criterion_armed(self) -> bool:
        return (self._armed is None or self._armed
                or not self.rules.criterion_only_in_toss_phase)

    def _on_event(self, event: WorldEvent) -> None:
        if event.name == 'toss' and self._armed is not None:
            self._armed = False    # one throw per toss phase

    def _apply_phase(self, kind: int) -> List[Happening]:
        world = self.world
        if world.time is None:
            return []   # no hand yet: nothing to release or reset
        if kind == _OTHER_PHASE_START:
            self._armed = False
            return []
        if kind == _TOSS_START:
            self._armed = True
            if world.state is BallState.DROPPED:
                # A new toss starts with the ball in the hand, even before reset_delay_s.
                world.reset()
                return [Happening(None, reset=True)]
            return []
        self._armed = False
        if not self.rules.release_on_phase_end:
            return []
        event = world.release()
        if event is None:
            return []
        self.fallback_releases += 1
        self._on_event(event)
        return [Happening(event, fallback=True)]
