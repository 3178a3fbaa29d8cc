"""A task model (ordered named phases) and its versioned, schema-checked JSON file.

The file stores, per phase, the regression F (not the demonstrations), the names, N, M, the
ridge setting and strengths, the optional duration regression, and the training summary: the
training conditions Q_i and durations T_i (small: n (q + 1) numbers) with their mean, std, min,
max and covariance.  Numbers are JSON numbers, which Python writes and reads back exactly; an
infinite ridge strength (a coefficient that is its training mean) is the string ``"inf"``.

The training coefficients P_i ((N + 2) d per demonstration) are stored only when asked
(``include_training=True``), since the statistics report and outlier screening need them, and
then packed: ``{"dtype": "<f8", "shape": [n, N + 2, d], "data": <base64>}``, the base64 of the
little-endian float64 array in C order, exact bit for bit at 10.7 characters a number instead
of about 20 in decimal (for 4 phases x 60 demonstrations x 3 variables at N = 20 the raw
float64 alone are 127 kB, so that file cannot be under 100 kB; without them it is).

Every field is checked on load: types, array shapes against N, d, q and n, the packed array's
dtype, shape and byte count, finite numbers; any problem raises :class:`ModelFileError` naming
the field.  Version 1 files (before the ridge strengths and the packing) still load.

Version 3 adds, per phase, ``residual_factor``: a factor R of the residual covariance of the
coefficients (``Sigma = R^T R``, shape ``[min(n, K), K]``, K = (N + 2) d, packed as above), which
the predictive distribution (``PhaseModel.predict``, the trajectory's band) needs.  It follows
exactly from the training coefficients, so it is written only when asked
(``include_uncertainty=True``, for a file without them) and is otherwise null; a phase with
neither has no predictive distribution.  A version 1 or 2 file loads with the factor computed
from its training coefficients when it has them, and its ridge setting ``'auto'`` (then the
per-coefficient leave-one-out choice) reads as ``'loo-coefficient'``.

Version 4 adds, per phase, ``regression_directions``: how many leading principal directions of
the standardised training conditions the regression uses (``PhaseModel.regression_directions``;
fewer than their rank when a ridge strength was chosen from n <= q + 1 demonstrations), which
the predictive distribution needs.  Null, and every file of an earlier version, means all of
them, as every fit before version 4 used.
"""

import base64
import binascii
import datetime
import json
import math
import os
import pathlib
from typing import Any, Iterator, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .errors import InputError, ModelFileError
from .phase_model import PhaseModel, TrainingSummary
from .regression import resolve_ridge

__all__ = ['TaskModel', 'FORMAT_NAME', 'FORMAT_VERSION']

FloatArray = NDArray[np.float64]
PathLike = str | os.PathLike[str]

#: The ``format`` field of a model file.
FORMAT_NAME = 'motion_model.task_model'
#: The version of the file format this code writes (it reads this one, 3, 2 and 1).
FORMAT_VERSION = 4
#: The versions this code reads.
READABLE_VERSIONS = (1, 2, 3, 4)
#: The dtype of a packed array: little-endian IEEE 754 double.
PACKED_DTYPE = '<f8'


def _package_version() -> str:
    from .. import __version__
    return str(__version__)


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')


class TaskModel:
    """Ordered phases of a task, each a fitted :class:`PhaseModel`, plus training metadata.

    Parameters
    ----------
    phases : mapping of str to PhaseModel, or sequence of PhaseModel
        The phases in task order (a sequence is keyed by each model's ``name``).
    name : str
        The task's name.
    source : str
        Where the training data came from (e.g. a bag or a list of CSV files).
    created : str, optional
        ISO 8601 creation time (default now, UTC).
    package_version : str, optional
        Version of the package that fitted it (default this one).
    extra : mapping, optional
        Further JSON-serialisable metadata (string keys).
    """

    def __init__(self, phases: Mapping[str, PhaseModel] | Sequence[PhaseModel] = (),
                 name: str = 'task', source: str = '', created: str | None = None,
                 package_version: str | None = None,
                 extra: Mapping[str, Any] | None = None) -> None:
        self.name = str(name)
        self.source = str(source)
        self.created = _now() if created is None else str(created)
        self.package_version = _package_version() if package_version is None \
            else str(package_version)
        self.extra: dict[str, Any] = dict(extra or {})
        self._phases: dict[str, PhaseModel] = {}
        items = phases.items() if isinstance(phases, Mapping) else \
            [(m.name, m) for m in phases]
        for phase_name, model in items:
            self.add(model, phase_name)

    # -- phases ---------------------------------------------------------------------------

    def add(self, model: PhaseModel, name: str | None = None) -> None:
        """Append a fitted phase (its name defaults to ``model.name``)."""
        key = model.name if name is None else str(name)
        if not isinstance(model, PhaseModel) or not model.is_fitted:
            raise InputError(f"phase '{key}': expected a fitted PhaseModel, got {model!r}")
        if key in self._phases:
            raise InputError(f"phase '{key}' is already in task '{self.name}'")
        model.name = key
        self._phases[key] = model

    @property
    def phases(self) -> dict[str, PhaseModel]:
        """Return the phases in task order (a copy of the mapping)."""
        return dict(self._phases)

    @property
    def phase_names(self) -> tuple[str, ...]:
        """Return the phase names in task order."""
        return tuple(self._phases)

    def __getitem__(self, name: str) -> PhaseModel:
        """Return the phase called ``name`` (InputError naming the known phases otherwise)."""
        try:
            return self._phases[name]
        except KeyError:
            raise InputError(f"unknown phase '{name}'; task '{self.name}' has phases "
                             f'{self.phase_names}') from None

    def __contains__(self, name: object) -> bool:
        """Whether a phase of this name exists."""
        return name in self._phases

    def __iter__(self) -> Iterator[str]:
        """Iterate over the phase names in task order."""
        return iter(self._phases)

    def __len__(self) -> int:
        """Return the number of phases."""
        return len(self._phases)

    def __repr__(self) -> str:
        """Summarise the task in one line."""
        return f'TaskModel({self.name!r}, phases={self.phase_names})'

    # -- serialisation --------------------------------------------------------------------

    def to_dict(self, include_training: bool = False,
                include_uncertainty: bool = False) -> dict[str, Any]:
        """Return the JSON document of the model (the module docstring says what it holds).

        Parameters
        ----------
        include_training : bool
            Also store each phase's training coefficients P_i.
        include_uncertainty : bool
            Also store each phase's residual factor (needed for the predictive distribution
            when the training coefficients are not stored; they imply it).

        Returns
        -------
        dict
            JSON-serialisable; every float finite.
        """
        return {
            'format': FORMAT_NAME,
            'format_version': FORMAT_VERSION,
            'metadata': {
                'name': self.name,
                'source': self.source,
                'created': self.created,
                'package_version': self.package_version,
                'extra': self.extra,
            },
            'phases': [_phase_to_dict(m, include_training, include_uncertainty)
                       for m in self._phases.values()],
        }

    def to_json(self, include_training: bool = False, include_uncertainty: bool = False) -> str:
        """Serialise to a JSON string (see :meth:`to_dict`)."""
        try:
            return json.dumps(self.to_dict(include_training, include_uncertainty),
                              allow_nan=False, separators=(',', ':'))
        except (TypeError, ValueError) as exc:
            raise ModelFileError(f"task '{self.name}' cannot be written as JSON: {exc}") from None

    def save(self, path: PathLike, include_training: bool = False,
             include_uncertainty: bool = False) -> None:
        """Write the model file atomically (a partial file never replaces a good one).

        Parameters
        ----------
        path : str or os.PathLike
            Destination (conventionally ``*.json``).
        include_training : bool
            Also store each phase's training coefficients P_i.
        include_uncertainty : bool
            Also store each phase's residual factor (see :meth:`to_dict`).
        """
        text = self.to_json(include_training, include_uncertainty)
        target = pathlib.Path(path)
        # A temporary name beside the target (same file system, so the rename is atomic),
        # created with open() so the file gets the usual umask permissions.
        tmp = target.with_name(f'.{target.name}.{os.getpid()}.tmp')
        try:
            with open(tmp, 'w', encoding='utf-8') as out:
                out.write(text)
            os.replace(tmp, target)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise ModelFileError(f"cannot write model file '{target}': {exc}") from None

    @classmethod
    def from_dict(cls, doc: Any, where: str = 'model') -> 'TaskModel':
        """Build a task model from a parsed document, checking every field.

        Parameters
        ----------
        doc : object
            A parsed JSON document.
        where : str
            How to call the document in error messages (e.g. the file name).

        Returns
        -------
        TaskModel

        Raises
        ------
        ModelFileError
            On a wrong format name or version, a missing or unexpected field, a wrong type or
            shape, or a number that is not finite.
        """
        top = _obj(doc, where, ('format', 'format_version', 'metadata', 'phases'))
        if top['format'] != FORMAT_NAME:
            raise ModelFileError(
                f"{where}: format is {top['format']!r}, expected {FORMAT_NAME!r}")
        version = top['format_version']
        if isinstance(version, bool) or version not in READABLE_VERSIONS:
            raise ModelFileError(
                f'{where}: format_version {version!r} is not supported; this package '
                f'({_package_version()}) reads format_version '
                f'{" and ".join(str(v) for v in READABLE_VERSIONS)}')
        meta = _obj(top['metadata'], f'{where}: metadata',
                    ('name', 'source', 'created', 'package_version', 'extra'))
        for key in ('name', 'source', 'created', 'package_version'):
            _str(meta[key], f'{where}: metadata.{key}')
        if not isinstance(meta['extra'], dict):
            raise ModelFileError(f'{where}: metadata.extra must be an object')
        phases = top['phases']
        if not isinstance(phases, list):
            raise ModelFileError(f'{where}: phases must be a list')
        task = cls(name=meta['name'], source=meta['source'], created=meta['created'],
                   package_version=meta['package_version'], extra=meta['extra'])
        for k, item in enumerate(phases):
            model = _phase_from_dict(item, f'{where}: phases[{k}]', version)
            if model.name in task:
                raise ModelFileError(f"{where}: phase '{model.name}' appears twice")
            task.add(model)
        return task

    @classmethod
    def from_json(cls, text: str, where: str = 'model') -> 'TaskModel':
        """Parse a JSON string (see :meth:`from_dict`)."""
        try:
            doc = json.loads(text, parse_constant=_reject_constant)
        except json.JSONDecodeError as exc:
            raise ModelFileError(
                f'{where}: not valid JSON (truncated or corrupt?): {exc.msg} at line '
                f'{exc.lineno} column {exc.colno}') from None
        except ValueError as exc:
            raise ModelFileError(f'{where}: {exc}') from None
        return cls.from_dict(doc, where)

    @classmethod
    def load(cls, path: PathLike) -> 'TaskModel':
        """Read and check a model file.

        Parameters
        ----------
        path : str or os.PathLike
            The model file.

        Returns
        -------
        TaskModel

        Raises
        ------
        ModelFileError
            If the file cannot be read or fails any check.
        """
        where = f"model file '{path}'"
        try:
            text = pathlib.Path(path).read_text(encoding='utf-8')
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelFileError(f'cannot read {where}: {exc}') from None
        return cls.from_json(text, where)


# -- phase (de)serialisation ----------------------------------------------------------------

_PHASE_KEYS_V1 = ('name', 'variable_names', 'condition_names', 'n_harmonics', 'n_samples',
                  'ridge', 'ridge_strength', 'regression', 'duration_regression', 'training')
_PHASE_KEYS_V2 = _PHASE_KEYS_V1 + ('ridge_strengths',)
_PHASE_KEYS_V3 = _PHASE_KEYS_V2 + ('residual_factor',)
_PHASE_KEYS = _PHASE_KEYS_V3 + ('regression_directions',)
_TRAINING_KEYS = ('n', 'conditions', 'durations', 'coefficients', 'conditions_mean',
                  'conditions_std', 'conditions_min', 'conditions_max', 'conditions_cov',
                  'durations_min', 'durations_mean', 'durations_max')
_PACKED_KEYS = ('dtype', 'shape', 'data')
#: How an infinite ridge strength is written (JSON has no infinity).
_INFINITE = 'inf'


def _list(a: np.ndarray | None) -> Any:
    return None if a is None else np.asarray(a, dtype=float).tolist()


def _pack(a: np.ndarray) -> dict[str, Any]:
    data = np.ascontiguousarray(a, dtype=PACKED_DTYPE)
    return {'dtype': PACKED_DTYPE, 'shape': list(data.shape),
            'data': base64.b64encode(data.tobytes()).decode('ascii')}


def _strength_out(value: float) -> Any:
    return _INFINITE if value == math.inf else float(value)


def _phase_to_dict(model: PhaseModel, include_training: bool,
                   include_uncertainty: bool) -> dict[str, Any]:
    tr = model.training
    n = tr.n
    strengths = model.ridge_strengths
    if strengths is None:
        strengths = np.full((model.n_harmonics + 2, len(model.variable_names)),
                            model.ridge_strength)
    return {
        'name': model.name,
        'variable_names': list(model.variable_names),
        'condition_names': list(model.condition_names),
        'n_harmonics': model.n_harmonics,
        'n_samples': model.n_samples,
        'ridge': model.ridge,
        'ridge_strength': _strength_out(model.ridge_strength),
        'ridge_strengths': [[_strength_out(v) for v in row] for row in strengths.tolist()],
        'regression': _list(model.regression),
        'residual_factor': (_pack(model.residual_factor) if include_uncertainty
                            and model.residual_factor is not None else None),
        'duration_regression': _list(model.duration_coefficients),
        'regression_directions': model.regression_directions,
        'training': {
            'n': n,
            'conditions': _list(tr.conditions),
            'durations': _list(tr.durations),
            'coefficients': (_pack(tr.coefficients)
                             if include_training and tr.coefficients is not None else None),
            # The statistics below are derived from the conditions; stored for readers of the
            # file, recomputed on load.
            'conditions_mean': _list(tr.conditions_mean),
            'conditions_std': _list(tr.conditions_std) if n > 1 else None,
            'conditions_min': _list(tr.conditions_min),
            'conditions_max': _list(tr.conditions_max),
            'conditions_cov': _list(tr.conditions_cov) if n > 1 else None,
            'durations_min': tr.durations_min,
            'durations_mean': tr.durations_mean,
            'durations_max': tr.durations_max,
        },
    }


def _phase_from_dict(item: Any, where: str, version: int = FORMAT_VERSION) -> PhaseModel:
    ph = _obj(item, where, _PHASE_KEYS if version >= 4 else _PHASE_KEYS_V3 if version == 3 else
              _PHASE_KEYS_V2 if version == 2 else _PHASE_KEYS_V1)
    name = _str(ph['name'], f'{where}.name')
    where = f"{where} (phase '{name}')"
    variables = _names(ph['variable_names'], f'{where}.variable_names')
    conditions = _names(ph['condition_names'], f'{where}.condition_names')
    n_h = _int(ph['n_harmonics'], f'{where}.n_harmonics', 0)
    m = _int(ph['n_samples'], f'{where}.n_samples', 3)
    ridge = ph['ridge']
    if isinstance(ridge, str):
        if version < 3 and ridge == 'auto':
            ridge = 'loo-coefficient'
        try:
            ridge = resolve_ridge(ridge) if ridge != 'auto' else ridge
        except InputError as exc:
            raise ModelFileError(f'{where}.ridge: {exc}') from None
    else:
        ridge = _float(ridge, f'{where}.ridge')
        if ridge < 0.0:
            raise ModelFileError(f'{where}.ridge must be >= 0 or a method name, got {ridge}')
    d, q = len(variables), len(conditions)
    if d == 0:
        raise ModelFileError(f'{where}.variable_names is empty')
    if version >= 2:
        strength = _strength(ph['ridge_strength'], f'{where}.ridge_strength')
        strengths: FloatArray | None = _strengths(ph['ridge_strengths'], (n_h + 2, d),
                                                  f'{where}.ridge_strengths')
    else:
        strength = _float(ph['ridge_strength'], f'{where}.ridge_strength')
        strengths = None
    f = _array(ph['regression'], (n_h + 2, d, q + 1), f'{where}.regression')
    dur = None if ph['duration_regression'] is None else \
        _array(ph['duration_regression'], (q + 1,), f'{where}.duration_regression')
    tr = _obj(ph['training'], f'{where}.training', _TRAINING_KEYS)
    n = _int(tr['n'], f'{where}.training.n', 1)
    q_mat = _array(tr['conditions'], (n, q), f'{where}.training.conditions')
    durations = _array(tr['durations'], (n,), f'{where}.training.durations')
    if np.any(durations <= 0.0):
        raise ModelFileError(f'{where}.training.durations must all be > 0 s')
    coeffs = None
    if tr['coefficients'] is not None:
        unpack = _unpack if version >= 2 else _array
        coeffs = unpack(tr['coefficients'], (n, n_h + 2, d), f'{where}.training.coefficients')
    for key in ('conditions_mean', 'conditions_min', 'conditions_max'):
        _array(tr[key], (q,), f'{where}.training.{key}')
    if tr['conditions_std'] is not None:
        _array(tr['conditions_std'], (q,), f'{where}.training.conditions_std')
    if tr['conditions_cov'] is not None:
        _array(tr['conditions_cov'], (q, q), f'{where}.training.conditions_cov')
    for key in ('durations_min', 'durations_mean', 'durations_max'):
        _float(tr[key], f'{where}.training.{key}')
    factor = None
    if version >= 3 and ph['residual_factor'] is not None:
        k = (n_h + 2) * d
        factor = _unpack(ph['residual_factor'], (min(n, k), k), f'{where}.residual_factor')
    directions = None
    if version >= 4 and ph['regression_directions'] is not None:
        directions = _int(ph['regression_directions'], f'{where}.regression_directions', 0)
        if directions > q:
            raise ModelFileError(f'{where}.regression_directions must be at most the {q} '
                                 f'conditions, got {directions}')
    summary = TrainingSummary(n, q_mat, durations, coeffs)
    try:
        return PhaseModel.from_regression(f, variables, conditions, summary, n_samples=m,
                                          ridge=ridge, ridge_strength=strength,
                                          duration_coefficients=dur, name=name,
                                          ridge_strengths=strengths, residual_factor=factor,
                                          regression_directions=directions)
    except InputError as exc:
        raise ModelFileError(f'{where}: {exc}') from None


# -- schema helpers -------------------------------------------------------------------------

def _reject_constant(token: str) -> float:
    raise ValueError(f'non-finite number {token} in JSON')


def _obj(value: Any, where: str, keys: Sequence[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ModelFileError(f'{where}: expected an object, got {type(value).__name__}')
    missing = [k for k in keys if k not in value]
    if missing:
        raise ModelFileError(f'{where}: missing field(s) {missing}')
    unexpected = sorted(set(value) - set(keys))
    if unexpected:
        raise ModelFileError(f'{where}: unexpected field(s) {unexpected}')
    return value


def _str(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise ModelFileError(f'{where}: expected a string, got {value!r}')
    return value


def _names(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ModelFileError(f'{where}: expected a list of non-empty strings')
    if len(set(value)) != len(value):
        raise ModelFileError(f'{where}: names must be unique, got {value}')
    return tuple(value)


def _int(value: Any, where: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ModelFileError(f'{where}: expected an integer >= {minimum}, got {value!r}')
    return value


def _float(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise ModelFileError(f'{where}: expected a finite number, got {value!r}')
    return float(value)


def _array(value: Any, shape: tuple[int, ...], where: str) -> FloatArray:
    def check(v: Any, depth: int) -> None:
        if depth == len(shape):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ModelFileError(f'{where}: expected finite numbers, found {v!r}')
            return
        if not isinstance(v, list) or len(v) != shape[depth]:
            got = f'length {len(v)}' if isinstance(v, list) else type(v).__name__
            raise ModelFileError(
                f'{where}: expected an array of shape {shape}, got {got} at depth {depth}')
        for x in v:
            check(x, depth + 1)

    check(value, 0)
    return np.array(value, dtype=float).reshape(shape)


def _strength(value: Any, where: str) -> float:
    if value == _INFINITE:
        return math.inf
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value < 0.0:
        raise ModelFileError(
            f"{where}: expected a finite number >= 0 or '{_INFINITE}', got {value!r}")
    return float(value)


def _strengths(value: Any, shape: tuple[int, int], where: str) -> FloatArray:
    if not isinstance(value, list) or len(value) != shape[0] or not all(
            isinstance(row, list) and len(row) == shape[1] for row in value):
        raise ModelFileError(f'{where}: expected an array of shape {shape}')
    return np.array([[_strength(v, where) for v in row] for row in value],
                    dtype=float).reshape(shape)


def _unpack(value: Any, shape: tuple[int, ...], where: str) -> FloatArray:
    packed = _obj(value, where, _PACKED_KEYS)
    if packed['dtype'] != PACKED_DTYPE:
        raise ModelFileError(f"{where}.dtype: expected '{PACKED_DTYPE}' (little-endian "
                             f"float64), got {packed['dtype']!r}")
    dims = packed['shape']
    if not isinstance(dims, list) or any(isinstance(v, bool) or not isinstance(v, int)
                                         for v in dims) or tuple(dims) != shape:
        raise ModelFileError(f'{where}.shape: expected {list(shape)}, got {dims!r}')
    text = packed['data']
    if not isinstance(text, str):
        raise ModelFileError(f'{where}.data: expected a base64 string')
    try:
        raw = base64.b64decode(text.encode('ascii'), validate=True)
    except (UnicodeEncodeError, binascii.Error) as exc:
        raise ModelFileError(f'{where}.data: not valid base64: {exc}') from None
    expected = 8 * math.prod(shape)
    if len(raw) != expected:
        raise ModelFileError(f'{where}.data: {len(raw)} bytes, expected {expected} for shape '
                             f'{list(shape)} (truncated?)')
    array = np.frombuffer(raw, dtype=PACKED_DTYPE).astype(float).reshape(shape)
    bad = ~np.isfinite(array)
    if np.any(bad):
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ModelFileError(
            f'{where}: expected finite numbers, found {float(array[index])!r} at {list(index)}')
    return array
