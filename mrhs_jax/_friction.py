"""Motor friction as an equivalent voltage (Table II's V_f^S, V_f^K; docs/model.md).

Two implementations of one law:

- **exact** stick-slip (set-valued): while moving, V_f = V_f^K sign(theta_d); at rest the
  motor stays at rest as long as the voltage needed to hold it, |V - Gamma^u / k_t|, is
  at most V_f^S, and breaks away above it. The simulator tracks a mode per motor
  (-1, 0 = stuck, +1) and switches it at events located by root finding
  (``mrhs_jax._simulate``), so a switch inside a control period is not smeared.
- **smooth**: a C-infinity function of the velocity for gradients,

      V_f(v) = V_f^K tanh(s) + c s exp((1 - s^2) / 2),  s = v / v_s,

  whose hump (at s ~ 1) is set so that V_f(v) + (B / A) v, the voltage a steady motion
  at v needs, peaks at V_f^S: breakaway happens at V_f^S, as in the exact law; it tends to
  V_f^K sign(v) for |v| >> v_s. As the smoothing scale v_s (u/s) goes to zero it
  converges to the exact law (tests/test_simulate.py, test_smooth_friction_converges_to_exact).
"""

from __future__ import annotations

import abc
import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

EXACT = "exact"
SMOOTH = "smooth"


class AbstractFriction(eqx.Module):
    """The motors' friction law in the simulation (``simulate(..., friction=...)``).

    ``name`` is what a result records (``result.friction``); ``stick_slip`` whether the
    simulator tracks a mode per motor with events (the exact law) or integrates a smooth
    field. ``table(params)`` gives the law's constants for a run (computed once);
    ``terms(params, table, v, mode)`` the friction voltages (2,) cu at the motor velocities
    `v` (u/s) and modes, and which motors are held stuck (2,).
    """

    name: ClassVar[str]
    stick_slip: ClassVar[bool]

    @abc.abstractmethod
    def table(self, params):
        raise NotImplementedError

    @abc.abstractmethod
    def terms(self, params, table, v, mode):
        raise NotImplementedError


class ExactFriction(AbstractFriction):
    """Stick-slip (the default): V_f^K sign(theta_d) while slipping, held at rest while the
    voltage needed is within V_f^S; a mode per motor switched at located events, at most
    `max_events` switches in one control period (more is reported as a failure)."""

    max_events: int = eqx.field(static=True, default=8)
    name: ClassVar[str] = EXACT
    stick_slip: ClassVar[bool] = True

    def __check_init__(self):
        if not isinstance(self.max_events, int) or isinstance(self.max_events, bool) or self.max_events < 1:
            raise ValueError(f"ExactFriction.max_events must be a whole number >= 1, got {self.max_events!r}")

    def table(self, params):
        return None

    def terms(self, params, table, v, mode):
        Vf = jnp.stack([kinetic_friction(mode[0], params.wheel_motor.VfK), kinetic_friction(mode[1], params.antenna_motor.VfK)])
        return Vf, mode == 0


class SmoothFriction(AbstractFriction):
    """The smooth law of :func:`smooth_friction` for gradients, with the smoothing scales
    v_s (u/s) of (wheel, antenna)."""

    scales: jax.Array
    name: ClassVar[str] = SMOOTH
    stick_slip: ClassVar[bool] = False

    def __init__(self, scales=(5.0, 100.0)):
        if not isinstance(scales, jax.core.Tracer):
            vals = [float(x) for x in (scales if hasattr(scales, "__len__") else [scales])]
            if len(vals) != 2 or not all(math.isfinite(x) and x > 0 for x in vals):
                raise ValueError(f"SmoothFriction.scales must be two smoothing velocities (wheel, antenna) > 0 in u/s, got {scales!r}")
        self.scales = jnp.asarray(scales, dtype=jnp.float64)

    def table(self, params):
        """[[v_s, c] per motor]: the hump heights computed once per run."""
        wm, am, sc = params.wheel_motor, params.antenna_motor, self.scales
        return jnp.stack([jnp.stack([sc[0], hump_height(wm.VfS, wm.VfK, sc[0], wm.B / wm.A)]),
                          jnp.stack([sc[1], hump_height(am.VfS, am.VfK, sc[1], am.B / am.A)])])

    def terms(self, params, table, v, mode):
        wm, am = params.wheel_motor, params.antenna_motor
        Vf = jnp.stack([smooth_friction(v[0], wm.VfS, wm.VfK, table[0, 0], c=table[0, 1]),
                        smooth_friction(v[1], am.VfS, am.VfK, table[1, 0], c=table[1, 1])])
        return Vf, jnp.zeros(2, dtype=bool)


def friction_law(friction, smoothing=None, max_events=None) -> AbstractFriction:
    """The law `friction` names: an :class:`AbstractFriction` as it is (then `smoothing` and
    `max_events` must be None: they are its own), or ``"exact"`` / ``"smooth"`` with them."""
    if isinstance(friction, AbstractFriction):
        if smoothing is not None or max_events is not None:
            raise ValueError(f"smoothing= and max_events= belong to the friction object ({type(friction).__name__}(...)): give them there")
        return friction
    if friction == EXACT:
        return ExactFriction(8 if max_events is None else int(max_events))
    if friction == SMOOTH:
        return SmoothFriction((5.0, 100.0) if smoothing is None else smoothing)
    raise ValueError(f"friction must be mrhs_jax.ExactFriction(), mrhs_jax.SmoothFriction(scales) or 'exact' / 'smooth', got {friction!r}")


def hump_height(VfS, VfK, v_s, b=0.0):
    """The hump height c (cu) of :func:`smooth_friction`: G(s) = V_f^K tanh s + c f(s) + beta s,
    beta = b v_s, f(s) = s exp((1 - s^2) / 2), peaks at V_f^S.

    Two Newton steps for the peak s* (from s = 1, where f peaks) with c re-solved from
    G(s*) = V_f^S after each: the peak is then V_f^S to ~1e-9 relative
    (tests/test_simulate.py). Needs a hump, i.e. V_f^K sech^2(1) + beta well below
    V_f^S - V_f^K; c is clipped at 0 (no stiction beyond kinetic friction).
    """
    beta = b * v_s

    def c_at(s):
        return (VfS - VfK * jnp.tanh(s) - beta * s) / (s * jnp.exp(0.5 * (1.0 - s * s)))

    s = jnp.ones_like(jnp.asarray(VfS * 1.0))
    for _ in range(2):
        c = c_at(s)
        e = jnp.exp(0.5 * (1.0 - s * s))
        sech2 = 1.0 / jnp.cosh(s) ** 2
        g1 = VfK * sech2 + c * (1.0 - s * s) * e + beta
        g2 = -2.0 * VfK * jnp.tanh(s) * sech2 + c * (s**3 - 3.0 * s) * e
        s = jnp.clip(s - g1 / jnp.minimum(g2, -1e-12), 0.5, 2.0)
    return jnp.maximum(c_at(s), 0.0)


def smooth_friction(v, VfS, VfK, v_s, b=0.0, c=None):
    """The smooth friction voltage (cu) at motor velocity `v` (u/s), smoothing scale `v_s` (u/s).

    V_f(v) = V_f^K tanh(s) + c s exp((1 - s^2) / 2), s = v / v_s, with the hump height c
    chosen so that the voltage a steady motion at v needs, V_f(v) + b v, peaks at V_f^S
    near s = 1. `b` (cu per u/s) is the motor's viscous term B / A of (33): with b = 0
    V_f itself peaks at V_f^S. With b = B / A the smooth motor breaks away, like the
    exact one, once |V - Gamma^u / k_t| exceeds V_f^S; with c = V_f^S instead it would
    creep below v_s until the push exceeded V_f^S + b v_s (for the wheel, 340 + 4.9 v_s
    cu: more than the controller's minimum push of 350 cu for v_s > 2 u/s, so breakaway
    waited for a growing position error; docs/model.md, "Smooth friction").
    `c`: the hump height if already known (:func:`hump_height`; the simulator computes it
    once per run, not at every evaluation).
    """
    s = v / v_s
    c = hump_height(VfS, VfK, v_s, b) if c is None else c
    return VfK * jnp.tanh(s) + c * s * jnp.exp(0.5 * (1.0 - s * s))


def kinetic_friction(mode, VfK):
    """The exact law while slipping in direction `mode` (+1 or -1): V_f^K sign(theta_d)."""
    return VfK * mode


def holds(v_required, VfS):
    """Stiction holds a motor at rest while the required friction voltage is within V_f^S."""
    return jnp.abs(v_required) <= VfS
