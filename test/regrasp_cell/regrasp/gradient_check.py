"""Helper for tests: a CV objective's analytic gradient against central finite differences."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def assert_gradient_matches_finite_differences(
    objective: Callable[..., object], u: np.ndarray, atol: float, eps: float = 1e-6
) -> None:
    """`objective(u)` returns (value, gradient) and `objective(u, False)` the value only; the
    value must not depend on whether the gradient is asked for."""
    value, gradient = objective(u)
    np.testing.assert_allclose(value, objective(u, False), rtol=1e-12)
    fd = np.array([(objective(u + e * eps, False) - objective(u - e * eps, False)) / (2 * eps)
                   for e in np.eye(len(u))])
    np.testing.assert_allclose(gradient, fd, rtol=1e-5, atol=atol)
