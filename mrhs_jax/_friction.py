"""Motor friction as an equivalent voltage (Table II's V_f^S, V_f^K; MODEL.md section 4).

Two implementations of one law:

- **exact** stick-slip (set-valued): while moving, V_f = V_f^K sign(theta_d); at rest the
  motor stays at rest as long as the voltage needed to hold it, |V - Gamma^u / k_t|, is
  at most V_f^S, and breaks away above it. The simulator tracks a mode per motor
  (-1, 0 = stuck, +1) and switches it at events located by root finding
  (``mrhs_jax._simulate``), so a switch inside a control period is not smeared.
- **smooth**: a C-infinity function of the velocity for gradients,

      V_f(v) = V_f^K tanh(s) + (V_f^S - V_f^K tanh 1) s exp((1 - s^2) / 2),  s = v / v_s,

  whose peak (at s ~ 1) is V_f^S, so breakaway happens at V_f^S, and which tends to
  V_f^K sign(v) for |v| >> v_s. As the smoothing scale v_s (u/s) goes to zero it
  converges to the exact law (tests/test_friction.py).
"""

from __future__ import annotations

import jax.numpy as jnp

EXACT = "exact"
SMOOTH = "smooth"


def smooth_friction(v, VfS, VfK, v_s):
    """The smooth friction voltage (cu) at motor velocity `v` (u/s), smoothing scale `v_s` (u/s)."""
    s = v / v_s
    return VfK * jnp.tanh(s) + (VfS - VfK * jnp.tanh(1.0)) * s * jnp.exp(0.5 * (1.0 - s * s))


def kinetic_friction(mode, VfK):
    """The exact law while slipping in direction `mode` (+1 or -1): V_f^K sign(theta_d)."""
    return VfK * mode


def holds(v_required, VfS):
    """Stiction holds a motor at rest while the required friction voltage is within V_f^S."""
    return jnp.abs(v_required) <= VfS
