"""mrhs-jax: differentiable simulator of the Mobile Robotic Haptic System (MRHS).

A mobile platform on eccentric wheels carrying a flexible antenna, modelled in the
vertical plane as in Mérida-Calvo, Haro-Olmo and Feliu, "Dynamic Model and Experimental Validation of
a Haptic Robot based on a Flexible Antenna mounted on an Omnidirectional Platform" (IROS 2024;
eqs. (1)-(36), Tables II-III), with the
project's documented decisions (``docs/model.md``). Float64 throughout: importing this
package enables ``jax_enable_x64``.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._adjoint import TickAdjoint as TickAdjoint
from ._antenna import antenna_response as antenna_response
from ._batch import batch_params as batch_params
from ._batch import batch_simulate as batch_simulate
from ._batch import monte_carlo as monte_carlo
from ._batch import sensitivities as sensitivities
from ._cache import disable_compilation_cache as disable_compilation_cache
from ._cache import enable_compilation_cache as enable_compilation_cache
from ._controller import AbstractCompensator as AbstractCompensator
from ._controller import AbstractController as AbstractController
from ._controller import DeadbandCompensator as DeadbandCompensator
from ._controller import Observation as Observation
from ._controller import Setpoint as Setpoint
from ._controller import TableIIController as TableIIController
from ._controller import encoder_counts as encoder_counts
from ._controller import quantize as quantize
from ._devices import use_cpu_cores as use_cpu_cores
from ._drive import AbstractDrive as AbstractDrive
from ._drive import ClosedLoop as ClosedLoop
from ._drive import Observer as Observer
from ._drive import Replay as Replay
from ._dynamics import accelerations as accelerations
from ._dynamics import mechanical_energy as mechanical_energy
from ._errors import MRHSError as MRHSError
from ._excitation import Chirp as Chirp
from ._excitation import Excitation as Excitation
from ._excitation import ExcitationSpace as ExcitationSpace
from ._excitation import Held as Held
from ._excitation import Multisine as Multisine
from ._exponential import ModalRK4 as ModalRK4
from ._friction import AbstractFriction as AbstractFriction
from ._friction import ExactFriction as ExactFriction
from ._friction import SmoothFriction as SmoothFriction
from ._friction import smooth_friction as smooth_friction
from ._kinematics import axle_position as axle_position
from ._kinematics import platform_derivatives as platform_derivatives
from ._kinematics import platform_position as platform_position
from ._kinematics import rod_point as rod_point
from ._kinematics import tip_position as tip_position
from ._kinematics import wheel_angle_from_position as wheel_angle_from_position
from ._lagrangian import generalized_forces as generalized_forces
from ._lagrangian import kinetic_energy as kinetic_energy
from ._lagrangian import potential_energy as potential_energy
from ._lagrangian import printed_equations_corrected as printed_equations_corrected
from ._modal import Modes as Modes
from ._modal import P_matrix as P_matrix
from ._modal import W_matrix as W_matrix
from ._modal import characteristic_roots as characteristic_roots
from ._modal import coupling_torque_balance as coupling_torque_balance
from ._modal import coupling_torque_printed as coupling_torque_printed
from ._modal import effective_mass_fractions as effective_mass_fractions
from ._modal import mode_shape as mode_shape
from ._modal import modes as modes
from ._modal import static_modal_state as static_modal_state
from ._modal import tip_deflection as tip_deflection
from ._modal import u_vector as u_vector
from ._params import SPEC as SPEC
from ._params import check_params as check_params
from ._params import ParameterError as ParameterError
from ._params import Params as Params
from ._params import control_record as control_record
from ._params import default_params as default_params
from ._params import get_value as get_value
from ._params import load_params as load_params
from ._params import params_to_toml as params_to_toml
from ._params import set_value as set_value
from ._params import with_control as with_control
from ._params import with_n_modes as with_n_modes
from ._params import with_options as with_options
from ._reference import Reference as Reference
from ._reference import ReferenceError as ReferenceError
from ._reference import from_arrays as reference_from_arrays
from ._reference import preset as reference_preset
from ._reference import preset_control as preset_control
from ._reference import read_reference_csv as read_reference_csv
from ._shaping import ChannelBasis as ChannelBasis
from ._shaping import InputShaper as InputShaper
from ._shaping import MotionLimits as MotionLimits
from ._shaping import Move as Move
from ._shaping import ShapedMove as ShapedMove
from ._shaping import ShapedMoveBasis as ShapedMoveBasis
from ._shaping import ShapingError as ShapingError
from ._shaping import check_motion_limits as check_motion_limits
from ._shaping import first_mode as first_mode
from ._shaping import first_mode_shaper as first_mode_shaper
from ._shaping import moving_after_move as moving_after_move
from ._shaping import quintic_move as quintic_move
from ._shaping import residual_vibration as residual_vibration
from ._shaping import residual_vibration_convergence as residual_vibration_convergence
from ._shaping import shape_move as shape_move
from ._shaping import shaped_quintic as shaped_quintic
from ._shaping import shaped_reference as shaped_reference
from ._shaping import zv_shaper as zv_shaper
from ._shaping import zvd_shaper as zvd_shaper
from ._sensors import Sensors as Sensors
from ._simulate import SimulationError as SimulationError
from ._options import SimOptions as SimOptions
from ._simulate import SimulationResult as SimulationResult
from ._simulate import default_substeps as default_substeps
from ._simulate import simulate as simulate
from ._solver import RK4 as RK4
from ._solver import AbstractPlantSolver as AbstractPlantSolver

__version__ = "0.1.0"
