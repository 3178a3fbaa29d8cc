"""The ``motion-model train`` subcommand: bags (or CSV recordings) + task file -> model + report.

``register_cli(subparsers)`` adds it to an :mod:`argparse` command (``motion-model`` lists it
in :data:`motion_model.cli.commands.SUBCOMMANDS`); :func:`run` hands the options to
:func:`motion_model.training.train_task.train_task`, which the demo calls too.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any, List, TextIO
import warnings

from motion_model.cli.arguments import ridge_argument
from motion_model.training.bag import DamagedBagWarning
from motion_model.training.screening import DEFAULT_MAX_FRACTION, DEFAULT_THRESHOLD
from motion_model.training.train_task import train_task, TRAINING_ERRORS

__all__ = ['register_cli', 'run']

_PROG = 'motion-model train'


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not 0.0 <= value < 0.5:
        raise argparse.ArgumentTypeError(f'expected a share in [0, 0.5), got {value}')
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f'expected a number > 0, got {value}')
    return value


def register_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``train`` subcommand (its ``func`` default runs :func:`run`).

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From ``parser.add_subparsers()``.

    Returns
    -------
    argparse.ArgumentParser
        The subcommand's parser.
    """
    p = subparsers.add_parser(
        'train', help='train a task model from rosbag2 recordings (or CSV)',
        description="Segment recordings offline with the task file's state machine, fit "
        'every phase (excluding demonstrations that are not instances of it), and write the '
        'model file (JSON) and, with --report, the training report (HTML and PNG). '
        'Recordings are rosbag2 directories (mcap or sqlite3), .mcap or .db3 files, or CSV '
        'files with a header time,x,y,z[,event].')
    p.add_argument('recordings', nargs='+', metavar='BAG',
                   help='rosbag2 recordings (several are pooled)')
    p.add_argument('--task', required=True, metavar='TASK.yaml',
                   help='task file (phases, conditions, end criteria), e.g. '
                   'config/juggling_task.yaml')
    p.add_argument('-o', '--output', required=True, metavar='MODEL.json',
                   help='model file to write')
    p.add_argument('--report', metavar='DIR',
                   help='write report.html and the PNG figures into this directory')
    p.add_argument('--pose-topic', help="PoseStamped topic (default: the task file's, "
                   'tracker/pose_1)')
    p.add_argument('--events-topic', help="WorldEvent topic (default: the task file's, events)")
    p.add_argument('--no-robust', action='store_true',
                   help="fit every demonstration (the paper's plain regression), no screening")
    p.add_argument('--outlier-threshold', type=_positive, default=DEFAULT_THRESHOLD,
                   metavar='Z', help='robust z-score above which a demonstration is excluded '
                   f'(default {DEFAULT_THRESHOLD:g})')
    p.add_argument('--max-excluded', type=_fraction, default=DEFAULT_MAX_FRACTION,
                   metavar='SHARE', help='largest share of a phase that may be excluded '
                   f'(default {DEFAULT_MAX_FRACTION:g})')
    p.add_argument('--ridge', type=ridge_argument, default='auto',
                   help="'auto' (default: empirical Bayes), 0 (the paper's pseudo-inverse), a "
                   'strength, or a method name (see `motion-model fit --help`)')
    p.add_argument('--no-training', action='store_true',
                   help='do not store the training coefficients in the model file (smaller, '
                   'but `motion-model inspect` then has no statistics)')
    p.add_argument('--strict', action='store_true',
                   help='refuse a cut-off bag (a crash, power loss or full disk) instead of '
                   'training on its complete messages with a warning saying what was lost')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('-q', '--quiet', action='store_true', help='print only errors and warnings')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace, out: TextIO | None = None,
        err: TextIO | None = None) -> int:
    """Run ``train`` with parsed arguments; return the exit status (0 ok, 1 error).

    Parameters
    ----------
    args : argparse.Namespace
        From the parser :func:`register` made.
    out, err : file-like, optional
        Where results and errors go (default stdout and stderr).

    Returns
    -------
    int
    """
    stdout = sys.stdout if out is None else out
    stderr = sys.stderr if err is None else err
    caught: List[warnings.WarningMessage] = []
    try:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter('always', DamagedBagWarning)
                trained = train_task(
                    args.recordings, args.task, args.output, report=args.report,
                    include_training=not args.no_training, pose_topic=args.pose_topic,
                    events_topic=args.events_topic,
                    progress=False if args.no_progress else None, strict=args.strict,
                    robust=not args.no_robust, threshold=args.outlier_threshold,
                    max_fraction=args.max_excluded, ridge=args.ridge)
        finally:
            # Also when training then fails: what was lost says why.
            for item in caught:
                if issubclass(item.category, DamagedBagWarning):
                    print(f'{_PROG}: warning: {item.message}', file=stderr)
                else:
                    warnings.warn_explicit(item.message, item.category, item.filename,
                                           item.lineno)
    except TRAINING_ERRORS as error:
        print(f'{_PROG}: error: {error}', file=stderr)
        return 1
    if not args.quiet:
        for line in trained.summary_lines():
            print(line, file=stdout)
    return 0
