"""Identification of the MRHS plant from experiment logs.

- :func:`read_log`, :func:`write_log`: the documented CSV log format (README).
- :func:`synthesize`: synthetic experiments through sensor models, labelled synthetic.
- :func:`fit`: weighted least squares by Levenberg-Marquardt (driven from the host around
  the compiled residuals and forward-mode Jacobian, :mod:`identification._lm`; or
  optimistix's) or Adam (optax), gradients through the diffrax simulator; standard errors,
  correlations, identifiability; several logs at once (stacked into one compiled
  simulation), breakaway tests (:func:`exact_only_log`) in the exact stage only.
  The stages (README "How the fit works"): :func:`spectral_stiffness` (EI from a
  ring-down, via :func:`ring_frequency`), then :func:`fit_stage` on the closed loop, the
  corrected replay and the replay (smooth friction), then :func:`exact_polish`: the
  replay with exact stick-slip, the static friction levels by :func:`profile_scan`.
"""

from ._design import DESIGN_FREE as DESIGN_FREE
from ._design import ClosedLoop as ClosedLoop
from ._design import DesignResult as DesignResult
from ._design import MultisineExcitation as MultisineExcitation
from ._design import Replay as Replay
from ._design import design_experiment as design_experiment
from ._design import design_objective as design_objective
from ._design import fisher_information as fisher_information
from ._design import paper_like_reference as paper_like_reference
from ._design import predicted_stderr as predicted_stderr
from ._fit import DEFAULT_FREE as DEFAULT_FREE
from ._fit import FitError as FitError
from ._fit import FitOptions as FitOptions
from ._fit import FitResult as FitResult
from ._fit import default_channels as default_channels
from ._fit import default_sigma as default_sigma
from ._fit import exact_only_log as exact_only_log
from ._fit import exact_polish as exact_polish
from ._fit import fit as fit
from ._fit import fit_stage as fit_stage
from ._fit import profile_scan as profile_scan
from ._fit import ring_frequency as ring_frequency
from ._fit import simulate_log as simulate_log
from ._fit import spectral_stiffness as spectral_stiffness
from ._fit_json import covariance_from_fit as covariance_from_fit
from ._fit_json import read_fit_json as read_fit_json
from ._fit_json import unidentifiable_in_fit as unidentifiable_in_fit
from ._log import CHANNELS as CHANNELS
from ._log import ExperimentLog as ExperimentLog
from ._log import LogError as LogError
from ._log import read_log as read_log
from ._log import write_log as write_log
from ._synth import SensorModel as SensorModel
from ._synth import synthesize as synthesize
