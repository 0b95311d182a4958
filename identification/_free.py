"""The names of the parameters a fit is asked to change, checked before it starts.

:func:`check_free` turns a list of names (dotted, or aliases such as ``EI``) into the
canonical dotted names, refusing what no fit can do: an empty list, a name given twice
(also as an alias of another), E and I together or either with EI (the beam's dynamics
(14)-(16) and its static sag depend on the product EI only: E and I are inseparable), and
parameters that are not fitted (delays, encoder resolutions, controller constants).
"""

from __future__ import annotations

from mrhs_jax.toolkit import resolve_name

from ._fit import FitError

_STIFFNESS = ("antenna.E", "antenna.I", "antenna.EI")


def check_free(names, where: str = "--free") -> list[str]:
    """Canonical names of the parameters to fit, in the order given.

    **Raises:** :class:`identification.FitError` naming `where`.
    """
    names = [str(n).strip() for n in names]
    if not names or not any(names):
        raise FitError(f"{where}: no parameter to fit; name at least one, e.g. --free EI,rho")
    if not all(names):
        raise FitError(f"{where}: an empty name in {','.join(names)!r} (two commas, or a comma at an end)")
    out: dict[str, str] = {}
    for n in names:
        try:
            full = resolve_name(n)
        except Exception as exc:  # ParameterError: an unknown or ambiguous name
            raise FitError(f"{where}: {exc}") from None
        if full in out:
            same = "" if out[full] == n else f" (as {out[full]!r})"
            raise FitError(f"{where}: {n!r} is named twice{same}")
        if full.endswith("_motor.L"):
            raise FitError(f"{where}: {full} is a whole number of control periods and cannot be fitted by gradients; compare fits at fixed delays")
        if full == "platform.g":
            raise FitError(f"{where}: platform.g is gravity, a constant of the model (docs/model.md), not a property of the robot to fit")
        if full.endswith("deg_per_count") or "_control." in full:
            raise FitError(f"{where}: {full} is known to the experimenter (encoder or controller constant) and is not fitted")
        out[full] = n
    stiff = [k for k in _STIFFNESS if k in out]
    if len(stiff) > 1:
        raise FitError(f"{where}: {' and '.join(out[k] for k in stiff)} cannot be fitted together: the beam depends on the product "
                       "E I only, so E and I are inseparable; fit EI (antenna.EI) alone")
    return list(out)
