"""Task templates: task files whose end criteria ``motion-model learn-segmentation`` fills in.

A template is a task file (``config/juggling_template.yaml`` is the annotated example) in which
a phase's ``end`` list may hold one *learn slot* in place of a criterion::

    end:
      - {criterion: position_reached, target: bottom, radius: 0.01}   # kept as written
      - learn:                                  # replaced by the criterion learned
          min_duration_s: [0.0, 0.3]            # optional: searched too [s]
          candidates:                           # the kinds to try, each with its search space
            - {criterion: velocity_sign_change, component: [x, z], min_speed: [0.05, 1.0]}
            - {criterion: acceleration_below, component: z, threshold: [-40.0, -2.0]}
            - speed_below                       # a kind alone: every key at its default
      - {criterion: timeout, after_s: 1.5}

In a candidate, a numeric key given as ``[low, high]`` is searched over that interval, a
number (or ``null``, where the criterion allows it) is kept; a key whose values are names
(``component``, ``direction``, ``name``) given as a list is searched among them, a name is kept;
``components``, ``target`` and ``valid`` are kept as given. A key left out takes its default
(``CANDIDATE_KEYS``, the table of docs/task-file.md), searched or kept. The slot's position in
``end`` is the learned criterion's priority; the other criteria stay as they are and are part
of the search (a timeout that would fire first counts). Everything else of a template is
checked as a task file is, with the same messages naming the file, the phase and the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import itertools
import os
from typing import Any, Dict, List, Mapping, Sequence, Tuple

from motion_model.core.segmentation.errors import TaskSpecError
from motion_model.core.segmentation.phases import COMPONENTS, Criterion, DIRECTIONS, Point
from motion_model.core.segmentation.spec import (_choice, _components, _mapping, _number,
                                                 _parse_criterion, _parse_task, _Where,
                                                 CRITERION_KEYS, TaskSpec)
import yaml

__all__ = ['Learnable', 'CANDIDATE_KEYS', 'SLOT_KEYS', 'Candidate', 'LearnSlot', 'TaskTemplate',
           'LEARNABLE_KINDS']

#: Marks a default that the phase supplies (its variables) or the recording (its event names).
VARIABLES = 'the phase variables'
RECORDING_EVENTS = "the recording's event names"


@dataclass(frozen=True)
class Learnable:
    """
    One key of a candidate criterion, as the search treats it.

    Attributes
    ----------
    name : str
        The criterion's key.
    kind : str
        ``'number'`` (a value or an interval to search), ``'name'`` (a name or a list of names
        to search among), ``'fixed'`` (kept as given: components, a target, valid).
    default : object
        What a candidate without the key gets: an interval ``(low, high)`` to search, a tuple
        of names to search among, a value to keep, :data:`VARIABLES` or
        :data:`RECORDING_EVENTS`.
    steps : int
        Points of the coarse grid over an interval (the search then refines the best point).
    unit : str
        Of a number.
    text : str
        What it is, for the documentation.

    """

    name: str
    kind: str
    default: Any
    steps: int = 0
    unit: str = ''
    text: str = ''


_VALID = Learnable('valid', 'fixed', True, text='Whether the segments it ends are '
                   'demonstrations; a learned criterion makes them by default (a timeout too).')
#: Per criterion kind, its keys in a candidate and their defaults. ``tau_complete`` is not
#: learnable: it never fires on a recording (only an executor sets a duration).
CANDIDATE_KEYS: Dict[str, Tuple[Learnable, ...]] = {
    'acceleration_below': (
        Learnable('component', 'name', VARIABLES),
        Learnable('threshold', 'number', (-50.0, 50.0), 41, 'm/s^2'),
        Learnable('min_velocity', 'number', None, 9, 'm/s', 'null: no velocity condition.'),
        _VALID),
    'position_reached': (
        Learnable('target', 'fixed', None, text='Required: a declared target or a point.'),
        Learnable('radius', 'number', (0.002, 0.1), 50, 'm'),
        Learnable('components', 'fixed', VARIABLES),
        _VALID),
    'event': (
        Learnable('name', 'name', RECORDING_EVENTS),
        _VALID),
    'velocity_sign_change': (
        Learnable('component', 'name', VARIABLES),
        Learnable('direction', 'name', DIRECTIONS),
        Learnable('min_speed', 'number', (0.05, 1.0), 20, 'm/s'),
        _VALID),
    'speed_above': (
        Learnable('threshold', 'number', (0.01, 0.5), 50, 'm/s'),
        Learnable('hold_s', 'number', (0.0, 0.1), 6, 's'),
        Learnable('components', 'fixed', VARIABLES),
        _VALID),
    'speed_below': (
        Learnable('threshold', 'number', (0.01, 0.2), 12, 'm/s',
                  'null: the peak fraction alone.'),
        Learnable('peak_fraction', 'number', (0.01, 0.3), 12, '',
                  'null: the absolute threshold alone.'),
        Learnable('min_peak', 'number', (0.05, 0.5), 5, 'm/s'),
        Learnable('hold_s', 'number', (0.0, 0.1), 5, 's'),
        Learnable('components', 'fixed', VARIABLES),
        _VALID),
    'timeout': (
        Learnable('after_s', 'number', (0.1, 10.0), 100, 's'),
        _VALID),
}
#: The kinds a slot may try.
LEARNABLE_KINDS = tuple(CANDIDATE_KEYS)
#: The keys of a learn slot's mapping.
SLOT_KEYS: Tuple[Learnable, ...] = (
    Learnable('candidates', 'list', None, text='Required: the criteria to try, each a kind '
              'name or a mapping `{criterion: <kind>, <key>: <value or search>}`.'),
    Learnable('min_duration_s', 'number', None, 7, 's', "The phase's `min_duration_s`: a "
              'number, or `[low, high]` to search; absent: as the phase has it.'),
)


@dataclass(frozen=True)
class Candidate:
    """
    One criterion kind to try in a slot, with its search space.

    Attributes
    ----------
    kind : str
        A name of :data:`CANDIDATE_KEYS`.
    fixed : dict
        Keys kept as given, in task-file form (``components`` a list, ``target`` a name or a
        point mapping, numbers, ``None``).
    ranges : dict of str to (float, float)
        Numeric keys searched over ``[low, high]``, with the coarse grid's points.
    choices : dict of str to tuple of str
        Name keys searched among these names.
    steps : dict of str to int
        Coarse grid points of each range.
    events_from_recording : bool
        ``name`` (an event) is searched among the recording's event names.

    """

    kind: str
    fixed: Dict[str, Any] = field(default_factory=dict, hash=False)
    ranges: Dict[str, Tuple[float, float]] = field(default_factory=dict, hash=False)
    choices: Dict[str, Tuple[str, ...]] = field(default_factory=dict, hash=False)
    steps: Dict[str, int] = field(default_factory=dict, hash=False)
    events_from_recording: bool = False

    def assignments(self, event_names: Sequence[str] = ()) -> List[Dict[str, str]]:
        """Return every combination of the name keys' choices (one dict per combination)."""
        choices = dict(self.choices)
        if self.events_from_recording:
            choices['name'] = tuple(event_names)
        names = list(choices)
        return [dict(zip(names, values))
                for values in itertools.product(*(choices[n] for n in names))]

    def raw(self, names: Mapping[str, str], numbers: Mapping[str, float | None]
            ) -> Dict[str, Any]:
        """Return the criterion in task-file form, with these names and numbers filled in.

        Its keys in the order of :data:`CANDIDATE_KEYS`; ``valid`` only where it is not the
        criterion's default.
        """
        values = {**self.fixed, **names, **numbers}
        out: Dict[str, Any] = {'criterion': self.kind}
        for key in CANDIDATE_KEYS[self.kind]:
            if key.name not in values:
                continue
            if key.name == 'valid' and values['valid'] == _schema_default(self.kind, 'valid'):
                continue
            out[key.name] = values[key.name]
        return out


@dataclass(frozen=True)
class LearnSlot:
    """
    A phase's learn slot.

    Attributes
    ----------
    phase : str
        The phase.
    position : int
        Where the learned criterion goes among the phase's other criteria (0: first).
    candidates : tuple of Candidate
        In the template's order (the earlier wins a tie).
    min_duration_s : float or (float, float) or None
        The phase's ``min_duration_s`` to use, or an interval to search; None: the phase's.
    min_duration_steps : int
        Coarse grid points of that interval.

    """

    phase: str
    position: int
    candidates: Tuple[Candidate, ...]
    min_duration_s: None | float | Tuple[float, float] = None
    min_duration_steps: int = 0


@dataclass(frozen=True)
class TaskTemplate:
    """
    A template: the task with its criteria as written, and the slots to fill.

    Attributes
    ----------
    spec : TaskSpec
        The task without the slots (a phase whose only criterion is a slot has none).
    slots : dict of str to LearnSlot
        Phase name -> its slot, in task order.
    data : dict
        The template as read (plain data), from which the learned task file is written.
    source : str
        Where it was read from.

    """

    spec: TaskSpec
    slots: Dict[str, LearnSlot]
    data: Dict[str, Any]
    source: str

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TaskTemplate:
        """
        Read and check a template.

        Raises
        ------
        TaskSpecError
            The file is missing, not YAML, fails the task-file schema or a slot is malformed;
            the message names the file, the phase and the key.

        """
        source = os.fspath(path)
        try:
            with open(source, encoding='utf-8') as stream:
                text = stream.read()
        except OSError as error:
            raise TaskSpecError(f'template {source!r}: cannot read it: {error.strerror}') \
                from None
        return cls.from_yaml(text, source=source)

    @classmethod
    def from_yaml(cls, text: str, source: str = '<string>') -> TaskTemplate:
        """Parse YAML text (``yaml.safe_load``) and check it; see :meth:`load`."""
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise TaskSpecError(f'template {source!r}: not valid YAML: {error}') from None
        return cls.from_dict(data, source=source)

    @classmethod
    def from_dict(cls, data: Any, source: str = '<dict>') -> TaskTemplate:
        """Check a parsed template and build it."""
        slots: List[LearnSlot] = []
        spec = _parse_task(data, source, _parse_slot, slots)
        if not slots:
            raise TaskSpecError(f'template {source!r}: no phase has a learn slot (an end item '
                                "'- learn: {candidates: [...]}'); nothing to learn")
        if spec.learned is not None:
            raise TaskSpecError(f"template {source!r}: has a 'learned' block: it is a learned "
                                'task file, not a template')
        return cls(spec=spec, slots={s.phase: s for s in slots}, data=data, source=source)


def _schema_default(kind: str, name: str) -> Any:
    return next(k.default for k in CRITERION_KEYS[kind] if k.name == name)


def _parse_slot(value: Any, where: _Where, phase: str, variables: Tuple[str, ...],
                targets: Mapping[str, Point | None], position: int) -> LearnSlot:
    """Check a ``learn`` slot (the hook :func:`.spec._parse_task` calls)."""
    if isinstance(value, list):
        value = {'candidates': value}
    data = _mapping(value, where, ('candidates',), ('min_duration_s',))
    raw = data['candidates']
    if not isinstance(raw, list) or not raw:
        raise (where / 'candidates').error(
            f'expected a non-empty list of criteria to try ({", ".join(LEARNABLE_KINDS)}), '
            f'got {raw!r}')
    candidates = tuple(_parse_candidate(item, where / f'candidates[{i}]', phase, variables,
                                        targets) for i, item in enumerate(raw))
    min_duration: None | float | Tuple[float, float] = None
    if 'min_duration_s' in data:
        min_duration = _number_or_range(data['min_duration_s'], where / 'min_duration_s', 's',
                                        minimum=0.0, nullable=False)
    return LearnSlot(phase=phase, position=position, candidates=candidates,
                     min_duration_s=min_duration,
                     min_duration_steps=next(k.steps for k in SLOT_KEYS
                                             if k.name == 'min_duration_s'))


def _number_or_range(value: Any, where: _Where, unit: str, minimum: float | None = None,
                     strict: bool = False, maximum: float | None = None,
                     nullable: bool = False) -> Any:
    """Read a number (kept), ``null`` (kept, where allowed) or ``[low, high]`` (searched)."""
    if value is None:
        if not nullable:
            raise where.error(f'expected a number [{unit}] or [low, high], got null')
        return None
    if isinstance(value, list):
        if len(value) != 2:
            raise where.error(f'expected [low, high] [{unit}] to search, got {value!r}')
        low, high = (_number(v, where, unit, minimum, strict=strict, maximum=maximum)
                     for v in value)
        if not low < high:
            raise where.error(f'expected low < high in [low, high], got {value!r}')
        return (low, high)
    return _number(value, where, unit, minimum, strict=strict, maximum=maximum)


def _parse_candidate(value: Any, where: _Where, phase: str, variables: Tuple[str, ...],
                     targets: Mapping[str, Point | None]) -> Candidate:
    if isinstance(value, str):
        value = {'criterion': value}
    if not isinstance(value, dict) or 'criterion' not in value:
        raise where.error("expected a criterion kind or a mapping with a 'criterion' key, got "
                          f'{value!r}')
    kind = value['criterion']
    outer = where
    if kind == 'tau_complete':
        raise where.error('tau_complete cannot be learned: it never fires on a recording '
                          '(only an executor sets a duration); list it as a criterion of end')
    if kind not in CANDIDATE_KEYS:
        raise where.error(f'unknown criterion {kind!r}; a slot can try: '
                          f'{", ".join(LEARNABLE_KINDS)}')
    where = where / str(kind)
    keys = CANDIDATE_KEYS[kind]
    required = tuple(k.name for k in keys if k.name == 'target')
    data = _mapping(value, where, ('criterion', *required),
                    tuple(k.name for k in keys if k.name != 'target'))
    schema = {k.name: k for k in CRITERION_KEYS[kind]}
    fixed: Dict[str, Any] = {}
    ranges: Dict[str, Tuple[float, float]] = {}
    choices: Dict[str, Tuple[str, ...]] = {}
    steps: Dict[str, int] = {}
    from_events = False
    for key in keys:
        kwhere = where / key.name
        given = key.name in data
        raw = data[key.name] if given else key.default
        if key.kind == 'fixed':
            if raw is VARIABLES:
                raw = list(variables)
            if key.name == 'components' and given:
                _components(raw, kwhere)
            fixed[key.name] = raw
        elif key.kind == 'name':
            allowed = (COMPONENTS if key.name == 'component' else
                       DIRECTIONS if key.name == 'direction' else None)
            if raw is RECORDING_EVENTS:
                from_events = True
                continue
            if raw is VARIABLES:
                raw = list(variables)
            names = raw if isinstance(raw, (list, tuple)) else [raw]
            if not names:
                raise kwhere.error('expected a name or a non-empty list of names')
            for i, name in enumerate(names):
                iwhere = kwhere / f'[{i}]' if isinstance(raw, (list, tuple)) else kwhere
                if not isinstance(name, str) or not name:
                    raise iwhere.error(f'expected a non-empty string, got {name!r}')
                if allowed is not None:
                    _choice(name, iwhere, allowed)
            if len(set(names)) != len(names):
                raise kwhere.error(f'repeated names in {list(names)!r}')
            if len(names) == 1:
                fixed[key.name] = names[0]
            else:
                choices[key.name] = tuple(names)
        else:
            entry = schema[key.name]
            read = (raw if not given and isinstance(raw, tuple) else
                    _number_or_range(raw, kwhere, key.unit, entry.minimum, entry.strict,
                                     entry.maximum, entry.nullable))
            if isinstance(read, tuple):
                ranges[key.name] = read
                steps[key.name] = key.steps
            else:
                fixed[key.name] = read
    if kind == 'speed_below' and fixed.get('threshold', 0.0) is None \
            and fixed.get('peak_fraction', 0.0) is None:
        raise where.error('threshold and peak_fraction are both null: give one (or a range)')
    # The candidate must make a criterion: checked with the task file's own rules, at the
    # middle of every range and the first of every choice.
    probe = Candidate(kind, fixed, ranges, choices, steps, from_events)
    first: Dict[str, str] = {k: v[0] for k, v in choices.items()}
    if from_events:
        first['name'] = 'event'
    _parse_criterion(probe.raw(first, {k: 0.5 * (lo + hi) for k, (lo, hi) in ranges.items()}),
                     outer, phase, variables, targets)
    return probe


def build_criterion(candidate: Candidate, names: Mapping[str, str],
                    numbers: Mapping[str, float | None], phase: str,
                    variables: Tuple[str, ...], targets: Mapping[str, Point | None],
                    source: str = '<learned>') -> Criterion:
    """Return the criterion a candidate makes with these values, checked as a task file's."""
    return _parse_criterion(candidate.raw(names, numbers), _Where(source, f'phase {phase!r}'),
                            phase, variables, targets)
