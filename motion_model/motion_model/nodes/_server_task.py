"""What the trajectory_server's configure loads and cleanup drops: the task, a model, its runner.

:class:`ServerTask` holds the task file, the executor's settings, the model file loaded (from
`model_file` or `~/load_model`) and the :class:`~motion_model.core.execution.TaskExecutor`
running it; :func:`answer_load_model` and :func:`answer_generate` answer the server's services
with it (or without one, before configure).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from motion_model.core.errors import ModelError
from motion_model.core.execution import ExecutorConfig, PlanCheck, TaskExecutor
from motion_model.core.requests import check_generate_request, generate, GenerateResult
from motion_model.core.segmentation import TaskSpec
from motion_model.core.task_model import TaskModel
from motion_model.nodes._messages import generated
from motion_model_interfaces.srv import GenerateTrajectory, LoadModel
import numpy as np
from rclpy.impl.rcutils_logger import RcutilsLogger

__all__ = ['ServerTask', 'answer_generate', 'answer_load_model']

_UNCONFIGURED = 'the node is unconfigured: configure it first'


class ServerTask:
    """A configured server's task: its spec and settings, and once loaded its model and runner.

    Parameters
    ----------
    spec : TaskSpec
        The task file's phases and criteria.
    config : ExecutorConfig
        The executor's settings.
    plan_check : PlanCheck, optional
        Every plan's check before it is used (the arm's joint limits).
    """

    def __init__(self, spec: TaskSpec, config: ExecutorConfig,
                 plan_check: PlanCheck | None) -> None:
        self.spec = spec
        self.config = config
        self._plan_check = plan_check
        #: Runs the model (None until one is loaded).
        self.executor: TaskExecutor | None = None
        self.model: TaskModel | None = None
        self.model_path = ''

    def load(self, path: str) -> tuple[bool, str]:
        """Load a model file and use it from the next phase on; return success and why."""
        try:
            model = TaskModel.load(path)
        except ModelError as error:
            return False, f'model file refused: {error}'
        try:
            if self.executor is None:
                self.executor = TaskExecutor(model, self.spec, self.config)
                if self._plan_check is not None:
                    self.executor.set_plan_check(self._plan_check)
            else:
                self.executor.set_model(model)
        except ModelError as error:
            return False, f'model file {path!r} refused: {error}'
        self.model = model
        self.model_path = path
        return True, f'loaded {path!r}: phases {", ".join(model.phase_names)}'

    def configure(self, **changes: Any) -> None:
        """Change the executor's settings (ExecutorConfig fields); they apply at once.

        Raises
        ------
        ExecutionError
            On a value ExecutorConfig refuses (nothing changes).
        """
        if self.executor is not None:
            self.executor.configure(**changes)
            self.config = self.executor.config
        else:
            self.config = dataclasses.replace(self.config, **changes)

    def generate(self, request: GenerateTrajectory.Request) -> GenerateResult:
        """Answer a GenerateTrajectory request's fields from the model loaded.

        Raises
        ------
        ModelError
            Without a model, or for a request that is wrong (the message says what).
        """
        model = self.model
        if model is None:
            raise ModelError('no model loaded: call ~/load_model first')
        return generate(model, check_generate_request(
            model, request.phase, np.asarray(request.conditions, dtype=float),
            float(request.duration), float(request.sample_rate),
            list(request.final_velocity_names),
            np.asarray(request.final_velocity_values, dtype=float),
            list(request.free_conditions)))


def answer_load_model(task: ServerTask | None, logger: RcutilsLogger,
                      request: LoadModel.Request,
                      response: LoadModel.Response) -> LoadModel.Response:
    """Answer a LoadModel request: the model replaces the task's from the next phase on.

    A file refused (or an empty path, or no task yet) leaves the model loaded before; the
    answer and a log line say why.
    """
    path = request.path
    if not path:
        ok, message = False, 'model file refused: empty path'
    elif task is None:
        ok, message = False, 'model file refused: the node is unconfigured (configure it first)'
    else:
        ok, message = task.load(path)
    model = None if task is None else task.model
    if not ok and model is not None:
        message += '; still using the model loaded before'
    response.success = ok
    response.message = message
    response.phases = list(model.phase_names) if model is not None else []
    # One call site per severity: rclpy's logger refuses to change it at one site.
    if ok:
        logger.info(message)
    else:
        logger.warning(message)
    return response


def answer_generate(task: ServerTask | None, request: GenerateTrajectory.Request,
                    response: GenerateTrajectory.Response) -> GenerateTrajectory.Response:
    """Answer a GenerateTrajectory request (a bad one: success false, with what is wrong)."""
    try:
        if task is None:
            raise ModelError(_UNCONFIGURED)
        return generated(response, task.generate(request))
    except (ModelError, ValueError) as error:
        response.success = False
        response.message = str(error)
        return response
