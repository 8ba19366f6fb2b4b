"""The exact zero-order-hold update of a small linear system."""

import numpy as np
import pytest
from scipy.linalg import expm

from autotuner.zoh import MAX_STATES, zoh_update


def _reference(a_mat, b_vec, t):
    n = a_mat.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n] = a_mat
    big[:n, n] = b_vec
    e = expm(big * t)
    return e[:n, :n], e[:n, n]


def _system(a, b, d, e):
    """The gain model's states (autotuner.oe_fit): y, y', the lead-lag's w, the further lag."""
    a_mat = np.array([[0.0, 1.0, 0.0, 0.0],
                      [-1.0 / a, -b / a, 0.0, 0.0],
                      [0.0, 1.0, -1.0 / d, 0.0],
                      [1.0 / e, 0.0, 2.0 / e, -1.0 / e]])
    return a_mat, np.array([0.0, 1.0 / a, 0.0, 0.0])


@pytest.mark.parametrize(("a", "b", "d", "e", "t", "rtol"), [
    (2.0, 3.0, 0.5, 0.7, 0.1, 1e-12),  # overdamped, moderate
    (4.0, 1.0, 0.5, 0.7, 2.5, 1e-12),  # underdamped, a long step
    # stiff: a vanishing second lag (b t / a = 7e8 takes 31 squarings, each of which can
    # double the rounding: 2^31 eps = 5e-7; measured 1.8e-7), a vanishing lead-lag lag (7e3:
    # 14 squarings). Either is far below what the record fit resolves (a share of 1e-12 of
    # the record's sum of squares against phases.NOISE_FREE_EXACT of 1e-9).
    (1e-9, 10.0, 5.0, 2.0, 0.07, 1e-6),
    (300.0, 40.0, 1e-5, 3.0, 0.07, 1e-10),
])
def test_zoh_update_is_the_exponential_of_the_augmented_system(a, b, d, e, t, rtol):
    a_mat, b_vec = _system(a, b, d, e)
    phi, gam = np.empty((MAX_STATES, MAX_STATES)), np.empty(MAX_STATES)
    zoh_update(a_mat, b_vec, 4, t, phi, gam)
    ref_phi, ref_gam = _reference(a_mat, b_vec, t)
    np.testing.assert_allclose(phi, ref_phi, rtol=rtol, atol=1e-14)
    np.testing.assert_allclose(gam, ref_gam, rtol=rtol, atol=1e-14)


def test_zoh_update_uses_only_the_first_n_states():
    a_mat, b_vec = _system(2.0, 3.0, 0.5, 0.7)
    a_mat[2:, :] = np.nan  # nothing beyond the first two states may be read
    b_vec[2:] = np.nan
    phi, gam = np.zeros((MAX_STATES, MAX_STATES)), np.zeros(MAX_STATES)
    zoh_update(a_mat, b_vec, 2, 0.3, phi, gam)
    ref_phi, ref_gam = _reference(a_mat[:2, :2], b_vec[:2], 0.3)
    np.testing.assert_allclose(phi[:2, :2], ref_phi, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gam[:2], ref_gam, rtol=1e-12, atol=1e-14)
