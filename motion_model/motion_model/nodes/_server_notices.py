"""The trajectory_server's notices: what its executor reports, to the arm, counts and log."""

from __future__ import annotations

from typing import Any

from motion_model.core.execution import (FinishedNotice, PhaseNotice, PlanNotice, RefusedNotice,
                                         TargetNotice, TaskExecutor)
from motion_model.nodes._server_diagnostics import ServerStats
from motion_model.nodes._server_outputs import ArmOutputs
from motion_model.nodes._server_runs import Runs
import numpy as np

__all__ = ['NoticeHandler']


def _rounded(position: np.ndarray | None) -> list[float] | None:
    return None if position is None else np.round(position, 4).tolist()


class NoticeHandler:
    """Publishes what the executor reported, counts it, logs it; resolves a goal whose run ended.

    Parameters
    ----------
    logger : rclpy logger
        The node's.
    stats : ServerStats
        What /diagnostics reports.
    outputs : ArmOutputs
        The arm's and the viewers' publishers.
    runs : Runs
        The action's goals.
    """

    def __init__(self, logger: Any, stats: ServerStats, outputs: ArmOutputs, runs: Runs) -> None:
        self._logger = logger
        self._stats = stats
        self._outputs = outputs
        self._runs = runs

    def handle(self, executor: TaskExecutor) -> bool:
        """Take the executor's notices; return whether there were any."""
        notices = executor.drain()
        for notice in notices:
            if isinstance(notice, PlanNotice):
                if notice.cause == 'refused':
                    self._stats.limit_refusals += 1
                    self._logger.warning(f'{notice.phase}: {notice.message}; the plan '
                                         'before it goes on')
                    continue
                if notice.cause != 'start':
                    self._stats.replans += 1
                self._outputs.plan_changed()
                if notice.message:
                    self._logger.warning(f'{notice.phase}: {notice.message}')
                if notice.far_outside:
                    self._logger.warning(
                        f'{notice.phase}: planned far outside the training range, where the '
                        f'model extrapolates: {", ".join(notice.far_outside)}',
                        throttle_duration_sec=2.0)
                # Only the latest plan goes out: a start and a replan in one batch send one.
                if notice is next(n for n in reversed(notices) if isinstance(n, PlanNotice)
                                  and n.cause != 'refused'):
                    self._outputs.plan(executor)
            elif isinstance(notice, PhaseNotice):
                self._outputs.phase(notice)
            elif isinstance(notice, RefusedNotice):
                self._stats.refused(notice)
                self._logger.warning(
                    f'cycle {notice.cycle + 1}: phase {notice.phase!r} refused: {notice.reason}; '
                    f'holding at {_rounded(executor.hold)} m, the ball counts as lost, the next '
                    'cycle starts from there')
                self._runs.hold(executor)
            elif isinstance(notice, TargetNotice):
                self._stats.target(notice)
                if notice.stale:
                    self._logger.info(notice.reason)
                else:
                    self._logger.warning(f'{notice.reason}: refused, nothing planned '
                                         'toward it', throttle_duration_sec=1.0)
            elif isinstance(notice, FinishedNotice):
                self._runs.finished(notice)
                self._stats.finished(notice)
                # One call site per severity: rclpy's logger refuses to change it at one site.
                text = f'run {self._runs.serial} over: {notice.message} ({notice.replans} replans)'
                if notice.safe_stop:
                    self._runs.hold(executor)
                    self._logger.error(f'{text}; holding at {_rounded(executor.hold)} m, '
                                       'waiting for a new goal')
                elif notice.success:
                    self._logger.info(text)
                else:
                    self._logger.warning(text)
        return bool(notices)
