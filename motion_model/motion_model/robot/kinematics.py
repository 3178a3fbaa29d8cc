"""
Kinematics and rigid-body dynamics of a serial chain read from a URDF, computed by pinocchio.

:meth:`Kinematics.from_urdf` reads the chain from ``base_link`` to ``tip_link``; joints off that
chain (and any before ``base_link``) are locked at zero. Poses, Jacobians and accelerations are
those of the tip link's frame, expressed in ``base_link``: its origin's position, its rotation,
and the 6-row Jacobian (linear velocity of the origin over angular velocity, both in
``base_link``'s axes). ``continuous`` joints are revolute joints without position limits: their
angle is unwrapped (it may leave [-pi, pi]), and their limits are -inf and +inf.

"""

from __future__ import annotations

from dataclasses import dataclass
import itertools
import math
import os
import pathlib
from typing import Any, Sequence
import xml.etree.ElementTree as ElementTree

from motion_model.robot.errors import (ChainError, ParameterError, RobotError,
                                       UnreachableError, URDFError)
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

__all__ = ['JointLimits', 'Kinematics', 'SUPPORTED_JOINT_TYPES']

FloatArray = NDArray[np.float64]

#: URDF joint types a chain may move: one coordinate each.
SUPPORTED_JOINT_TYPES = ('revolute', 'continuous', 'prismatic')
#: URDF joint types that do not move (no coordinate).
_FIXED = 'fixed'
#: The position limits a continuous joint is given for pinocchio, which models a continuous
#: joint on the unit circle (two coordinates): as a revolute joint its angle is one number,
#: unwrapped. Limits here become -inf and +inf.
_UNBOUNDED_RAD = 1e9


def _array(value: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    """Return ``value`` as a finite float array of ``shape``, or raise naming ``name``."""
    array = np.asarray(value, dtype=float)
    if array.shape != shape:
        raise ParameterError(f'{name}: expected shape {shape}, got shape {array.shape}')
    if not np.isfinite(array).all():
        raise ParameterError(f'{name}: expected finite values, got {array.tolist()}')
    return array


@dataclass(frozen=True)
class JointLimits:
    """
    Limits of the joints of a chain, in the order of its ``joint_names``.

    Attributes
    ----------
    lower, upper : ndarray, shape (n,)
        Position limits [rad] or [m]; -inf and +inf for a continuous joint.
    velocity : ndarray, shape (n,)
        Speed limits (absolute value) [rad/s] or [m/s].
    effort : ndarray, shape (n,)
        Torque or force limits [N m] or [N].
    acceleration : ndarray, shape (n,), optional
        Acceleration limits [rad/s^2] or [m/s^2]; a URDF has none, so None unless given.

    Raises
    ------
    ParameterError
        When the shapes differ, a value is NaN, ``lower >= upper``, or a velocity, effort or
        acceleration limit is not positive and finite.

    """

    lower: FloatArray
    upper: FloatArray
    velocity: FloatArray
    effort: FloatArray
    acceleration: FloatArray | None = None

    def __post_init__(self) -> None:
        """Convert to read-only float arrays and check them."""
        n = int(np.size(self.lower))
        for name in ('lower', 'upper'):
            array = np.asarray(getattr(self, name), dtype=float)
            if array.shape != (n,) or np.isnan(array).any():
                raise ParameterError(f'JointLimits.{name}: expected {n} values, none NaN, got '
                                     f'{array.tolist()}')
            array = array.copy()
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        names = ['velocity', 'effort'] + (['acceleration'] if self.acceleration is not None
                                          else [])
        for name in names:
            array = _array(getattr(self, name), (n,), f'JointLimits.{name}').copy()
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        for i in range(n):
            if not self.lower[i] < self.upper[i]:
                raise ParameterError(
                    f'JointLimits: joint {i}: lower limit {self.lower[i]} must be below the '
                    f'upper limit {self.upper[i]}')
        for name in names:
            values = getattr(self, name)
            if np.any(values <= 0.0):
                raise ParameterError(
                    f'JointLimits.{name}: expected values > 0, got {values.tolist()}')

    @property
    def size(self) -> int:
        """Return the number of joints."""
        return int(self.lower.shape[0])

    @property
    def bounded(self) -> NDArray[np.bool_]:
        """Return which joints have position limits (False: a continuous joint), shape (n,)."""
        return np.isfinite(self.lower) & np.isfinite(self.upper)


def _pinocchio() -> Any:
    """Import pinocchio on first use, so that the rest of :mod:`motion_model.robot` need not."""
    try:
        import pinocchio
    except ImportError as error:
        raise RobotError(f'robot kinematics need pinocchio (pip install pin): {error}') from None
    return pinocchio


def _read_urdf(urdf_xml_or_path: str | os.PathLike[str]) -> tuple[str, str]:
    """Return the URDF's text and a name for messages (its path, or 'URDF string')."""
    if isinstance(urdf_xml_or_path, str) and urdf_xml_or_path.lstrip().startswith('<'):
        return urdf_xml_or_path, 'URDF string'
    path = pathlib.Path(urdf_xml_or_path)
    try:
        return path.read_text(encoding='utf-8'), f'URDF {str(path)!r}'
    except FileNotFoundError:
        raise URDFError(f'URDF file {str(path)!r} not found') from None
    except (OSError, UnicodeDecodeError) as error:
        raise URDFError(f'URDF file {str(path)!r} cannot be read: {error}') from None


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str
    parent: str
    child: str


def _parse_tree(text: str,
                source: str) -> tuple[ElementTree.Element, list[str], dict[str, _Joint]]:
    """Return the root, the link names and the joints (by child link) of a URDF."""
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise URDFError(f'{source}: malformed XML: {error}') from None
    if root.tag != 'robot':
        raise URDFError(f'{source}: the root element is <{root.tag}>, expected <robot>')
    links = [str(link.get('name')) for link in root.findall('link')]
    if not links:
        raise URDFError(f'{source}: no <link> elements')
    by_child: dict[str, _Joint] = {}
    for element in root.findall('joint'):
        name = element.get('name')
        parent, child = element.find('parent'), element.find('child')
        if name is None or parent is None or child is None:
            raise URDFError(f'{source}: a <joint> element lacks its name, <parent> or <child>')
        joint = _Joint(name, str(element.get('type')), str(parent.get('link')),
                       str(child.get('link')))
        if joint.child in by_child:
            raise URDFError(f'{source}: link {joint.child!r} is the child of two joints, '
                            f'{by_child[joint.child].name!r} and {name!r}')
        by_child[joint.child] = joint
    return root, links, by_child


def _chain(links: list[str], by_child: dict[str, _Joint], base_link: str, tip_link: str,
           source: str) -> list[_Joint]:
    """Return the joints from ``base_link`` down to ``tip_link``, fixed ones included."""
    for role, link in (('base_link', base_link), ('tip_link', tip_link)):
        if link not in links:
            raise ChainError(f'{source}: {role} {link!r} is not a link of the URDF '
                             f'(links: {", ".join(links)})')
    path = [tip_link]
    joints: list[_Joint] = []
    while path[-1] != base_link and path[-1] in by_child:
        joint = by_child[path[-1]]
        joints.append(joint)
        path.append(joint.parent)
        if len(path) > len(links) + 1:
            raise URDFError(f'{source}: the links form a loop through {joint.name!r}')
    if path[-1] != base_link:
        raise ChainError(
            f'{source}: no chain from base_link {base_link!r} to tip_link {tip_link!r}: '
            f'{base_link!r} is not on the path from {tip_link!r} up to the root '
            f'({" <- ".join(path)})')
    joints.reverse()
    return joints


def _unwrap_continuous(root: ElementTree.Element, names: set[str], source: str) -> str:
    """Return the URDF with the named continuous joints as revolute ones without limits."""
    for element in root.findall('joint'):
        if element.get('name') not in names:
            continue
        limit = element.find('limit')
        if limit is None:
            raise ChainError(f'{source}: continuous joint {element.get("name")!r} has no '
                             '<limit> with its velocity and effort')
        element.set('type', 'revolute')
        limit.set('lower', repr(-_UNBOUNDED_RAD))
        limit.set('upper', repr(_UNBOUNDED_RAD))
    return ElementTree.tostring(root, encoding='unicode')


class Kinematics:
    """
    Forward, differential and inverse kinematics, and dynamics, of one chain of a URDF.

    Build it with :meth:`from_urdf`.

    Attributes
    ----------
    joint_names : tuple of str
        The chain's movable joints, in the order of every joint vector here.
    limits : JointLimits
        Their limits, from the URDF (acceleration from ``from_urdf``'s argument).
    base_link, tip_link : str
        The frame poses are expressed in, and the link whose frame they are of.

    """

    def __init__(self, pin: Any, model: Any, base_link: str, tip_link: str,
                 joint_names: tuple[str, ...], limits: JointLimits) -> None:
        """Wrap a pinocchio model; use :meth:`from_urdf` instead."""
        self._pin = pin
        self._model = model
        self._data = model.createData()
        self.base_link = base_link
        self.tip_link = tip_link
        self.joint_names = joint_names
        self.limits = limits
        self._n = len(joint_names)
        # pinocchio is untyped: what it gives is named with the type it has.
        self._idx_q: NDArray[np.intp] = np.array([model.joints[model.getJointId(name)].idx_q
                                                  for name in joint_names])
        self._idx_v: NDArray[np.intp] = np.array([model.joints[model.getJointId(name)].idx_v
                                                  for name in joint_names])
        self._tip = model.getFrameId(tip_link, pin.FrameType.BODY)
        base = model.getFrameId(base_link, pin.FrameType.BODY)
        # Every joint above base_link is locked, so the base frame is fixed in the world.
        pin.framesForwardKinematics(model, self._data, pin.neutral(model))
        placement = self._data.oMf[base]
        self._base_rotation_t = np.array(placement.rotation).T.copy()
        self._base_translation = np.array(placement.translation).copy()
        self._world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        self._q_pin: FloatArray = pin.neutral(model)
        self._zero = np.zeros(model.nv)
        self._identity = np.eye(self._n)
        # Fast paths for the common case (joint order = pinocchio's, base = world): the
        # differential inverse kinematics runs these a few times per sample of a plan.
        self._natural_order = (np.array_equal(self._idx_q, np.arange(self._n))
                               and np.array_equal(self._idx_v, np.arange(self._n))
                               and model.nq == model.nv == self._n)
        self._base_is_world = (np.array_equal(self._base_rotation_t, np.eye(3))
                               and not np.any(self._base_translation))
        # Gravity acts along -z of the URDF's root link, which base_link may be rotated from.
        self.gravity_in_base = self._base_rotation_t @ np.asarray(model.gravity.linear)

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_urdf(cls, urdf_xml_or_path: str | os.PathLike[str], base_link: str,
                  tip_link: str, joint_names: Sequence[str] | None = None,
                  acceleration_limits: ArrayLike | None = None) -> Kinematics:
        """
        Read the chain ``base_link`` -> ``tip_link`` of a URDF.

        Parameters
        ----------
        urdf_xml_or_path : str or path-like
            The URDF's XML (a string starting with ``<``, e.g. ``robot_description``) or the
            path of a URDF file.
        base_link, tip_link : str
            Links at the two ends of the chain; ``base_link`` must be above ``tip_link``.
        joint_names : sequence of str, optional
            The chain's movable joints in the order joint vectors use; default the order from
            base to tip. When given, it must name each of them once, and nothing else.
        acceleration_limits : array_like, shape (n,), optional
            Joint acceleration limits [rad/s^2] in ``joint_names`` order (a URDF has none;
            e.g. the manufacturer's).

        Returns
        -------
        Kinematics

        Raises
        ------
        URDFError
            The file is missing or unreadable, the XML malformed, or pinocchio rejects it.
        ChainError
            A link or joint is missing, the chain does not connect ``base_link`` to
            ``tip_link``, a joint on it is of an unsupported type (planar, floating) or has no
            usable limits, or ``joint_names`` does not match the chain.

        """
        text, source = _read_urdf(urdf_xml_or_path)
        root, links, by_child = _parse_tree(text, source)
        chain = _chain(links, by_child, base_link, tip_link, source)
        movable = [joint for joint in chain if joint.kind != _FIXED]
        for joint in movable:
            if joint.kind not in SUPPORTED_JOINT_TYPES:
                raise ChainError(
                    f'{source}: joint {joint.name!r} on the chain is of type {joint.kind!r}; '
                    f'supported: {", ".join(SUPPORTED_JOINT_TYPES)} and fixed')
        chain_names = tuple(joint.name for joint in movable)
        if not chain_names:
            raise ChainError(f'{source}: no movable joint between base_link {base_link!r} and '
                             f'tip_link {tip_link!r}')
        names = chain_names if joint_names is None else tuple(joint_names)
        _check_joint_names(names, chain_names, {j.name for j in by_child.values()},
                           base_link, tip_link, source)
        continuous = {joint.name for joint in movable if joint.kind == 'continuous'}
        if continuous:
            text = _unwrap_continuous(root, continuous, source)
        pin = _pinocchio()
        try:
            full = pin.buildModelFromXML(text)
        except (RuntimeError, ValueError) as error:
            raise URDFError(f'{source}: pinocchio cannot build a model: {error}') from None
        locked = [full.getJointId(name) for name in list(full.names)[1:]
                  if name not in chain_names]
        model = (pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full)
        limits = _limits(pin, model, names, continuous, acceleration_limits, source)
        return cls(pin, model, base_link, tip_link, names, limits)

    # -- kinematics ------------------------------------------------------------------------
    @property
    def size(self) -> int:
        """Return the number of joints n."""
        return self._n

    def _pin_q(self, q: FloatArray) -> FloatArray:
        """Return pinocchio's configuration vector for checked joint positions ``q``."""
        if self._natural_order:
            return q
        self._q_pin[self._idx_q] = q
        return self._q_pin

    def _pin_v(self, qd: FloatArray) -> FloatArray:
        """Return pinocchio's velocity vector for checked joint velocities ``qd``."""
        if self._natural_order:
            return qd
        v = self._zero.copy()
        v[self._idx_v] = qd
        return v

    def forward(self, q: ArrayLike) -> FloatArray:
        """
        Position of the tip link's origin.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].

        Returns
        -------
        ndarray, shape (3,)
            ``[x, y, z]`` in ``base_link`` [m].

        """
        return self.forward_pose(q)[0]

    def forward_pose(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """
        Pose of the tip link.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].

        Returns
        -------
        position : ndarray, shape (3,)
            Its origin in ``base_link`` [m].
        rotation : ndarray, shape (3, 3)
            Its axes in ``base_link`` (columns).

        """
        placement = self._tip_placement(q)
        return self._in_base(np.asarray(placement.translation), np.asarray(placement.rotation))

    def _tip_placement(self, q: ArrayLike) -> Any:
        """Run pinocchio's forward kinematics at ``q``; return the tip's world placement."""
        pin = self._pin
        pin.forwardKinematics(self._model, self._data, self._pin_q(_array(q, (self._n,), 'q')))
        return pin.updateFramePlacement(self._model, self._data, self._tip)

    def _in_base(self, position: FloatArray, rotation: FloatArray) -> tuple[FloatArray,
                                                                            FloatArray]:
        if self._base_is_world:
            return position.copy(), rotation.copy()
        return (self._base_rotation_t @ (position - self._base_translation),
                self._base_rotation_t @ rotation)

    def chain_points(self, q: ArrayLike) -> FloatArray:
        """
        Origins of the base link, of every movable joint of the chain and of the tip link.

        For drawing the arm.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].

        Returns
        -------
        ndarray, shape (n + 2, 3)
            In ``base_link`` [m], from the base to the tip.

        """
        tip = np.asarray(self._tip_placement(q).translation)
        # The reduced model holds the chain's joints alone, in its order from the base.
        joints = [np.asarray(self._data.oMi[j].translation)
                  for j in range(1, self._model.njoints)]
        world = np.vstack([self._base_translation] + joints + [tip])
        points: FloatArray = (world - self._base_translation) @ self._base_rotation_t.T
        return points

    def forward_jacobian(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """
        Position and position Jacobian of the tip at once (one pass of pinocchio).

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].

        Returns
        -------
        position : ndarray, shape (3,)
            Tip position in ``base_link`` [m].
        jacobian : ndarray, shape (3, n)
            d position / d q in ``base_link`` [m/rad] or [m/m].

        """
        position, _, jacobian = self._pose_jacobian(_array(q, (self._n,), 'q'))
        return position, jacobian[:3]

    def pose_jacobian(self, q: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """
        Pose and 6-row Jacobian of the tip at once.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].

        Returns
        -------
        position : ndarray, shape (3,)
            Tip position in ``base_link`` [m].
        rotation : ndarray, shape (3, 3)
            Tip axes in ``base_link``.
        jacobian : ndarray, shape (6, n)
            Rows 0-2: d position / d q [m/rad]; rows 3-5: the angular velocity per unit joint
            velocity [rad/rad], both in ``base_link``'s axes.

        """
        return self._pose_jacobian(_array(q, (self._n,), 'q'))

    def _pose_jacobian(self, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`pose_jacobian` of a checked ``q``."""
        full = self._pin.computeFrameJacobian(self._model, self._data, self._pin_q(q),
                                              self._tip, self._world)
        placement = self._data.oMf[self._tip]
        jacobian = full if self._natural_order else full[:, self._idx_v]
        position, rotation = self._in_base(np.asarray(placement.translation),
                                           np.asarray(placement.rotation))
        if not self._base_is_world:
            jacobian = np.vstack((self._base_rotation_t @ jacobian[:3],
                                  self._base_rotation_t @ jacobian[3:]))
        return position, rotation, jacobian

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """
        Jacobian of the tip position.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].

        Returns
        -------
        ndarray, shape (3, n)
            d position / d q in ``base_link``; column j is joint ``joint_names[j]``.

        """
        return self.forward_jacobian(q)[1]

    def jacobian_dot_qd(self, q: ArrayLike, qd: ArrayLike) -> FloatArray:
        """
        Compute the velocity-product acceleration ``Jdot(q, qd) qd`` of the tip's position.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].
        qd : array_like, shape (n,)
            Joint velocities [rad/s] or [m/s].

        Returns
        -------
        ndarray, shape (3,)
            The tip's acceleration in ``base_link`` when the joint accelerations are zero
            [m/s^2], so that ``a = J qdd + Jdot qd``.

        """
        return self.spatial_jacobian_dot_qd(q, qd)[:3]

    def spatial_jacobian_dot_qd(self, q: ArrayLike, qd: ArrayLike) -> FloatArray:
        """
        Compute ``Jdot(q, qd) qd`` of the 6-row Jacobian of :meth:`pose_jacobian`.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint positions [rad] or [m].
        qd : array_like, shape (n,)
            Joint velocities [rad/s] or [m/s].

        Returns
        -------
        ndarray, shape (6,)
            The tip origin's acceleration [m/s^2] over the angular acceleration [rad/s^2] of
            the tip when the joint accelerations are zero, in ``base_link``.

        """
        return self._spatial_jacobian_dot_qd(_array(q, (self._n,), 'q'),
                                             _array(qd, (self._n,), 'qd'))

    def _spatial_jacobian_dot_qd(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """:meth:`spatial_jacobian_dot_qd` of checked arguments."""
        pin = self._pin
        pin.forwardKinematics(self._model, self._data, self._pin_q(q), self._pin_v(qd),
                              self._zero)
        acceleration = pin.getFrameClassicalAcceleration(self._model, self._data, self._tip,
                                                         self._world)
        both = np.concatenate((np.asarray(acceleration.linear),
                               np.asarray(acceleration.angular)))
        if self._base_is_world:
            return both
        return np.concatenate((self._base_rotation_t @ both[:3],
                               self._base_rotation_t @ both[3:]))

    # -- dynamics --------------------------------------------------------------------------
    def inverse_dynamics(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> FloatArray:
        """
        Joint torques that produce ``qdd`` at ``(q, qd)`` under gravity (-z of the root link).

        Parameters
        ----------
        q, qd, qdd : array_like, shape (n,)
            Joint positions, velocities, accelerations [rad], [rad/s], [rad/s^2].

        Returns
        -------
        ndarray, shape (n,)
            Torques [N m] (forces [N] for prismatic joints), from the URDF's inertias (RNEA).

        """
        n = self._n
        tau = self._pin.rnea(self._model, self._data, self._pin_q(_array(q, (n,), 'q')).copy(),
                             self._pin_v(_array(qd, (n,), 'qd')).copy(),
                             self._pin_v(_array(qdd, (n,), 'qdd')).copy())
        tau = np.asarray(tau)
        return tau.copy() if self._natural_order else tau[self._idx_v].copy()

    def forward_dynamics(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike) -> FloatArray:
        """
        Joint accelerations that torques ``tau`` produce at ``(q, qd)`` under gravity (ABA).

        Parameters
        ----------
        q, qd : array_like, shape (n,)
            Joint positions [rad] and velocities [rad/s].
        tau : array_like, shape (n,)
            Joint torques [N m] (forces [N]).

        Returns
        -------
        ndarray, shape (n,)
            [rad/s^2] ([m/s^2]).

        """
        n = self._n
        qdd = self._pin.aba(self._model, self._data, self._pin_q(_array(q, (n,), 'q')).copy(),
                            self._pin_v(_array(qd, (n,), 'qd')).copy(),
                            self._pin_v(_array(tau, (n,), 'tau')).copy())
        accelerations: FloatArray = np.asarray(qdd)
        return accelerations.copy() if self._natural_order else accelerations[self._idx_v].copy()

    def _rnea(self, q: FloatArray, qd: FloatArray, qdd: FloatArray) -> FloatArray:
        """:meth:`inverse_dynamics` of checked arrays, without copies: a simulator's hot path."""
        if self._natural_order:
            torques: FloatArray = np.asarray(self._pin.rnea(self._model, self._data, q, qd, qdd))
            return torques
        torques = np.asarray(self._pin.rnea(self._model, self._data, self._pin_q(q),
                                            self._pin_v(qd), self._pin_v(qdd)))
        return torques[self._idx_v]

    def _aba(self, q: FloatArray, qd: FloatArray, tau: FloatArray) -> FloatArray:
        """:meth:`forward_dynamics` of checked arrays, without copies: a simulator's hot path."""
        if self._natural_order:
            accelerations: FloatArray = np.asarray(self._pin.aba(self._model, self._data, q, qd,
                                                                 tau))
            return accelerations
        accelerations = np.asarray(self._pin.aba(self._model, self._data, self._pin_q(q),
                                                 self._pin_v(qd), self._pin_v(tau)))
        return accelerations[self._idx_v]

    # -- inverse kinematics ----------------------------------------------------------------
    def inverse(self, position: ArrayLike, q_seed: ArrayLike, tolerance_m: float = 1e-6,
                restarts: bool = True, max_iterations: int = 100,
                rotation: ArrayLike | None = None, tolerance_rad: float = 1e-6,
                orientation_length_m: float = 0.1) -> FloatArray:
        """
        Joint positions within the limits that put the tip at ``position`` (and ``rotation``).

        Damped least squares (Levenberg-Marquardt), warm-started at ``q_seed`` and kept inside
        the position limits, so that a seed near the previous solution stays on its branch.
        Only when that fails and ``restarts`` is set, it starts again from seeds spread over
        the joint ranges and keeps the solution nearest ``q_seed``.

        Parameters
        ----------
        position : array_like, shape (3,)
            Target ``[x, y, z]`` in ``base_link`` [m].
        q_seed : array_like, shape (n,)
            Start of the iteration [rad] (clipped into the limits).
        tolerance_m : float
            Largest accepted distance between tip and target [m].
        restarts : bool
            Try other seeds when the warm start does not reach the target.
        max_iterations : int
            Iterations per seed.
        rotation : array_like, shape (3, 3), optional
            Target axes of the tip in ``base_link``; None: the position alone.
        tolerance_rad : float
            Largest accepted angle between the tip's axes and ``rotation`` [rad].
        orientation_length_m : float
            How many metres of position error a radian of orientation error weighs as in the
            least squares [m/rad].

        Returns
        -------
        ndarray, shape (n,)
            Joint positions [rad] or [m].

        Raises
        ------
        UnreachableError
            Naming the pose, the distance of the nearest pose reached, and the joints that
            ended at a limit.

        """
        target = _array(position, (3,), 'position')
        seed = _array(q_seed, (self._n,), 'q_seed')
        goal_rotation = None if rotation is None else _array(rotation, (3, 3), 'rotation')
        for name, value in (('tolerance_m', tolerance_m), ('tolerance_rad', tolerance_rad),
                            ('orientation_length_m', orientation_length_m)):
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f'{name}: expected a value > 0, got {value}')
        return self._inverse(target, seed, tolerance_m, restarts, max_iterations,
                             goal_rotation, tolerance_rad, orientation_length_m)[0]

    def _inverse(self, target: FloatArray, seed: FloatArray, tolerance_m: float,
                 restarts: bool, max_iterations: int = 100,
                 rotation: FloatArray | None = None, tolerance_rad: float = 1e-6,
                 length: float = 0.1) -> tuple[FloatArray, FloatArray]:
        """:meth:`inverse` of checked arguments; return the solution and its task Jacobian."""
        seed = np.minimum(np.maximum(seed, self.limits.lower), self.limits.upper)
        q, jac, errors = self._solve(target, rotation, seed, tolerance_m, tolerance_rad,
                                     length, max_iterations)
        if errors[0] <= tolerance_m and errors[1] <= tolerance_rad:
            return q, jac
        if not restarts:
            raise UnreachableError(self._unreachable_message(target, rotation, q, errors))
        best_q, best_errors = q, errors
        solutions = []
        for start in self._restart_seeds(seed):
            q, jac, errors = self._solve(target, rotation, start, tolerance_m, tolerance_rad,
                                         length, max_iterations)
            if errors[0] <= tolerance_m and errors[1] <= tolerance_rad:
                solutions.append((q, jac))
            elif errors[0] + length * errors[1] < best_errors[0] + length * best_errors[1]:
                best_q, best_errors = q, errors
        if not solutions:
            raise UnreachableError(self._unreachable_message(target, rotation, best_q,
                                                             best_errors))
        return min(solutions, key=lambda s: float(np.sum((s[0] - seed) ** 2)))

    def _task_residual(self, q: FloatArray, target: FloatArray, rotation: FloatArray | None,
                       length: float) -> tuple[FloatArray, FloatArray, float, float]:
        """Return the weighted residual, its Jacobian, and the position and angle errors."""
        position, axes, jacobian = self._pose_jacobian(q)
        residual = target - position
        distance = math.sqrt(float(residual @ residual))
        if rotation is None:
            return residual, jacobian[:3], distance, 0.0
        turn = np.asarray(self._pin.log3(rotation @ axes.T))
        angle = math.sqrt(float(turn @ turn))
        return (np.concatenate((residual, length * turn)),
                np.vstack((jacobian[:3], length * jacobian[3:])), distance, angle)

    def _solve(self, target: FloatArray, rotation: FloatArray | None, q: FloatArray,
               tolerance_m: float, tolerance_rad: float, length: float,
               max_iterations: int) -> tuple[FloatArray, FloatArray, tuple[float, float]]:
        """Levenberg-Marquardt from ``q``; return the end point, its Jacobian and errors."""
        lower, upper = self.limits.lower, self.limits.upper
        # Converge well below the tolerance: Newton's last step costs one Jacobian and makes
        # the joint velocities of a plan consistent with its positions to rounding.
        goal = (1e-3 * min(tolerance_m, length * tolerance_rad)) ** 2
        identity = self._identity
        residual, jac, distance, angle = self._task_residual(q, target, rotation, length)
        error2 = float(residual @ residual)
        damping = 1e-9
        for _ in range(max_iterations):
            if error2 <= goal:
                break
            # LAPACK's Cholesky solve directly: numpy's solve costs six times as much on these
            # n x n systems.
            _, step, info = lapack.dposv(jac.T @ jac + damping * identity, jac.T @ residual)
            if info != 0:
                break               # not positive definite: values not finite
            candidate = np.minimum(np.maximum(q + step, lower), upper)
            if float(np.abs(candidate - q).max()) < 1e-15:
                break               # at a limit or a stationary point: nothing to gain
            found = self._task_residual(candidate, target, rotation, length)
            candidate_error2 = float(found[0] @ found[0])
            if candidate_error2 < error2:
                q = candidate
                residual, jac, distance, angle = found
                error2 = candidate_error2
                damping = max(damping * 0.1, 1e-12)
            else:
                damping *= 10.0
                if damping > 1e6:
                    break           # no descent left: the nearest pose the seed leads to
        return q.copy(), jac, (distance, angle)

    def _restart_seeds(self, seed: FloatArray) -> list[FloatArray]:
        """Return seeds spread over the joint ranges (a grid, or seeded random for n > 4)."""
        # A continuous joint has no range: its seeds spread over one turn about the seed.
        lower = np.where(self.limits.bounded, self.limits.lower, seed - math.pi)
        upper = np.where(self.limits.bounded, self.limits.upper, seed + math.pi)
        if self._n <= 4:
            fractions = (1.0 / 6.0, 0.5, 5.0 / 6.0)
            return [lower + np.array(f) * (upper - lower)
                    for f in itertools.product(fractions, repeat=self._n)]
        rng = np.random.default_rng(0)
        return [lower + rng.uniform(size=self._n) * (upper - lower) for _ in range(81)]

    def _unreachable_message(self, target: FloatArray, rotation: FloatArray | None,
                             q: FloatArray, errors: tuple[float, float]) -> str:
        nearest = self.forward(q)
        at_limit = [f'{name!r} at its {side} limit {limit:.4g}'
                    for name, value, low, high in zip(self.joint_names, q, self.limits.lower,
                                                      self.limits.upper)
                    for side, limit in (('lower', low), ('upper', high))
                    if math.isfinite(limit) and abs(value - limit) <= 1e-9 * max(1.0,
                                                                                 abs(limit))]
        note = f'; joints {", ".join(at_limit)}' if at_limit else ''
        what = 'point' if rotation is None else 'pose at point'
        turn = '' if rotation is None else f' and {math.degrees(errors[1]):.3g} deg'
        return (f'{what} {np.round(target, 6).tolist()} [m] is {errors[0]:.4g} m{turn} out of '
                f'reach of the chain {self.base_link} -> {self.tip_link} (nearest point reached '
                f'{np.round(nearest, 6).tolist()} m{note})')


def _check_joint_names(names: tuple[str, ...], chain_names: tuple[str, ...], all_names: set[str],
                       base_link: str, tip_link: str, source: str) -> None:
    """Check that ``names`` lists each movable joint of the chain once, and nothing else."""
    chain = f'{base_link} -> {tip_link} (joints {", ".join(chain_names)})'
    seen = set()
    for name in names:
        if name in seen:
            raise ChainError(f'{source}: joint_names: {name!r} given twice')
        seen.add(name)
        if name not in all_names:
            raise ChainError(f'{source}: joint_names: {name!r} is not a joint of the URDF')
        if name not in chain_names:
            raise ChainError(f'{source}: joint_names: {name!r} is not a movable joint of the '
                             f'chain {chain}')
    missing = [name for name in chain_names if name not in seen]
    if missing:
        raise ChainError(f'{source}: joint_names: {", ".join(map(repr, missing))} missing '
                         f'from the chain {chain}')


def _limits(pin: Any, model: Any, names: tuple[str, ...], continuous: set[str],
            acceleration_limits: ArrayLike | None, source: str) -> JointLimits:
    """Read the joints' limits from the pinocchio model, checking them joint by joint."""
    values: dict[str, list[float]] = {'lower': [], 'upper': [], 'velocity': [], 'effort': []}
    for name in names:
        joint = model.joints[model.getJointId(name)]
        if joint.nq != 1 or joint.nv != 1:
            raise ChainError(f'{source}: joint {name!r} has {joint.nq} coordinates, expected 1')
        i, k = joint.idx_q, joint.idx_v
        lower, upper = float(model.lowerPositionLimit[i]), float(model.upperPositionLimit[i])
        if name in continuous:
            lower, upper = -math.inf, math.inf
        velocity, effort = float(model.velocityLimit[k]), float(model.effortLimit[k])
        if name not in continuous and not (math.isfinite(lower) and math.isfinite(upper)
                                           and lower < upper):
            raise ChainError(f'{source}: joint {name!r}: position limits {lower} .. {upper}: '
                             f'expected finite lower < upper in its <limit>')
        for what, value in (('velocity', velocity), ('effort', effort)):
            if not (math.isfinite(value) and value > 0.0):
                raise ChainError(f'{source}: joint {name!r}: {what} limit {value}: expected '
                                 f'> 0 in its <limit>')
        for key, value in zip(values, (lower, upper, velocity, effort)):
            values[key].append(value)
    acceleration = None
    if acceleration_limits is not None:
        acceleration = _array(acceleration_limits, (len(names),), 'acceleration_limits')
    return JointLimits(np.array(values['lower']), np.array(values['upper']),
                       np.array(values['velocity']), np.array(values['effort']), acceleration)
