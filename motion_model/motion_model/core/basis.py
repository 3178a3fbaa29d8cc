"""The harmonic basis of the paper (eq. 2-4): evaluation, DST-I encoding, and resampling.

A variable y on normalised time tau in [0, 1] is represented by its coefficients
``P = [y(0), y(1) - y(0), b_1, ..., b_N]`` in the basis
``Phi(tau) = [1, tau, sin(pi tau), sin(2 pi tau), ..., sin(N pi tau)]``: the first two make the
straight line between the end points, the sines expand the residual
``D(tau) = y(tau) - (y(0) + tau (y(1) - y(0)))``, which is zero at both ends, so its odd,
2-periodic extension has a pure sine series.  On a uniform grid of M points the interior samples
of the discrete sines are orthogonal, so the least-squares fit of the first N sines is a
truncated type-I DST (exact for a pure sine series of up to N, in fact up to M - 2, terms).
"""

import functools
import math
from typing import NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import fft as _fft

from .errors import DemonstrationError, DurationError, InputError

__all__ = [
    'DEFAULT_SAMPLES',
    'DIRECT_DST_MAX_HARMONICS',
    'Resampled',
    'ResampledSet',
    'basis',
    'basis_derivative',
    'basis_second_derivative',
    'basis_all',
    'basis_higher_derivative',
    'derivative_gram',
    'evaluate',
    'evaluate_checked',
    'evaluate_stacked',
    'tau_grid',
    'encode',
    'encode_checked',
    'encode_series',
    'decode',
    'resample',
    'resample_all',
    'harmonics_for_tolerance',
]

FloatArray = NDArray[np.float64]

#: Default number M of points of the uniform tau grid a demonstration is resampled onto.
DEFAULT_SAMPLES = 200
#: Up to this N, :func:`encode` evaluates the truncated DST-I as a matrix product (faster than
#: the FFT for few harmonics); above it, with ``scipy.fft.dst``.  Both give the same sums.
DIRECT_DST_MAX_HARMONICS = 64
#: Matrix products of the core run in row blocks of at most this many multiply-adds.  A BLAS
#: runs a larger product on several threads (OpenBLAS above 4 x 65536), and on a busy machine
#: waking them costs milliseconds, far more than the product: a fit's DST product took a
#: median of 5 ms that way instead of 80 us in blocks.
BLOCK_MULTIPLY_ADDS = 1 << 18


def _matmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Return ``a @ b`` for 2-D arrays, in row blocks of :data:`BLOCK_MULTIPLY_ADDS`."""
    rows = max(1, BLOCK_MULTIPLY_ADDS // max(1, a.shape[1] * b.shape[1]))
    if a.shape[0] <= rows:
        return a @ b
    out = np.empty((a.shape[0], b.shape[1]))
    for first in range(0, a.shape[0], rows):
        np.matmul(a[first:first + rows], b, out=out[first:first + rows])
    return out


def _check_harmonics(n_harmonics: int) -> int:
    if isinstance(n_harmonics, bool) or not isinstance(n_harmonics, (int, np.integer)):
        raise InputError(f'n_harmonics must be an integer >= 0, got {n_harmonics!r}')
    if n_harmonics < 0:
        raise InputError(f'n_harmonics must be >= 0, got {n_harmonics}')
    return int(n_harmonics)


def _as_tau(tau: ArrayLike) -> FloatArray:
    values = np.atleast_1d(np.asarray(tau, dtype=float))
    if values.ndim != 1:
        raise InputError(f'tau must be a scalar or a 1-D array, got shape {values.shape}')
    return values


def basis_all(tau: ArrayLike, n_harmonics: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Evaluate the basis and its first two tau-derivatives together (they share the sines).

    Parameters
    ----------
    tau : array_like, shape (k,) or scalar
        Normalised time [-].
    n_harmonics : int
        Number N of sine terms.

    Returns
    -------
    phi, dphi, ddphi : ndarray, shape (k, N + 2)
        ``Phi(tau)``, ``dPhi/dtau`` and ``d2Phi/dtau2``, one row per tau.
    """
    n = _check_harmonics(n_harmonics)
    t = _as_tau(tau)
    omega = np.pi * np.arange(1, n + 1, dtype=float)
    angle = np.outer(t, omega)
    sines = np.sin(angle)
    k = t.shape[0]
    phi = np.empty((k, n + 2))
    phi[:, 0] = 1.0
    phi[:, 1] = t
    phi[:, 2:] = sines
    dphi = np.zeros((k, n + 2))
    dphi[:, 1] = 1.0
    dphi[:, 2:] = np.cos(angle) * omega
    ddphi = np.zeros((k, n + 2))
    ddphi[:, 2:] = -sines * omega ** 2
    return phi, dphi, ddphi


def basis(tau: ArrayLike, n_harmonics: int) -> FloatArray:
    """Evaluate ``Phi(tau) = [1, tau, sin(pi tau), ..., sin(N pi tau)]`` (eq. 2).

    Parameters
    ----------
    tau : array_like, shape (k,) or scalar
        Normalised time [-].
    n_harmonics : int
        Number N of sine terms.

    Returns
    -------
    ndarray, shape (k, N + 2)
        One row ``Phi(tau_j)^T`` per tau.
    """
    n = _check_harmonics(n_harmonics)
    t = _as_tau(tau)
    phi = np.empty((t.shape[0], n + 2))
    phi[:, 0] = 1.0
    phi[:, 1] = t
    phi[:, 2:] = np.sin(np.outer(t, np.pi * np.arange(1, n + 1, dtype=float)))
    return phi


def basis_derivative(tau: ArrayLike, n_harmonics: int) -> FloatArray:
    """Evaluate ``dPhi/dtau = [0, 1, pi cos(pi tau), ..., N pi cos(N pi tau)]``.

    Parameters
    ----------
    tau : array_like, shape (k,) or scalar
        Normalised time [-].
    n_harmonics : int
        Number N of sine terms.

    Returns
    -------
    ndarray, shape (k, N + 2)
        One row per tau [1/tau].
    """
    return basis_all(tau, n_harmonics)[1]


def basis_second_derivative(tau: ArrayLike, n_harmonics: int) -> FloatArray:
    """Evaluate ``d2Phi/dtau2 = [0, 0, -(pi)^2 sin(pi tau), ..., -(N pi)^2 sin(N pi tau)]``.

    Parameters
    ----------
    tau : array_like, shape (k,) or scalar
        Normalised time [-].
    n_harmonics : int
        Number N of sine terms.

    Returns
    -------
    ndarray, shape (k, N + 2)
        One row per tau [1/tau^2].
    """
    return basis_all(tau, n_harmonics)[2]


def basis_higher_derivative(tau: ArrayLike, n_harmonics: int, order: int) -> FloatArray:
    """Evaluate the ``order``-th tau-derivative of ``Phi`` (any order >= 0).

    ``d^r/dtau^r sin(k pi tau) = (k pi)^r sin(k pi tau + r pi / 2)``; the line ``[1, tau]``
    has derivatives ``[0, 1]`` (r = 1) and ``[0, 0]`` (r >= 2).  Used for the jerk and snap
    that locate the velocity and acceleration peaks (:mod:`motion_model.core.limits`).

    Parameters
    ----------
    tau : array_like, shape (k,) or scalar
        Normalised time [-].
    n_harmonics : int
        Number N of sine terms.
    order : int
        Derivative order r >= 0.

    Returns
    -------
    ndarray, shape (k, N + 2)
        One row per tau [1/tau^r].
    """
    n = _check_harmonics(n_harmonics)
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise InputError(f'derivative order must be an integer >= 0, got {order!r}')
    r = int(order)
    t = _as_tau(tau)
    omega = np.pi * np.arange(1, n + 1, dtype=float)
    out = np.zeros((t.shape[0], n + 2))
    if r == 0:
        out[:, 0] = 1.0
        out[:, 1] = t
    elif r == 1:
        out[:, 1] = 1.0
    angle = np.outer(t, omega)
    # sin(x + r pi / 2) cycles through sin, cos, -sin, -cos: exact, no rounding of r pi / 2.
    wave = (np.sin, np.cos)[r % 2](angle)
    sign = -1.0 if r % 4 in (2, 3) else 1.0
    out[:, 2:] = sign * wave * omega ** r
    return out


def _sinc_minus_one(x: FloatArray) -> FloatArray:
    """``sin(x) / x - 1``, accurate for small x too (series below 0.1), 0 at x = 0."""
    out = np.empty_like(x)
    small = np.abs(x) < 0.1
    xs = x[small] ** 2
    out[small] = xs * (-1.0 / 6.0 + xs * (1.0 / 120.0 + xs * (-1.0 / 5040.0 + xs / 362880.0)))
    big = x[~small]
    out[~small] = np.sin(big) / big - 1.0
    return out


def derivative_gram(tau1: float, n_harmonics: int, order: int = 2) -> FloatArray:
    """Gram matrix ``G = integral from tau_1 to 1 of Phi^(r)(tau) Phi^(r)(tau)^T dtau``, exact.

    ``dP^T G dP`` is the energy ``integral |dY^(r)|^2 dtau`` of the curve ``dY = Phi^T dP``
    over the rest of a phase (r = 2: acceleration, r = 3: jerk), in tau units.  With
    ``w_k = k pi``, ``h = 1 - tau_1`` and, for ``g = m pi``,
    ``C(g) = integral cos(g tau) dtau = (-1)^m h sin(g h) / (g h)`` (``C(0) = h``), the sine
    block is ``w_k^r w_l^r (C(w_k - w_l) - (-1)^r C(w_k + w_l)) / 2``.  ``k - l`` and ``k + l``
    have the same parity, so for even r the two 1s of ``sin(x) / x = 1 + (sin(x) / x - 1)``
    cancel exactly and the rest is computed without the cancellation that would cost a
    relative 1e-16 / h^2 on a short interval.  For r = 1 the line's slope adds
    ``G[1, 1] = h`` and ``G[1, 1 + k] = (-1)^k sin(w_k h)``.

    Parameters
    ----------
    tau1 : float
        Lower end of the interval, 0 <= tau_1 <= 1.
    n_harmonics : int
        Number N of sine terms.
    order : int
        Derivative order r, 1 <= r (2: acceleration, the default; 3: jerk).

    Returns
    -------
    ndarray, shape (N + 2, N + 2)
        Symmetric, positive semi-definite [1/tau^(2 r - 1)].
    """
    n = _check_harmonics(n_harmonics)
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise InputError(f'derivative order must be an integer >= 1, got {order!r}')
    a = float(tau1)
    if not (0.0 <= a <= 1.0):
        raise InputError(f'tau_1 must be in [0, 1], got {tau1!r}')
    r = int(order)
    k = np.arange(1, n + 1)
    omega = np.pi * k.astype(float)
    h = 1.0 - a
    diff = np.subtract.outer(k, k)
    total = np.add.outer(k, k)
    parity = np.where(total % 2 == 0, 1.0, -1.0)
    f_diff = _sinc_minus_one(np.pi * diff * h)
    f_total = _sinc_minus_one(np.pi * total * h)
    if r % 2 == 0:
        bracket = parity * h * (f_diff - f_total)
    else:
        bracket = parity * h * (2.0 + f_diff + f_total)
    scale = omega ** r
    gram = np.zeros((n + 2, n + 2))
    gram[2:, 2:] = 0.5 * np.outer(scale, scale) * bracket
    if r == 1:
        gram[1, 1] = h
        gram[1, 2:] = gram[2:, 1] = np.where(k % 2 == 0, 1.0, -1.0) * np.sin(omega * h)
    return gram


def _as_coefficients(coefficients: ArrayLike) -> FloatArray:
    p = np.asarray(coefficients, dtype=float)
    if p.ndim == 1:
        p = p[:, None]
    if p.ndim != 2 or p.shape[0] < 2:
        raise InputError(
            f'coefficients must have shape (N + 2, d) with N >= 0, got {np.shape(coefficients)}')
    return p


@functools.lru_cache(maxsize=64)
def _derivative_scales(n_harmonics: int) -> FloatArray:
    """Return the (N + 2, 3) factors of P in the three column blocks of the evaluation product.

    Column 0 (positions) is 1; column 1 (velocities, before dividing by T) is
    ``[0, 1, pi, 2 pi, ..., N pi]``; column 2 (accelerations, before dividing by -T^2) is
    ``[0, 0, pi^2, (2 pi)^2, ..., (N pi)^2]``.  Read-only.
    """
    omega = np.pi * np.arange(1, n_harmonics + 1, dtype=float)
    scales = np.zeros((n_harmonics + 2, 3))
    scales[:, 0] = 1.0
    scales[1, 1] = 1.0
    scales[2:, 1] = omega
    scales[2:, 2] = omega ** 2
    scales.setflags(write=False)
    return scales


def _fill_powers(powers: NDArray[np.complex128], tau: FloatArray) -> None:
    """Fill ``powers[k - 1] = exp(i k pi tau)``, k = 1 .. N, in place (shape (N, len(tau))).

    The powers ``z^k`` of ``z = exp(i pi tau)`` by doubling: ``z^(k + b) = z^k z^b`` fills the
    powers b + 1 .. 2 b from 1 .. b in one complex product, so there are about log2(N)
    products and each value is at most 2 log2(N) roundings away from the exact one (below
    2e-14 at N = 20; ``np.sin`` of the large argument ``N pi tau`` loses as much to the
    rounding of the argument), instead of N len(tau) sines and cosines, which would dominate
    generation.  At tau = 0 the values are exactly 1.
    """
    n_harmonics = powers.shape[0]
    if n_harmonics == 0:
        return
    angle = np.pi * tau
    np.cos(angle, out=powers[0].real)
    np.sin(angle, out=powers[0].imag)
    done = 1
    while done < n_harmonics:
        upto = min(2 * done, n_harmonics)
        np.multiply(powers[:upto - done], powers[done - 1], out=powers[done:upto])
        done = upto


def evaluate(coefficients: ArrayLike, tau: ArrayLike,
             duration: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Positions, velocities and accelerations of coefficients P at normalised times (eq. 8).

    ``y = Phi(tau)^T P``, ``v = Phi'(tau)^T P / T``, ``a = Phi''(tau)^T P / T^2``, analytic; the
    sines and cosines are evaluated as powers of ``exp(i pi tau)``, accurate to a few 1e-15
    (see :func:`basis_all` for the directly evaluated basis).  At tau = 0 the positions are
    ``P[0]`` exactly.

    Parameters
    ----------
    coefficients : array_like, shape (N + 2, d) or (N + 2,)
        Coefficients P, one column per variable [variable units].
    tau : array_like, shape (k,) or scalar
        Normalised time t / T [-].
    duration : float
        Duration T of the phase [s], > 0.

    Returns
    -------
    positions, velocities, accelerations : ndarray, shape (k, d)
        In [u], [u/s] and [u/s^2] where u is the unit of the variable.

    Raises
    ------
    DurationError
        If the duration is not a finite positive number.
    """
    p = _as_coefficients(coefficients)
    t_s = float(duration)
    if not math.isfinite(t_s) or t_s <= 0.0:
        raise DurationError(f'duration must be a finite number > 0 s, got {duration!r}')
    return evaluate_checked(p, _as_tau(tau), t_s)


#: Trajectories of up to this many samples have their design matrix cached (see
#: :func:`_design`); a longer one is rare and would hold megabytes per entry.
DESIGN_CACHE_MAX_SAMPLES = 4096


def _build_design(tau: FloatArray, n_harmonics: int) -> FloatArray:
    """Return the interleaved design matrix of :func:`evaluate_checked`, shape (N + 2, 2 k).

    Column 2 j of the product's left factor (row 2 j of ``X = result.T``) is
    ``[1, 1, cos(pi tau_j), ..., cos(N pi tau_j)]``, column 2 j + 1 is
    ``[1, tau_j, sin(pi tau_j), ..., sin(N pi tau_j)]``: the even rows of ``X`` differentiate
    ``[1, tau, sin]`` once (up to the factors k pi), the odd rows are ``Phi(tau_j)``.  Stored
    this way round so that rows 2.. are the complex powers ``exp(i k pi tau)`` in place: the
    cheapest matrix to build, for a grid seen once (a new duration at fixed times).
    """
    k = tau.shape[0]
    xt = np.empty((n_harmonics + 2, 2 * k))
    xt[0] = 1.0
    pairs = xt[1].reshape(k, 2)
    pairs[:, 0] = 1.0
    pairs[:, 1] = tau
    _fill_powers(xt[2:].view(complex), tau)
    return xt


@functools.lru_cache(maxsize=8)
def _cached_design(tau_bytes: bytes, n_harmonics: int) -> FloatArray:
    design = _build_design(np.frombuffer(tau_bytes, dtype=float), n_harmonics)
    design.setflags(write=False)
    return design


def _design(tau: FloatArray, n_harmonics: int) -> FloatArray:
    """:func:`_build_design`, cached for the last few tau grids of up to 4096 samples.

    A server asked again and again for the same duration at the same rate (the model's own
    duration, say) evaluates the same tau grid each time; the cache key is the grid's bytes,
    so a different grid never gets a stale matrix.
    """
    if tau.shape[0] > DESIGN_CACHE_MAX_SAMPLES:
        return _build_design(tau, n_harmonics)
    return _cached_design(tau.tobytes(), n_harmonics)


@functools.lru_cache(maxsize=8)
def _uniform_design(n_samples: int, n_harmonics: int) -> FloatArray:
    """Return the stacked design of the uniform grid ``tau_grid(n_samples)``, (3, k, N + 2).

    ``[0]`` is ``Phi(tau)`` (row j: ``[1, tau_j, sin(pi tau_j), ..., sin(N pi tau_j)]``),
    ``[1]`` ``dPhi/dtau`` (``[0, 1, pi cos(pi tau_j), ..., N pi cos(N pi tau_j)]``) and ``[2]``
    ``-d2Phi/dtau2`` (``[0, 0, pi^2 sin(pi tau_j), ...]``): one batched product with P scaled
    by 1, 1 / T and -1 / T^2 gives positions, velocities and accelerations as contiguous
    blocks, without the unused half of the interleaved product.  Built once per (k, N), keyed
    on the two integers (no hashing of the grid): a client asking for k samples of a new
    duration each time.  Read-only.
    """
    tau = tau_grid(n_samples)
    interleaved = _build_design(tau, n_harmonics)
    omega = np.pi * np.arange(1, n_harmonics + 1, dtype=float)
    design = np.zeros((3, n_samples, n_harmonics + 2))
    design[0, :, 0] = 1.0
    design[0, :, 1] = tau
    design[1, :, 1] = 1.0
    design[0, :, 2:] = interleaved[2:, 1::2].T
    design[1, :, 2:] = interleaved[2:, 0::2].T * omega
    design[2, :, 2:] = interleaved[2:, 1::2].T * omega ** 2
    design.setflags(write=False)
    return design


def evaluate_stacked(p: FloatArray, tau: FloatArray, t_s: float,
                     uniform: bool = False) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`evaluate` without the checks; ``uniform`` when ``tau`` is ``tau_grid(k)``.

    Parameters
    ----------
    p : ndarray, shape (N + 2, d)
        Coefficients P, float64.
    tau : ndarray, shape (k,)
        Normalised time [-], float64, 1-D.
    t_s : float
        Duration T [s], finite and > 0.
    uniform : bool
        The caller knows that ``tau`` is ``tau_grid(k)``: its basis is then cached by k alone
        (:func:`_uniform_design`), and the results are contiguous blocks of one array.

    Returns
    -------
    positions, velocities, accelerations : ndarray, shape (k, d)
        In [u], [u/s] and [u/s^2]; views of one fresh array.
    """
    k, n, d = tau.shape[0], p.shape[0] - 2, p.shape[1]
    if uniform and 3 * k * (n + 2) * d <= BLOCK_MULTIPLY_ADDS:
        scaled = p * np.array([1.0, 1.0 / t_s, -1.0 / (t_s * t_s)])[:, None, None]
        out = np.matmul(_uniform_design(k, n), scaled)
        return out[0], out[1], out[2]
    # Positions, velocities and accelerations come out of one matrix product X @ R (X from
    # _build_design): the three column blocks of R are P scaled row-wise by 1, by
    # [0, 1, k pi] / T and by [0, 0, (k pi)^2] / -T^2, and the odd rows of X give
    #     y = P0 + tau P1 + sum b_k sin(k pi tau),  a = -sum (k pi)^2 b_k sin(k pi tau) / T^2,
    # the even rows v = (P1 + sum k pi b_k cos(k pi tau)) / T.  Half of the product is not
    # used, which costs less than two more products on arrays this small.
    scales = _derivative_scales(n) * np.array([1.0, 1.0 / t_s, -1.0 / (t_s * t_s)])
    rhs = (scales[:, :, None] * p[:, None, :]).reshape(n + 2, 3 * d)
    out = _matmul(_design(tau, n).T, rhs)
    return out[1::2, :d], out[0::2, d:2 * d], out[1::2, 2 * d:]


def evaluate_checked(p: FloatArray, tau: FloatArray,
                     t_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`evaluate` without the checks, for callers that validated their inputs.

    Parameters
    ----------
    p : ndarray, shape (N + 2, d)
        Coefficients P, float64.
    tau : ndarray, shape (k,)
        Normalised time [-], float64, 1-D.
    t_s : float
        Duration T [s], finite and > 0.

    Returns
    -------
    positions, velocities, accelerations : ndarray, shape (k, d)
        Strided views of one fresh array, as :func:`evaluate`.
    """
    return evaluate_stacked(p, tau, t_s)


def tau_grid(n_samples: int = DEFAULT_SAMPLES) -> FloatArray:
    """Return the uniform normalised-time grid ``tau_j = j / (M - 1)``, j = 0 .. M - 1.

    Parameters
    ----------
    n_samples : int
        Number M of grid points, >= 3.

    Returns
    -------
    ndarray, shape (M,)
        From 0 to 1 inclusive [-].
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
            or n_samples < 3:
        raise InputError(f'n_samples must be an integer >= 3, got {n_samples!r}')
    return np.linspace(0.0, 1.0, int(n_samples))


def encode(samples: ArrayLike, n_harmonics: int) -> FloatArray:
    """Coefficients P of samples on the uniform tau grid (eq. 3-4), by a type-I DST.

    ``P[0] = y(0)``, ``P[1] = y(1) - y(0)``; ``P[2:]`` is the least-squares fit of the first N
    sines to the residual D on the grid, exact when D is a sine series of at most N (< M - 1)
    terms.

    Parameters
    ----------
    samples : array_like, shape (M,) or (M, d)
        Values on :func:`tau_grid` (M) [u].
    n_harmonics : int
        Number N of sine terms, 0 <= N <= M - 2.

    Returns
    -------
    ndarray, shape (N + 2, d)
        Coefficients P, one column per variable.

    Raises
    ------
    InputError
        If there are fewer than 3 samples, N is out of range or a value is not finite.
    """
    y = np.asarray(samples, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2:
        raise InputError(f'samples must have shape (M,) or (M, d), got {y.shape}')
    m = y.shape[0]
    n = _check_harmonics(n_harmonics)
    if m < 3:
        raise InputError(f'encode needs at least 3 grid samples, got {m}')
    if n > m - 2:
        raise InputError(
            f'n_harmonics = {n} needs at least {n + 2} grid samples (N + 2), got {m}')
    if not np.all(np.isfinite(y)):
        raise InputError('samples contain NaN or inf')
    return encode_checked(y, n)


def encode_checked(samples: FloatArray, n_harmonics: int) -> FloatArray:
    """:func:`encode` without the checks, for callers that validated their inputs.

    Parameters
    ----------
    samples : ndarray, shape (M, d)
        Finite values on :func:`tau_grid` (M >= 3) [u], float64.
    n_harmonics : int
        Number N of sine terms, 0 <= N <= M - 2.

    Returns
    -------
    ndarray, shape (N + 2, d)
        Coefficients P, as :func:`encode`.
    """
    return encode_series(samples.T, n_harmonics).T


def encode_series(series: FloatArray, n_harmonics: int) -> FloatArray:
    """:func:`encode_checked` of many series stored one per row (the transposed layout).

    For many demonstrations and variables (a fit), the rows of a C-ordered array keep every
    step on contiguous memory.

    Parameters
    ----------
    series : ndarray, shape (K, M)
        K finite series on :func:`tau_grid` (M >= 3) [u], float64.
    n_harmonics : int
        Number N of sine terms, 0 <= N <= M - 2.

    Returns
    -------
    ndarray, shape (K, N + 2)
        The coefficients P of each series, one row each (a new C-ordered array).
    """
    m = series.shape[1]
    n = n_harmonics
    start = series[:, 0]
    delta = series[:, -1] - start
    p = np.empty((series.shape[0], n + 2))
    p[:, 0] = start
    p[:, 1] = delta
    if n == 0:
        return p
    # DST-I of the L = M - 2 interior samples of the residual D = y - (start + tau delta):
    # X_k = 2 sum_j D_j sin(pi (k+1) j / (L+1)), and
    # sum_j sin(pi a j / (L+1)) sin(pi b j / (L+1)) = (L+1)/2 delta_ab, so b_k = X_{k-1} / (M-1).
    if n <= DIRECT_DST_MAX_HARMONICS:
        # The transform is linear: transform y and subtract the transforms of the line's two
        # terms (two vectors of N), instead of forming D, which costs more than the product.
        rows, of_one, of_tau = _truncated_dst1(m - 2, n)
        b = _matmul(series[:, 1:-1], rows.T)
        b -= start[:, None] * of_one
        b -= delta[:, None] * of_tau
        p[:, 2:] = b
    else:
        residual = series - (start[:, None] + delta[:, None] * np.linspace(0.0, 1.0, m))
        p[:, 2:] = _fft.dst(residual[:, 1:-1], type=1, axis=1)[:, :n] / (m - 1)
    return p


@functools.lru_cache(maxsize=32)
def _truncated_dst1(length: int,
                    n_harmonics: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return the first N rows of the DST-I matrix of size L, over L + 1, and two of its sums.

    Returns the rows R (N, L), ``R @ 1`` and ``R @ tau_interior`` (N,), read-only.  The FFT
    computes all L outputs in O(L log L), but for L + 1 prime (the default M = 200 gives 199)
    pocketfft falls back to a much slower algorithm; the product with these N rows is the same
    sums, and faster whenever N is small.
    """
    k = np.arange(1, n_harmonics + 1)
    j = np.arange(1, length + 1)
    # Reduce the integer phase k j modulo 2 (L + 1) first, so the sine's argument stays small.
    phase = np.outer(k, j) % (2 * (length + 1))
    rows = 2.0 * np.sin(np.pi * phase / (length + 1)) / (length + 1)
    of_one = rows.sum(axis=1)
    of_tau = rows @ np.linspace(0.0, 1.0, length + 2)[1:-1]
    for a in (rows, of_one, of_tau):
        a.setflags(write=False)
    return rows, of_one, of_tau


def decode(coefficients: ArrayLike, tau: ArrayLike) -> FloatArray:
    """Values ``Phi(tau)^T P`` of coefficients at normalised times (the inverse of encode).

    Parameters
    ----------
    coefficients : array_like, shape (N + 2, d) or (N + 2,)
        Coefficients P.
    tau : array_like, shape (k,) or scalar
        Normalised time [-].

    Returns
    -------
    ndarray, shape (k, d)
        Values [u].
    """
    p = _as_coefficients(coefficients)
    return basis(tau, p.shape[0] - 2) @ p


class Resampled(NamedTuple):
    """A demonstration on the uniform tau grid."""

    #: Normalised time grid, shape (M,) [-].
    tau: FloatArray
    #: Values on the grid, shape (M, d) [u].
    positions: FloatArray
    #: Duration T = t[-1] - t[0] [s].
    duration: float
    #: Time stamp of the first sample [s].
    start_time: float


def resample(times: ArrayLike, positions: ArrayLike, n_samples: int = DEFAULT_SAMPLES,
             name: str = 'demonstration', grid: FloatArray | None = None) -> Resampled:
    """Resample an irregularly time-stamped demonstration onto the uniform tau grid.

    Time is normalised as ``tau = (t - t[0]) / T`` with ``T = t[-1] - t[0]``, and the values are
    interpolated linearly, so the first and last grid values equal the first and last samples.

    Parameters
    ----------
    times : array_like, shape (m,)
        Strictly increasing time stamps [s], m >= 3.
    positions : array_like, shape (m,) or (m, d)
        Samples [u], finite.
    n_samples : int
        Number M of grid points (default 200).
    name : str
        What to call the demonstration in error messages.
    grid : ndarray, shape (M,), optional
        ``tau_grid(n_samples)``, when the caller already has it (resampling many
        demonstrations).

    Returns
    -------
    Resampled
        tau (M,), positions (M, d), duration [s] and start time [s].

    Raises
    ------
    DemonstrationError
        On NaN/inf, time stamps that do not increase, fewer than 3 samples or mismatched shapes.
    """
    t = np.asarray(times, dtype=float)
    y = np.asarray(positions, dtype=float)
    if t.ndim != 1:
        raise DemonstrationError(f'{name}: times must be 1-D, got shape {t.shape}')
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2:
        raise DemonstrationError(
            f'{name}: positions must have shape (m,) or (m, d), got {y.shape}')
    if y.shape[0] != t.shape[0]:
        raise DemonstrationError(
            f'{name}: {t.shape[0]} time stamps but {y.shape[0]} position samples')
    if t.shape[0] < 3:
        raise DemonstrationError(f'{name}: {t.shape[0]} samples, need at least 3')
    if not np.isfinite(t).all():
        raise DemonstrationError(
            f'{name}: time stamp {int(np.flatnonzero(~np.isfinite(t))[0])} is NaN or inf')
    if not np.isfinite(y).all():
        row, col = np.argwhere(~np.isfinite(y))[0]
        raise DemonstrationError(
            f'{name}: sample {int(row)} of variable {int(col)} is NaN or inf')
    steps = t[1:] - t[:-1]
    if (steps <= 0.0).any():
        k = int(np.flatnonzero(steps <= 0.0)[0])
        raise DemonstrationError(
            f'{name}: time stamps must increase strictly, but t[{k + 1}] = {t[k + 1]!r} '
            f'<= t[{k}] = {t[k]!r}')
    if grid is None:
        grid = tau_grid(n_samples)
    duration = float(t[-1] - t[0])
    tau = (t - t[0]) / duration
    tau[-1] = 1.0
    out = np.empty((grid.shape[0], y.shape[1]))
    for j in range(y.shape[1]):
        out[:, j] = np.interp(grid, tau, y[:, j])
    return Resampled(grid, out, duration, float(t[0]))


class ResampledSet(NamedTuple):
    """Several demonstrations on the same uniform tau grid (see :func:`resample_all`)."""

    #: Normalised time grid, shape (M,) [-].
    tau: FloatArray
    #: Values on the grid, shape (n, M, d) [u], ``positions[i]`` as :func:`resample` gives it
    #: for demonstration i.  Usually a view of a (d, n, M) array.
    positions: FloatArray
    #: Durations T_i = t_i[-1] - t_i[0], shape (n,) [s].
    durations: FloatArray
    #: Time stamps of the first samples, shape (n,) [s].
    start_times: FloatArray


def resample_all(demos: Sequence[tuple[ArrayLike, ArrayLike]],
                 n_samples: int = DEFAULT_SAMPLES, n_variables: int | None = None,
                 prefix: str = '') -> ResampledSet:
    """Resample many demonstrations onto one tau grid, as :func:`resample` does each.

    The same values as calling :func:`resample` on every demonstration (bit for bit: the
    arithmetic of ``np.interp``), and the same checks and error messages, in the same order;
    but every step runs once over all the samples instead of once per demonstration and
    variable.

    Parameters
    ----------
    demos : sequence of (times (m_i,), positions (m_i,) or (m_i, d))
        The demonstrations: strictly increasing time stamps [s], m_i >= 3, finite samples [u].
    n_samples : int
        Number M of grid points (default 200).
    n_variables : int, optional
        The number d of variables every demonstration must have (default: the first one's).
    prefix : str
        Put before ``demonstration <i>`` in error messages (e.g. ``"phase 'toss', "``).

    Returns
    -------
    ResampledSet
        tau (M,), positions (n, M, d), durations (n,) [s] and start times (n,) [s].

    Raises
    ------
    DemonstrationError
        On an empty sequence, an item that is not a pair, NaN/inf, time stamps that do not
        increase, fewer than 3 samples, mismatched shapes or a different number of variables.
    """
    grid = tau_grid(n_samples)
    if len(demos) == 0:
        raise DemonstrationError(f'{prefix}no demonstrations')
    times: list[FloatArray] = []
    values: list[FloatArray] = []
    expected = n_variables
    for demo in demos:
        if not isinstance(demo, (tuple, list)) or len(demo) != 2:
            return _resample_each(demos, grid, n_variables, prefix)
        t = np.asarray(demo[0], dtype=float)
        y = np.asarray(demo[1], dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        if t.ndim != 1 or y.ndim != 2 or y.shape[0] != t.shape[0] or t.shape[0] < 3 \
                or (expected is not None and y.shape[1] != expected):
            return _resample_each(demos, grid, n_variables, prefix)
        expected = y.shape[1]
        times.append(t)
        values.append(y)
    n, m, d = len(times), grid.shape[0], values[0].shape[1]
    lengths = np.array([t.shape[0] for t in times])
    ends = np.cumsum(lengths)
    last = ends - 1
    total = int(ends[-1])
    t_all = np.concatenate(times)
    increasing = t_all[1:] > t_all[:-1]
    increasing[last[:-1]] = True       # from one demonstration to the next
    if not (np.isfinite(t_all).all() and increasing.all()):
        # Find and name the first problem exactly as resample() does.
        return _resample_each(demos, grid, n_variables, prefix)
    firsts = ends - lengths
    start_times = t_all[firsts]
    durations = t_all[last] - start_times
    # tau = (t - t[0]) / T of every sample, as resample() computes it.
    tau = (t_all - np.repeat(start_times, lengths)) / np.repeat(durations, lengths)
    tau[last] = 1.0
    # np.interp's formula, exactly: at grid point g, with j the last sample at or before it,
    # y_j + slope_j (g - tau_j), slope_j = (y_j+1 - y_j) / (tau_j+1 - tau_j), and y_j itself
    # where g = tau_j.  Sample j is the j of the grid points in [tau_j, tau_j+1), so with
    # before_j the number of grid points below tau_j, j repeats before_j+1 - before_j times
    # (the last sample once: for g = 1).  before_j is ceil(tau_j (M - 1)) up to rounding,
    # which the two loops correct against the grid itself (usually without a single step).
    before = np.ceil(tau * (m - 1)).astype(np.intp)
    below = grid[before] < tau
    while below.any():
        before[below] += 1
        below = grid[before] < tau
    previous = np.concatenate(([-np.inf], grid))       # previous[k] is grid[k - 1]
    above = previous[before] >= tau
    while above.any():
        before[above] -= 1
        above = previous[before] >= tau
    repeats = np.empty_like(before)
    repeats[:-1] = before[1:]
    repeats[last] = m
    repeats -= before
    j = np.repeat(np.arange(total), repeats)
    offset = (grid - tau[j].reshape(n, m)).reshape(-1)
    on_sample = offset == 0.0
    steps = tau[1:] - tau[:-1]
    # One variable at a time, through the same few buffers of one value per sample or grid
    # point: arrays of all variables at once would be large enough for the allocator to map
    # fresh pages for them on every call, whose page faults cost more than the arithmetic.
    out = np.empty((d, n * m))
    samples, slopes = np.empty(total), np.empty(total)
    at_j, slope_at_j = np.empty(n * m), np.empty(n * m)
    slopes[last] = 0.0
    for v in range(d):
        np.concatenate([y[:, v] for y in values], out=samples)
        if not np.isfinite(samples).all():
            return _resample_each(demos, grid, n_variables, prefix)
        np.subtract(samples[1:], samples[:-1], out=slopes[:-1])
        with np.errstate(over='ignore'):
            np.divide(slopes[:-1], steps, out=slopes[:-1])
        slopes[last] = 0.0
        if not np.isfinite(slopes).all():
            # A slope overflowed (steps in tau of 1e-300): np.interp's fallback, one by one.
            return _resample_each(demos, grid, n_variables, prefix)
        np.take(samples, j, out=at_j)
        np.take(slopes, j, out=slope_at_j)
        row = out[v]
        np.multiply(slope_at_j, offset, out=row)
        row += at_j
        np.copyto(row, at_j, where=on_sample)
    return ResampledSet(grid, out.reshape(d, n, m).transpose(1, 2, 0), durations, start_times)


def _resample_each(demos: Sequence[tuple[ArrayLike, ArrayLike]], grid: FloatArray,
                   n_variables: int | None, prefix: str) -> ResampledSet:
    """:func:`resample_all` one demonstration at a time (where its fast checks found a fault)."""
    grids = []
    durations = []
    start_times = []
    d = n_variables
    for i, demo in enumerate(demos):
        name = f'{prefix}demonstration {i}'
        if not isinstance(demo, (tuple, list)) or len(demo) != 2:
            raise DemonstrationError(f'{name}: expected a pair (times, positions)')
        res = resample(demo[0], demo[1], grid.shape[0], name=name, grid=grid)
        if d is None:
            d = res.positions.shape[1]
        if res.positions.shape[1] != d:
            raise DemonstrationError(
                f'{name}: {res.positions.shape[1]} variables, expected {d}')
        grids.append(res.positions)
        durations.append(res.duration)
        start_times.append(res.start_time)
    return ResampledSet(grid, np.stack(grids), np.array(durations), np.array(start_times))


def harmonics_for_tolerance(grids: Sequence[ArrayLike], tolerance: float,
                            max_harmonics: int) -> int:
    """Return the smallest N whose reconstruction RMS error is within tolerance for every grid.

    The error of a demonstration and variable is the root mean square, over the M grid points,
    of the difference between the samples and ``decode(encode(samples, N), tau_grid(M))``; N is
    the smallest value for which the largest such error is <= tolerance, or ``max_harmonics``
    when none is.

    Parameters
    ----------
    grids : sequence of array_like, each shape (M, d)
        Demonstrations resampled on the same tau grid [u].
    tolerance : float
        Largest RMS reconstruction error allowed [u], > 0.
    max_harmonics : int
        Upper bound on N (at most M - 2).

    Returns
    -------
    int
        The number of harmonics N.
    """
    if not np.isfinite(tolerance) or tolerance <= 0.0:
        raise InputError(f'tolerance must be a finite number > 0, got {tolerance!r}')
    arrays = [np.asarray(g, dtype=float) for g in grids]
    stacked = np.concatenate([a.reshape(a.shape[0], -1) for a in arrays], axis=1)
    m: int = stacked.shape[0]
    n_max = min(_check_harmonics(max_harmonics), m - 2)
    full = encode(stacked, n_max)
    tau = np.linspace(0.0, 1.0, m)
    sines = basis(tau, n_max)
    approx = sines[:, :2] @ full[:2]
    for n in range(n_max + 1):
        if n > 0:
            approx = approx + np.outer(sines[:, n + 1], full[n + 1])
        rms = np.sqrt(np.mean((stacked - approx) ** 2, axis=0))
        if float(np.max(rms)) <= tolerance:
            return n
    return n_max
