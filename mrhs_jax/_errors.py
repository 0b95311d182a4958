"""The one base class of the errors a user can mend (bad input, a failed simulation).

Every error that the libraries raise for something the user gave them (a parameter file,
a reference, a log, a unit, options that cannot work together) or for a run that failed
(a non-finite state, too many stick-slip events) derives from :class:`MRHSError`. The
command line reports these in one line and exits with status 2; any other exception is a
bug, shown with its traceback.
"""

from __future__ import annotations


class MRHSError(Exception):
    """Something the user can mend: the message says what is wrong and where."""


class MissingDependencyError(MRHSError, RuntimeError):
    """An optional dependency (an extra such as ``mrhs-jax[plot]``) is not installed."""
