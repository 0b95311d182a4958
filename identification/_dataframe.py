"""A log from a table in memory: a pandas DataFrame, or a dict of arrays.

pandas is optional (``pip install 'mrhs-jax[pandas]'``): the reader is duck-typed and takes
anything with columns by name (a DataFrame, a dict ``name -> 1-D array``, a NumPy
structured array). The checks and messages are those of the CSV reader
(:mod:`identification._logdata`), with ``row <index label>, column N (name)`` in place of
the file's line and column.
"""

from __future__ import annotations

import json

import numpy as np

from ._logdata import ExperimentLog, Locator, LogError, build_log


class _TableLocator(Locator):
    def __init__(self, source, labels):
        self.source, self.labels = source, labels

    def column(self, j, name):
        return f"{self.source}: column {j + 1} ({name})"

    def cell(self, r, j, name):
        label = self.labels[r] if self.labels is not None and r < len(self.labels) else r
        return f"{self.source}: row {label!r}, column {j + 1} ({name})"


def _columns(table) -> list[str]:
    if hasattr(table, "columns"):
        return [str(c) for c in table.columns]
    if getattr(getattr(table, "dtype", None), "names", None):
        return list(table.dtype.names)
    if hasattr(table, "keys"):
        return [str(c) for c in table.keys()]
    raise LogError(f"a log table must have named columns (a pandas DataFrame or a dict of arrays), got {type(table).__name__}")


def _as_float(col, where: str, labels) -> np.ndarray:
    """A column as float64 (missing values NaN), or :class:`LogError` naming the first bad cell."""
    if getattr(col, "dtype", None) is not None and str(col.dtype).startswith(("datetime", "timedelta")):
        raise LogError(f"{where}: times as {col.dtype}; give seconds from the start, e.g. (df.t - df.t.iloc[0]).dt.total_seconds()")
    if hasattr(col, "to_numpy"):
        try:
            col = col.to_numpy(dtype=np.float64, na_value=np.nan)
        except (TypeError, ValueError):
            col = col.to_numpy(dtype=object)
    arr = np.asarray(col)
    if arr.ndim != 1:
        raise LogError(f"{where}: a column must be one-dimensional, got shape {arr.shape}")
    if arr.dtype.kind in "fiu":
        return arr.astype(np.float64)
    if arr.dtype.kind in "bc":  # float() of a bool or a complex is a value no sensor gave
        kind = {"b": "booleans", "c": "complex numbers"}[arr.dtype.kind]
        raise LogError(f"{where}: the column holds {kind} ({arr.dtype}), not real numbers; give the channel's values in its unit")
    out = np.empty(arr.size)
    for r, v in enumerate(arr):
        if v is None:
            out[r] = np.nan
            continue
        if isinstance(v, (bool, np.bool_, str, bytes, complex, np.complexfloating)):
            label = labels[r] if labels is not None else r
            raise LogError(f"{where}, row {label!r}: {v!r} is not a number")
        try:
            out[r] = float(v)
        except (TypeError, ValueError):
            label = labels[r] if labels is not None else r
            raise LogError(f"{where}, row {label!r}: {v!r} is not a number") from None
    return out


def log_from_dataframe(table, *, units: dict[str, str], meta: dict | None = None, params=None, time: str = "t",
                       source: str = "<DataFrame>") -> ExperimentLog:
    """An :class:`ExperimentLog` from a table of channels.

    **Arguments:**

    - `table`: a pandas DataFrame, a dict ``name -> 1-D array``, or a NumPy structured
      array; one row per sample time, NaN (or None, pandas NA) where a channel has no sample.
      Columns are channel names (docs/logs.md); a column named
      ``"name [unit]"`` carries its unit in the name, as in the CSV header.
    - `units`: the unit of each column, ``{"t": "s", "theta_a": "count", "gamma_c": "N m"}``.
    - `meta`: metadata as in the CSV's ``# key: value`` lines (``control`` may be a dict).
    - `params`: encoder resolutions for columns in counts (default: the shipped parameters).
    - `time`: the name of the time column (put first); `source`: the name used in messages.

    **Returns:** an :class:`ExperimentLog` in SI units.

    **Raises:** :class:`identification.LogError` for what the CSV reader refuses, naming
    `source`, the row label and the column.
    """
    if params is None:
        from mrhs_jax import default_params

        params = default_params()
    cols = _columns(table)
    if time not in cols and not any(c.split("[")[0].strip() == time for c in cols):
        raise LogError(f"{source}: no time column {time!r} (has: {', '.join(cols)})")
    twice = sorted({c for c in cols if cols.count(c) > 1})
    if twice:
        raise LogError(f"{source}: {len(cols) - len(set(cols))} column name(s) appear more than once ({', '.join(map(repr, twice))}); "
                       "give each channel one column")
    names, unit_list, keys = [], [], []
    for c in cols:
        if c.endswith("]") and "[" in c:
            n, u = c[:-1].split("[", 1)
            n, u = n.strip(), u.strip()
            if n in (units or {}) and units[n] != u:
                raise LogError(f"{source}: column {c!r} carries the unit {u!r} in its name, and units= gives {units[n]!r} for {n!r}; "
                               "give the unit once")
        else:
            n = c
            if n not in (units or {}):
                raise LogError(f"{source}: column {n!r} has no unit; give it in units={{{n!r}: ...}} or name the column '{n} [unit]'")
            u = units[n]
        if not isinstance(u, str):
            raise LogError(f"{source}: the unit of {n!r} must be a string such as 'rad', got {u!r}")
        names.append("t" if n == time else n)
        unit_list.append(u)
        keys.append(c)
    extra = set(units or {}) - {n for n in names} - {time} - set(cols)
    if extra:
        raise LogError(f"{source}: units given for columns the table does not have: {', '.join(sorted(extra))}")
    order = [names.index("t")] + [j for j, n in enumerate(names) if n != "t"]
    names, unit_list, keys = [names[j] for j in order], [unit_list[j] for j in order], [keys[j] for j in order]
    index = getattr(table, "index", None)
    labels = list(index) if index is not None and not callable(index) else None
    arrays = [_as_float(table[k], f"{source}: column {j + 1} ({n})", labels) for j, (k, n) in enumerate(zip(keys, names))]
    sizes = {a.size for a in arrays}
    if len(sizes) > 1:
        raise LogError(f"{source}: columns of different lengths ({', '.join(f'{n}: {a.size}' for n, a in zip(names, arrays))})")
    data = np.column_stack(arrays)
    m = {}
    for k, v in (meta or {}).items():
        m[str(k)] = v if isinstance(v, str) else json.dumps(v)
    return build_log(names, unit_list, data, _TableLocator(source, labels), params, meta=m)
