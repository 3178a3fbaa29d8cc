"""The soak's faults: their kinds, when each comes (a seeded schedule), and what followed.

ROS-free. :func:`schedule` spreads the faults over a run, every kind at least once; a
:class:`Fault` records when it was injected, whether the system answered as it must and how
long the loop took to resume (:func:`first_after`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import List, Sequence

import numpy as np

__all__ = ['FAULT_KINDS', 'MIN_SLOT_S', 'SoakError', 'Fault', 'schedule', 'first_after',
           'first_fresh_catch']

FAULT_KINDS = ('target_within_reach', 'target_beyond_reach', 'tracking_error_burst',
               'ee_pose_silence', 'model_reload_good', 'model_reload_corrupt', 'arm_restart',
               'tracker_replug', 'goal_cancel', 'goal_preempt')
# Faults are at least this far apart on average [s]: the loop needs a cycle or two to show
# that it recovered.
MIN_SLOT_S = 5.0


class SoakError(Exception):
    """The soak cannot go on; the message says why."""


@dataclasses.dataclass
class Fault:
    """One injected fault and what followed it. Times are seconds since the run started."""

    kind: str
    at_s: float                     # when it was scheduled
    started_s: float = math.nan     # when it was injected
    ended_s: float = math.nan       # when the fault was over (the arm continued, restarted...)
    injected: bool = False          # False: it could not be injected (e.g. no goal to cancel)
    expected: bool = True           # the system answered as it must (e.g. corrupt refused)
    detail: str = ''
    resume_catch_s: float | None = None      # fault end -> catch of a ball tossed after it
    resume_cycle_s: float | None = None      # fault end -> next end of a cycle
    resume_tracker_s: float | None = None    # tracker_replug: plugged in -> next pose


def schedule(rng: np.random.Generator, duration_s: float, warmup_s: float, tail_s: float,
             interval_s: float, kinds: Sequence[str] = FAULT_KINDS) -> List[Fault]:
    """Return the faults of a run: when (seconds since its start) and which kind.

    The window from `warmup_s` to ``duration_s - tail_s`` is cut into equal slots, one fault
    each, at a random time in the middle 60% of its slot (so two faults are at least 40% of
    a slot apart). The slots are `interval_s` long, or shorter to fit every kind once; the
    first ``len(kinds)`` faults are a shuffle of all kinds, the rest drawn at random.

    Raises
    ------
    SoakError
        When the window cannot hold every kind with slots of at least MIN_SLOT_S.
    """
    window = duration_s - tail_s - warmup_s
    if window < MIN_SLOT_S * len(kinds):
        raise SoakError(
            f'{duration_s:g} s with a {warmup_s:g} s warm-up and a {tail_s:g} s tail leave '
            f'{window:g} s for faults; {len(kinds)} kinds need at least '
            f'{MIN_SLOT_S * len(kinds):g} s ({MIN_SLOT_S:g} s each)')
    count = max(len(kinds), int(window // interval_s))
    slot = window / count
    names = list(rng.permutation(list(kinds)))
    names += list(rng.choice(list(kinds), size=count - len(kinds)))
    return [Fault(str(kind), warmup_s + slot * (i + float(rng.uniform(0.2, 0.8))))
            for i, kind in enumerate(names)]


def first_after(times: Sequence[float], t: float) -> float | None:
    """Return the time from `t` to the first of the sorted `times` after it (None: none)."""
    i = int(np.searchsorted(np.asarray(times, dtype=float), t, side='right'))
    return None if i >= len(times) else float(times[i]) - t


def first_fresh_catch(tosses: Sequence[float], catches: Sequence[float], t: float
                      ) -> float | None:
    """Return the time from `t` to the first catch of a ball tossed after `t` (None: none).

    A ball already flying at `t` does not count: its catch shows nothing of what the loop does
    after `t`, e.g. after a goal was cancelled while the ball flew.  `tosses` and `catches`
    are sorted times.
    """
    toss = first_after(tosses, t)
    if toss is None:
        return None
    catch = first_after(catches, t + toss)
    return None if catch is None else toss + catch
