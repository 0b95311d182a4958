"""Profile scans of the static friction levels V_f^S on the exact stick-slip replay.

With exact friction and held voltages, a motor breaks away on the tick at which the held
voltage first exceeds V_f^S: the loss is piecewise constant in V_f^S (zero gradient
almost everywhere), so each is searched on a grid (:func:`profile_scan`), the other
parameters following to first order by variable projection (:func:`projection_basis`);
the plateaus the linearised scan cannot rank are tried for real (:func:`candidates`).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import diffrax
import jax.numpy as jnp
import numpy as np

from mrhs_jax import get_value, set_value
from mrhs_jax.toolkit import resolve_name, unit_of

from ._data import prepare_all
from ._freeset import FreeSet
from ._progress import as_progress
from ._residuals import _RES, _RES_BATCH, _RJ, SimOptions, by_log

# Stage 3: exact stick-slip
# --------------------------------------------------------------------------------------

# Profile-scan grids (factors of the current value, points). The antenna's push rises by
# K_c = 0.45 cu per count of error, so its breakaway plateaus in V_f^S are ~2.5% wide and a
# deep one can be narrower: with 6% spacing the scan missed the right one (loss 3864
# against 2829; docs/identification.md), hence 1.4%.
SCAN_COARSE = (0.75, 1.3, 41)
SCAN_FINE = 0.03  # then +- this factor around the coarse minimum, 11 points
SCAN_FINAL = (0.94, 1.06, 25)  # the interval at the end
SCAN_ROUND = (0.9, 1.1, 15)  # the scans after the start scan (the full window again where this one reaches its edge)
# replays run at once by a scan (threads; each replay is one compiled program)
SCAN_THREADS = max(1, min(4, os.cpu_count() or 1))
# a scan's grid points replayed as one vmapped batch of this many (0: one replay at a time,
# in threads); a round with fewer than SCAN_BATCH_MIN new points replays them one by one
SCAN_BATCH = 16
SCAN_BATCH_MIN = 3
POLISH_ROUND = 4  # LM steps of a candidate fit in the exact stage (from near its optimum: converges in 2-3)


def batch_rows(params, names) -> np.ndarray:
    """The rows of one batch of scan replays at `params`: :data:`SCAN_BATCH` copies of the
    current values of `names` (the batched program's argument; a scan sets its own column)."""
    return np.tile([float(get_value(params, n)) for n in names], (SCAN_BATCH, 1))


def at_once(fn, items) -> list:
    """``[fn(x) for x in items]``, run at once on up to :data:`SCAN_THREADS` threads: for
    independent computations that are loops in Python around compiled programs (which
    release Python's lock while they run); the results in the order of `items`."""
    items = list(items)
    if len(items) < 2 or SCAN_THREADS < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(min(SCAN_THREADS, len(items))) as pool:
        return list(pool.map(fn, items))


def profile_scan(logs, params, name, options: SimOptions, *, sigma=None, channels=None, s2: float = 1.0, basis=None,
                 coarse=SCAN_COARSE, fine=SCAN_FINE, free=None, extend: bool = False, batch_names=None, batch_ready=None, progress=None):
    """The profile of the exact stick-slip replay's loss in `name` (a V_f^S).

    With exact friction and held voltages, a motor breaks away on the tick at which
    |V - Gamma^u / k_t| first exceeds V_f^S: the loss is piecewise constant in V_f^S (its
    gradient is zero almost everywhere) and is searched on a grid instead: log-spaced
    factors `coarse` = (low, high, points) of the current value, then 11 points within
    +-`fine` of the best and 11 within +-`fine`/5 of the best again (every fifth coarse point first: when those are all equal the
    profile is flat and the scan stops there). `basis`: an orthonormal basis Q of the columns of the
    Jacobian of the residuals in the other free parameters; each grid point's loss is
    then minimised over those to first order, 1/2 (|r|^2 - |Q^T r|^2) (variable
    projection): a profile, in which the other parameters follow V_f^S. The estimate is
    the middle of the run of grid points that share the minimum (the current value if it
    is one of them); the interval is the range of grid points whose loss is within
    0.5 s2 of it (the profile-likelihood 1-sigma rule, Delta chi^2 = 1, the noise scaled
    by the reduced chi-square `s2`), ``interval_2sigma`` within 2 s2 (Delta chi^2 = 4).

    **Returns:** dict with ``value``, ``interval`` and ``interval_2sigma`` (lo, hi; None
    at a side where the scan's edge is within it: the data do not bound it there),
    ``grid``, ``loss``, ``replays`` (how many replays the scan ran: a grid point between
    two neighbours with the same loss lies on their plateau and is not replayed). `free`:
    the free set whose compiled residuals evaluate the grid (at z = 0, `name` set in the
    base parameters; default `name` alone): the stage's own, so that a scan compiles
    nothing new. `batch_names`: the parameters that the batched replays of the grid
    (:data:`SCAN_BATCH` at a time, one vmapped program) set per member, `name` among
    them (default `name` alone): the exact stage passes all its V_f^S, so that the scans
    of both motors share one program. `batch_ready`: a callable, false while that program
    is still compiling in the background (the scan then replays one point at a time, the
    same profile to rounding); default always ready. `extend`: when the sparse first
    points fall towards an edge of the window, move the window that way (by its own
    width, up to a factor 4 from the current value) before the full grid: a start far from
    the plateau that the data prefer (smooth stages on a log that does not hold V_f^S can
    leave it far from the truth, a factor 3 on the breakaway test of docs/identification.md).
    """
    v0 = float(get_value(params, name))
    fs = FreeSet.build(params, free or [name])
    loop_opts = options.with_(friction="exact", loop="replay")
    prog = as_progress(progress)
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop="replay")
    z0 = jnp.zeros(len(fs.names))

    def loss_of(r):
        rr = float(r @ r)
        if basis is not None:
            rr -= float(np.sum((basis.T @ r) ** 2))
        return 0.5 * rr

    def loss_at(f):
        return loss_of(np.asarray(by_log(_RES, z0, (fs, set_value(params, name, v0 * f), data, loop_opts, diffrax.ForwardMode()))))

    bnames = tuple(resolve_name(n) for n in (batch_names or [name]))
    col = bnames.index(resolve_name(name))

    def losses_batched(factors):
        """The losses at `factors`, :data:`SCAN_BATCH` replays per call of the vmapped
        program (a short last batch padded with its last point)."""
        out = []
        for a in range(0, len(factors), SCAN_BATCH):
            chunk = factors[a:a + SCAN_BATCH]
            rows = batch_rows(params, bnames)
            rows[:, col] = v0 * np.asarray(chunk + [chunk[-1]] * (SCAN_BATCH - len(chunk)))
            R = np.asarray(by_log(_RES_BATCH, z0, (fs, params, data, loop_opts, diffrax.ForwardMode()), bnames, jnp.asarray(rows), axis=1))
            out += [loss_of(R[k]) for k in range(len(chunk))]
        return out

    def batched():
        return SCAN_BATCH > 1 and (batch_ready is None or batch_ready())

    cache = {}  # one replay per distinct factor (log rounded to 1e-9): (factor, loss)
    replays = [0]

    def key(f):
        return round(math.log(f), 9)

    def evaluate(factors):
        """Replay the `factors` not yet known: :data:`SCAN_BATCH` at a time in one vmapped
        program, or, fewer than :data:`SCAN_BATCH_MIN` of them (or no batching), several at
        once on the CPU's cores (the replays are independent; each is one compiled program
        run, which releases Python's lock; each replay's result does not depend on which
        others run beside it)."""
        new = list({key(f): float(f) for f in factors if key(f) not in cache}.values())
        if not new:
            return
        prog.status(f"profile scan of {name}: {replays[0]} replays, now {v0 * new[0]:.5g} {unit_of(name)}")
        losses = losses_batched(new) if len(new) >= SCAN_BATCH_MIN and batched() else at_once(loss_at, new)
        for f, L in zip(new, losses):
            cache[key(f)] = (f, L)
        replays[0] += len(new)

    def spread(lst, k):
        """`k` points of the sorted run `lst`, evenly spaced (its middle for k = 1), and the
        runs between them."""
        k = max(1, min(k, len(lst)))
        idx = sorted({int(i) for i in np.floor((np.arange(k) + 0.5) * len(lst) / k)})
        cuts = [-1] + idx + [len(lst)]
        return [lst[i] for i in idx], [lst[cuts[j] + 1:cuts[j + 1]] for j in range(len(cuts) - 1)]

    def fill(factors):
        """The losses at `factors`, replaying only where the plateau is not already known: a
        point between two evaluated neighbours whose losses are equal (to 1e-12 relative:
        the same replay) lies on their plateau (each breakaway and stop moves monotonically
        with V_f^S, so equal replays at both ends are equal between) and takes their loss
        unreplayed. The others are replayed by bisection (the middle of each unsettled run
        first, all runs' middles at once), so that one replay can settle a run of points
        on either side; with batching, each round replays up to a batch of points spread
        over the unsettled runs (every point of them where they fit in one batch)."""

        def same(a, b):
            return abs(a - b) <= 1e-12 * max(abs(a), abs(b), 1.0)

        runs = [sorted({key(f): float(f) for f in factors if key(f) not in cache}.values())]
        while runs:
            known = sorted(cache.values())
            open_runs = []
            for lst in runs:
                if not lst:
                    continue
                below = [x for x in known if x[0] < lst[0]]
                above = [x for x in known if x[0] > lst[-1]]
                if below and above and same(below[-1][1], above[0][1]):
                    for f in lst:
                        cache[key(f)] = (f, below[-1][1])
                    continue
                open_runs.append(lst)
            total = sum(len(lst) for lst in open_runs)
            if total >= SCAN_BATCH_MIN and batched():
                # the batch's points over the runs, in proportion to their lengths (one each at least)
                budget = SCAN_BATCH * max(1, math.ceil(len(open_runs) / SCAN_BATCH))
                ks = [len(lst) if total <= budget else max(1, (budget * len(lst)) // total) for lst in open_runs]
            else:
                ks = [1] * len(open_runs)
            middles, nxt = [], []
            for lst, k in zip(open_runs, ks):
                pts, rest = spread(lst, k)
                middles += pts
                nxt += rest
            evaluate(middles)
            runs = nxt
        return [cache[key(f)] for f in factors]

    lo, hi, n = coarse
    tol = 0.01 * s2  # "the same loss": far below the 1-sigma step of 0.5 s2
    full = sorted(set(np.geomspace(lo, hi, n).tolist()) | {1.0})
    # every 5th point first: a breakaway tick is monotone in V_f^S, so a replay that is the
    # same at both ends and between is the same throughout (a flat profile: the data do
    # not hold it) and the rest of the grid is not needed
    pre = full[::5] + ([full[-1]] if (len(full) - 1) % 5 else [])
    evaluate(pre)
    pre_pts = [cache[key(f)] for f in pre]
    flat = max(L for _, L in pre_pts) - min(L for _, L in pre_pts) <= tol
    centre = 1.0
    while extend and not flat:
        pts = sorted(cache.values())
        k = int(np.argmin([L for _, L in pts]))
        if 0 < k < len(pts) - 1:
            break
        step = lo if k == 0 else hi
        if not (0.25 <= centre * step <= 4.0):
            break
        centre *= step
        evaluate([centre * f for f in pre])
    if centre != 1.0:
        full = sorted(set(centre * f for f in full) | {1.0})
    pts = dict(cache) if flat else {key(f): x for f, x in zip(full, fill(full))}
    # refine twice around the best point: +-fine, then +-fine/5 (11 points each); a
    # breakaway test's staircase has plateaus ~0.3% wide (five breakaways, each moving
    # by one tick per ~1% of V_f^S), narrower than one refinement's grid
    for width in [] if flat else (fine, fine / 5):
        fb = min(pts.values(), key=lambda x: x[1])[0]
        window = np.geomspace(fb / (1 + width), fb * (1 + width), 11).tolist()
        for f, x in zip(window, fill(window)):
            pts[key(f)] = x
    grid = [f for f, _ in pts.values()]
    losses = [L for _, L in pts.values()]
    order = np.argsort(grid)
    grid, losses = np.asarray(grid)[order], np.asarray(losses)[order]
    i = int(np.argmin(losses))
    j0 = j1 = i
    while j0 > 0 and losses[j0 - 1] <= losses[i] + tol:
        j0 -= 1
    while j1 < grid.size - 1 and losses[j1 + 1] <= losses[i] + tol:
        j1 += 1
    i1 = int(np.argmin(np.abs(grid - 1.0)))
    value = v0 if losses[i1] <= losses[i] + tol else v0 * math.sqrt(grid[j0] * grid[j1])
    def interval_at(dl):
        within = np.nonzero(losses <= losses[i] + dl)[0]
        a, b = int(within.min()), int(within.max())
        return (v0 * grid[a - 1] if a > 0 else None, v0 * grid[b + 1] if b < grid.size - 1 else None)

    return {"name": name, "value": value, "interval": interval_at(0.5 * s2), "interval_2sigma": interval_at(2.0 * s2),
            "grid": (v0 * grid).tolist(), "loss": losses.tolist(), "at": v0, "replays": replays[0],
            "profiled_over": [] if basis is None else "the other free parameters (first order)"}


def projection_basis(logs, params, free, cols, options, sigma, channels):
    """Orthonormal basis of the columns of d r / d z for the names `cols` at `params`
    (exact replay), from the compiled Jacobian of the free set `free`."""
    fs = FreeSet.build(params, free)
    data = prepare_all(logs, params, channels=channels, sigma=sigma, loop="replay")
    _, J = by_log(_RJ, jnp.zeros(len(fs.names)), (fs, params, data, options, diffrax.ForwardMode()))
    J = np.asarray(J)[:, [fs.names.index(resolve_name(n)) for n in cols]]
    if not np.all(np.isfinite(J)):
        return None
    U, S, _ = np.linalg.svd(J, full_matrices=False)
    return U[:, S > S[0] * 1e-10]


def _iv(iv) -> str:
    lo, hi = iv
    return f"{'unbounded' if lo is None else f'{lo:.4g}'} .. {'unbounded' if hi is None else f'{hi:.4g}'}"


def candidates(prof, width: float, current: float, most: int = 5):
    """Up to `most` plateaus of a profile scan to try for real, as ``(value, loss)``: one per
    plateau within `width` of its minimum (the value the middle of its run of equal
    losses, the loss the scan's, linearised), spread over the range, the plateau of the
    current value left out."""
    g, L = np.asarray(prof["grid"]), np.asarray(prof["loss"])
    tol = 1e-3 * width
    runs, a = [], 0
    for b in range(1, g.size + 1):
        if b == g.size or abs(L[b] - L[a]) > tol:
            runs.append((a, b - 1))
            a = b
    ok = [(math.sqrt(g[a] * g[b]), L[a]) for a, b in runs if L[a] <= L.min() + width and not (g[a] * (1 - 1e-9) <= current <= g[b] * (1 + 1e-9))]
    if len(ok) > most:
        best = min(ok, key=lambda x: x[1])
        idx = np.linspace(0, len(ok) - 1, most - 1).round().astype(int)
        ok = [best] + [ok[i] for i in idx if ok[i] is not best]
    return ok[:most]


def plateau_middle(prof, value: float, tol: float) -> float | None:
    """The middle (geometric) of the run of grid points around `value` whose losses equal
    the loss at `value` within `tol`, where that run is the profile's minimum; else None.

    Every V_f^S on such a run gives the same replay (each breakaway and stop moves
    monotonically with V_f^S), so the data hold it anywhere on the plateau: the middle is
    the estimate. Left at the value the stages arrived with, it sits near the plateau's
    edge on the side they came from, standard errors from a truth at the other edge
    (docs/fit.md, "The exact stage's choices")."""
    g, L = np.asarray(prof["grid"]), np.asarray(prof["loss"])
    i = int(np.argmin(np.abs(g - value)))
    if L[i] > L.min() + tol:
        return None
    a = b = i
    while a > 0 and abs(L[a - 1] - L[i]) <= tol:
        a -= 1
    while b < g.size - 1 and abs(L[b + 1] - L[i]) <= tol:
        b += 1
    return float(math.sqrt(g[a] * g[b]))


def loss_near(prof, value: float) -> float:
    """The profile scan's (linearised) loss at the grid point nearest `value`."""
    g = np.asarray(prof["grid"])
    return float(np.asarray(prof["loss"])[int(np.argmin(np.abs(g - value)))])

