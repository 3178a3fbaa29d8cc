"""Fixtures of the node tests: a juggling model trained from the virtual performer, the loop."""

from motion_model.core import TaskModel
from motion_model.core.segmentation import TaskSpec
from motion_model.sim.demonstrator import VirtualDemonstrator
from motion_model.training import pipeline as training
import pytest
from ros_harness import config_file, robot_parameters, RosProcess


@pytest.fixture(scope='session')
def model_file(tmp_path_factory):
    """Return the path of a task model trained on 15 cycles of the virtual performer."""
    recording = VirtualDemonstrator(seed=0).juggle(15)
    spec = TaskSpec.load(config_file('juggling_task.yaml'))
    data = training.Recording('virtual performer, seed 0', recording.times,
                              recording.positions, tuple(tuple(e) for e in recording.events))
    path = tmp_path_factory.mktemp('model') / 'juggling_model.json'
    training.train([data], spec).task_model.save(path)
    return str(path)


def _mean_condition(model_file, phase, name):
    """Return a condition's mean over the phase's demonstrations [m]."""
    model = TaskModel.load(model_file)[phase]
    return float(model.training.conditions_mean[list(model.condition_names).index(name)])


@pytest.fixture
def juggling_loop(domain_id, tmp_path, model_file):
    """Return the loop's juggling_world, arm_sim and trajectory_server (not started yet).

    Each with the package's YAML; the world predicts the catch at the model's mean catch
    height and the arm starts at the toss's mean start, as `make demo` sets them up.
    """
    world = RosProcess('juggling_world', domain_id, tmp_path,
                       params_file=config_file('juggling_world.yaml'),
                       params={'catch_height': _mean_condition(model_file, 'catch', 'end.z')})
    x, z = (_mean_condition(model_file, 'toss', name) for name in ('start.x', 'start.z'))
    home = [x, 0.0, z]
    arm = RosProcess('arm_sim', domain_id, tmp_path, params_file=config_file('arm_sim.yaml'),
                     params={'initial_position': home})
    server = RosProcess('trajectory_server', domain_id, tmp_path,
                        params_file=config_file('trajectory_server.yaml'),
                        params={**robot_parameters('trajectory_server'),
                                'model_file': model_file})
    return world, arm, server
