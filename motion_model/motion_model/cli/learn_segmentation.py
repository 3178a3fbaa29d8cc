"""The ``motion-model learn-segmentation`` subcommand: recording + labels + template -> task file.

``register_cli(subparsers)`` adds it to the ``motion-model`` parser (listed in
:data:`motion_model.cli.commands.SUBCOMMANDS`); :func:`run` hands the options to
:func:`motion_model.training.learn_task.learn_segmentation`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from typing import Any, TextIO

from motion_model.training.learn_task import learn_segmentation
from motion_model.training.train_task import TRAINING_ERRORS

__all__ = ['register_cli', 'run']

_PROG = 'motion-model learn-segmentation'


def register_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``learn-segmentation`` subcommand (its ``func`` default runs :func:`run`).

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
        'learn-segmentation', help="learn a task file's end criteria from labelled "
        'boundaries in a recording',
        description='Fill the learn slots of a template (a task file whose phases leave '
        'their end criteria to learn, with the kinds of criterion to try and their bounds) '
        'with the criteria and thresholds that make the phase state machine, the one the '
        'robot runs, end the labelled segments on their samples; write the task file, with a '
        'learned block saying how and with which boundary errors. Prints per phase the rule '
        'chosen, its boundary errors on the labelled segments, on them with each cycle left '
        'out of the search, and with --truth on the cycles not labelled, and the segments '
        'each rule accepted and rejected over the recording.')
    p.add_argument('recording', metavar='BAG',
                   help='the rosbag2 recording (directory, .mcap or .db3) or a CSV recording')
    p.add_argument('--labels', required=True, metavar='LABELS',
                   help='the labelled segments: YAML or CSV (phase, start_s, end_s[, cycle])')
    p.add_argument('--task', required=True, metavar='TEMPLATE.yaml',
                   help="the template: a task file with learn slots in its phases' end lists")
    p.add_argument('-o', '--output', required=True, metavar='TASK.yaml',
                   help='the task file to write')
    p.add_argument('--truth', metavar='LABELS',
                   help='every true segment (same form as --labels), to score the cycles not '
                   "labelled against, e.g. a simulator's")
    p.add_argument('--strict', action='store_true',
                   help='refuse a cut-off bag instead of reading its complete messages')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('-q', '--quiet', action='store_true', help='print only errors')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace, out: TextIO | None = None,
        err: TextIO | None = None) -> int:
    """Run ``learn-segmentation`` with parsed arguments; return the exit status.

    Parameters
    ----------
    args : argparse.Namespace
        From the parser :func:`register_cli` made.
    out, err : file-like, optional
        Where results and errors go (default stdout and stderr).

    Returns
    -------
    int
        0, or 1 after a one-line error naming the file at fault.
    """
    stdout = sys.stdout if out is None else out
    stderr = sys.stderr if err is None else err
    words = [*_PROG.split(), args.recording, '--labels', args.labels, '--task', args.task,
             '-o', args.output] + (['--truth', args.truth] if args.truth else [])
    try:
        learned = learn_segmentation(
            args.recording, args.labels, args.task, args.output, truth=args.truth,
            command=shlex.join(words), progress=False if args.no_progress else None,
            strict=args.strict)
    except TRAINING_ERRORS as error:
        print(f'{_PROG}: error: {error}', file=stderr)
        return 1
    if not args.quiet:
        for line in learned.summary_lines():
            print(line, file=stdout)
    return 0
