"""Each channel of a log against what the others and the geometry predict.

The per-value checks of :mod:`identification._logdata` catch a value no robot gives; a
channel written in the wrong unit (metres under an 'mm' header, radians under 'deg', the
torque in N m under 'mN m') often gives values that are each plausible. What gives it away
is its relation to the other channels, which the model fixes:

- h_b against the wheel encoder, eq. (2): h_b = R + e sin(theta_w + varphi), up to the
  capture's origin (and a term in the rolled distance for a frame rotated in the plane);
- the tip (p_t, h_t) at the rod's length L from the antenna's axle on each sample, eqs.
  (4)-(5), and its direction from the axle turning with theta_a;
- each encoder against its reference (the closed loop tracks it), p_b against p_b_ref;
- Gamma_c against the rigid rod's base moment, rho g L^2/2 cos theta_a + rho L^3/3
  theta_a'' (the rod's static moment and its inertia; the modes add a ring about it);
- the applied voltages within the controllers' saturation V_sat (Table II).

A relation is tested only where the data carry it (a wheel that turns, an antenna that
swings); each is a gain (least squares, with an intercept) that must lie within
:data:`GAIN` of 1. The refusal names the channel, the check and the unit under which the
channel fits, where one does.
"""

from __future__ import annotations

import numpy as np

GAIN = (1 / 3, 3.0)  # a channel's gain on its prediction outside this: refused
TIP_BAND = 0.15  # the tip's distance from the axle within this fraction of L ...
TIP_SHARE = 0.9  # ... on at least this share of the samples with all four positions
SAT_MARGIN = 1.05  # an applied voltage beyond this times V_sat: refused
# the least excitation for which each relation is tested
HB_MIN_M = 3e-3  # e (sin(theta_w + varphi)) spanning 3 mm: the wheel turned about half a turn
ANGLE_MIN_RAD = np.deg2rad(3.0)  # the antenna (and its reference) swinging 3 deg
WHEEL_MIN_RAD = 1.0  # the wheel's reference turning 1 rad (27 mm rolled)
PB_MIN_M = 0.02  # p_b_ref spanning 20 mm
TORQUE_MIN_NM = 1e-3  # the rigid rod's base moment spanning 1 mN m
# the units a channel of each dimension is most often written in by mistake (SI factor)
_ALT = {"length": {"m": 1.0, "mm": 1e-3}, "angle": {"rad": 1.0, "deg": np.pi / 180},
        "torque": {"N m": 1.0, "mN m": 1e-3}}


def _at(t, x, tq):
    """`x` (NaN where not sampled) at the times `tq`, linearly between its samples."""
    ok = np.isfinite(x)
    return np.interp(tq, t[ok], x[ok])


def _gain(y, x, *extra):
    """Least-squares coefficient of `x` in y ~ c + k x (+ the `extra` regressors)."""
    A = np.column_stack([np.ones_like(x), x, *extra])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return float(coef[1])


def _fits(k) -> bool:
    return GAIN[0] <= k <= GAIN[1]


def _unit_hint(name, k, units, dims) -> str:
    """'; read in deg it fits: ...' where another unit of the channel's dimension brings the
    gain `k` (of the channel in its written unit) within :data:`GAIN`."""
    u = units.get(name)
    table = _ALT.get(dims.get(name))
    if not table or u not in table:
        return ""
    for alt, f in table.items():
        if alt != u and _fits(k * f / table[u]):
            return f"; read in {alt} it fits: write its unit in the header as '{name} [{alt}]'"
    return ""


def check_cross_channels(data: dict, t: np.ndarray, units: dict, dims: dict, source: str, params, error) -> None:
    """Raise `error` (the log reader's error type) naming the channel and the check where a
    channel disagrees with the others beyond what the model allows; see the module's text.
    `data` in SI units on the rows `t`; `dims` the dimension of each channel."""
    if params is None:
        return
    trusted = set()  # channels a relation has confirmed: a later mismatch is the other channel's
    if "p_b" in data and "theta_w" in data and float(params.platform.R) * np.ptp(data["theta_w"][np.isfinite(data["theta_w"])]) >= PB_MIN_M:
        trusted.add("p_b")  # the reader's travel check has held p_b against the rolled distance
    for check in (_platform_height, _tip, _tip_direction, _tracking, _torque, _saturation):
        msg = check(data, t, units, dims, params, trusted)
        if msg:
            raise error(f"{source}: {msg}")


def _rows(data, *names):
    """The rows where every channel of `names` is sampled."""
    if not all(n in data for n in names):
        return None
    ok = np.logical_and.reduce([np.isfinite(data[n]) for n in names])
    return ok if np.count_nonzero(ok) >= 10 else None


def _platform_height(data, t, units, dims, params, trusted):
    ok = _rows(data, "h_b")
    if ok is None or "theta_w" not in data or np.count_nonzero(np.isfinite(data["theta_w"])) < 10:
        return None
    pl = params.platform
    th = _at(t, data["theta_w"], t[ok])
    pred = float(pl.e) * np.sin(th + float(pl.varphi))
    if np.ptp(pred) < HB_MIN_M:
        return None
    k = _gain(data["h_b"][ok], pred, float(pl.R) * th)
    if _fits(k):
        trusted.update(("h_b", "theta_w"))
        return None
    return (f"column h_b: by eq. (2) the platform's height follows the wheel, h_b = R + e sin(theta_w + varphi), which spans "
            f"{np.ptp(pred) * 1e3:.3g} mm over this log (e = {float(pl.e) * 1e3:.3g} mm), but h_b moves with it {k:.3g} times as much"
            + (_unit_hint("h_b", k, units, dims) or "; check h_b's unit and which marker it records, platform.e and platform.varphi, and "
               "the wheel encoder's resolution wheel_motor.deg_per_count"))


def tip_from_axle(pb, hb, pt, ht, params):
    """The tip's offset (dx, dz) in m from the antenna's axle r_b + d [cos alpha, sin alpha]
    (eq. (4)), from the captured platform and tip."""
    pl = params.platform
    return pt - (pb + float(pl.d) * np.cos(float(pl.alpha))), ht - (hb + float(pl.d) * np.sin(float(pl.alpha)))


def _tip_distance(data, rows, params, scale=None):
    x = [data[n][rows] * (scale.get(n, 1.0) if scale else 1.0) for n in ("p_b", "h_b", "p_t", "h_t")]
    dx, dz = tip_from_axle(*x, params)
    return np.hypot(dx, dz), dx, dz


def _tip_share(dist, L):
    return float(np.mean(np.abs(dist / L - 1) <= TIP_BAND))


def _tip(data, t, units, dims, params, trusted):
    ok = _rows(data, "p_b", "h_b", "p_t", "h_t")
    if ok is None:
        return None
    L = float(params.antenna.L)
    dist, *_ = _tip_distance(data, ok, params)
    share = _tip_share(dist, L)
    if share >= TIP_SHARE:
        return None
    msg = (f"columns p_b, h_b, p_t, h_t: by eqs. (4)-(5) the tip is about L = {L * 1e3:.4g} mm from the antenna's axle, but it is "
           f"within {TIP_BAND:.0%} of that on {share:.0%} of the {np.count_nonzero(ok)} rows with all four "
           f"(distance {np.percentile(dist, 5) * 1e3:.4g} to {np.percentile(dist, 95) * 1e3:.4g} mm, 5th to 95th percentile)")
    for n in ("p_t", "h_t", "h_b", "p_b"):
        table = _ALT["length"]
        u = units.get(n)
        if u not in table:
            continue
        for alt, f in table.items():
            if alt != u and _tip_share(_tip_distance(data, ok, params, {n: f / table[u]})[0], L) >= TIP_SHARE:
                return msg + f"; read {n} in {alt} it fits: write its unit in the header as '{n} [{alt}]'"
    return msg + "; check each position's unit, which marker each column records, and antenna.L (pass the robot's own parameters)"


def _tip_direction(data, t, units, dims, params, trusted):
    ok = _rows(data, "p_b", "h_b", "p_t", "h_t")
    if ok is None or "theta_a" not in data or np.count_nonzero(np.isfinite(data["theta_a"])) < 10:
        return None
    th = _at(t, data["theta_a"], t[ok])
    if np.ptp(th) < ANGLE_MIN_RAD:
        return None

    def turn(scale=None, th=th):
        _, dx, dz = _tip_distance(data, ok, params, scale)
        return _gain(np.unwrap(np.arctan2(dz, dx)), th)

    k = turn()
    if _fits(k):
        trusted.update(("theta_a", "p_t", "h_t"))
        return None
    msg = (f"columns p_t, h_t and theta_a: by eqs. (4)-(5) the tip's direction from the antenna's axle turns with theta_a, "
           f"but it turns {k:.3g} rad per rad of theta_a (theta_a spans {np.ptp(th):.3g} rad)")
    table = _ALT["length"]
    for n in ("h_t", "p_t"):
        u = units.get(n)
        for alt, f in table.items():
            if u in table and alt != u and _fits(turn({n: f / table[u]})):
                return msg + f"; read {n} in {alt} it fits: write its unit in the header as '{n} [{alt}]'"
    hint = _unit_hint("theta_a", 1 / k if k else np.inf, units, dims)
    return msg + (hint or "; check the units of p_t, h_t and theta_a (antenna_motor.deg_per_count for counts)")


def _tracking(data, t, units, dims, params, trusted):
    for enc, ref, least in (("theta_a", "theta_a_ref", ANGLE_MIN_RAD), ("theta_w", "theta_w_ref", WHEEL_MIN_RAD),
                            ("p_b", "p_b_ref", PB_MIN_M)):
        ok = _rows(data, ref)
        if ok is None or enc not in data or np.count_nonzero(np.isfinite(data[enc])) < 10:
            continue
        r = data[ref][ok]
        y = _at(t, data[enc], t[ok])
        if max(np.ptp(r), np.ptp(y)) < least:
            continue
        k = _gain(y, r) if np.ptp(r) >= np.ptp(y) else 1 / _gain(r, y)
        if _fits(k):
            trusted.add(enc)
            continue
        si = "m" if dims[ref] == "length" else "rad"
        msg = (f"columns {enc} and {ref}: the closed loop tracks its reference, which spans {np.ptp(r):.4g} {si}, but {enc} "
               f"follows it {k:.3g} times as much")
        inv = 1 / k if k else np.inf
        hint = _unit_hint(ref, inv, units, dims) if enc in trusted else (_unit_hint(enc, k, units, dims) or _unit_hint(ref, inv, units, dims))
        if not hint and units.get(enc) == "count":
            motor = "wheel_motor" if enc == "theta_w" else "antenna_motor"
            hint = f"; check the encoder's resolution {motor}.deg_per_count in the parameters"
        return msg + (hint or f"; check the units of {enc} and {ref}")
    return None


def _torque(data, t, units, dims, params, trusted):
    ok = _rows(data, "gamma_c")
    if ok is None or "theta_a" not in data:
        return None
    src = "theta_a_ref" if "theta_a_ref" in data and np.count_nonzero(np.isfinite(data["theta_a_ref"])) >= 10 else "theta_a"
    tk = np.isfinite(data[src])
    ts, th = t[tk], data[src][tk]
    if th.size < 10:
        return None
    if src == "theta_a":  # the encoder's quantised angle, smoothed over 50 ms before it is differentiated
        w = max(1, int(round(0.05 / np.median(np.diff(ts)))))
        th = np.convolve(th, np.ones(w) / w, mode="same")
    acc = np.gradient(np.gradient(th, ts), ts)
    a = params.antenna
    rho, L, g = float(a.rho), float(a.L), float(params.platform.g)
    pred = rho * g * L ** 2 / 2 * np.cos(th) + rho * L ** 3 / 3 * acc
    pred = np.interp(t[ok], ts, pred)
    if np.ptp(np.percentile(pred, [1, 99])) < TORQUE_MIN_NM:
        return None
    k = _gain(data["gamma_c"][ok], pred)
    if _fits(k):
        return None
    return (f"column gamma_c: the rigid rod's base moment, rho g L^2/2 cos theta_a + rho L^3/3 theta_a'' (antenna.rho = "
            f"{rho:.4g} kg/m, L = {L * 1e3:.4g} mm), spans {np.ptp(pred) * 1e3:.3g} mN m over this log, but gamma_c follows it "
            f"{k:.3g} times as much" + (_unit_hint("gamma_c", k, units, dims) or "; check gamma_c's unit and sign, and antenna.rho"))


def _saturation(data, t, units, dims, params, trusted):
    for ch, ctrl in (("V_w", "wheel_control"), ("V_a", "antenna_control")):
        if ch not in data:
            continue
        v = np.abs(data[ch][np.isfinite(data[ch])])
        sat = float(getattr(params, ctrl).V_sat)
        if v.size and v.max() > SAT_MARGIN * sat:
            return (f"column {ch}: the applied voltage reaches {v.max():.5g} cu, {v.max() / sat:.3g} times the controller's "
                    f"saturation {ctrl}.V_sat = {sat:.5g} cu (Table II), which no command exceeds; check the column's scale, "
                    f"or give the drive's own V_sat ('# control:' line or the parameters)")
    return None
