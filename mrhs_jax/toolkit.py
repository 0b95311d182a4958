"""Building blocks under the public API, for the sibling packages (``identification``, the
``mrhs`` command line) and for tools of one's own built on mrhs-jax: parameter names and
their units, the least-squares solver protocol, the text-file readers' parts, the reference presets' limits, plotting,
programs kept on disk. Import them from here, not from the private modules that define
them (those may move)."""

from ._errors import MissingDependencyError as MissingDependencyError
from ._lstsq import AbstractLeastSquaresSolver as AbstractLeastSquaresSolver
from ._lstsq import LeastSquaresProblem as LeastSquaresProblem
from ._lstsq import LevenbergMarquardt as LevenbergMarquardt
from ._lstsq import LMResult as LMResult
from ._lstsq import ScalarProblem as ScalarProblem
from ._lstsq import SolveResult as SolveResult
from ._lstsq import levenberg_marquardt as levenberg_marquardt
from ._lstsq import solve as solve
from ._modal import modal_constants as modal_constants
from ._modal import static_base_torque_closed_form as static_base_torque_closed_form
from ._modal import static_sag_closed_form as static_sag_closed_form
from ._params import MODEL_OPTIONS as MODEL_OPTIONS
from ._params import VIRTUAL as VIRTUAL
from ._params import control_names as control_names
from ._params import get_file_value as get_file_value
from ._params import resolve_name as resolve_name
from ._params import small_deflection_warning as small_deflection_warning
from ._params import unit_of as unit_of
from ._plotting import _plt as pyplot
from ._plotting import plot_simulation as plot_simulation
from ._plotting import save_figure as save_figure
from ._programs import StoredProgram as StoredProgram
from ._reference import MAX_SIMULATION_BYTES as MAX_SIMULATION_BYTES
from ._reference import PRESETS as PRESETS
from ._reference import SIM_BYTES_PER_TICK as SIM_BYTES_PER_TICK
from ._reference import check_duration as check_duration
from ._reference import preset as preset
from ._simulate import steps_per_period as steps_per_period
from ._textfile import parse_header as parse_header
from ._textfile import parse_number as parse_number
from ._textfile import read_text as read_text
from ._textfile import separator_hint as separator_hint
from ._textfile import split_cells as split_cells
from ._textfile import unique_keys as unique_keys
from ._units import DEG as DEG
from ._units import UnitError as UnitError
from ._units import convert as convert
