"""The fit's least-squares solver protocol and its Levenberg-Marquardt: defined in
:mod:`mrhs_jax._lstsq` (exported by :mod:`mrhs_jax.toolkit`), re-exported here for the
fit's modules and users (``identification.LevenbergMarquardt``, ...); the fit's other solvers
are in :mod:`identification._optim`."""

from mrhs_jax.toolkit import (  # noqa: F401
    AbstractLeastSquaresSolver,
    LeastSquaresProblem,
    LevenbergMarquardt,
    LMResult,
    ScalarProblem,
    SolveResult,
    levenberg_marquardt,
    solve,
)
