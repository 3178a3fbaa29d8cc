"""
Train a task from recordings and write what `motion-model train` writes: model, report, summary.

ROS-free. :func:`train_task` is the one way from a recording to a saved model: the
``motion-model train`` command and the demo (``motion-model demo``, ``motion-model soak``) both
call it. It trains with :func:`motion_model.training.pipeline.train_files`, writes the model
file, optionally the HTML report (:mod:`motion_model.training.report`), and returns a
:class:`TrainedTask` whose :meth:`~TrainedTask.summary_lines` say per phase what was used and
excluded, and where everything went.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
import pathlib
import time
from typing import Any, List, TYPE_CHECKING

from motion_model.core import ModelError
from motion_model.core.segmentation import TaskSpec
from motion_model.training.bag import BagError
from motion_model.training.pipeline import train_files, TrainingError, TrainingResult

if TYPE_CHECKING:
    from motion_model.training.report import ReportFiles

__all__ = ['TRAINING_ERRORS', 'TrainedTask', 'train_task', 'phase_lines']

PathLike = str | os.PathLike[str]

#: What :func:`train_task` raises for bad input (a bag, a task file, a path): each names it.
TRAINING_ERRORS = (BagError, TrainingError, ModelError, OSError)


def phase_lines(result: TrainingResult) -> List[str]:
    """Return per phase: demonstrations, exclusions (where and why), N and final velocities."""
    lines = []
    for name, phase in result.phases.items():
        velocity = ', '.join(f'{v} {phase.final_velocity[v]:+.3f} m/s'
                             for v in phase.final_velocity)
        lines.append(f'{name}: {len(phase.demos)} demonstrations, {len(phase.kept)} used, '
                     f'{len(phase.exclusions)} excluded, N = {phase.model.n_harmonics}, '
                     f'final velocity {velocity}')
        for item in phase.exclusions:
            where = phase.sources[item.index]
            lines.append(f'  excluded #{item.index} ({where.source} at {where.start_s:.2f} s, '
                         f'{item.kind}): {item.message}')
    return lines


@dataclass(frozen=True)
class TrainedTask:
    """
    A trained task and the files written for it.

    Attributes
    ----------
    result : TrainingResult
        The training (the model, its phases' demonstrations, exclusions and timings).
    model_path : pathlib.Path
        The model file written.
    report : ReportFiles or None
        The report written, or None when none was asked for.
    report_s : float
        Wall time of writing the report [s] (0 without one).
    """

    result: TrainingResult
    model_path: pathlib.Path
    report: ReportFiles | None
    report_s: float = 0.0

    def summary_lines(self) -> List[str]:
        """Return what `motion-model train` prints: per phase, the training, the report."""
        result = self.result
        lines = phase_lines(result)
        lines.append(f'trained on {result.n_samples} samples from {len(result.sources)} '
                     f'recording(s) in {result.timings["total"]:.2f} s -> '
                     f'{os.fspath(self.model_path)}')
        if self.report is not None:
            lines.extend(self.report.summary)
            lines.append(f'report -> {self.report.html} in {self.report_s:.1f} s')
        return lines


def train_task(recordings: List[PathLike], task: TaskSpec | PathLike, output: PathLike,
               *, report: PathLike | None = None, include_training: bool = True,
               ridge: Any = 'auto', **options: Any) -> TrainedTask:
    """
    Train a task from recordings; write the model file and, with `report`, the report.

    Parameters
    ----------
    recordings : list of str or path-like
        rosbag2 recordings (directories, .mcap or .db3 files) or CSV files; several are pooled.
    task : TaskSpec or str or path-like
        The task, or its YAML file.
    output : str or path-like
        The model file to write (its directory is created if missing).
    report : str or path-like, optional
        The directory to write ``report.html`` and its PNG figures into.
    include_training : bool
        Store the training coefficients in the model file (what `motion-model inspect` reads
        its statistics from); without them, each phase's residual factor is stored instead.
    ridge : str or float
        The regression's ridge (see :class:`motion_model.core.PhaseModel`); 'auto' (empirical
        Bayes), the default of `motion-model train` and of the demo.
    **options
        Keyword arguments of :func:`motion_model.training.pipeline.train_files` (topics,
        ``progress``, ``strict``) and of :func:`~motion_model.training.pipeline.train`
        (``robust``, ``threshold``, ``max_fraction``).

    Returns
    -------
    TrainedTask

    Raises
    ------
    BagError, TrainingError, ModelError, OSError
        (:data:`TRAINING_ERRORS`) A recording, the task file or a path that does not do; the
        message names it. No model file is written then.
    """
    result = train_files(recordings, task, ridge=ridge, **options)
    path = pathlib.Path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    result.task_model.save(path, include_training=include_training,
                           include_uncertainty=not include_training)
    if report is None:
        return TrainedTask(result, path, None)
    # Imported here: matplotlib, which the report draws with, takes 0.8 s to import (on a
    # busy 2-core EPYC, where all of `motion-model --help` takes 3 s; the command imports this
    # module), and a training without a report has no need of it.
    from motion_model.training.report import write_report

    started = time.perf_counter()
    files = write_report(result, report)
    return TrainedTask(result, path, files, time.perf_counter() - started)
