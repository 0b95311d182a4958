"""What the controllers read every tick: the in-loop sensor model (section IV, docs/model.md).

The encoders read the nearest count of each shaft angle (quantisation, with a
straight-through gradient); the FT sensor at the antenna's base reads the coupling
torque Gamma_c of eq. (30) plus its offset and white noise. These are the readings a
controller of the robot sees (:class:`mrhs_jax.Observation`), in the loop, before its
decision; a log's recorded channels are made after the run (identification's synthetic
logs add their own noise to each logged channel).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._controller import Observation, encoder_counts
from ._modal import coupling_torque_printed


class Sensors(eqx.Module):
    """The in-loop sensors.

    - `quantization`: encoders read whole counts (default); ``False`` feeds the exact
      angles back in counts (for accuracy and gradient studies without count flips).
    - `ft_offset` (N m): the FT sensor's constant offset on Gamma_c.
    - `ft_noise` (N m): the standard deviation of its white noise, drawn per tick from
      `seed` (the same run gives the same draws).
    """

    quantization: bool = eqx.field(static=True, default=True)
    ft_offset: float = 0.0
    ft_noise: float = 0.0
    seed: int = eqx.field(static=True, default=0)

    def __check_init__(self):
        for name in ("ft_offset", "ft_noise"):
            v = getattr(self, name)
            if isinstance(v, (int, float)) and not (v == v and abs(v) < float("inf")):
                raise ValueError(f"Sensors.{name} must be finite, got {v!r} N m")
        if isinstance(self.ft_noise, (int, float)) and self.ft_noise < 0:
            raise ValueError(f"Sensors.ft_noise is a standard deviation (N m) and must be >= 0, got {self.ft_noise!r}")

    def read(self, params, m, t, k, y) -> Observation:
        """The observation at tick `k` (time `t`, s) of the plant in state `y` with modes `m`."""
        n = params.n_modes
        th_w, th_a, phi = y[0], y[1], y[2 : n + 2]
        wm, am = params.wheel_motor, params.antenna_motor
        if self.quantization:
            enc_w, enc_a = encoder_counts(th_w, wm.rad_per_count), encoder_counts(th_a, am.rad_per_count)
        else:
            enc_w, enc_a = th_w / wm.rad_per_count, th_a / am.rad_per_count
        gamma_c = coupling_torque_printed(params, m, phi) + self.ft_offset
        if not (isinstance(self.ft_noise, (int, float)) and self.ft_noise == 0):
            gamma_c = gamma_c + self.ft_noise * jax.random.normal(jax.random.fold_in(jax.random.key(self.seed), k), dtype=jnp.result_type(gamma_c))
        return Observation(t=t, enc_w=enc_w, enc_a=enc_a, gamma_c=gamma_c)
