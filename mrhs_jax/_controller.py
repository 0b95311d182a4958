"""The discrete control of the motors (section IV, Table II, docs/model.md).

Every Ts = 10 ms:

1. the sensors are read (:class:`mrhs_jax.Sensors`): each encoder the nearest count of its
   shaft angle (quantisation; a straight-through estimator gives it an identity gradient
   where gradients are taken) and the FT sensor's Gamma_c, into an :class:`Observation`;
2. the controller (:class:`AbstractController`, replaceable; it may keep a state from tick
   to tick) gives both motors' commands from the observation and the references; the
   default, :class:`TableIIController`, is the paper's law per motor: e_k = theta*_k -
   theta_meas_k in the motor-model angle unit u, and the compensator
   (:class:`DeadbandCompensator`) u_k = 0 for |e_k| <= e_min, else
   sign(e_k) max(K_c |e_k| + V_f^ff, V_f^min) (proportional action, kinetic-friction
   feed-forward, minimum push);
3. each command is saturated at +-V_sat,
4. it reaches the motor L / Ts periods later and is held constant for one period.

Steps 3 and 4 are the loop's, whatever the controller: a controller cannot exceed Table
II's saturation or skip its delays.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from ._params import Control


def quantize(x, straight_through: bool = True):
    """Round to the nearest integer; with `straight_through` the gradient is the identity."""
    if not straight_through:
        return jnp.round(x)
    return x + jax.lax.stop_gradient(jnp.round(x) - x)


def encoder_counts(theta, rad_per_count, straight_through: bool = True):
    """The encoder reading in counts of a shaft at `theta` rad (nearest count)."""
    return quantize(theta / rad_per_count, straight_through)


class AbstractCompensator(eqx.Module):
    """The control law from the position error (u) to the command (cu), before saturation.

    Subclass it and pass an instance as ``simulate(..., compensator=(wheel, antenna))`` to
    replace the paper's law; it must be a pure JAX function of its arguments.
    """

    def __call__(self, error, ctrl: Control, unit_per_rad):
        raise NotImplementedError


class DeadbandCompensator(AbstractCompensator):
    """docs/model.md: dead band, proportional gain, kinetic feed-forward, minimum push."""

    def __call__(self, error, ctrl: Control, unit_per_rad):
        e_min = ctrl.e_min * unit_per_rad  # Table II prints e_min in degrees
        mag = jnp.maximum(ctrl.Kc * jnp.abs(error) + ctrl.Vf_ff, ctrl.Vf_min)
        return jnp.where(jnp.abs(error) <= e_min, 0.0, jnp.sign(error) * mag)


class Observation(eqx.Module):
    """What a controller reads at a control tick (step 1): ``t`` (s); the encoders
    ``enc_w``, ``enc_a`` (counts: whole numbers unless the sensors' quantisation is off);
    the FT sensor's ``gamma_c`` (N m, eq. (30), with the sensors' offset and noise)."""

    t: jax.Array
    enc_w: jax.Array
    enc_a: jax.Array
    gamma_c: jax.Array


class Setpoint(eqx.Module):
    """The references at a control tick: ``theta_w``, ``theta_a`` (rad, the motors' shaft
    angles; the platform's p_b* is ``R theta_w*``, eq. (1))."""

    theta_w: jax.Array
    theta_a: jax.Array


class AbstractController(eqx.Module):
    """Both motors' control law, run every Ts on what the robot reads (step 2).

    Subclass it and pass an instance as ``simulate(..., controller=...)``. Two methods,
    pure JAX functions of their arguments (the closed loop is jitted and differentiated
    through them):

    - ``init(params, observation) -> state``: the state before the first tick (any pytree
      of arrays; ``()`` for a law without one), from the first observation;
    - ``__call__(params, observation, state, setpoint) -> (commands, state)``: the commands
      ``(2,)`` (wheel, antenna) in cu before saturation, and the next state.

    `params` is the :class:`Params` of the run (the controller constants
    ``params.wheel_control``, ``params.antenna_control`` are the experiment's, e.g. a
    log's ``# control:`` line), `observation` an :class:`Observation`, `setpoint` a
    :class:`Setpoint`. The loop saturates the commands at +-V_sat and delays them by L
    (steps 3-4).
    """

    @abc.abstractmethod
    def init(self, params, observation: Observation):
        raise NotImplementedError

    @abc.abstractmethod
    def __call__(self, params, observation: Observation, state, setpoint: Setpoint):
        raise NotImplementedError


class TableIIController(AbstractController):
    """The paper's law (Table II): one :class:`AbstractCompensator` per motor on its own
    position error from the quantised encoder, no state. The default controller;
    ``TableIIController(wheel, antenna)`` replaces the per-motor laws."""

    wheel: AbstractCompensator = DeadbandCompensator()
    antenna: AbstractCompensator = DeadbandCompensator()

    def init(self, params, observation: Observation):
        return ()

    def __call__(self, params, observation: Observation, state, setpoint: Setpoint):
        wm, am = params.wheel_motor, params.antenna_motor
        c_w, c_a = params.motor_unit_per_rad(wm), params.motor_unit_per_rad(am)
        u_w = self.wheel(setpoint.theta_w * c_w - observation.enc_w * wm.rad_per_count * c_w, params.wheel_control, c_w)
        u_a = self.antenna(setpoint.theta_a * c_a - observation.enc_a * am.rad_per_count * c_a, params.antenna_control, c_a)
        return jnp.stack([u_w, u_a]), state


def saturate(commands, params):
    """Step 3: the commands (wheel, antenna) clipped at each motor's +-V_sat (cu)."""
    wc, ac = params.wheel_control, params.antenna_control
    return jnp.clip(commands[0], -wc.V_sat, wc.V_sat), jnp.clip(commands[1], -ac.V_sat, ac.V_sat)


def push_delay(buffer, u):
    """Step 5: the command applied now (from len(buffer) periods ago) and the new buffer.

    The buffer starts at zeros: nothing is applied before the first command arrives.
    """
    if buffer.shape[0] == 0:
        return u, buffer
    return buffer[0], jnp.concatenate([buffer[1:], jnp.reshape(u, (1,))])
