"""Simulations whose outputs are stored once (tests/data/golden_runs.npz) so that a change to
the simulator's structure is checked against the runs it made before: every drive (closed
loop, replay, observer), both friction laws, fine output, exact angles fed back, a replaced
compensator, a gradient. `python tests/support/golden_runs.py` writes the file again (only when
the physics is meant to change: say so in the commit)."""

from __future__ import annotations

import pathlib

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import mrhs_jax as mj  # noqa: E402

PATH = pathlib.Path(__file__).resolve().parents[1] / "data" / "golden_runs.npz"
SIGNALS = ("theta_w", "theta_a", "phi", "gamma_c", "gamma_c_balance", "w_tip", "V_w", "V_a", "enc_w", "enc_a", "stuck")


class HalfGain(mj.AbstractCompensator):
    """A replaced law: half the dead-band law's command (checks that a compensator is honoured)."""

    def __call__(self, error, ctrl, unit_per_rad):
        return 0.5 * mj.DeadbandCompensator()(error, ctrl, unit_per_rad)


def cases():
    """name -> a function of nothing giving a dict of arrays."""
    p = mj.default_params()
    ref = mj.reference_preset(p, "validation", duration=2.0)
    ring = mj.reference_preset(p, "ring", duration=1.5)
    closed = mj.simulate(p, ref)
    V = (np.asarray(closed.V_w), np.asarray(closed.V_a))
    meas = (np.asarray(closed.theta_w) + 1e-3, np.asarray(closed.theta_a) - 2e-3)

    def run(**kw):
        return lambda: _signals(mj.simulate(p, kw.pop("reference", ref), **kw))

    def gradient():
        def loss(EI):
            q = mj.set_value(p, "antenna.EI", EI)
            r = mj.simulate(q, ring, friction="smooth", check=False)
            return jnp.sum(r.gamma_c ** 2)
        return {"grad": np.asarray(jax.grad(loss)(p.antenna.EI))}

    return {
        "exact_closed": run(),
        "smooth_closed": run(friction="smooth"),
        "exact_ring": run(reference=ring),
        "exact_fine": lambda: _signals(mj.simulate(p, ref, output_substeps=2).fine),
        "exact_unquantised": run(quantization=False),
        "exact_half_gain": run(compensator=(HalfGain(), HalfGain())),
        "exact_replay": run(voltages=V),
        "smooth_replay": run(friction="smooth", voltages=V),
        "exact_observer": run(voltages=V, voltage_feedback=(*meas, (30.0, 800.0))),
        "smooth_observer": run(friction="smooth", voltages=V, voltage_feedback=(*meas, (30.0, 800.0))),
        "smooth_gradient": gradient,
    }


def _signals(r) -> dict:
    return {s: np.asarray(getattr(r, s)) for s in SIGNALS}


def compute() -> dict:
    return {f"{name}/{k}": v for name, f in cases().items() for k, v in f().items()}


if __name__ == "__main__":
    out = compute()
    np.savez_compressed(PATH, **out)
    print(f"{PATH}: {len(out)} arrays")
