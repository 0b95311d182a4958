"""Text tables as labs write them: UTF-8 files, comma-separated cells, numbers.

Shared by the reference reader (:func:`mrhs_jax.read_reference_csv`) and the log reader
(:func:`identification.read_log`): each error is raised as the caller's error class and
names the file (and the line and column). UTF-8 byte-order marks are dropped (spreadsheets
write one; a file saved twice over, two), UTF-16 and binary files are named as such, a file
larger than the bound is refused before it is read, lines separated by semicolons, tabs,
'|' or spaces get a hint naming the separator.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ._errors import MRHSError

MAX_CELL_CHARS = 64  # no number needs more characters
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_BINARY = {".bag": "a ROS 1 bag: read it with identification.read_bag", ".db3": "a ROS 2 bag: read it with identification.read_bag",
           ".mcap": "a ROS 2 bag: read it with identification.read_bag", ".xlsx": "a spreadsheet: export it as CSV (UTF-8, comma-separated)",
           ".xls": "a spreadsheet: export it as CSV (UTF-8, comma-separated)"}


def read_text(path: Path, what: str, error=MRHSError, max_bytes: int = 512 * 2**20) -> str:
    """The text of a UTF-8 file (a byte-order mark dropped), or `error` naming the file:
    not found, a directory, unreadable, larger than `max_bytes`, or not UTF-8 text."""
    try:
        size = path.stat().st_size
        if path.is_dir():
            raise error(f"{path}: is a directory, not a {what}")
        if size > max_bytes:
            raise error(f"{path}: the {what} is {size / 2**20:.0f} MiB, beyond the {max_bytes / 2**20:.0f} MiB this reader holds in memory")
        data = path.read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise error(f"{path}: the {what} is UTF-16 text (a spreadsheet's 'Unicode text'); save it as CSV UTF-8")
    try:
        text = data.decode("utf-8-sig").lstrip("\ufeff")
    except UnicodeDecodeError as exc:
        hint = _BINARY.get(path.suffix.lower(), "save it as UTF-8 text")
        raise error(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason}); {hint}") from None
    if "\x00" in text:
        raise error(f"{path}: not a text file (it holds NUL bytes); {_BINARY.get(path.suffix.lower(), 'give the CSV file')}")
    return text


def split_cells(text: str, where: str) -> list[str]:
    """The comma-separated cells of a line, stripped, a pair of double quotes removed."""
    cells = [c.strip() for c in text.split(",")]
    return [c[1:-1].strip() if len(c) >= 2 and c[0] == c[-1] == '"' else c for c in cells]


def separator_hint(text: str) -> str:
    if ";" in text:
        return " (the line is separated by ';', as a spreadsheet with a European locale writes it: export with ',' between values and '.' as decimal point)"
    if "\t" in text:
        return " (the line is separated by tabs: export with ',' between values)"
    if "|" in text:
        return " (the line is separated by '|': export with ',' between values)"
    if re.search(r"[\d.]\s+[-+.\d]|\]\s+\w", text.strip()):
        return " (the values are separated by spaces: export with ',' between values)"
    return ""


def parse_number(v: str, where: str, error=MRHSError) -> float:
    """A number (or NaN for an empty cell or ``nan``), or `error` naming `where`."""
    if v == "" or v.lower() == "nan":
        return np.nan
    if len(v) > MAX_CELL_CHARS:
        raise error(f"{where}: a cell of {len(v)} characters is not a number")
    if not _NUMBER.fullmatch(v):
        hint = "; write the decimal point as '.'" if re.fullmatch(r"[+-]?\d+,\d+", v) else separator_hint(v)
        if v.lower().lstrip("+-") in ("inf", "infinity"):
            raise error(f"{where}: {v!r} is not finite (write a missing sample as empty or nan)")
        raise error(f"{where}: {v!r} is not a number{hint}")
    return float(v)


def parse_header(path, lineno: int, text: str, error=MRHSError) -> tuple[list[str], list[str]]:
    """``name [unit]`` cells of a header line."""
    names, units = [], []
    cells = split_cells(text, f"{path}:{lineno}")
    for j, c in enumerate(cells):
        if not (c.endswith("]") and "[" in c):
            raise error(f"{path}:{lineno}: column {j + 1} {c[:60]!r} has no unit; write it as 'name [unit]', e.g. 'gamma_c [N m]'"
                        + separator_hint(text))
        n, u = c[:-1].split("[", 1)
        names.append(n.strip())
        units.append(u.strip())
    if len(cells) == 1 and separator_hint(text):
        raise error(f"{path}:{lineno}: one column only{separator_hint(text)}")
    return names, units


def unique_keys(where: str, error=ValueError):
    """A ``json.loads`` ``object_pairs_hook`` that refuses a key given twice (JSON keeps the
    last silently), raising `error` with `where` and the keys."""
    def hook(pairs):
        names = [k for k, _ in pairs]
        twice = sorted({k for k in names if names.count(k) > 1})
        if twice:
            raise error(f"{where}: {', '.join(twice)} given twice")
        return dict(pairs)

    return hook
