"""The error of a fit that cannot run as asked."""

from mrhs_jax import MRHSError


class FitError(MRHSError, ValueError):
    """A fit cannot run as asked (unknown or inseparable parameters, logs lacking what a stage needs)."""
