"""What the trajectory_server counts and reports on /diagnostics, in every lifecycle state."""

from __future__ import annotations

import dataclasses
import math

from diagnostic_msgs.msg import DiagnosticStatus
from motion_model.core.execution import FinishedNotice, RefusedNotice, TargetNotice
from motion_model.nodes._common import diagnostic_values

__all__ = ['ServerStats']


@dataclasses.dataclass
class ServerStats:
    """Counts since the node started, and the last safe stop."""

    replans: int = 0
    replans_reported: int = 0           # at the last /diagnostics, for the rate
    reported_at: float = -math.inf      # when that was [executor s]
    tick_overruns: int = 0              # ticks that came more than a period late
    last_tick: float = math.inf         # [executor s]; inf: the tick was stopped
    limit_refusals: int = 0             # plans the limits refused (none of them sent)
    phases_refused: int = 0             # phase starts refused in whole-task runs (which went on)
    last_refusal: str = ''
    targets_refused: int = 0            # outside the workspace, or not finite
    last_target_refusal: str = ''
    stale_targets: int = 0              # landings the world's catch target came after
    safe_stops: int = 0
    last_safe_stop: str = ''
    last_result: str = ''

    def tick(self, t: float, period_s: float) -> None:
        """Count a tick at `t` [s] that came more than a period late."""
        if t - self.last_tick > 2.0 * period_s:
            self.tick_overruns += 1
        self.last_tick = t

    def refused(self, notice: RefusedNotice) -> None:
        """Count a phase start refused in a run that goes on (a limit, for the counts too)."""
        self.phases_refused += 1
        self.limit_refusals += 1
        self.last_refusal = f'{notice.phase}: {notice.reason}'

    def target(self, notice: TargetNotice) -> None:
        """Count a target refused, or dropped as stale."""
        if notice.stale:
            self.stale_targets += 1
        else:
            self.targets_refused += 1
            self.last_target_refusal = notice.reason

    def finished(self, notice: FinishedNotice) -> None:
        """Count a run's end."""
        self.last_result = notice.message
        if notice.refused:
            self.limit_refusals += 1
        if notice.safe_stop:
            self.safe_stops += 1
            self.last_safe_stop = notice.message

    def status(self, t: float, lifecycle: str, hardware_id: str, configured: bool,
               model_file: str | None, phase: str | None, cycle: int, waiting: bool,
               run: int) -> DiagnosticStatus:
        """Return the server's status at `t` [s] and count the replans reported.

        Parameters
        ----------
        t : float
            Now [executor s].
        lifecycle : str
            The lifecycle state.
        hardware_id : str
            What the arm is reached through.
        configured : bool
            Whether a task is loaded (configure succeeded).
        model_file : str or None
            The model loaded from ('' for one given otherwise), or None: no model.
        phase : str or None
            The running phase ('' while a run starts), or None: no run.
        cycle : int
            The running cycle.
        waiting : bool
            Whether a run waits for the arm.
        run : int
            Runs started so far.
        """
        rate = 0.0
        if math.isfinite(self.reported_at) and t > self.reported_at:
            rate = (self.replans - self.replans_reported) / (t - self.reported_at)
        self.replans_reported, self.reported_at = self.replans, t
        running = phase is not None
        entry = DiagnosticStatus(name='trajectory_server', hardware_id=hardware_id)
        entry.level, entry.message = DiagnosticStatus.OK, lifecycle
        if configured and model_file is None:
            entry.level, entry.message = DiagnosticStatus.WARN, 'no model loaded'
        elif self.last_safe_stop and not running and not waiting:
            # Until the next run: the arm holds where the server stopped it.
            entry.level, entry.message = DiagnosticStatus.ERROR, self.last_safe_stop
        elif running:
            entry.message = f'{lifecycle}: running {phase or "(starting)"}'
        elif waiting:
            entry.message = f'{lifecycle}: waiting for the arm'
        entry.values = diagnostic_values(
            lifecycle_state=lifecycle, model_loaded=model_file is not None,
            model_file=model_file or '', running=running, phase=phase or '',
            cycle=cycle if running else 0, run=run, replans_per_s=f'{rate:.2f}',
            replans=self.replans, tick_overruns=self.tick_overruns,
            limit_refusals=self.limit_refusals, phases_refused=self.phases_refused,
            last_refusal=self.last_refusal, targets_refused=self.targets_refused,
            last_target_refusal=self.last_target_refusal, stale_targets=self.stale_targets,
            safe_stops=self.safe_stops,
            last_safe_stop=self.last_safe_stop, last_result=self.last_result)
        return entry
