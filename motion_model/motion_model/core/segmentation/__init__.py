"""Phase segmentation: the task file and the state machine that cuts a pose stream into phases.

Online a node feeds samples one by one to a :class:`PhaseStateMachine`; offline,
:func:`segment_recording` finds the same segments in a whole recording at once (or feeds the
machine sample by sample, ``sample_by_sample=True``)::

    spec = TaskSpec.load('config/juggling_task.yaml')
    machine = PhaseStateMachine(spec)
    for output in machine.update(t, [x, y, z], events=('catch',)):
        ...                                   # Boundary (start/end) or finished Segment
    segments = segment_recording(spec, times, positions, events)
"""

from motion_model.core.segmentation.errors import SampleError, SegmentationError, TaskSpecError
from motion_model.core.segmentation.filter import (CausalDifferentiator, estimate_recording,
                                                   KinematicEstimate, RecordingEstimates)
from motion_model.core.segmentation.machine import (Boundary, END, FINISHED, PhaseStateMachine,
                                                    RUNNING, Segment, START, SYNCHRONISING)
from motion_model.core.segmentation.offline import segment_recording
from motion_model.core.segmentation.retargeting import compose, retargeted
from motion_model.core.segmentation.spec import (AccelerationBelow, COMPONENTS, CRITERIA,
                                                 Criterion, EventCriterion, FilterSpec,
                                                 FORMAT_VERSION, PhaseSpec, PositionReached,
                                                 SpeedAbove, SpeedBelow, TaskSpec, TauComplete,
                                                 Timeout, VelocitySignChange)

__all__ = [
    'TaskSpec', 'PhaseSpec', 'FilterSpec', 'Criterion', 'AccelerationBelow', 'PositionReached',
    'EventCriterion', 'VelocitySignChange', 'SpeedAbove', 'SpeedBelow', 'TauComplete', 'Timeout',
    'CRITERIA', 'COMPONENTS',
    'FORMAT_VERSION', 'PhaseStateMachine', 'segment_recording', 'Boundary', 'Segment', 'START',
    'END', 'SYNCHRONISING', 'RUNNING', 'FINISHED', 'CausalDifferentiator', 'KinematicEstimate',
    'estimate_recording', 'RecordingEstimates',
    'SegmentationError', 'TaskSpecError', 'SampleError', 'retargeted', 'compose',
]
