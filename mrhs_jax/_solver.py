"""The default fixed-step integrator: classical fourth-order Runge-Kutta as a diffrax solver.

Measured on this project's vector field (docs/performance.md): diffrax's ``Tsit5`` costs
about five times more per period than this tableau at equal stability, because of its
dense-output coefficients; with a constant step the embedded error estimate is unused.
The last stage is f(y1) (first-same-as-last), so the third-order Hermite dense output,
which the stick-slip event location uses, costs nothing extra. The embedded estimate
(k4 replaced by f(y1)) is third order.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from diffrax import AbstractERK, ButcherTableau
from diffrax._local_interpolation import ThirdOrderHermitePolynomialInterpolation

_rk4_tableau = ButcherTableau(
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0]), np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6])),
    b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6, 0.0]),
    b_error=np.array([0.0, 0.0, 0.0, 1 / 6, -1 / 6]),
    c=np.array([0.5, 0.5, 1.0, 1.0]),
)


class RK4(AbstractERK):
    """Classical RK4 (4 function evaluations per step with FSAL), stable for |omega h| < 2.83."""

    tableau: ClassVar[ButcherTableau] = _rk4_tableau
    interpolation_cls: ClassVar = ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        del terms
        return 4
