"""Rotations: one matrix at a time gives what the vectorised conversion gives, bit for bit."""

from motion_model.core.errors import InputError
from motion_model.core.rotations import matrix_to_quaternion, quaternion_to_matrix
import numpy as np
import pytest


def _rotations():
    """Return random rotation matrices with each of Shepperd's four cases, and half turns."""
    rng = np.random.default_rng(3)
    q = rng.normal(size=(4000, 4))
    q[:100, 3] = 0.0                       # half turns: w = 0, the trace at -1
    q[100:200, :3] = 1e-9                  # near the identity
    for axis in range(3):                  # each diagonal entry the largest
        q[200 + 100 * axis:300 + 100 * axis, axis] = 10.0
    return quaternion_to_matrix(q), q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_one_matrix_gives_the_vectorised_quaternion_exactly():
    matrices, _ = _rotations()
    batch = matrix_to_quaternion(matrices)
    one = np.array([matrix_to_quaternion(m) for m in matrices])
    assert one.shape == (len(matrices), 4)
    np.testing.assert_array_equal(one, batch)


def test_the_quaternion_comes_back_with_w_not_negative():
    matrices, q = _rotations()
    back = np.array([matrix_to_quaternion(m) for m in matrices])
    # The same rotation: q or -q, the sign chosen so that w >= 0.
    expected = q * np.where(q[:, 3:] < 0.0, -1.0, 1.0)
    assert np.all(back[:, 3] >= 0.0)
    np.testing.assert_allclose(np.abs(np.sum(back * expected, axis=1)), 1.0, atol=1e-12)


def test_a_matrix_of_the_wrong_shape_is_refused():
    with pytest.raises(InputError, match=r'expected shape \(\.\.\., 3, 3\), got \(3, 4\)'):
        matrix_to_quaternion(np.zeros((3, 4)))
