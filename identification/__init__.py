"""Identification of the MRHS plant from experiment logs.

- :func:`read_log`, :func:`write_log`: the documented CSV log format (docs/logs.md);
  :func:`log_from_dataframe` (a pandas DataFrame or a dict of arrays) and :func:`read_bag`
  (ROS 1 / ROS 2 bags through a TOML mapping, :func:`read_mapping`) with the same checks.
- :func:`synthesize`: synthetic experiments through sensor models, labelled synthetic.
- :func:`fit`: weighted least squares through the diffrax simulator, run as a
  :class:`Strategy` of stages, each named by what it does (docs/fit.md):
  :class:`SpectralStart`, :class:`ClosedLoopFit`, :class:`ObserverReplay`,
  :class:`CycleRescan`, :class:`SmoothReplay`, :class:`ExactFrictionReplay`; standard errors, correlations,
  identifiability, and the misfit test (reduced chi-square beyond 1 + 3 sqrt(2/N)).

The package by concern: ``_data`` (prepared logs, channels, weights, stacking),
``_freeset`` (free parameters and their transforms), ``_residuals`` (residuals, loss,
their compiled programs; :class:`SimOptions`), ``_lm`` and ``_optim`` (optimisers),
``_least_squares`` (one fit: :func:`fit_stage`), ``_uncertainty`` (covariance,
identifiability, the misfit test), ``_profile`` (profile scans), ``_exact`` (the exact
stick-slip replay: :func:`exact_polish`), ``_spectral`` (the spectral start),
``_stages`` (the stage objects), ``_fit`` (the driver), ``_result`` (:class:`FitResult`,
its JSON), ``_progress`` (progress lines), ``_report``, ``_fit_json``.
"""

from ._data import default_channels as default_channels
from ._data import default_sigma as default_sigma
from ._data import exact_only_log as exact_only_log
from ._dataframe import log_from_dataframe as log_from_dataframe
from ._design import DESIGN_FREE as DESIGN_FREE
from ._design import DesignResult as DesignResult
from ._design import DOptimal as DOptimal
from ._design import MultisineExcitation as MultisineExcitation
from ._design import WorstDetermined as WorstDetermined
from ._design import design_experiment as design_experiment
from ._design import design_objective as design_objective
from ._design import fisher_information as fisher_information
from ._design import paper_like_reference as paper_like_reference
from ._design import predicted_stderr as predicted_stderr
from ._errors import FitError as FitError
from ._convergence import ConvergenceCheck as ConvergenceCheck
from ._exact import exact_polish as exact_polish
from ._fit import Fallback as Fallback
from ._fit import Rescan as Rescan
from ._fit import Rescue as Rescue
from ._fit import Retry as Retry
from ._fit import Strategy as Strategy
from ._fit import fit as fit
from ._fit_json import covariance_from_fit as covariance_from_fit
from ._fit_json import read_fit_json as read_fit_json
from ._fit_json import unidentifiable_in_fit as unidentifiable_in_fit
from ._free import check_free as check_free
from ._freeset import DEFAULT_FREE as DEFAULT_FREE
from ._least_squares import fit_stage as fit_stage
from ._lm import AbstractLeastSquaresSolver as AbstractLeastSquaresSolver
from ._lm import LeastSquaresProblem as LeastSquaresProblem
from ._lm import ScalarProblem as ScalarProblem
from ._lm import LevenbergMarquardt as LevenbergMarquardt
from ._lm import SolveResult as SolveResult
from ._lm import solve as solve_least_squares
from ._log import CHANNELS as CHANNELS
from ._optim import Adam as Adam
from ._optim import OptimistixLevenbergMarquardt as OptimistixLevenbergMarquardt
from ._optim import ScipyLeastSquares as ScipyLeastSquares
from ._log import ExperimentLog as ExperimentLog
from ._log import LogError as LogError
from ._log import read_log as read_log
from ._log import write_log as write_log
from ._profile import profile_scan as profile_scan
from ._progress import Progress as Progress
from ._residuals import SimOptions as SimOptions
from ._residuals import simulate_log as simulate_log
from ._result import FitResult as FitResult
from ._rig import RigModel as RigModel
from ._rosbag import read_bag as read_bag
from ._rosbag import read_mapping as read_mapping
from ._spectral import motion_stiffness as motion_stiffness
from ._spectral import ring_frequency as ring_frequency
from ._spectral import spectral_stiffness as spectral_stiffness
from ._stages import ClosedLoopFit as ClosedLoopFit
from ._stages import CycleRescan as CycleRescan
from ._stages import ExactFrictionReplay as ExactFrictionReplay
from ._stages import ObserverReplay as ObserverReplay
from ._stages import SmoothReplay as SmoothReplay
from ._stages import SpectralStart as SpectralStart
from ._stages import Stage as Stage
from ._synth import SensorModel as SensorModel
from ._synth import synthesize as synthesize
