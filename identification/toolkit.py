"""Building blocks under the public API, for the ``mrhs`` command line and for tools of
one's own built on the fit: the prepared data, the measured channels, the reports' parts.
Import them from here, not from the private modules that define them (those may move)."""

from ._bounds import bound_text as bound_text
from ._data import lacks_voltages as lacks_voltages
from ._data import prepare as prepare
from ._log import MEASURED as MEASURED
from ._report import params_from_meta as params_from_meta
from ._report import write_report as write_report
from ._residuals import channel_rmse as channel_rmse
from ._result import plain as plain
from ._rig import term_line as term_line
