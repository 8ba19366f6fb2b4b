"""expm2 against scipy's expm for every damping, including a pole far faster than t."""

import numpy as np
import pytest
import scipy.linalg

from autotuner.sopdt_state import expm2


@pytest.mark.parametrize(
    "a, b, t",
    [
        (20.0, 12.0, 0.01),  # overdamped (paper plant 1)
        (20.0, 12.0, 37.5),
        (4.0, 4.0, 0.7),  # critically damped, b^2 = 4a
        (25.0, 2.0, 3.3),  # underdamped
        (1e-6, 10.0, 0.5),  # a fast pole: a/b = 1e-7 s, r t ~ 5e6 overflows cosh
    ],
)
def test_expm2_equals_scipy_expm(a, b, t):
    out = np.empty((2, 2))
    expm2(a, b, t, out)
    ref = scipy.linalg.expm(t * np.array([[0.0, 1.0], [-1.0 / a, -b / a]]))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
