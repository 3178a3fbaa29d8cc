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
"""

import pathlib
import tempfile
import time
from typing import Any, Dict, List

from benchlib import Row
from motion_model.core.segmentation import TaskSpec
from motion_model.core.segmentation.labels import Labels
from motion_model.core.segmentation.learning import instances_from_labels
from motion_model.core.statistics import leave_one_out_error
from motion_model.training.learn_task import learn_segmentation, read_recording_for, score_task
from motion_model.training.pipeline import train
from motion_model.training.report import template_of

ROOT = pathlib.Path(__file__).resolve().parent.parent
LABELS = ROOT / 'data' / 'segmentation_labels'
CONFIG = ROOT / 'motion_model' / 'config'
TASKS = {
    'juggling': (ROOT / 'data' / 'juggling_demonstrations', LABELS / 'juggling_labels.yaml'),
    'reaching': (ROOT / 'data' / 'reaching_demonstrations', LABELS / 'reaching_labels.csv'),
}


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
                               'wall_s': learned.wall_s, 'files': {}}
    for label, spec in files.items():
        score = score_task(spec, recording, marked, every)
        phases = {name: score.summary('unlabelled', name) for name in spec.phase_names}
        figures['files'][label] = {'unlabelled': score.summary('unlabelled'), 'phases': phases,
                                   'labelled': score.summary('labelled'),
                                   'models': _loo(spec, recording)}
    rules = learned.spec.learned['phases']
    figures['rules'] = {name: rule['rule'] for name, rule in rules.items()}
    return figures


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


def _tables() -> None:
    for task in TASKS:
        figures = compare(task)
        print(f'\n{task} (learn-segmentation: {figures["cpu_s"]:.1f} s CPU, the search '
              f'{figures["search_cpu_s"]:.1f} s; {figures["wall_s"]:.1f} s wall)\n')
        print('| phase | learned rule | boundaries not labelled, learned: on the sample, '
              'median, worst [ms] | hand-written | LOO [mm] learned / hand-written (used) |')
        print('|---|---|---|---|---|')
        learned, hand = figures['files']['learned'], figures['files']['hand-written']
        for name, rule in figures['rules'].items():
            a, b = learned['phases'][name], hand['phases'][name]
            ma, mb = learned['models'][name], hand['models'][name]
            print(f'| {name} | {rule} | {a["exact"]}/{a["boundaries"]}, {a["median_ms"]}, '
                  f'{a["worst_ms"]} | {b["exact"]}/{b["boundaries"]}, {b["median_ms"]}, '
                  f'{b["worst_ms"]} | {ma["loo_mm"]:.2f} ({ma["used"]}) / '
                  f'{mb["loo_mm"]:.2f} ({mb["used"]}) |')
        for label in ('learned', 'hand-written'):
            summary = figures['files'][label]['unlabelled']
            print(f'{label}: all phases {summary}')


if __name__ == '__main__':
    _tables()
