"""The ROS-free numerical core: the harmonic phase model of Lippi, Avizzano and Ruffaldi.

>>> from motion_model.core import PhaseModel
>>> model = PhaseModel(n_harmonics=10).fit(demos, conditions)      # doctest: +SKIP
>>> traj = model.generate(conditions_row, duration=1.2, rate_hz=200.0)  # doctest: +SKIP

The statistics report (:mod:`motion_model.core.statistics`) and the segmentation state machine
(:mod:`motion_model.core.segmentation`) are imported from their modules.
"""

from .basis import (basis, basis_all, basis_derivative, basis_second_derivative, decode,
                    DEFAULT_SAMPLES, encode, evaluate, harmonics_for_tolerance, resample,
                    Resampled, tau_grid)
from .coefficient_map import boundary_columns, CoefficientMap
from .constraints import constrain_final_velocity, ConstraintResult, final_velocity_rows
from .errors import (ConditionError, ConstraintError, DemonstrationError, DurationError,
                     InputError, ModelError, ModelFileError, NotFittedError, ReplanError)
from .phase_model import boundary_conditions, Demonstration, PhaseModel, TrainingSummary
from .regression import augment, check_conditions, fit_regression, loo_scores, RegressionFit
from .replanning import REPLAN_MODES, Replanner, ReplanResult, samples_from, splice
from .task_model import FORMAT_VERSION, TaskModel
from .trajectory import sample_times, Trajectory

__all__ = [
    # models
    'PhaseModel',
    'TaskModel',
    'Trajectory',
    'TrainingSummary',
    'Demonstration',
    'CoefficientMap',
    'FORMAT_VERSION',
    # basis
    'basis',
    'basis_all',
    'basis_derivative',
    'basis_second_derivative',
    'evaluate',
    'encode',
    'decode',
    'resample',
    'Resampled',
    'tau_grid',
    'harmonics_for_tolerance',
    'sample_times',
    'DEFAULT_SAMPLES',
    # regression
    'fit_regression',
    'RegressionFit',
    'check_conditions',
    'loo_scores',
    'augment',
    'boundary_columns',
    'boundary_conditions',
    # constraints and replanning
    'constrain_final_velocity',
    'ConstraintResult',
    'final_velocity_rows',
    'Replanner',
    'ReplanResult',
    'REPLAN_MODES',
    'splice',
    'samples_from',
    # errors
    'ModelError',
    'InputError',
    'DemonstrationError',
    'ConditionError',
    'DurationError',
    'ConstraintError',
    'ReplanError',
    'NotFittedError',
    'ModelFileError',
]
