"""A task file retargeted: every number scaled by its unit, points moved, the mapping recorded.

:func:`retargeted` turns a task (a person's juggling, in the person's metres and seconds) into
the same task for a robot: the filter's window and gate, each phase's minimum duration, the end
criteria's thresholds, radii and timeouts, fixed target points and final velocities, each by the
unit the schema's key tables give it (:data:`motion_model.core.retarget.UNIT_POWERS`). A
recording segmented with the task before and with its retargeted version after
:meth:`~motion_model.core.retarget.Retarget` maps it gives the same phases, sample for sample.
"""

from __future__ import annotations

import copy
from typing import Any, Dict, Mapping, Sequence

from motion_model.core.errors import InputError
from motion_model.core.retarget import Retarget
from motion_model.core.segmentation.errors import TaskSpecError
from motion_model.core.segmentation.phases import COMPONENTS, FROM_DEMONSTRATIONS
from motion_model.core.segmentation.spec import (CONSTRAINT_KEYS, CRITERION_KEYS, FILTER_KEYS,
                                                 Key, PHASE_KEYS, TaskSpec)

__all__ = ['retargeted', 'compose']


def compose(first: Retarget, then: Retarget) -> Retarget:
    """Return the retargeting that applies ``first``, then ``then``."""
    x, y, z = (float(v) for v in then.positions(first.to))
    return Retarget(first.scale * then.scale, first.time_scale * then.time_scale, first.origin,
                    (x, y, z))


def _scaled_numbers(data: Dict[str, Any], keys: Sequence[Key], retarget: Retarget,
                    where: str) -> None:
    """Scale, in place, every number of ``data`` that its key table gives a unit."""
    for key in keys:
        value = data.get(key.name)
        if key.kind != 'number' or value is None or isinstance(value, bool):
            continue
        if not isinstance(value, (int, float)):
            continue          # the checker names it when the result is read back
        try:
            data[key.name] = retarget.quantity(value, key.unit)
        except InputError as error:
            raise TaskSpecError(f'{where}.{key.name}: {error}') from None


def _point(point: Mapping[str, Any], retarget: Retarget) -> Dict[str, float]:
    return {c: retarget.component(float(v), COMPONENTS.index(c)) for c, v in point.items()}


def retargeted(spec: TaskSpec, retarget: Retarget, name: str | None = None) -> TaskSpec:
    """
    Return the task scaled onto a robot by ``retarget`` (composed with the spec's own).

    Parameters
    ----------
    spec : TaskSpec
        The task as demonstrated (or already retargeted: the two mappings compose, and the
        result maps the original recordings).
    retarget : Retarget
        Positions, durations, and so velocities and accelerations.
    name : str, optional
        The new task's name; default the spec's.

    Returns
    -------
    TaskSpec
        With ``retarget`` set: training maps a recording by it before segmenting it.

    Raises
    ------
    TaskSpecError
        A number whose unit has no known scaling (naming the key).
    """
    data = copy.deepcopy(spec.to_dict())
    data.pop('retarget', None)
    if name is not None:
        data['task'] = name
    _scaled_numbers(data['filter'], FILTER_KEYS, retarget, 'filter')
    data['targets'] = {target: None if point is None else _point(point, retarget)
                       for target, point in data['targets'].items()}
    for i, phase in enumerate(data['phases']):
        where = f"phases[{i}] ({phase['name']})"
        _scaled_numbers(phase, PHASE_KEYS, retarget, where)
        constraints = phase.get('constraints')
        if constraints:
            _scaled_numbers(constraints, CONSTRAINT_KEYS, retarget, f'{where}.constraints')
            constraints['final_velocity'] = {
                variable: value if value == FROM_DEMONSTRATIONS
                else retarget.quantity(float(value), 'm/s')
                for variable, value in constraints.get('final_velocity', {}).items()}
        for j, criterion in enumerate(phase['end']):
            keys = CRITERION_KEYS[criterion['criterion']]
            _scaled_numbers(criterion, keys, retarget, f'{where}.end[{j}]')
            target = criterion.get('target')
            if isinstance(target, Mapping):
                criterion['target'] = _point(target, retarget)
    whole = retarget if spec.retarget is None else compose(spec.retarget, retarget)
    data['retarget'] = whole.to_dict()
    return TaskSpec.from_dict(data, source=f'{spec.source} retargeted')
