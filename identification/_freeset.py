"""The parametrisation: which parameters are free, how the optimiser's z maps to them.

Free parameters are chosen by name (dotted, or an alias such as ``"EI"``); the others
are held at their values in the base parameters. The optimiser works on unconstrained
z (one entry per free parameter, z = 0 at the base values):

- a positive parameter (lower bound 0 in the table, or EI): theta = theta_0 exp(z),
  within a factor :data:`SEARCH_FACTOR` of theta_0 (a tanh saturation), so a
  Gauss-Newton step from far away cannot leave physics or throw the plant into a range
  where the fixed-step integration is unstable;
- the modal damping ratio ``antenna.zeta``: one ratio shared by every mode (the
  parameters store one per mode; a fit frees them together, broadcast), zeta =
  max(zeta_0 + s z, 0) with s = max(zeta_0, 0.01) (z = 1 is one per cent of damping
  from an undamped start, where a log scale cannot start: the paper's rod has zeta = 0);
- any other: theta = theta_0 + z max(|theta_0|, 1).

Encoder and controller constants are the experimenter's and are refused; the delays are
whole control periods and are refused (compare fits at fixed delays).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mrhs_jax import SPEC, get_value, set_value
from mrhs_jax.toolkit import VIRTUAL, resolve_name

from ._errors import FitError

# the rod's modal damping is free by default: a real carbon-fibre rod rings down, and a fit
# that holds it at 0 misses on such a log (docs/identification.md, "The rig's terms and the
# rod's damping"); on an undamped rod it costs the others' standard errors under 0.2% and
# is reported as a one-sided bound (identification/_bounds.py)
DEFAULT_FREE = (
    "antenna.EI", "antenna.rho",
    "wheel_motor.A", "wheel_motor.B", "wheel_motor.VfS", "wheel_motor.VfK",
    "antenna_motor.A", "antenna_motor.B", "antenna_motor.VfS",
    "antenna.zeta",
)

SEARCH_FACTOR = 4.0  # a positive parameter is searched within [initial / 4, initial * 4]
LOG_RANGE = math.log(SEARCH_FACTOR)
ZETA_SCALE = 0.01  # the damping ratio's step per unit of z from an undamped start


def value_of(params, name: str):
    """The scalar value of a free parameter (the shared damping ratio: the first mode's)."""
    v = get_value(params, name)
    return v[0] if name == "antenna.zeta" else v


@dataclasses.dataclass(frozen=True)
class FreeSet:
    """The free parameters of a fit and their transforms (module docstring).

    `names`: canonical dotted names; `initial`: their values at build (SI; for reports
    only: the transforms read the start from the base parameters, traced, so that
    stages with other starts share one compilation); `kind`: ``"log"``, ``"damping"``
    or ``"linear"`` per name; `bounds`: the table's (lower, upper).
    """

    names: tuple[str, ...]
    initial: tuple[float, ...] = dataclasses.field(compare=False)
    kind: tuple[str, ...] = ()
    bounds: tuple[tuple[float, float], ...] = ()

    @classmethod
    def build(cls, params, names):
        names = tuple(dict.fromkeys(resolve_name(n) for n in names))
        init, kinds, bounds = [], [], []
        for n in names:
            if n.endswith("_motor.L"):
                raise FitError(f"{n} is a whole number of control periods and cannot be fitted by gradients; compare fits at fixed delays")
            if n.endswith("deg_per_count") or "_control." in n:
                raise FitError(f"{n} is known to the experimenter (encoder or controller constant) and is not fitted")
            v = np.asarray(get_value(params, n), dtype=float)
            if n == "antenna.zeta":
                if v.ndim and not np.all(v == v.flat[0]):
                    raise FitError(f"antenna.zeta differs between the modes ({', '.join(f'{x:g}' for x in v)}): the fit frees one ratio "
                                   "shared by every mode; set one value (antenna.zeta = 0.01) in the parameters")
                v = v.flat[0]
                kind = "damping"
            elif v.ndim:
                raise FitError(f"{n} is an array ({v.size} values) and cannot be fitted")
            elif n in VIRTUAL or SPEC[n].lower == 0:
                kind = "log"  # positive: theta = theta_0 exp(z)
            else:
                kind = "linear"
            v = float(v)
            if kind == "log" and not v > 0:
                raise FitError(f"{n} starts at {v:g}: a positive parameter is fitted in log scale and needs a positive initial value")
            lo = SPEC[n].lower if n in SPEC else 0.0
            hi = SPEC[n].upper if n in SPEC else math.inf
            init.append(v)
            kinds.append(kind)
            bounds.append((lo, hi))
        return cls(names, tuple(init), tuple(kinds), tuple(bounds))

    def to_params(self, base, z):
        """The parameters at `z` (shape (n_free,)): `base` with each free one set."""
        p = base
        for i, (n, k, (lo, hi)) in enumerate(zip(self.names, self.kind, self.bounds)):
            v0 = value_of(base, n)
            if k == "log":
                val = v0 * jnp.exp(LOG_RANGE * jnp.tanh(z[i] / LOG_RANGE))
            elif k == "damping":
                val = jnp.clip(v0 + jnp.maximum(v0, ZETA_SCALE) * z[i], lo, 0.999 * hi)
            else:
                val = v0 + z[i] * jnp.maximum(jnp.abs(v0), 1.0)
            p = set_value(p, n, val)
        return p

    def values(self, base, z) -> np.ndarray:
        """The free parameters' values at `z` (SI), shape (n_free,)."""
        p = self.to_params(base, z)
        return np.array([float(value_of(p, n)) for n in self.names])

    def at_bound(self, z) -> list[str]:
        """Parameters whose search came within 2% of the edge of its range."""
        return [n for n, k, zi in zip(self.names, self.kind, np.asarray(z)) if k == "log" and abs(np.tanh(zi / LOG_RANGE)) > 0.98]

    def dvalue_dz(self, base, z) -> np.ndarray:
        """d theta / d z, shape (n_free, n_free) (diagonal; for the covariance in theta)."""
        return np.asarray(jax.jacfwd(lambda zz: jnp.stack([value_of(self.to_params(base, zz), n) for n in self.names]))(jnp.asarray(z)))
