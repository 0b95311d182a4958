"""Classical fourth-order Runge-Kutta as a diffrax solver (``solver=RK4()``; the default is
:class:`mrhs_jax.ModalRK4`).

Two implementations of one method, tested equal (tests/test_solver.py):

- :class:`RK4`: the four stages written out, with the last evaluation
  f(y1) carried to the next step (first-same-as-last, so 4 evaluations per step).
- :class:`RK4Tableau`: the same method as a diffrax ``AbstractERK`` Butcher tableau.

Why two: diffrax's generic explicit Runge-Kutta loops over the stages and forms each
stage's increment as a dot product of the tableau row with the stored stages; under
``vmap`` that dot is a library call per stage that XLA does not fuse with the vector
field. Written out, the step is plain elementwise arithmetic (measured,
docs/performance.md). diffrax's ``Tsit5`` costs about five times more per period than
either at equal stability, because of its dense-output coefficients; with a constant
step an embedded error estimate would be unused, so none is returned.

Dense output (used by the stick-slip event location) is the third-order Hermite
polynomial through y0, y1, f(y0), f(y1): both slopes are stages already computed.
"""

from __future__ import annotations

import abc
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from diffrax import RESULTS, AbstractERK, AbstractSolver, ButcherTableau, ConstantStepSize, ODETerm
from diffrax._local_interpolation import ThirdOrderHermitePolynomialInterpolation

_tmap = jax.tree_util.tree_map

# Nominal highest modal frequency (Table III) per number of modes, for the default step.
_NOMINAL_OMEGA_MAX = {1: 63.3, 2: 396.7, 3: 1110.7, 4: 2176.6}


class AbstractPlantSolver(AbstractSolver):
    """A fixed-step diffrax solver of the simulator: what the closed loop asks of it.

    - :meth:`default_substeps`: its own steps per control period (abstract);
    - :meth:`for_plant`: the solver given the plant's modes (identity by default);
    - :meth:`with_step`: the solver given its nominal step, to precompute what depends
      on it (identity by default);
    - :meth:`fixed_step`: one step of that nominal length in a fixed-step loop (by
      default :meth:`step` from t0 to t0 + h).

    Any other diffrax solver is taken too, with :class:`RK4`'s step rule and the defaults
    above (:func:`mrhs_jax.default_substeps`).
    """

    @abc.abstractmethod
    def default_substeps(self, n_modes: int, Ts: float = 0.01, friction: str = "exact") -> int:
        raise NotImplementedError

    def for_plant(self, params, m) -> "AbstractPlantSolver":
        """This solver for the plant `params` with modes `m` (:class:`mrhs_jax.Modes`)."""
        del params, m
        return self

    def with_step(self, h) -> "AbstractPlantSolver":
        """This solver with its nominal step `h` (s)."""
        del h
        return self

    def fixed_step(self, terms, t0, h, y0, args, state):
        """``(y1, state)``: one step of length `h` (the nominal one) from `t0`."""
        y1, _, _, state, _ = self.step(terms, t0, t0 + h, y0, args, state, False)
        return y1, state


class RK4(AbstractPlantSolver):
    """Classical RK4, stages written out (4 evaluations per step with FSAL); stable for |omega h| < 2.83.

    No error estimate: use it with ``diffrax.ConstantStepSize`` (as the simulator does).
    """

    term_structure: ClassVar = ODETerm
    interpolation_cls: ClassVar = ThirdOrderHermitePolynomialInterpolation.from_k

    def default_substeps(self, n_modes: int, Ts: float = 0.01, friction: str = "exact") -> int:
        """Steps per control period: omega_max h <= 1 for the nominal rod, at least 16.

        RK4 is stable to omega h = 2.83; 1 keeps the phase error of the highest mode
        moderate (22 steps per 10 ms for n = 4). The floor of 16 is for the motors with
        smooth friction (its slope at rest is steep): with n = 1 mode, 8 steps per period
        are visibly off in the tip height and Gamma_c within 2 s of the paper-like run, 16
        are converged (tests/test_simulate.py checks it).
        """
        del friction
        w = _NOMINAL_OMEGA_MAX.get(n_modes, 63.3 * (((n_modes - 0.5) / 0.5968) ** 2))
        return max(16, int(math.ceil(Ts * w / 1.0)))

    def order(self, terms):
        del terms
        return 4

    def init(self, terms, t0, t1, y0, args):
        del t1
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        def f(t, y):
            return terms.vf(t, y, args)

        if made_jump is False:  # resolved at trace time by diffrax for jump-free solves
            k1 = solver_state
        else:
            k1 = jax.lax.cond(made_jump, lambda: f(t0, y0), lambda: solver_state)
        h = t1 - t0
        th = t0 + 0.5 * h
        k2 = f(th, _tmap(lambda y, k: y + (0.5 * h) * k, y0, k1))
        k3 = f(th, _tmap(lambda y, k: y + (0.5 * h) * k, y0, k2))
        k4 = f(t1, _tmap(lambda y, k: y + h * k, y0, k3))
        y1 = _tmap(lambda y, a, b, c, d: y + (h / 6.0) * (a + 2.0 * b + 2.0 * c + d), y0, k1, k2, k3, k4)
        f1 = f(t1, y1)
        dense = dict(y0=y0, y1=y1, k=_tmap(lambda a, b: jnp.stack([h * a, h * b]), k1, f1))
        return y1, None, dense, f1, RESULTS.successful

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)


_rk4_tableau = ButcherTableau(
    a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0]), np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6])),
    b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6, 0.0]),
    b_error=np.array([0.0, 0.0, 0.0, 1 / 6, -1 / 6]),
    c=np.array([0.5, 0.5, 1.0, 1.0]),
)


class RK4Tableau(AbstractERK):
    """The same RK4 as a diffrax Butcher tableau (5 stages, FSAL); the reference for :class:`RK4`.

    The embedded estimate (k4 replaced by f(y1)) is third order.
    """

    tableau: ClassVar[ButcherTableau] = _rk4_tableau
    interpolation_cls: ClassVar = ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        del terms
        return 4


class FixedStep(ConstantStepSize):
    """diffrax's ``ConstantStepSize`` with the step held by the controller (``dt0=None``).

    ``diffeqsolve(..., dt0=h)`` with a traced `h` adds a run-time check that
    (t1 - t0) dt0 >= 0, and a run-time check is a host callback: JAX's persistent
    compilation cache refuses to store a program with one, so every closed loop would be
    compiled again in every process. Here the step is data of the controller and no such
    check is built; the steps are those of ``ConstantStepSize`` (the interval divided
    into ceil((t1 - t0) / dt) equal steps).
    """

    dt: jax.Array

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        del dt0
        return super().init(terms, t0, t1, y0, self.dt, args, func, error_order)
