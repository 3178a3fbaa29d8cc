"""The planar arm's URDF against PlanarArm, and Kinematics: FK, Jacobian, IK, bad URDFs."""

import math
import pathlib
import sys

from conftest import URDF_PATH
from motion_model.robot import (ChainError, JointLimits, Kinematics, ParameterError,
                                planar_arm_urdf, RobotError, UnreachableError, URDFError)
from motion_model.sim.arm import ArmParams, PlanarArm
import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

CONFIG = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'arm_sim.yaml'


def random_angles(rng, n=50):
    """Joint angles inside the limits, away from the elbow's folded end."""
    return np.column_stack([rng.uniform(-math.pi, math.pi, n), rng.uniform(-2.9, 2.9, n)])


def test_urdf_is_the_installed_one():
    assert planar_arm_urdf().read_text() == URDF_PATH.read_text()


def test_forward_kinematics_equals_planar_arm(arm):
    sim = PlanarArm()
    for q in random_angles(np.random.default_rng(0)):
        position = arm.forward(q)
        assert position.shape == (3,)
        assert position[1] == pytest.approx(0.0, abs=1e-15)
        assert_allclose(position[[0, 2]], sim.forward_kinematics(q), atol=1e-12)


def test_jacobian_equals_planar_arm_and_finite_differences(arm):
    sim = PlanarArm()
    h = 1e-6
    for q in random_angles(np.random.default_rng(1), 20):
        jac = arm.jacobian(q)
        assert jac.shape == (3, 2)
        assert_allclose(jac[[0, 2]], sim.jacobian(q), atol=1e-12)
        numeric = np.column_stack([(arm.forward(q + h * e) - arm.forward(q - h * e)) / (2 * h)
                                   for e in np.eye(2)])
        assert_allclose(jac, numeric, atol=1e-8)
        position, jac2 = arm.forward_jacobian(q)
        assert_allclose(position, arm.forward(q), atol=0)
        assert_allclose(jac2, jac, atol=0)


def test_jacobian_dot_qd_against_finite_differences(arm):
    rng = np.random.default_rng(2)
    h = 1e-6
    for q in random_angles(rng, 10):
        qd = rng.uniform(-3.0, 3.0, 2)
        numeric = (arm.jacobian(q + h * qd) - arm.jacobian(q - h * qd)) / (2 * h) @ qd
        assert_allclose(arm.jacobian_dot_qd(q, qd), numeric, atol=1e-7)


def test_masses_and_inertias_equal_planar_arm(arm):
    # The hand's and rods' 1e-6 kg m^2 keep the tensors positive definite: that much apart.
    sim = PlanarArm()
    rng = np.random.default_rng(3)
    for q in random_angles(rng, 10):
        qd = rng.uniform(-3.0, 3.0, 2)
        qdd = rng.uniform(-20.0, 20.0, 2)
        coriolis = arm.inverse_dynamics(q, qd, np.zeros(2)) - arm.inverse_dynamics(
            q, np.zeros(2), np.zeros(2))
        assert_allclose(arm.inverse_dynamics(q, np.zeros(2), np.zeros(2)),
                        sim.gravity_torque(q), atol=1e-9)
        assert_allclose(arm.inverse_dynamics(q, np.zeros(2), qdd) - sim.gravity_torque(q),
                        sim.mass_matrix(q) @ qdd, atol=1e-4)
        assert_allclose(coriolis, sim.inverse_dynamics(q, qd, np.zeros(2))
                        - sim.gravity_torque(q), atol=1e-9)


def test_limits_match_arm_params_and_arm_sim_yaml(arm):
    params = ArmParams()
    config = yaml.safe_load(CONFIG.read_text())['/arm_sim']['ros__parameters']
    assert arm.joint_names == PlanarArm.joint_names == ('shoulder', 'elbow')
    for name, expected in {'lower': params.joint_lower, 'upper': params.joint_upper,
                           'velocity': params.velocity_limits,
                           'effort': params.torque_limits}.items():
        assert_allclose(getattr(arm.limits, name), expected, rtol=1e-15)
    assert arm.limits.acceleration is None
    # arm_sim takes its geometry, masses and joint limits from this URDF: its YAML has none.
    for name in ('link_lengths', 'joint_lower', 'joint_upper', 'velocity_limits',
                 'torque_limits', 'link_masses', 'tip_mass'):
        assert name not in config
    assert config['robot_description_file'] == 'package://motion_model/urdf/planar_arm.urdf'
    # Stretched: the hand at the links' total length along +x.
    assert_allclose(arm.forward([0.0, 0.0]), [sum(params.link_lengths), 0.0, 0.0], atol=1e-15)


def test_inverse_round_trip_stays_on_the_seeds_branch(arm):
    rng = np.random.default_rng(4)
    for q in random_angles(rng, 40):
        if abs(q[1]) < 0.2:
            continue            # near stretched: the two branches nearly meet
        seed = q + rng.uniform(-0.1, 0.1, 2)
        solution = arm.inverse(arm.forward(q), seed)
        assert_allclose(solution, q, atol=1e-7)
        assert np.all(solution >= arm.limits.lower) and np.all(solution <= arm.limits.upper)


def test_inverse_restarts_from_a_singular_seed(arm):
    target = np.array([0.5, 0.0, 0.0])
    q = arm.inverse(target, [0.0, 0.0])        # stretched: the gradient vanishes there
    assert_allclose(arm.forward(q), target, atol=1e-7)
    with pytest.raises(UnreachableError, match='out of reach'):
        arm.inverse(target, [0.0, 0.0], restarts=False)


@pytest.mark.parametrize('point, distance, note', [
    ([1.2, 0.0, 0.0], 0.25, 'nearest point reached .0.95, 0.0, 0.0'),
    ([0.5, 0.1, 0.0], 0.1, 'nearest point reached .0.5, 0.0'),
    ([0.01, 0.0, 0.0], None, "'elbow' at its lower limit -3"),
])
def test_inverse_names_the_point_and_the_distance(arm, point, distance, note):
    with pytest.raises(UnreachableError, match=note) as error:
        arm.inverse(point, [0.3, -0.5])
    message = str(error.value)
    assert f'point {point}' in message and 'out of reach of the chain base_link -> hand' \
        in message
    if distance is not None:
        assert f'is {distance:.4g} m out of reach' in message


def test_inverse_refuses_bad_arguments(arm):
    with pytest.raises(ParameterError, match=r'position: expected shape \(3,\)'):
        arm.inverse([0.5, 0.0], [0.0, 0.0])
    with pytest.raises(ParameterError, match='q_seed: expected finite'):
        arm.inverse([0.5, 0.0, 0.0], [np.nan, 0.0])
    with pytest.raises(ParameterError, match=r'q: expected shape \(2,\)'):
        arm.forward([0.0, 0.0, 0.0])


def test_joint_names_set_the_order(urdf_text, arm):
    swapped = Kinematics.from_urdf(urdf_text, 'base_link', 'hand', ['elbow', 'shoulder'])
    assert swapped.joint_names == ('elbow', 'shoulder')
    q = np.array([0.4, -1.1])
    assert_allclose(swapped.forward(q[::-1]), arm.forward(q), atol=1e-15)
    assert_allclose(swapped.jacobian(q[::-1]), arm.jacobian(q)[:, ::-1], atol=1e-15)
    assert_allclose(swapped.limits.velocity, [15.0, 10.0])
    assert_allclose(swapped.inverse(arm.forward(q), q[::-1] + 0.05), q[::-1], atol=1e-7)


def with_wrist(text: str) -> str:
    """Add a wrist joint after the hand and a fixed mount above the base."""
    extra = """
  <link name="world"/>
  <joint name="mount" type="fixed">
    <parent link="world"/><child link="base_link"/><origin xyz="0 0 1.0" rpy="0 0 0.5"/>
  </joint>
  <joint name="wrist" type="revolute">
    <parent link="hand"/><child link="finger"/><origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" velocity="5" effort="5"/>
  </joint>
  <link name="finger"/>
</robot>"""
    return text.replace('</robot>', extra)


def test_a_sub_chain_of_a_larger_urdf(urdf_text, arm):
    text = with_wrist(urdf_text)
    inner = Kinematics.from_urdf(text, 'base_link', 'hand')
    assert inner.joint_names == ('shoulder', 'elbow')
    q = np.array([0.2, 0.7])
    assert_allclose(inner.forward(q), arm.forward(q), atol=1e-12)   # in base_link, not world
    assert_allclose(inner.jacobian(q), arm.jacobian(q), atol=1e-12)
    outer = Kinematics.from_urdf(text, 'world', 'finger')
    assert outer.joint_names == ('shoulder', 'elbow', 'wrist')
    position = outer.forward([0.2, 0.7, 0.0])
    rotation = np.array([[math.cos(0.5), -math.sin(0.5), 0.0],
                         [math.sin(0.5), math.cos(0.5), 0.0], [0.0, 0.0, 1.0]])
    expected = rotation @ (arm.forward(q) + 0.1 * np.array([math.cos(0.9), 0.0,
                                                            math.sin(0.9)])) + [0, 0, 1.0]
    assert_allclose(position, expected, atol=1e-12)
    h = 1e-6
    q3 = np.array([0.2, 0.7, 0.3])
    numeric = np.column_stack([(outer.forward(q3 + h * e) - outer.forward(q3 - h * e)) / (2 * h)
                               for e in np.eye(3)])
    assert_allclose(outer.jacobian(q3), numeric, atol=1e-8)
    upper = Kinematics.from_urdf(text, 'upper_arm', 'hand')
    assert upper.joint_names == ('elbow',)
    assert_allclose(upper.forward([0.0]), [0.95, 0.0, 0.0], atol=1e-15)


BAD_URDFS = [
    ('<robot name="a"><link name="base_link"/>', URDFError, 'malformed XML'),
    ('<model name="a"><link name="base_link"/></model>', URDFError,
     r'root element is <model>, expected <robot>'),
    ('<robot name="a"></robot>', URDFError, 'no <link> elements'),
]


@pytest.mark.parametrize('text, error, message', BAD_URDFS)
def test_malformed_urdfs_are_refused(text, error, message):
    with pytest.raises(error, match=message):
        Kinematics.from_urdf(text, 'base_link', 'hand')


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(URDFError, match=r"URDF file '.*nothing.urdf' not found"):
        Kinematics.from_urdf(tmp_path / 'nothing.urdf', 'base_link', 'hand')


def test_missing_links_and_broken_chains_are_refused(urdf_text):
    with pytest.raises(ChainError, match=r"tip_link 'gripper' is not a link of the URDF "
                                         r'\(links: base_link, upper_arm, forearm, hand\)'):
        Kinematics.from_urdf(urdf_text, 'base_link', 'gripper')
    with pytest.raises(ChainError, match="base_link 'world' is not a link"):
        Kinematics.from_urdf(urdf_text, 'world', 'hand')
    with pytest.raises(ChainError, match=r"no chain from base_link 'hand' to tip_link "
                                         r"'upper_arm'.*upper_arm <- base_link"):
        Kinematics.from_urdf(urdf_text, 'hand', 'upper_arm')
    with pytest.raises(ChainError, match="no movable joint between base_link 'forearm' and "
                                         "tip_link 'hand'"):
        Kinematics.from_urdf(urdf_text, 'forearm', 'hand')
    detached = urdf_text.replace('<parent link="upper_arm"/>', '<parent link="base_link"/>')
    with pytest.raises(ChainError, match=r"no chain from base_link 'upper_arm'.*"
                                         r'hand <- forearm <- base_link'):
        Kinematics.from_urdf(detached, 'upper_arm', 'hand')


def test_joint_names_that_do_not_match_the_chain_are_refused(urdf_text):
    text = with_wrist(urdf_text)
    cases = [(['shoulder', 'elbow', 'elbow'], "'elbow' given twice"),
             (['shoulder', 'knee'], "'knee' is not a joint of the URDF"),
             (['shoulder', 'elbow', 'wrist'], r"'wrist' is not a movable joint of the chain "
                                              r'base_link -> hand \(joints shoulder, elbow\)'),
             (['shoulder'], r"'elbow' missing from the chain"),
             (['shoulder', 'mount'], "'mount' is not a movable joint")]
    for names, message in cases:
        with pytest.raises(ChainError, match=message):
            Kinematics.from_urdf(text, 'base_link', 'hand', names)


def test_unsupported_joints_and_bad_limits_are_refused(urdf_text):
    planar = urdf_text.replace('name="elbow" type="revolute"', 'name="elbow" type="planar"')
    with pytest.raises(ChainError, match="joint 'elbow' on the chain is of type 'planar'; "
                                         'supported: revolute, continuous, prismatic'):
        Kinematics.from_urdf(planar, 'base_link', 'hand')
    continuous = urdf_text.replace('name="elbow" type="revolute"',
                                   'name="elbow" type="continuous"').replace(
        '<limit lower="-3.0" upper="3.0" velocity="15.0" effort="40.0"/>', '')
    with pytest.raises(ChainError, match="continuous joint 'elbow' has no <limit> with its "
                                         'velocity and effort'):
        Kinematics.from_urdf(continuous, 'base_link', 'hand')
    no_speed = urdf_text.replace('velocity="15.0"', 'velocity="0"')
    with pytest.raises(ChainError, match=r"joint 'elbow': velocity limit 0.0: expected > 0"):
        Kinematics.from_urdf(no_speed, 'base_link', 'hand')
    inverted = urdf_text.replace('lower="-3.0" upper="3.0"', 'lower="3.0" upper="-3.0"')
    with pytest.raises(ChainError, match=r"joint 'elbow': position limits 3.0 .. -3.0"):
        Kinematics.from_urdf(inverted, 'base_link', 'hand')
    with pytest.raises(ParameterError, match=r'acceleration_limits: expected shape \(2,\)'):
        Kinematics.from_urdf(urdf_text, 'base_link', 'hand', acceleration_limits=[1.0])
    accelerated = Kinematics.from_urdf(urdf_text, 'base_link', 'hand',
                                       acceleration_limits=[50.0, 80.0])
    assert_allclose(accelerated.limits.acceleration, [50.0, 80.0])


def test_urdf_that_pinocchio_rejects(urdf_text):
    # Well-formed XML, but a revolute joint without <limit>: urdfdom refuses it.
    text = urdf_text.replace(
        '<limit lower="-3.0" upper="3.0" velocity="15.0" effort="40.0"/>', '')
    with pytest.raises(URDFError, match='pinocchio cannot build a model'):
        Kinematics.from_urdf(text, 'base_link', 'hand')


def test_joint_limits_are_checked():
    ones = np.ones(2)
    with pytest.raises(ParameterError, match='joint 1: lower limit 1.0 must be below the '
                                             'upper limit 1.0'):
        JointLimits(np.array([-1.0, 1.0]), ones, ones, ones)
    with pytest.raises(ParameterError, match=r'JointLimits.velocity: expected values > 0'):
        JointLimits(-ones, ones, np.array([1.0, 0.0]), ones)
    with pytest.raises(ParameterError, match=r'JointLimits.acceleration: expected shape'):
        JointLimits(-ones, ones, ones, ones, np.ones(3))
    with pytest.raises(ParameterError, match=r'JointLimits.effort: expected finite'):
        JointLimits(-ones, ones, ones, np.array([1.0, np.nan]))


def test_without_pinocchio_the_error_says_what_to_install(urdf_text, monkeypatch):
    monkeypatch.setitem(sys.modules, 'pinocchio', None)     # import pinocchio -> ImportError
    with pytest.raises(RobotError, match=r'need pinocchio \(pip install pin\)'):
        Kinematics.from_urdf(urdf_text, 'base_link', 'hand')
