"""Learned against hand-written task files on both bundled recordings (learned-segmentation.md).

For juggling and reaching: ``motion-model learn-segmentation`` learns the template's end
criteria from the labels of five clean cycles (data/segmentation_labels/, the simulators'
truth); then each task file, the learned one and the hand-written one, segments the whole
recording with the state machine, and its boundaries are compared with the truth on the
cycles that were not labelled (every phase's end: its count, how many on the true sample, the
median and the worst error [ms], the cycles missed). Each file is then trained on the
recording as ``motion-model train`` does (``ridge='auto'``, screened), and each phase's
leave-one-out trajectory error (the report's: every kept demonstration predicted from its own
conditions and duration by a model fitted without it, the mean point error) is given for both,
with the demonstrations used. The CPU time of the learning (the filter's run, the search, the
check by the machine) is the last row.

    python bench/bench_learned_segmentation.py          # the tables of the docs page
    python bench/bench_learned_segmentation.py --record docs/results/learned_segmentation.json

``--record PATH`` also writes every cell of the two tables as a figure of a record
(:mod:`motion_model.testing.records`), with what they were made from as its data: the page
quotes them from it (:func:`figures` names the keys).
"""

import argparse
import pathlib
import tempfile
import time
from typing import Any, Dict, List

from benchlib import Row
from motion_model.core.segmentation import TaskSpec
from motion_model.core.segmentation.labels import Labels
from motion_model.core.segmentation.learning import instances_from_labels
from motion_model.core.statistics import leave_one_out_error
from motion_model.testing import records
from motion_model.training.learn_task import learn_segmentation, read_recording_for, score_task
from motion_model.training.pipeline import describe_criterion, train
from motion_model.training.report import template_of

ROOT = pathlib.Path(__file__).resolve().parent.parent
LABELS = ROOT / 'data' / 'segmentation_labels'
CONFIG = ROOT / 'motion_model' / 'config'
TASKS = {
    'juggling': (ROOT / 'data' / 'juggling_demonstrations', LABELS / 'juggling_labels.yaml'),
    'reaching': (ROOT / 'data' / 'reaching_demonstrations', LABELS / 'reaching_labels.csv'),
}
#: What the figures depend on: a commit to these makes the record stale (``make docs`` warns).
MEASURES = ('motion_model/motion_model', 'motion_model/config', 'data',
            'bench/bench_learned_segmentation.py')
#: The two files compared, as the figures' keys name them.
FILES = {'learned': 'learned', 'hand-written': 'hand'}


def _loo(spec: TaskSpec, recording: Any) -> Dict[str, Dict[str, float]]:
    """Per phase: the leave-one-out trajectory error [mm] and the demonstrations used."""
    result = train([recording], spec, ridge='auto')
    out = {}
    for name, phase in result.phases.items():
        model = phase.model
        demos = [phase.demos[i] for i in phase.kept]
        loo = leave_one_out_error(demos, model.training.conditions, template_of(model),
                                  n_samples=model.n_samples)
        out[name] = {'loo_mm': 1e3 * loo.mean, 'used': len(demos),
                     'segments': sum(phase.reasons.values())}
    return out


def compare(task: str) -> Dict[str, Any]:
    """Learn the task's template; score and train both files; return the figures."""
    bag, labels = TASKS[task]
    truth = LABELS / f'{task}_truth.yaml'
    started = time.process_time()
    with tempfile.TemporaryDirectory() as scratch:
        learned = learn_segmentation(bag, labels, CONFIG / f'{task}_template.yaml',
                                     pathlib.Path(scratch) / 'learned.yaml', truth=truth,
                                     progress=False)
    cpu = time.process_time() - started
    hand = TaskSpec.load(CONFIG / f'{task}_task.yaml')
    recording = read_recording_for(hand, bag, progress=False)
    marked = instances_from_labels(Labels.load(labels, hand.phase_names), recording.times)
    every = instances_from_labels(Labels.load(truth, hand.phase_names), recording.times)
    files = {'learned': learned.spec, 'hand-written': hand}
    figures: Dict[str, Any] = {'cpu_s': cpu, 'search_cpu_s': learned.learned.cpu_s,
                               'wall_s': learned.wall_s, 'samples': len(recording.times),
                               'files': {}}
    for label, spec in files.items():
        score = score_task(spec, recording, marked, every)
        phases = {name: score.summary('unlabelled', name) for name in spec.phase_names}
        labelled = {name: score.summary('labelled', name) for name in spec.phase_names}
        figures['files'][label] = {'unlabelled': score.summary('unlabelled'), 'phases': phases,
                                   'labelled': score.summary('labelled'),
                                   'labelled_phases': labelled,
                                   'models': _loo(spec, recording)}
    rules = learned.spec.learned['phases']
    figures['rules'] = {name: rule['rule'] for name, rule in rules.items()}
    # The learned block without the candidates' list; the criterion the hand-written file has
    # in the learn slot's place, for each phase.
    figures['learned'] = {name: {k: v for k, v in rule.items() if k != 'tried'}
                          for name, rule in rules.items()}
    figures['hand_rules'] = {}
    for name, rule in rules.items():
        phase = hand.phase(name)
        figures['hand_rules'][name] = {
            'rule': describe_criterion(phase.end[rule['position']]),
            'min_duration_s': phase.min_duration_s}
    return figures


def _cell(summary: Dict[str, Any]) -> str:
    """Boundaries as a table cell: on the true sample, median and worst [ms]."""
    return (f'{summary["exact"]}/{summary["boundaries"]}, {summary["median_ms"]:.1f}, '
            f'{summary["worst_ms"]:.1f}')


def _ms(value: float) -> str:
    return f'{value:.1f} ms'


def figures(compared: Dict[str, Dict[str, Any]]) -> Dict[str, str]:
    """Return every cell of the two tables as the record's figures: key -> the text quoted.

    Per task ``T`` (``juggling``, ``reaching``), phase ``P`` and file ``F`` (``learned``,
    ``hand``):

    - ``T-P-rule``, ``T-P-hand-rule``: the learned rule and the hand-written file's
      criterion in its place, with the phase's ``min_duration_s``; ``T-P-range-K``: the range
      of the learned threshold ``K`` that does as well on the labels (``low..high``);
    - ``T-P-F``: the boundaries on the cycles not labelled as the table writes them (on the
      true sample, median, worst [ms]), and apart: ``T-P-F-exact``, ``T-P-F-median``,
      ``T-P-F-worst``; ``T-P-F-labelled`` (and ``-labelled-worst``): on the labelled
      segments; ``T-P-left-out``: the learned rule's with each labelled cycle left out;
    - ``T-P-F-loo``: the leave-one-out trajectory error [mm] with the demonstrations used,
      ``4.16 (48)``;
    - ``T-all-F``: every phase's boundaries together, with the cycles missed;
      ``T-unlabelled``: the cycles not labelled; ``T-left-out-median`` and
      ``T-unlabelled-median``: the spread of the learned rules' medians over the phases, with
      each labelled cycle left out and on the cycles not labelled; ``T-loo-difference``: the
      spread of the phases' leave-one-out differences between the files;
    - ``T-samples``, ``T-cpu``, ``T-search-cpu``: the recording's samples, the learning's CPU
      time and its search's.
    """
    out: Dict[str, str] = {}
    for task, compared_task in compared.items():
        files = {FILES[label]: data for label, data in compared_task['files'].items()}
        learned = compared_task['learned']
        phases = list(learned)
        out[f'{task}-unlabelled'] = str(files['learned']['phases'][phases[0]]['boundaries'])
        for name in phases:
            rule = learned[name]
            hand = compared_task['hand_rules'][name]
            out[f'{task}-{name}-rule'] = (f'{rule["rule"]}, min_duration_s '
                                          f'{rule["min_duration_s"]:g}')
            out[f'{task}-{name}-hand-rule'] = (f'{hand["rule"]}, min_duration_s '
                                               f'{hand["min_duration_s"]:g}')
            for key, (low, high) in rule['ranges'].items():
                out[f'{task}-{name}-range-{key}'] = f'{low:g}..{high:g}'
            out[f'{task}-{name}-left-out'] = _cell(rule['left_out'])
            for short, data in files.items():
                cell = data['phases'][name]
                key = f'{task}-{name}-{short}'
                out[key] = _cell(cell)
                out[f'{key}-exact'] = f'{cell["exact"]}/{cell["boundaries"]}'
                out[f'{key}-median'] = _ms(cell['median_ms'])
                out[f'{key}-worst'] = _ms(cell['worst_ms'])
                out[f'{key}-labelled'] = _cell(data['labelled_phases'][name])
                out[f'{key}-labelled-worst'] = _ms(data['labelled_phases'][name]['worst_ms'])
                model = data['models'][name]
                out[f'{key}-loo'] = f'{model["loo_mm"]:.2f} ({model["used"]})'
        for short, data in files.items():
            every = data['unlabelled']
            missed = 'none missed' if not every['missed'] else f'{every["missed"]} missed'
            out[f'{task}-all-{short}'] = f'{_cell(every)}, {missed}'
        out[f'{task}-left-out-median'] = records.span(
            [learned[name]['left_out']['median_ms'] for name in phases], 1, 'ms')
        out[f'{task}-unlabelled-median'] = records.span(
            [files['learned']['phases'][name]['median_ms'] for name in phases], 1, 'ms')
        out[f'{task}-loo-difference'] = records.span(
            [abs(files['learned']['models'][name]['loo_mm']
                 - files['hand']['models'][name]['loo_mm']) for name in phases], 2, 'mm')
        out[f'{task}-samples'] = str(compared_task['samples'])
        out[f'{task}-cpu'] = f'{compared_task["cpu_s"]:.1f} s'
        out[f'{task}-search-cpu'] = f'{compared_task["search_cpu_s"]:.1f} s'
    return out


def run() -> List[Row]:
    """Rows of the comparison (see the module docstring)."""
    rows = []
    for task in TASKS:
        figures = compare(task)
        for label, data in figures['files'].items():
            summary = data['unlabelled']
            rows.append(Row('learned segmentation', f'{task}, {label}: boundaries on the '
                            'cycles not labelled, median', summary['median_ms'], 'ms', None,
                            f'worst {summary["worst_ms"]} ms, {summary["exact"]}/'
                            f'{summary["boundaries"]} on the true sample, '
                            f'{summary["missed"]} missed'))
            loo = ', '.join(f'{n} {v["loo_mm"]:.2f}' for n, v in data['models'].items())
            mean = sum(v['loo_mm'] for v in data['models'].values()) / len(data['models'])
            rows.append(Row('learned segmentation', f'{task}, {label}: leave-one-out '
                            'trajectory error, mean over the phases', mean, 'mm', None,
                            f'per phase {loo} mm'))
        rows.append(Row('learned segmentation', f'{task}: learn-segmentation CPU time',
                        figures['cpu_s'], 's', None,
                        f'of which the search {figures["search_cpu_s"]:.2f} s'))
    return rows


def _tables(compared: Dict[str, Dict[str, Any]]) -> None:
    for task, result in compared.items():
        print(f'\n{task} (learn-segmentation: {result["cpu_s"]:.1f} s CPU, the search '
              f'{result["search_cpu_s"]:.1f} s; {result["wall_s"]:.1f} s wall; '
              f'{result["samples"]} samples)\n')
        print('| phase | learned rule | boundaries not labelled, learned: on the sample, '
              'median, worst [ms] | hand-written | LOO [mm] learned / hand-written (used) |')
        print('|---|---|---|---|---|')
        learned, hand = result['files']['learned'], result['files']['hand-written']
        for name, rule in result['rules'].items():
            ma, mb = learned['models'][name], hand['models'][name]
            print(f'| {name} | {rule} | {_cell(learned["phases"][name])} | '
                  f'{_cell(hand["phases"][name])} | {ma["loo_mm"]:.2f} ({ma["used"]}) / '
                  f'{mb["loo_mm"]:.2f} ({mb["used"]}) |')
        for label in ('learned', 'hand-written'):
            summary = result['files'][label]['unlabelled']
            print(f'{label}: all phases {summary}')


def main(argv: List[str] | None = None) -> int:
    """Print the tables; with ``--record PATH``, write their figures as a record too."""
    parser = argparse.ArgumentParser(description=(__doc__ or '').split('\n\n')[0])
    parser.add_argument('--record', type=pathlib.Path, metavar='PATH',
                        help='write every figure of the tables as a record here '
                        '(docs/results/learned_segmentation.json)')
    args = parser.parse_args(argv)
    started = records.stamp(ROOT, MEASURES)
    compared = {task: compare(task) for task in TASKS}
    _tables(compared)
    if args.record is not None:
        path = args.record.resolve()
        shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
        command = f'python bench/bench_learned_segmentation.py --record {shown}'
        records.write(path, ROOT, command, MEASURES, figures(compared),
                      records.without_paths(compared), started)
        print(f'\nwrote the record {shown}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
