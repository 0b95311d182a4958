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

import jax.numpy as jnp

EXACT = "exact"
SMOOTH = "smooth"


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
