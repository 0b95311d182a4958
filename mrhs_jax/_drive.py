"""What drives the motors each tick: the controllers, or a log's applied voltages.

A drive chooses the voltage applied over each control period (docs/model.md):

- :class:`ClosedLoop`: the controller's commands, saturated and delayed as Table II's
  (the simulation of an experiment);
- :class:`Replay`: a log's applied voltages, open loop (the fit's replay stages);
- :class:`Observer`: a log's voltages corrected towards its measured angles,
  V + k (theta_meas - theta) clipped at V_sat (an output-error observer that keeps a replay
  from drifting away from the log when the parameters are far off: the fit's
  ObserverReplay stage; with k = 0 it is the plain replay).
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp

from ._controller import AbstractController, Observation, Setpoint, TableIIController


class AbstractDrive(eqx.Module):
    """The voltage applied each period. The loop calls, every tick: ``commands`` (what a
    controller asks, before the loop's saturation and delay) and ``applied`` (the voltage
    the motors get, from the delayed commands and this tick's ``inputs``)."""

    def init(self, params, observation: Observation):
        """The drive's state before the first tick (a controller's); ``()`` by default."""
        return ()

    def commands(self, params, observation: Observation, state, setpoint: Setpoint):
        """``(commands (2,) cu, state)``; none by default (an open-loop drive)."""
        return jnp.zeros(2, dtype=jnp.result_type(observation.enc_w, float)), state

    def inputs(self, n_ticks: int):
        """The per-tick arrays the loop hands `applied` (leading axis `n_ticks`); ``()`` by default."""
        return ()

    @abc.abstractmethod
    def applied(self, params, delayed, x, q):
        """The voltages (2,) cu applied over this period, from the commands arriving now
        (`delayed`, saturated), this tick's `x` of :meth:`inputs`, and the angles `q[:2]` (rad)."""
        raise NotImplementedError

    def check(self, n_ticks: int) -> None:
        """Raise ``ValueError`` where the drive's arrays do not fit a run of `n_ticks` ticks."""

    def check_shapes(self, params) -> None:
        """Raise ``TypeError`` where ``init`` and ``commands`` do not give what the loop needs
        (commands of shape (2,), a state of one structure from tick to tick), traced once on
        abstract values, before the run, so that a controller's mistake is named here rather
        than inside the compiled loop."""
        f64 = jax.ShapeDtypeStruct((), jnp.float64)
        obs = Observation(t=f64, enc_w=f64, enc_a=f64, gamma_c=f64)
        sp = Setpoint(theta_w=f64, theta_a=f64)
        who = type(getattr(self, "controller", self)).__name__
        try:
            state = jax.eval_shape(lambda o: self.init(params, o), obs)
            out = jax.eval_shape(lambda o, s_, r: self.commands(params, o, s_, r), obs, state, sp)
        except Exception as exc:  # noqa: BLE001 - re-raised with the controller named
            raise TypeError(f"{who}: init(params, observation) or __call__(params, observation, state, setpoint) failed on a "
                            f"scalar observation: {type(exc).__name__}: {exc}") from exc
        if not (isinstance(out, tuple) and len(out) == 2):
            raise TypeError(f"{who}.__call__ must return (commands, state), got {type(out).__name__}")
        commands, state1 = out
        if getattr(commands, "shape", None) != (2,) or not jnp.issubdtype(commands.dtype, jnp.floating):
            raise TypeError(f"{who}.__call__ must return commands of shape (2,) (wheel, antenna; cu, float), got "
                            f"{getattr(commands, 'shape', type(commands).__name__)} {getattr(commands, 'dtype', '')}")
        s0 = jax.tree_util.tree_map(lambda a: (a.shape, jnp.dtype(a.dtype)), state)
        s1 = jax.tree_util.tree_map(lambda a: (a.shape, jnp.dtype(a.dtype)), state1)
        if jax.tree_util.tree_structure(state) != jax.tree_util.tree_structure(state1) or s0 != s1:
            raise TypeError(f"{who}: the state __call__ returns must have the structure, shapes and dtypes of the one init gives "
                            f"(init: {s0}; __call__: {s1})")


class ClosedLoop(AbstractDrive):
    """The controllers run the motors (default :class:`TableIIController`, the paper's)."""

    controller: AbstractController = TableIIController()

    def __check_init__(self):
        if not isinstance(self.controller, AbstractController):
            raise TypeError(f"controller must be an mrhs_jax.AbstractController, got {type(self.controller).__name__}")

    def init(self, params, observation):
        return self.controller.init(params, observation)

    def commands(self, params, observation, state, setpoint):
        return self.controller(params, observation, state, setpoint)

    def applied(self, params, delayed, x, q):
        return delayed


def _pair(values, what: str):
    """(V_w, V_a) arrays or a (K, 2) array -> (K, 2) float64."""
    if isinstance(values, (tuple, list)):
        parts = [jnp.asarray(v, dtype=jnp.float64) for v in values]
        if len(parts) != 2 or any(v.ndim != 1 or v.shape != parts[0].shape for v in parts):
            raise ValueError(f"{what} must be two arrays (wheel, antenna) of one sample per tick, got shapes {[v.shape for v in parts]}")
        return jnp.stack(parts, axis=1)
    a = jnp.asarray(values, dtype=jnp.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{what} must be (wheel, antenna) arrays or a (K, 2) array, got shape {a.shape}")
    return a


class Replay(AbstractDrive):
    """A log's applied voltages, ``(K, 2)`` cu (wheel, antenna; or a pair of ``(K,)``), one per tick."""

    voltages: jax.Array

    def __init__(self, voltages):
        self.voltages = _pair(voltages, "voltages")

    def inputs(self, n_ticks):
        return self.voltages

    def applied(self, params, delayed, x, q):
        return x

    def check(self, n_ticks):
        if self.voltages.shape != (n_ticks, 2):
            raise ValueError(f"voltages must be two arrays of {n_ticks} samples (one per tick), got shape {self.voltages.shape}")


class Observer(AbstractDrive):
    """A log's voltages corrected towards its measured angles: V + k (theta_meas - theta),
    clipped at each motor's V_sat. `voltages` and `measured` ``(K, 2)`` (cu; rad, the
    wheel's and the antenna's shaft angles, one per tick), `gains` (k_w, k_a) cu/rad."""

    voltages: jax.Array
    measured: jax.Array
    gains: jax.Array

    def __init__(self, voltages, measured, gains):
        self.voltages = _pair(voltages, "voltages")
        self.measured = _pair(measured, "measured angles")
        self.gains = jnp.asarray(gains, dtype=jnp.float64)

    def inputs(self, n_ticks):
        return self.voltages, self.measured

    def applied(self, params, delayed, x, q):
        V, meas = x
        v_sat = jnp.stack([params.wheel_control.V_sat, params.antenna_control.V_sat])
        return jnp.clip(V + self.gains * (meas - q[:2]), -v_sat, v_sat)

    def check(self, n_ticks):
        if self.voltages.shape != (n_ticks, 2):
            raise ValueError(f"voltages must be two arrays of {n_ticks} samples (one per tick), got shape {self.voltages.shape}")
        if self.measured.shape != self.voltages.shape:
            raise ValueError(f"the observer's measured angles must be two arrays of {n_ticks} samples, got shape {self.measured.shape}")
        if self.gains.shape != (2,):
            raise ValueError(f"the observer's gains must be (k_w, k_a) in cu/rad, got shape {self.gains.shape}")
