"""The task file: phases in order, their variables, conditions, constraints and end criteria.

A task file is YAML read with ``yaml.safe_load`` and checked against the schema below; every
error names the file, the phase, the key and what was expected. ``config/juggling_task.yaml``
is the annotated example.

The schema (``format_version: 1``) is held as data, in the tables ``TASK_KEYS``, ``TOPIC_KEYS``,
``FILTER_KEYS``, ``PHASE_KEYS``, ``CONSTRAINT_KEYS`` and ``CRITERION_KEYS`` below: the checks
read their key sets, defaults, allowed values and bounds from them, and docs/task-file.md is
generated from them (``make docs``). In outline::

    format_version: 1
    task: <name>
    frame: world
    cyclic: true
    n_samples: 200
    topics: {pose: tracker/pose_1, events: events, targets: {<target>: <topic>}}
    filter: {method: local_polynomial, order: 2, window_s: 0.05, outlier_gate_m: 0.01,
             max_rejected: 5, max_acceleration: 100.0}
    targets: {<name>: null | {x: .., y: .., z: ..}}
    phases:
      - name: <name>
        variables: [x, z]
        conditions: [start.x, start.z, end.x, end.z]     # start.<v>, end.<v>, <target>.<c>
        n_harmonics: 10 | auto
        duration: given | regressed | world
        constraints: {final_velocity: {z: from_demonstrations}, free_conditions: [end.z]}
        min_duration_s: 0.2
        invalid_if_moved: [<target>]
        end:                # the first that fires ends the phase
          - {criterion: acceleration_below | position_reached | event |
                        velocity_sign_change | speed_above | speed_below | tau_complete |
                        timeout, ...}
    learned: {...}          # written by `motion-model learn-segmentation` (see below)

A *template* (``motion-model learn-segmentation``, :mod:`.template`) is a task file in which an
``end`` list may hold one ``{learn: ...}`` slot that the command fills with the criterion it
learns from labelled boundaries; the task file it writes records how in ``learned``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
import math
import os
from typing import Any, Callable, Dict, List, Mapping, Sequence, Tuple

from motion_model.core.constraints import FREE_DURATION
from motion_model.core.errors import InputError
from motion_model.core.retarget import Retarget
from motion_model.core.segmentation.errors import TaskSpecError
from motion_model.core.segmentation.phases import (AccelerationBelow, COMPONENTS, CRITERIA,
                                                   Criterion, DIRECTIONS, DURATION_RULES,
                                                   EventCriterion, FilterSpec,
                                                   FROM_DEMONSTRATIONS, PhaseSpec, Point,
                                                   PositionReached, SpeedAbove, SpeedBelow,
                                                   TauComplete, Timeout, VelocitySignChange)
import yaml

__all__ = [
    'FORMAT_VERSION', 'COMPONENTS', 'CRITERIA', 'FilterSpec', 'Criterion', 'AccelerationBelow',
    'PositionReached', 'EventCriterion', 'VelocitySignChange', 'SpeedAbove', 'SpeedBelow',
    'TauComplete', 'Timeout',
    'PhaseSpec', 'TaskSpec', 'Key', 'NO_DEFAULT', 'TASK_KEYS', 'TOPIC_KEYS', 'FILTER_KEYS',
    'PHASE_KEYS', 'CONSTRAINT_KEYS', 'CRITERION_KEYS', 'LEARNED_KEYS', 'LEARN_SLOT',
]

#: The task-file version this module reads and writes.
FORMAT_VERSION = 1


# PyYAML's safe loader with libyaml's parser where PyYAML has it (the same constructor, so the
# same data, about ten times faster); on an error the pure-Python loader parses the text again
# for its message, which shows the line.
_FAST_SAFE_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def safe_load(text: str) -> Any:
    """Return the data of YAML ``text`` as ``yaml.safe_load`` does, parsed by libyaml if there."""
    try:
        return yaml.load(text, Loader=_FAST_SAFE_LOADER)  # noqa: S506 (a safe loader)
    except yaml.YAMLError:
        return yaml.safe_load(text)


@dataclass(frozen=True)
class TaskSpec:
    """
    A task: its phases in order and how to segment a pose stream into them.

    Attributes
    ----------
    name : str
        Task name.
    phases : tuple of PhaseSpec
        In execution order.
    frame : str
        Frame of positions and conditions.
    cyclic : bool
        Whether the first phase follows the last.
    n_samples : int
        M, the size of the uniform tau grid of the fit.
    pose_topic, events_topic : str
        Topics a recording is read from.
    target_topics : dict
        Runtime target name -> the geometry_msgs/PointStamped topic that sets it in a
        recording (the world's ``target``).
    filter_spec : FilterSpec
        The causal differentiator's settings (the file's ``filter``).
    targets : dict
        Target name -> fixed point ``(x, y, z)`` [m] (NaN where not given) or None (runtime).
    learned : dict or None
        The file's ``learned`` block (see :data:`LEARNED_KEYS`): how
        ``motion-model learn-segmentation`` chose the end criteria, from which labels, with
        which boundary errors; None for a task file written by hand.
    source : str
        Where the spec was read from (for messages).
    retarget : motion_model.core.retarget.Retarget, optional
        The task is a demonstrated one scaled onto a robot (see
        :func:`motion_model.core.segmentation.retargeted`): recordings are in the
        demonstration's units and are mapped by it before they are segmented.

    """

    name: str
    phases: Tuple[PhaseSpec, ...]
    frame: str = 'world'
    cyclic: bool = True
    n_samples: int = 200
    pose_topic: str = 'tracker/pose_1'
    events_topic: str = 'events'
    target_topics: Dict[str, str] = field(default_factory=dict, hash=False)
    filter_spec: FilterSpec = FilterSpec()
    targets: Dict[str, Point | None] = field(default_factory=dict, hash=False)
    learned: Dict[str, Any] | None = field(default=None, hash=False)
    source: str = '<memory>'
    retarget: Retarget | None = None

    @property
    def phase_names(self) -> Tuple[str, ...]:
        """Return the phase names in order."""
        return tuple(p.name for p in self.phases)

    def phase(self, name: str) -> PhaseSpec:
        """Return the phase called ``name``; raise :class:`TaskSpecError` if there is none."""
        for phase in self.phases:
            if phase.name == name:
                return phase
        raise TaskSpecError(f'task {self.name!r}: no phase named {name!r}; '
                            f'phases: {", ".join(self.phase_names)}')

    def index(self, name: str) -> int:
        """Return the position of phase ``name`` in the task."""
        return self.phase_names.index(self.phase(name).name)

    # -- reading and writing ----------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TaskSpec:
        """
        Read and check a task file.

        Parameters
        ----------
        path : str or path-like
            The YAML file.

        Returns
        -------
        TaskSpec

        Raises
        ------
        TaskSpecError
            The file is missing or unreadable, is not YAML, or fails the schema.

        """
        source = os.fspath(path)
        try:
            with open(source, encoding='utf-8') as stream:
                text = stream.read()
        except OSError as error:
            raise TaskSpecError(f'task file {source!r}: cannot read it: {error.strerror}') \
                from None
        return cls.from_yaml(text, source=source)

    @classmethod
    def from_yaml(cls, text: str, source: str = '<string>') -> TaskSpec:
        """Parse YAML text (``yaml.safe_load``) and check it; see :meth:`load`."""
        try:
            data = safe_load(text)
        except yaml.YAMLError as error:
            raise TaskSpecError(f'task file {source!r}: not valid YAML: {error}') from None
        return cls.from_dict(data, source=source)

    @classmethod
    def from_dict(cls, data: Any, source: str = '<dict>') -> TaskSpec:
        """Check a parsed task file (a mapping as in the module docstring) and build the spec."""
        return _parse_task(data, source)

    def to_dict(self) -> Dict[str, Any]:
        """Return the spec as plain data that :meth:`from_dict` reads back to an equal spec."""
        return {
            'format_version': FORMAT_VERSION,
            'task': self.name,
            'frame': self.frame,
            'cyclic': self.cyclic,
            'n_samples': self.n_samples,
            'topics': {'pose': self.pose_topic, 'events': self.events_topic,
                       **({'targets': dict(self.target_topics)} if self.target_topics else {})},
            'filter': {'method': self.filter_spec.method, 'order': self.filter_spec.order,
                       'window_s': self.filter_spec.window_s,
                       'outlier_gate_m': self.filter_spec.outlier_gate_m,
                       'max_rejected': self.filter_spec.max_rejected,
                       'max_acceleration': self.filter_spec.max_acceleration},
            'targets': {name: None if point is None else _point_to_dict(point)
                        for name, point in self.targets.items()},
            'phases': [_phase_to_dict(p) for p in self.phases],
            **({} if self.retarget is None else {'retarget': self.retarget.to_dict()}),
            **({'learned': copy.deepcopy(self.learned)} if self.learned is not None else {}),
        }


# -- the schema as data ----------------------------------------------------------------------
class _NoDefault:
    """Marks a key without a default (a required key, or one whose absence means something)."""

    def __repr__(self) -> str:
        return 'NO_DEFAULT'


NO_DEFAULT: Any = _NoDefault()


@dataclass(frozen=True)
class Key:
    """
    One key of the task file, as the checker reads it.

    The checker takes the key sets, defaults, allowed values and bounds from these tables, and
    ``scripts/make_docs.py`` writes docs/task-file.md from the same tables, so the two agree.

    Attributes
    ----------
    name : str
        The key.
    kind : str
        ``'string'``, ``'boolean'``, ``'integer'``, ``'number'`` or ``'choice'`` (checked by
        :func:`_scalar`), or a word for a structured value the parser checks itself.
    text : str
        What the key means (one sentence, for the documentation).
    required : bool
        Whether the key must be present.
    default : object
        The value used when the key is absent; ``NO_DEFAULT`` when there is none.
    choices : tuple of str
        The allowed values of a ``'choice'``.
    minimum, maximum : float or None
        Bounds of a number or an integer (``strict``: the minimum itself is refused).
    unit : str
        Unit of a number, for messages and the documentation.
    nullable : bool
        ``null`` is accepted (and read as None).

    """

    name: str
    kind: str
    text: str
    required: bool = False
    default: Any = NO_DEFAULT
    choices: Tuple[str, ...] = ()
    minimum: float | None = None
    maximum: float | None = None
    strict: bool = False
    unit: str = ''
    nullable: bool = False


#: The top level of a task file.
TASK_KEYS: Tuple[Key, ...] = (
    Key('format_version', 'version', f'Schema version; this module reads {FORMAT_VERSION}.',
        required=True, choices=(str(FORMAT_VERSION),)),
    Key('task', 'string', 'Task name.', required=True),
    Key('frame', 'string', 'Frame of positions and conditions.', default=TaskSpec.frame),
    Key('cyclic', 'boolean', 'After the last phase comes the first again (recordings are '
        "synchronised on the last phase's end).", default=TaskSpec.cyclic),
    Key('n_samples', 'integer', 'M, the points of the uniform tau grid each demonstration is '
        'fitted on.', default=TaskSpec.n_samples, minimum=3),
    Key('topics', 'mapping', 'Topics a recording is read from (see `topics`).', default={}),
    Key('filter', 'mapping', 'The causal differentiator the end criteria look at (see '
        '`filter`).', default={}),
    Key('targets', 'mapping', 'Named points the phases refer to: `<name>: {x: .., y: .., '
        "z: ..}` fixed (some of x, y, z [m]), or `null`: set at runtime. Not 'start', 'end' "
        'or a phase name.', default={}),
    Key('phases', 'list', 'The phases in order, unique names (see `phases[]`).',
        required=True),
    Key('retarget', 'mapping', 'The task is a demonstrated one scaled onto a robot: '
        '`{scale, time_scale, origin: [x, y, z], to: [x, y, z]}` (`motion-model retarget` '
        'writes it, with every number of the file scaled by its unit); recordings are in the '
        "demonstration's units and are mapped by it before they are segmented."),
    Key('learned', 'mapping', 'Written by `motion-model learn-segmentation`: how the end '
        'criteria were learned (see `learned`); absent in a file written by hand.'),
)
#: ``topics``.
TOPIC_KEYS: Tuple[Key, ...] = (
    Key('pose', 'string', 'PoseStamped topic of the hand.', default=TaskSpec.pose_topic),
    Key('events', 'string', 'WorldEvent topic (toss, catch, drop).',
        default=TaskSpec.events_topic),
    Key('targets', 'mapping', '`<target>: <topic>`: a geometry_msgs/PointStamped topic of the '
        "world's target (e.g. `goal: target`); each message sets that runtime (null) target "
        "from its stamp on, for the phases' `<target>.<c>` conditions and `invalid_if_moved`.",
        default={}),
)
#: ``filter`` (:class:`FilterSpec`).
FILTER_KEYS: Tuple[Key, ...] = (
    Key('method', 'choice', 'A least-squares polynomial over the last `window_s`, evaluated '
        'at the newest sample.', default=FilterSpec.method, choices=('local_polynomial',)),
    Key('order', 'integer', 'Polynomial order.', default=FilterSpec.order, minimum=2,
        maximum=3),
    Key('window_s', 'number', 'Length of the fitted window.', default=FilterSpec.window_s,
        minimum=0.0, strict=True, unit='s'),
    Key('outlier_gate_m', 'number', "A sample farther than this from the filter's prediction "
        'is a tracker glitch and left out; null: no gate.',
        default=FilterSpec.outlier_gate_m, minimum=0.0, strict=True, unit='m', nullable=True),
    Key('max_rejected', 'integer', 'Consecutive gated samples after which a jump is taken as '
        'real.', default=FilterSpec.max_rejected, minimum=0),
    Key('max_acceleration', 'number', 'Largest acceleration of the motion: the gate widens by '
        'a dt^2 / 2.', default=FilterSpec.max_acceleration, minimum=0.0, unit='m/s^2'),
)
#: ``phases[]`` (:class:`PhaseSpec`); the order of required and of optional keys is the order
#: the checker's messages list them in.
PHASE_KEYS: Tuple[Key, ...] = (
    Key('name', 'string', 'Phase name, unique in the task.', required=True),
    Key('variables', 'components', 'Modelled coordinates, a subset of x, y, z in model order, '
        'no repeats.', required=True),
    Key('conditions', 'conditions', 'Q in model order: `start.<variable>`, `end.<variable>` '
        'or `<target>.<x|y|z>`, no repeats.', required=True),
    Key('n_harmonics', 'harmonics', "N, the sine terms: an integer >= 1, or 'auto' (chosen "
        'for reconstruction_tolerance_m).', required=True),
    Key('duration', 'choice', 'How T is decided when the phase is generated: given by the '
        "caller, regressed from Q, or set by the world (the ball's arrival).", required=True,
        choices=DURATION_RULES),
    Key('end', 'criteria', 'End criteria, non-empty, in priority order: the first that fires '
        'ends the phase (see `end[]`).', required=True),
    Key('min_duration_s', 'number', 'Criteria other than timeout wait this long.',
        default=PhaseSpec.min_duration_s, minimum=0.0, unit='s'),
    Key('reconstruction_tolerance_m', 'number', 'Reconstruction tolerance of `n_harmonics: auto`.',
        default=PhaseSpec.reconstruction_tolerance_m, minimum=0.0, strict=True,
        unit='m'),
    Key('constraints', 'mapping', 'Final-velocity constraint (eq. 9; see `constraints`).'),
    Key('invalid_if_moved', 'target list', 'Declared targets whose move during the phase '
        'makes its segment no demonstration (reason `<criterion>+target_moved:<target>`): a '
        'reach whose target jumped was corrected on the way.', default=[]),
)
#: ``phases[].constraints``.
CONSTRAINT_KEYS: Tuple[Key, ...] = (
    Key('final_velocity', 'mapping', f'`<variable>: <m/s>` or `<variable>: '
        f'{FROM_DEMONSTRATIONS}` (the velocity at tau = 1 for the mean training conditions); '
        'needs free_conditions.', default={}),
    Key('free_conditions', 'condition list', 'Conditions of the phase that may change to meet '
        f'it; never start.*; `{FREE_DURATION}` lets the duration change too (the plan takes the '
        'duration the constraint chooses; not with `duration: world`).', default=[]),
)
#: ``learned``: provenance that ``motion-model learn-segmentation`` writes (the training report
#: draws the learned rules from it). Keys besides these are refused; their values are checked
#: as far as the report reads them.
LEARNED_KEYS: Tuple[Key, ...] = (
    Key('command', 'string', 'The command line that wrote the file.', required=True),
    Key('recording', 'string', 'The recording the rules were learned on.', required=True),
    Key('labels', 'string', 'The labels file.', required=True),
    Key('template', 'string', 'The template the criteria were filled into.', required=True),
    Key('labelled', 'list', 'The labelled segments: `{phase, start_s, end_s}` [s], on the '
        "recording's time base.", required=True),
    Key('phases', 'mapping', 'Per phase whose criterion was learned: the rule, its boundary '
        'errors [ms] and the segments it accepted and rejected.', required=True),
    Key('errors', 'mapping', 'Boundary errors [ms] over every phase: on the labelled segments, '
        'on the others a truth file gave, and left out one labelled cycle at a time.',
        default={}),
    Key('truth', 'string', 'The truth file the unlabelled cycles were scored against; null: '
        'none.', default=None, nullable=True),
    Key('cpu_s', 'number', 'CPU time of the search.', default=None, minimum=0.0, unit='s',
        nullable=True),
)
#: The key of a template's slot in an ``end`` list (``- learn: {...}``).
LEARN_SLOT = 'learn'
_VALID_TEXT = 'Whether a segment this criterion ends is a demonstration of the phase.'
#: ``phases[].end[]``: the keys of each criterion besides ``criterion`` itself.
CRITERION_KEYS: Dict[str, Tuple[Key, ...]] = {
    AccelerationBelow.kind: (
        Key('component', 'choice', 'The coordinate.', required=True, choices=COMPONENTS),
        Key('threshold', 'number', 'Fires when the filtered acceleration falls below this.',
            required=True, unit='m/s^2'),
        Key('min_velocity', 'number', 'Only while the velocity of the component is at least '
            'this; null: always.', default=AccelerationBelow.min_velocity, unit='m/s',
            nullable=True),
        Key('valid', 'boolean', _VALID_TEXT, default=AccelerationBelow.valid),
    ),
    PositionReached.kind: (
        Key('target', 'target', 'A name of `targets`, or a point `{x: .., z: ..}` [m].',
            required=True),
        Key('radius', 'number', 'Fires when the filtered position is this close.',
            required=True, minimum=0.0, strict=True, unit='m'),
        Key('components', 'components', 'The coordinates the distance is measured on; '
            "default: the phase's variables."),
        Key('valid', 'boolean', _VALID_TEXT, default=PositionReached.valid),
    ),
    EventCriterion.kind: (
        Key('name', 'string', 'Fires when this world event arrives with a sample.',
            required=True),
        Key('valid', 'boolean', _VALID_TEXT, default=EventCriterion.valid),
    ),
    VelocitySignChange.kind: (
        Key('component', 'choice', 'The coordinate.', required=True, choices=COMPONENTS),
        Key('direction', 'choice', 'Fires when the filtered velocity changes sign this way.',
            required=True, choices=DIRECTIONS),
        Key('min_speed', 'number', 'Armed once the velocity was beyond this on the side it '
            'starts from.', default=VelocitySignChange.min_speed, minimum=0.0, unit='m/s'),
        Key('valid', 'boolean', _VALID_TEXT, default=VelocitySignChange.valid),
    ),
    SpeedAbove.kind: (
        Key('threshold', 'number', "Fires once the speed (the filter's, at its window's "
            'middle) has stayed above this for hold_s.', required=True, minimum=0.0,
            strict=True, unit='m/s'),
        Key('hold_s', 'number', 'How long the speed must stay above; the boundary is the '
            "hold's first sample (known hold_s + window_s / 2 later).",
            default=SpeedAbove.hold_s, minimum=0.0, unit='s'),
        Key('components', 'components', 'The coordinates whose velocity norm is the speed; '
            "default: the phase's variables."),
        Key('valid', 'boolean', _VALID_TEXT, default=SpeedAbove.valid),
    ),
    SpeedBelow.kind: (
        Key('threshold', 'number', 'Absolute threshold; with peak_fraction, the higher of '
            'the two (at least one of them).', default=SpeedBelow.threshold, minimum=0.0,
            strict=True, unit='m/s', nullable=True),
        Key('peak_fraction', 'number', "Threshold as a fraction of the phase's running peak "
            'speed (causal: the highest so far).', default=SpeedBelow.peak_fraction,
            minimum=0.0, maximum=1.0, strict=True, nullable=True),
        Key('min_peak', 'number', 'Armed once the running peak speed has reached this.',
            default=SpeedBelow.min_peak, minimum=0.0, unit='m/s'),
        Key('hold_s', 'number', 'How long the speed must stay below; the boundary is the '
            "hold's first sample (known hold_s + window_s / 2 later).",
            default=SpeedBelow.hold_s, minimum=0.0, unit='s'),
        Key('components', 'components', 'The coordinates whose velocity norm is the speed; '
            "default: the phase's variables."),
        Key('valid', 'boolean', _VALID_TEXT, default=SpeedBelow.valid),
    ),
    TauComplete.kind: (
        Key('valid', 'boolean', _VALID_TEXT, default=TauComplete.valid),
    ),
    Timeout.kind: (
        Key('after_s', 'number', 'Fires this long after the phase started, regardless of '
            'min_duration_s (at least min_duration_s).', required=True, minimum=0.0,
            strict=True, unit='s'),
        Key('valid', 'boolean', _VALID_TEXT, default=Timeout.valid),
    ),
}


def _names(keys: Sequence[Key]) -> Tuple[Tuple[str, ...], Tuple[str, ...]]:
    """Return the required and the optional key names, each in table order."""
    return (tuple(k.name for k in keys if k.required),
            tuple(k.name for k in keys if not k.required))


def _key(keys: Sequence[Key], name: str) -> Key:
    return next(k for k in keys if k.name == name)


def _scalar(keys: Sequence[Key], name: str, data: Mapping[str, Any], where: _Where) -> Any:
    """Check the value of a scalar key (or its default when absent) against its table entry."""
    key = _key(keys, name)
    value = data[name] if name in data or key.default is NO_DEFAULT else key.default
    where = where / name
    if key.nullable and value is None:
        return None
    if key.kind == 'string':
        return _string(value, where)
    if key.kind == 'boolean':
        return _boolean(value, where)
    if key.kind == 'choice':
        return _choice(value, where, key.choices)
    if key.kind == 'integer':
        number = _integer(value, where, int(key.minimum if key.minimum is not None else 0))
        if key.maximum is not None and number > key.maximum:
            raise where.error(f'expected {key.minimum} or {key.maximum}, got {number}')
        return number
    if key.kind == 'number':
        return _number(value, where, key.unit, key.minimum, strict=key.strict,
                       maximum=key.maximum)
    raise TypeError(f'{name}: {key.kind} is not a scalar kind')


# -- writing helpers -------------------------------------------------------------------------
def _point_to_dict(point: Point) -> Dict[str, float]:
    return {c: v for c, v in zip(COMPONENTS, point) if not math.isnan(v)}


def _criterion_to_dict(criterion: Criterion, phase_name: str) -> Dict[str, Any]:
    out: Dict[str, Any] = {'criterion': criterion.kind}
    if isinstance(criterion, AccelerationBelow):
        out.update(component=criterion.component, threshold=criterion.threshold,
                   min_velocity=criterion.min_velocity)
    elif isinstance(criterion, PositionReached):
        # A point given in the criterion itself is named after the phase (no target may be).
        target: Any = (_point_to_dict(criterion.point)
                       if criterion.target == phase_name and criterion.point is not None
                       else criterion.target)
        out.update(target=target, radius=criterion.radius,
                   components=list(criterion.components))
    elif isinstance(criterion, EventCriterion):
        out.update(name=criterion.name)
    elif isinstance(criterion, VelocitySignChange):
        out.update(component=criterion.component, direction=criterion.direction,
                   min_speed=criterion.min_speed)
    elif isinstance(criterion, SpeedAbove):
        out.update(threshold=criterion.threshold, hold_s=criterion.hold_s,
                   components=list(criterion.components))
    elif isinstance(criterion, SpeedBelow):
        out.update(threshold=criterion.threshold, peak_fraction=criterion.peak_fraction,
                   min_peak=criterion.min_peak, hold_s=criterion.hold_s,
                   components=list(criterion.components))
    elif isinstance(criterion, Timeout):
        out.update(after_s=criterion.after_s)
    out['valid'] = criterion.valid
    return out


def _phase_to_dict(phase: PhaseSpec) -> Dict[str, Any]:
    return {
        'name': phase.name,
        'variables': list(phase.variables),
        'conditions': list(phase.conditions),
        'n_harmonics': phase.n_harmonics,
        'reconstruction_tolerance_m': phase.reconstruction_tolerance_m,
        'duration': phase.duration,
        'constraints': {'final_velocity': dict(phase.final_velocity),
                        'free_conditions': list(phase.free_conditions)},
        'min_duration_s': phase.min_duration_s,
        **({'invalid_if_moved': list(phase.invalid_if_moved)} if phase.invalid_if_moved
           else {}),
        'end': [_criterion_to_dict(c, phase.name) for c in phase.end],
    }


# -- schema checks ---------------------------------------------------------------------------
class _Where:
    """Where in the task file a value is, for error messages."""

    def __init__(self, *parts: str) -> None:
        self.parts = parts

    def __truediv__(self, part: str) -> _Where:
        return _Where(*self.parts, part)

    def error(self, message: str) -> TaskSpecError:
        return TaskSpecError(': '.join((*self.parts, message)))


def _mapping(value: Any, where: _Where, required: Sequence[str],
             optional: Sequence[str]) -> Mapping[str, Any]:
    """Check that ``value`` is a mapping with the required keys and no unknown ones."""
    if not isinstance(value, dict):
        raise where.error(f'expected a mapping, got {type(value).__name__}')
    for key in value:
        if key not in required and key not in optional:
            allowed = ', '.join((*required, *optional))
            raise where.error(f'unknown key {key!r}; expected one of: {allowed}')
    for key in required:
        if key not in value:
            raise where.error(f'missing required key {key!r}')
    return value


def _string(value: Any, where: _Where) -> str:
    if not isinstance(value, str) or not value:
        raise where.error(f'expected a non-empty string, got {value!r}')
    return value


def _number(value: Any, where: _Where, unit: str, minimum: float | None = None,
            strict: bool = False, maximum: float | None = None) -> float:
    """Check a finite real (not a bool), optionally >= or > ``minimum`` and <= ``maximum``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise where.error(f'expected a finite number [{unit}], got {value!r}')
    if minimum is not None and (value <= minimum if strict else value < minimum):
        relation = '>' if strict else '>='
        raise where.error(f'expected a number {relation} {minimum} [{unit}], got {value!r}')
    if maximum is not None and value > maximum:
        raise where.error(f'expected a number <= {maximum} [{unit}], got {value!r}')
    return float(value)


def _integer(value: Any, where: _Where, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise where.error(f'expected an integer >= {minimum}, got {value!r}')
    return value


def _boolean(value: Any, where: _Where) -> bool:
    if not isinstance(value, bool):
        raise where.error(f'expected true or false, got {value!r}')
    return value


def _choice(value: Any, where: _Where, choices: Sequence[str]) -> str:
    if value not in choices:
        raise where.error(f'expected one of {", ".join(choices)}; got {value!r}')
    return str(value)


def _string_list(value: Any, where: _Where, allow_empty: bool = False) -> Tuple[str, ...]:
    if not isinstance(value, list) or (not value and not allow_empty):
        raise where.error(f'expected a {"" if allow_empty else "non-empty "}list, got {value!r}')
    items = tuple(_string(item, where / f'[{i}]') for i, item in enumerate(value))
    repeated = sorted({item for item in items if items.count(item) > 1})
    if repeated:
        raise where.error(f'repeated entries: {", ".join(repeated)}')
    return items


def _components(value: Any, where: _Where) -> Tuple[str, ...]:
    items = _string_list(value, where)
    for i, item in enumerate(items):
        _choice(item, where / f'[{i}]', COMPONENTS)
    return items


def _point(value: Any, where: _Where) -> Point:
    """Read a point given as a mapping of some of x, y, z [m]; NaN where not given."""
    data = _mapping(value, where, (), COMPONENTS)
    if not data:
        raise where.error('expected at least one of x, y, z [m]')
    x, y, z = (_number(data[c], where / c, 'm') if c in data else math.nan
               for c in COMPONENTS)
    return (x, y, z)


def _parse_filter(value: Any, where: _Where) -> FilterSpec:
    data = _mapping(value, where, *_names(FILTER_KEYS))
    return FilterSpec(**{key.name: _scalar(FILTER_KEYS, key.name, data, where)
                         for key in FILTER_KEYS})


def _parse_criterion(value: Any, where: _Where, phase_name: str, variables: Tuple[str, ...],
                     targets: Mapping[str, Point | None]) -> Criterion:
    if not isinstance(value, dict) or 'criterion' not in value:
        raise where.error("expected a mapping with a 'criterion' key "
                          f'({", ".join(CRITERIA)}), got {value!r}')
    kind = value['criterion']
    if kind not in CRITERIA:
        raise where.error(f'unknown criterion {kind!r}; expected one of: {", ".join(CRITERIA)}')
    where = where / str(kind)
    keys = CRITERION_KEYS[kind]
    required, optional = _names(keys)
    data = _mapping(value, where, ('criterion', *required), optional)
    common: Dict[str, Any] = {}
    if 'valid' in data:
        common['valid'] = _scalar(keys, 'valid', data, where)
    if kind == 'acceleration_below':
        min_velocity = _scalar(keys, 'min_velocity', data, where)   # checked first, as before
        return AccelerationBelow(
            component=_scalar(keys, 'component', data, where),
            threshold=_scalar(keys, 'threshold', data, where), min_velocity=min_velocity,
            **common)
    if kind == 'position_reached':
        components = (_components(data['components'], where / 'components')
                      if 'components' in data else variables)
        raw_target = data['target']
        if isinstance(raw_target, str):
            if raw_target not in targets:
                declared = ', '.join(targets) or 'none'
                raise (where / 'target').error(
                    f'unknown target {raw_target!r}; targets declared: {declared}')
            name, point = raw_target, targets[raw_target]
        else:
            name, point = phase_name, _point(raw_target, where / 'target')
        if point is not None:
            missing = [c for c, v in zip(COMPONENTS, point) if c in components and math.isnan(v)]
            if missing:
                raise (where / 'target').error(
                    f'the fixed target has no {", ".join(missing)}, which the distance uses '
                    f'(components: {", ".join(components)})')
        return PositionReached(target=name, point=point, components=components,
                               radius=_scalar(keys, 'radius', data, where), **common)
    if kind == 'event':
        return EventCriterion(name=_scalar(keys, 'name', data, where), **common)
    if kind == 'velocity_sign_change':
        min_speed = _scalar(keys, 'min_speed', data, where)   # checked first, as before
        return VelocitySignChange(
            component=_scalar(keys, 'component', data, where),
            direction=_scalar(keys, 'direction', data, where), min_speed=min_speed, **common)
    if kind in ('speed_above', 'speed_below'):
        components = (_components(data['components'], where / 'components')
                      if 'components' in data else variables)
        hold_s = _scalar(keys, 'hold_s', data, where)
        threshold = _scalar(keys, 'threshold', data, where)
        if kind == 'speed_above':
            return SpeedAbove(threshold=threshold, hold_s=hold_s, components=components,
                              **common)
        peak_fraction = _scalar(keys, 'peak_fraction', data, where)
        if threshold is None and peak_fraction is None:
            raise where.error('give threshold [m/s], peak_fraction, or both (the higher '
                              'counts)')
        return SpeedBelow(threshold=threshold, peak_fraction=peak_fraction,
                          min_peak=_scalar(keys, 'min_peak', data, where), hold_s=hold_s,
                          components=components, **common)
    if kind == 'tau_complete':
        return TauComplete(**common)
    return Timeout(after_s=_scalar(keys, 'after_s', data, where), **common)


#: Reads a template's ``learn`` slot: (value, where, phase name, variables, targets, the
#: number of criteria before it) -> the slot (see :mod:`.template`).
SlotParser = Callable[[Any, '_Where', str, Tuple[str, ...], Mapping[str, Point | None], int],
                      Any]


def _parse_phase(value: Any, where: _Where, targets: Mapping[str, Point | None],
                 slot_parser: SlotParser | None = None,
                 slots: List[Any] | None = None) -> PhaseSpec:
    if isinstance(value, dict) and isinstance(value.get('name'), str):
        where = _Where(*where.parts[:-1], f'phase {value["name"]!r}')
    data = _mapping(value, where, *_names(PHASE_KEYS))
    name = _scalar(PHASE_KEYS, 'name', data, where)
    variables = _components(data['variables'], where / 'variables')
    conditions = _string_list(data['conditions'], where / 'conditions')
    for i, condition in enumerate(conditions):
        _check_condition(condition, where / f'conditions[{i}]', variables, targets)
    raw_n = data['n_harmonics']
    n_harmonics: int | str = (raw_n if raw_n == 'auto'
                              else _integer(raw_n, where / 'n_harmonics', 1))
    tolerance = _scalar(PHASE_KEYS, 'reconstruction_tolerance_m', data, where)
    duration = _scalar(PHASE_KEYS, 'duration', data, where)
    min_duration = _scalar(PHASE_KEYS, 'min_duration_s', data, where)
    final_velocity: Dict[str, float | str] = {}
    free: Tuple[str, ...] = ()
    if 'constraints' in data:
        cwhere = where / 'constraints'
        constraints = _mapping(data['constraints'], cwhere, *_names(CONSTRAINT_KEYS))
        fv_where = cwhere / 'final_velocity'
        fv = _mapping(constraints.get('final_velocity', _key(CONSTRAINT_KEYS,
                                                             'final_velocity').default),
                      fv_where, (), variables)
        for variable, speed in fv.items():
            final_velocity[variable] = (FROM_DEMONSTRATIONS if speed == FROM_DEMONSTRATIONS
                                        else _number(speed, fv_where / variable, 'm/s'))
        free = _string_list(constraints.get('free_conditions',
                                            _key(CONSTRAINT_KEYS, 'free_conditions').default),
                            cwhere / 'free_conditions', allow_empty=True)
        for i, condition in enumerate(free):
            fwhere = cwhere / f'free_conditions[{i}]'
            if condition == FREE_DURATION and condition not in conditions:
                if duration == 'world':
                    raise fwhere.error(f"{condition!r} cannot be free: 'duration: world' means "
                                       "the world's timing sets it")
                continue
            if condition not in conditions:
                raise fwhere.error(f"{condition!r} is not one of the phase's conditions "
                                   f'({", ".join(conditions)})')
            if condition.startswith('start.'):
                raise fwhere.error(f'{condition!r} cannot be free: the start is where the arm '
                                   'is')
        if free and all(c == FREE_DURATION for c in free):
            raise (cwhere / 'free_conditions').error(
                f'{FREE_DURATION!r} alone: name a condition that may change too (e.g. an end.*)')
        if final_velocity and not free:
            raise cwhere.error('final_velocity needs free_conditions (the conditions that may '
                               'change to meet it)')
    invalid_if_moved = _string_list(
        data.get('invalid_if_moved', _key(PHASE_KEYS, 'invalid_if_moved').default),
        where / 'invalid_if_moved', allow_empty=True)
    for i, target in enumerate(invalid_if_moved):
        if target not in targets:
            declared = ', '.join(targets) or 'none'
            raise (where / f'invalid_if_moved[{i}]').error(
                f'unknown target {target!r}; targets declared: {declared}')
    if not isinstance(data['end'], list) or not data['end']:
        raise (where / 'end').error(f'expected a non-empty list of criteria, got {data["end"]!r}')
    criteria: List[Criterion] = []
    has_slot = False
    for i, item in enumerate(data['end']):
        iwhere = where / f'end[{i}]'
        if isinstance(item, dict) and LEARN_SLOT in item:
            if slot_parser is None or slots is None:
                raise iwhere.error(f'a {LEARN_SLOT!r} slot belongs in a template for '
                                   '`motion-model learn-segmentation`, which fills it; a task '
                                   'file names its criteria')
            if len(item) != 1:
                others = ', '.join(repr(k) for k in item if k != LEARN_SLOT)
                raise iwhere.error(f'a {LEARN_SLOT!r} slot is a mapping with that one key; '
                                   f'got also {others}')
            if has_slot:
                raise iwhere.error(f'a second {LEARN_SLOT!r} slot: a phase has at most one')
            has_slot = True
            slots.append(slot_parser(item[LEARN_SLOT], iwhere / LEARN_SLOT, name, variables,
                                     targets, len(criteria)))
            continue
        criteria.append(_parse_criterion(item, iwhere, name, variables, targets))
    end = tuple(criteria)
    for i, criterion in enumerate(end):
        if isinstance(criterion, Timeout) and criterion.after_s < min_duration:
            raise (where / f'end[{i}]' / 'timeout').error(
                f'after_s {criterion.after_s} is shorter than min_duration_s {min_duration}')
    return PhaseSpec(name=name, variables=variables, conditions=conditions,
                     n_harmonics=n_harmonics, reconstruction_tolerance_m=tolerance,
                     duration=duration, final_velocity=final_velocity, free_conditions=free,
                     end=end, min_duration_s=min_duration, invalid_if_moved=invalid_if_moved)


def _check_condition(name: str, where: _Where, variables: Tuple[str, ...],
                     targets: Mapping[str, Point | None]) -> None:
    """Check a condition name: ``start.<v>`` / ``end.<v>`` of a variable or ``<target>.<c>``."""
    prefix, dot, component = name.rpartition('.')
    if not dot:
        raise where.error(f'{name!r}: expected start.<variable>, end.<variable> or '
                          '<target>.<x|y|z>')
    if prefix in ('start', 'end'):
        if component not in variables:
            raise where.error(f'{name!r}: {component!r} is not a variable of the phase '
                              f'({", ".join(variables)})')
    elif prefix in targets:
        if component not in COMPONENTS:
            raise where.error(f'{name!r}: expected a component x, y or z after the target')
    else:
        declared = ', '.join(targets) or 'none'
        raise where.error(f'{name!r}: {prefix!r} is neither start, end nor a declared target '
                          f'(targets: {declared})')


def _parse_learned(value: Any, where: _Where, phases: Sequence[str]) -> Dict[str, Any]:
    """Check a ``learned`` block as far as the report reads it; return a copy."""
    data = _mapping(value, where, *_names(LEARNED_KEYS))
    for key in LEARNED_KEYS:
        if key.kind in ('string', 'number'):
            _scalar(LEARNED_KEYS, key.name, data, where)
    labelled = data['labelled']
    if not isinstance(labelled, list):
        raise (where / 'labelled').error(f'expected a list, got {labelled!r}')
    for i, item in enumerate(labelled):
        iwhere = where / f'labelled[{i}]'
        entry = _mapping(item, iwhere, ('phase', 'start_s', 'end_s'), ('cycle',))
        _choice(entry['phase'], iwhere / 'phase', phases)
        start = _number(entry['start_s'], iwhere / 'start_s', 's')
        if _number(entry['end_s'], iwhere / 'end_s', 's') <= start:
            raise iwhere.error('end_s must be after start_s')
    rules = _mapping(data['phases'], where / 'phases', (), phases)
    for name, rule in rules.items():
        if not isinstance(rule, dict):
            raise (where / 'phases' / name).error(f'expected a mapping, got {rule!r}')
    if 'errors' in data and not isinstance(data['errors'], dict):
        raise (where / 'errors').error(f'expected a mapping, got {data["errors"]!r}')
    return copy.deepcopy(dict(data))


def _parse_task(data: Any, source: str, slot_parser: SlotParser | None = None,
                slots: List[Any] | None = None) -> TaskSpec:
    where = _Where(f'{"task file" if slot_parser is None else "template"} {source!r}')
    top = _mapping(data, where, *_names(TASK_KEYS))
    version = top['format_version']
    if version != FORMAT_VERSION:
        raise (where / 'format_version').error(
            f'this version reads format_version {FORMAT_VERSION}, got {version!r}')
    name = _scalar(TASK_KEYS, 'task', top, where)
    frame = _scalar(TASK_KEYS, 'frame', top, where)
    cyclic = _scalar(TASK_KEYS, 'cyclic', top, where)
    n_samples = _scalar(TASK_KEYS, 'n_samples', top, where)
    topics = _mapping(top.get('topics', _key(TASK_KEYS, 'topics').default), where / 'topics',
                      *_names(TOPIC_KEYS))
    pose_topic = _scalar(TOPIC_KEYS, 'pose', topics, where / 'topics')
    events_topic = _scalar(TOPIC_KEYS, 'events', topics, where / 'topics')
    raw_target_topics = topics.get('targets', _key(TOPIC_KEYS, 'targets').default)
    if not isinstance(raw_target_topics, dict):
        raise (where / 'topics' / 'targets').error(
            f'expected a mapping <target>: <topic>, got {raw_target_topics!r}')
    filter_spec = _parse_filter(top.get('filter', _key(TASK_KEYS, 'filter').default),
                                where / 'filter')
    raw_targets = top.get('targets', _key(TASK_KEYS, 'targets').default) or {}
    if not isinstance(raw_targets, dict):
        raise (where / 'targets').error(f'expected a mapping, got {raw_targets!r}')
    targets: Dict[str, Point | None] = {}
    for target_name, value in raw_targets.items():
        twhere = where / 'targets' / str(target_name)
        _string(target_name, twhere)
        if target_name in ('start', 'end'):
            # start.<v> / end.<v> are the phase's boundary positions.
            raise twhere.error('start and end name the phase boundaries; pick another name')
        targets[target_name] = None if value is None else _point(value, twhere)
    target_topics: Dict[str, str] = {}
    for target_name, topic in raw_target_topics.items():
        twhere = where / 'topics' / 'targets' / str(target_name)
        if target_name not in targets:
            declared = ', '.join(map(str, targets)) or 'none'
            raise twhere.error(f'unknown target {target_name!r}; declare it in targets '
                               f'(declared: {declared})')
        if targets[target_name] is not None:
            raise twhere.error(f'target {target_name!r} is fixed in targets; only a runtime '
                               '(null) target can come from a topic')
        target_topics[target_name] = _string(topic, twhere)
    raw_phases = top['phases']
    if not isinstance(raw_phases, list) or not raw_phases:
        raise (where / 'phases').error(f'expected a non-empty list, got {raw_phases!r}')
    phases = tuple(_parse_phase(p, where / f'phases[{i}]', targets, slot_parser, slots)
                   for i, p in enumerate(raw_phases))
    names = [p.name for p in phases]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise (where / 'phases').error(f'repeated phase names: {", ".join(repeated)}')
    clash = sorted(set(names) & set(targets))
    if clash:
        raise (where / 'targets').error(f'{", ".join(clash)}: a target may not share a name '
                                        'with a phase')
    retarget = None
    if top.get('retarget') is not None:
        try:
            retarget = Retarget.from_dict(top['retarget'])
        except InputError as error:
            raise (where / 'retarget').error(str(error)) from None
    learned = (_parse_learned(top['learned'], where / 'learned', names)
               if 'learned' in top else None)
    return TaskSpec(name=name, phases=phases, frame=frame, cyclic=cyclic, n_samples=n_samples,
                    pose_topic=pose_topic, events_topic=events_topic,
                    target_topics=target_topics, filter_spec=filter_spec,
                    targets=targets, learned=learned, source=source, retarget=retarget)
