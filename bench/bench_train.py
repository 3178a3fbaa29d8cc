"""Training at tracker speed: `motion-model train` from bag to model, in poses per second.

Per bundled recording (``data/juggling_demonstrations`` with ``config/juggling_task.yaml``,
``data/reaching_demonstrations`` with ``config/reaching_task.yaml``), what the command does
after Python's start-up and its imports: read the task file, read the bag (every pose message
decoded and checked), segment it, fit and screen every phase, write the model file
(``training.train_task`` without a report). The figure is the recording's poses over the median
wall time of ``REPEAT`` runs in this process (the first run is a warm-up: it parses the bag's
message definitions once; it is reported apart); target: at least 100,000 poses/s. The note
gives the CPU time of the same runs (what the training needs when it has a core to itself: the
machine is shared) and the load average over the runs.

Where the time goes: the read (rosbags' index and decompression, the records and the CDR
fields with numpy), the causal filter (``estimate_recording``), the phase state machine (the
rest of ``segment_recording``), the fitting with its screening, the model file; and the report,
which the command writes only when asked (``--report``). Each is a median over runs of its own.

Side by side in the same run (:func:`benchlib.paired`, medians, the ratio of the two): the
vectorised segmentation against the sample-by-sample machine (``sample_by_sample=True``, what
segmenting was before; the two give the same segments, checked here), and the bag read against
rosbags' reader deserialising message by message (what reading was before).
"""

import os
import pathlib
import statistics
import sys
import tempfile
import time

from benchlib import paired, Row
from motion_model.core.segmentation import estimate_recording, segment_recording, TaskSpec
from motion_model.training import bag as bagio
from motion_model.training.bag_chunks import split_messages
from motion_model.training.pipeline import load_recordings, train_files
from motion_model.training.train_task import train_task
from rosbags.rosbag2 import Reader

ROOT = pathlib.Path(__file__).resolve().parent.parent
CASES = (('juggling', ROOT / 'data' / 'juggling_demonstrations',
          ROOT / 'motion_model' / 'config' / 'juggling_task.yaml'),
         ('reaching', ROOT / 'data' / 'reaching_demonstrations',
          ROOT / 'motion_model' / 'config' / 'reaching_task.yaml'))
REPEAT = 15
PAIRED_REPEAT = 3


def _median_run(call, repeat):
    """Return the median wall and CPU time [s] of ``call``, after one warm-up call."""
    call()
    walls, cpus = [], []
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.thread_time()
        call()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.thread_time() - cpu)
    return statistics.median(walls), statistics.median(cpus)


def _rosbags_read(path, spec):
    """Read the poses as before: rosbags' reader and deserialiser, message by message."""
    reader = Reader(path)
    reader.open()
    try:
        poses = bagio._find_connections(path, reader.connections, spec.pose_topic,
                                        bagio.POSE_TYPE)
        split = split_messages(((c, raw) for c, _, raw in reader.messages(connections=poses)),
                               {c.id for c in poses})
        store, _ = bagio._store_for(poses)
        return bagio._decode_poses(store, split.poses, standard=False)
    finally:
        reader.close()


def _case(name, path, task, output):
    spec = TaskSpec.load(task)
    load = os.getloadavg()[0]
    first = time.perf_counter()
    trained = train_task([path], task, output)
    first = time.perf_counter() - first
    n = trained.result.n_samples
    wall, cpu = _median_run(lambda: train_task([path], task, output), REPEAT)
    load = f'{load:.1f}-{os.getloadavg()[0]:.1f}'
    rows = [Row('train', f'{name}: bag to model file ({n} poses)', n / wall, 'poses/s',
                '>= 100000', f'median {wall * 1e3:.0f} ms wall, {cpu * 1e3:.0f} ms CPU '
                f'({n / cpu:,.0f} poses/s of CPU); first run {first * 1e3:.0f} ms; load '
                f'average {load}')]
    # Where the time goes.
    recordings = load_recordings([path], pose_topic=spec.pose_topic,
                                 events_topic=spec.events_topic,
                                 target_topics=spec.target_topics)
    rec = recordings[0]
    centre = any(c.kind in ('speed_above', 'speed_below') for p in spec.phases for c in p.end)
    stages = {
        'read the task file': lambda: TaskSpec.load(task),
        'read the bag': lambda: load_recordings(
            [path], pose_topic=spec.pose_topic, events_topic=spec.events_topic,
            target_topics=spec.target_topics),
        'causal filter': lambda: estimate_recording(spec.filter_spec, rec.times,
                                                    rec.positions, centre),
        'segment (filter and state machine)': lambda: segment_recording(
            spec, rec.times, rec.positions, rec.events, targets=rec.targets),
    }
    times = {label: _median_run(call, REPEAT) for label, call in stages.items()}
    result = train_files([path], spec, ridge='auto')
    fits = [train_files([path], spec, ridge='auto').timings['fit'] for _ in range(REPEAT)]
    times['fit and screen'] = (statistics.median(fits), float('nan'))
    times['write the model file'] = _median_run(
        lambda: result.task_model.save(output, include_training=True), REPEAT)
    machine = times['segment (filter and state machine)'][0] - times['causal filter'][0]
    for label, (seconds, _) in times.items():
        rows.append(Row('train', f'{name}: {label}', seconds * 1e3, 'ms'))
    rows.append(Row('train', f'{name}: state machine (segment - filter)', machine * 1e3, 'ms'))
    with tempfile.TemporaryDirectory() as report:
        started = time.perf_counter()
        train_task([path], task, output, report=report)
        rows.append(Row('train', f'{name}: the report (--report, once, with the training)',
                        (time.perf_counter() - started) * 1e3, 'ms'))
    # Side by side.
    vectorised = segment_recording(spec, rec.times, rec.positions, rec.events,
                                   targets=rec.targets)
    by_sample = segment_recording(spec, rec.times, rec.positions, rec.events,
                                  targets=rec.targets, sample_by_sample=True)
    if [(s.phase, s.reason, s.start_sample, s.end_sample) for s in vectorised] != \
            [(s.phase, s.reason, s.start_sample, s.end_sample) for s in by_sample]:
        raise RuntimeError(f"{name}: the vectorised segments differ from the machine's")
    timing = paired(stages['segment (filter and state machine)'], lambda: segment_recording(
        spec, rec.times, rec.positions, rec.events, targets=rec.targets,
        sample_by_sample=True), PAIRED_REPEAT, warmup=1)
    rows.append(Row('train', f'{name}: segment, vectorised', n / timing.wall * 1e9, 'poses/s',
                    None, f'{timing.reference / timing.wall:.0f} x the sample-by-sample '
                    f"machine's {n / timing.reference * 1e9:,.0f} poses/s (same run, same "
                    f'{len(vectorised)} segments)'))
    timing = paired(stages['read the bag'], lambda: _rosbags_read(path, spec), PAIRED_REPEAT,
                    warmup=1)
    rows.append(Row('train', f'{name}: read the bag, poses/s', n / timing.wall * 1e9, 'poses/s',
                    None,
                    f'{timing.reference / timing.wall:.1f} x rosbags message by message '
                    f'({n / timing.reference * 1e9:,.0f} poses/s, same run)'))
    return rows


def run() -> list[Row]:
    """Return the training rows of the benchmark table."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, path, task in CASES:
            rows += _case(name, path, task, pathlib.Path(tmp) / f'{name}.json')
    return rows


if __name__ == '__main__':
    from run_all import machine, table
    print(table(run()))
    print(f"machine: {machine()['cpu']}, {machine()['cores']} cores")
    sys.exit(0)
