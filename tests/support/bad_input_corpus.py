"""A corpus of malformed (and a few valid) inputs, as a lab produces them by accident.

``cases()`` returns :class:`Case` objects, each with a class name, the entry point it goes
through (``log``: :func:`identification.read_log`; ``params``: :func:`mrhs_jax.load_params`;
``reference``: :func:`mrhs_jax.read_reference_csv`; ``cli``: ``mrhs_cli.main``), how to
write its files into a folder, and the expected outcome: refused with words the message
must contain, or accepted. Run as a script, it writes the corpus into a folder and prints
its size per class::

    python tests/support/bad_input_corpus.py /tmp/corpus
"""

from __future__ import annotations

import dataclasses
import sys
from collections import Counter
from pathlib import Path

LOG_HEADER = "t [s],theta_a [count],gamma_c [N m],p_b [mm]"
LOG_ROWS = "0.00,0,0.0058,0.0\n0.01,1,0.0059,0.1\n0.02,2,0.0057,0.2\n"
GOOD_LOG = f"# format: mrhs-log 1\n{LOG_HEADER}\n{LOG_ROWS}"
REF_HEADER = "t [s],p_b [m],theta_a [deg]"
GOOD_REF = f"{REF_HEADER}\n0.0,0.0,0.0\n0.5,0.001,1.0\n1.0,0.002,2.0\n"


@dataclasses.dataclass
class Case:
    """One input: `files` (name -> text or bytes; a name ending in ``/`` is a folder) and
    `args` (for ``cli``: the argument list, ``{d}`` standing for the folder; otherwise the
    file name of the input). `words`: what the message must contain (``{d}`` expanded);
    `accept`: a valid input; `setup`: ``"no_matplotlib"`` hides matplotlib."""

    cls: str
    entry: str
    files: dict
    args: object
    words: tuple = ()
    accept: bool = False
    setup: str = ""
    names_file: bool = True  # the message names the input file
    outputs: tuple = ()  # files (under the folder) that must not exist afterwards

    @property
    def id(self) -> str:
        return self.cls


def _log(cls, text, *words, accept=False, name="log.csv", names_file=True):
    return Case(cls, "log", {name: text}, name, tuple(words), accept, names_file=names_file)


def _par(cls, text, *words, accept=False, name="p.toml"):
    return Case(cls, "params", {name: text}, name, tuple(words), accept)


def _ref(cls, text, *words, accept=False, name="ref.csv"):
    return Case(cls, "reference", {name: text}, name, tuple(words), accept)


def _cli(cls, args, *words, files=None, accept=False, setup="", outputs=("out.csv",), names_file=False):
    return Case(cls, "cli", dict(files or {}), ["--no-cache", *args], tuple(words), accept, setup, names_file, tuple(outputs))


def log_cases():
    c = []
    h, rows = LOG_HEADER, LOG_ROWS
    # files that are no logs
    c.append(Case("log/directory", "log", {"log.csv/": None}, "log.csv", ("is a directory",)))
    c.append(Case("log/missing", "log", {}, "log.csv", ("not found",)))
    c.append(_log("log/empty-file", "", "no header line"))
    c.append(_log("log/blank-lines-only", "\n\n  \n", "no header line"))
    c.append(_log("log/comments-only", "# format: mrhs-log 1\n# label: x\n", "no header line"))
    c.append(_log("log/header-only", f"{h}\n", "no data rows"))
    c.append(_log("log/time-only", "t [s]\n0.0\n0.01\n", ":1:", "only column"))
    c.append(_log("log/trailing-comma-header", f"{h},\n{rows}", ":1:", "column 5", "has no unit"))
    c.append(_log("log/unicode-minus", f"{h}\n0.0,\u22121,0,0\n", ":2:", "not a number"))
    c.append(_log("log/header-only-crlf", f"{h}\r\n\r\n", "no data rows"))
    c.append(_log("log/undecodable-latin1", f"# label: caf\xe9\n{h}\n{rows}".encode("latin-1"), "not a UTF-8 text file"))
    c.append(_log("log/undecodable-binary", bytes(range(256)) * 4, "not a UTF-8 text file"))
    c.append(_log("log/utf16-spreadsheet", f"{h}\n{rows}".encode("utf-16"), "UTF-16"))
    c.append(_log("log/nul-bytes", f"{h}\n0.0,0\x00,0,0\n", "NUL"))
    c.append(_log("log/ros-bag-given-as-csv", b"#ROSBAG V2.0\n\xff\xfe\x00\x01" * 8, "read_bag", name="run.bag"))
    c.append(_log("log/xlsx-given-as-csv", b"PK\x03\x04\x14\x00\x06\x00\x08\x00\xa1\xb2" * 4, "export it as CSV", name="run.xlsx"))
    # huge cells
    c.append(_log("log/huge-cell-data", f"{h}\n0.0,{'1' * 200_000},0,0\n", ":2:", "column 2 (theta_a)", "200000 characters"))
    c.append(_log("log/huge-cell-data-digits-exp", f"{h}\n0.0,0,{'9' * 70}e1,0\n", ":2:", "column 3 (gamma_c)", "characters"))
    c.append(_log("log/huge-cell-header", f"t [s],{'x' * 200_000}\n0.0,1\n", ":1:", "column 2", "has no unit"))
    c.append(_log("log/huge-line-no-commas", f"{h}\n{'0' * 300_000}\n", ":2:", "1 values"))
    # separators and decimal commas from European spreadsheets
    c.append(_log("log/semicolon-separated", h.replace(",", ";") + "\n0,00;0;0,0058;0,0\n", ":1:", "';'", "European"))
    c.append(_log("log/tab-separated", h.replace(",", "\t") + "\n0.0\t0\t0.0058\t0.0\n", ":1:", "tabs"))
    c.append(_log("log/pipe-separated", h.replace(",", "|") + "\n0.0|0|0.0058|0.0\n", ":1:", "separated by '|'"))
    c.append(_log("log/space-separated", h.replace(",", " ") + "\n0.0 0 0.0058 0.0\n", ":1:", "separated by spaces"))
    c.append(_log("log/pipe-row-under-comma-header", f"{h}\n0.0|1|0.0058|0.1\n", ":2:", "separated by '|'"))
    c.append(_log("log/decimal-comma-in-row", f"{h}\n0,01,1,0.0058,0.1\n", ":2:", "5 values", "4 columns"))
    c.append(_log("log/semicolon-row-under-comma-header", f"{h}\n0.0;1;0.0058;0.1\n", ":2:", "';'"))
    # header
    c.append(_log("log/no-unit", "t [s],theta_a\n0.0,1\n", ":1:", "column 2", "has no unit"))
    c.append(_log("log/no-unit-time", "t,theta_a [count]\n0.0,1\n", ":1:", "column 1", "has no unit"))
    c.append(_log("log/time-not-first", "theta_a [count],t [s]\n1,0.0\n", ":1:", "first column must be the time"))
    for ch in ("theta_c", "Theta_a", "gamma", "x", "tip_z"):
        c.append(_log(f"log/unknown-channel-{ch}", f"t [s],{ch} [m]\n0.0,1\n", ":1:", "column 2", f"'{ch}'", "not a known channel"))
    c.append(_log("log/duplicate-column", "t [s],theta_a [count],theta_a [deg]\n0.0,1,2\n", ":1:", "column 3", "appears twice"))
    c.append(_log("log/duplicate-time-column", "t [s],t [s]\n0.0,0.0\n", ":1:", "column 2", "not a known channel"))
    for ch, u in (("gamma_c", "furlong"), ("theta_a", "rad/s"), ("p_b", ""), ("V_w", "V"), ("t", "h"), ("h_t", "inch")):
        c.append(_log(f"log/unknown-unit-{ch}-{u or 'empty'}", f"t [s],{ch} [{u}]\n0.0,1\n" if ch != "t" else f"t [{u}],theta_a [count]\n0.0,1\n",
                      ":1:", "unknown unit"))
    for ch, u, a, b in (("gamma_c", "mm", "length", "torque"), ("p_b", "deg", "angle", "length"), ("theta_a", "N m", "torque", "angle"),
                        ("h_b", "kg", "mass", "length"), ("t", "m", "length", "time")):
        text = f"t [s],{ch} [{u}]\n0.0,1\n" if ch != "t" else f"t [{u}],theta_a [count]\n0.0,1\n"
        c.append(_log(f"log/wrong-dimension-{ch}-{u.replace(' ', '')}", text, ":1:", a, b))
    for ch in ("p_b", "gamma_c", "V_a"):
        c.append(_log(f"log/count-unit-for-{ch}", f"t [s],{ch} [count]\n0.0,1\n", ":1:", "only for encoder angles"))
    # cells
    c.append(_log("log/time-missing", f"{h}\n0.0,0,0,0\n,1,0,0\n", ":3:", "column 1 (t)", "missing"))
    c.append(_log("log/time-nan", f"{h}\n0.0,0,0,0\nnan,1,0,0\n", ":3:", "column 1 (t)", "missing"))
    for v in ("inf", "-inf", "Infinity", "+inf", "INF"):
        c.append(_log(f"log/non-finite-cell-{v}", f"{h}\n0.0,0,{v},0\n", ":2:", "column 3 (gamma_c)", "not finite"))
    c.append(_log("log/non-finite-time", f"{h}\n0.0,0,0,0\ninf,0,0,0\n", ":3:", "column 1 (t)", "not finite"))
    for v in ("abc", "1_000", "0x10", "1.2.3", "--1", "1e", "NA", "null", "1 2", "½", "1e5000x"):
        c.append(_log(f"log/not-a-number-{v}", f"{h}\n0.0,{v},0,0\n", ":2:", "column 2 (theta_a)", "not a number"))
    c.append(_log("log/decimal-comma-quoted", f'{h}\n0.0,"1,5",0,0\n', ":2:", "values"))
    c.append(_log("log/overflow-exponent", f"{h}\n0.0,0,1e999,0\n", ":2:", "column 3 (gamma_c)", "not finite"))
    c.append(_log("log/row-too-long", f"{h}\n0.0,1,2,3,4\n", ":2:", "5 values", "4 columns"))
    c.append(_log("log/row-too-short", f"{h}\n0.0,1\n", ":2:", "2 values", "4 columns"))
    # times
    c.append(_log("log/duplicate-time", f"{h}\n0.0,0,0,0\n0.01,1,0,0\n0.01,2,0,0\n", ":4:", "column 1 (t)", "does not increase"))
    c.append(_log("log/decreasing-time", f"{h}\n0.0,0,0,0\n0.02,1,0,0\n0.01,2,0,0\n", ":4:", "does not increase"))
    c.append(_log("log/epoch-time", f"{h}\n1718000000.00,0,0,0\n1718000000.01,1,0,0\n", ":2:", "column 1 (t)", "start of the experiment"))
    c.append(_log("log/time-in-ms-huge", "t [ms],theta_a [count]\n0,0\n1e10,1\n", ":3:", "beyond"))
    # plausibility in every unit
    for name, unit, v, line, words in (
        ("theta_a-rad-45", "theta_a [rad]", "45.0", 3, ("degrees", "'theta_a [deg]'")),
        ("p_t-m-474", "p_t [m]", "474.0", 3, ("millimetres", "'p_t [mm]'")),
        ("gamma_c-Nm-5.8", "gamma_c [N m]", "5.8", 3, ("millinewton", "'gamma_c [mN m]'")),
        ("theta_a-deg-1e5", "theta_a [deg]", "1e5", 3, ("implausible", "100000 deg")),
        ("theta_a-count--1e9", "theta_a [count]", "-1e9", 3, ("implausible",)),
        ("p_b-mm-1e308", "p_b [mm]", "1e308", 3, ("implausible",)),
        ("p_t-km-1e308", "p_t [km]", "1e308", 3, ("implausible",)),
        ("h_b-cm-1e4", "h_b [cm]", "1e4", 3, ("implausible",)),
        ("theta_w-count-1e12", "theta_w [count]", "1000000000000", 3, ("implausible",)),
        ("gamma_c-Nmm-1e7", "gamma_c [N mm]", "1e7", 3, ("implausible",)),
        ("V_w-cu-1e9", "V_w [cu]", "1e9", 3, ("implausible",)),
        ("theta_a_ref-deg-720", "theta_a_ref [deg]", "720", 3, ("implausible",)),
        ("p_b_ref-m-1e3", "p_b_ref [m]", "1000", 3, ("implausible",)),
    ):
        col = unit.split(" [")[0]
        c.append(_log(f"log/implausible-{name}", f"t [s],{unit}\n0.0,0\n0.01,{v}\n", f":{line}:", f"column 2 ({col})", *words))
    # the platform and the tip captured: the tip about L = 474 mm from the axle (eqs. (4)-(5));
    # tests/test_log.py reads the same rows in the right units
    pos = "t [s],p_b [mm],h_b [mm],p_t [mm],h_t [mm]\n"
    rows_m = "0.00,0.0,0.0222,0.6161,0.0822\n0.01,0.0001,0.0222,0.6162,0.0823\n0.02,0.0002,0.0223,0.6164,0.0821\n"
    c.append(_log("log/positions-m-under-mm", pos + rows_m, "p_b, h_b, p_t, h_t", "474 mm long", "read as metres", "'p_t [m]'"))
    c.append(_log("log/positions-tip-is-the-platform", pos + "0.00,0.0,22.2,0.0,22.2\n0.01,0.1,22.2,0.1,22.2\n0.02,0.2,22.3,0.2,22.3\n",
                  "p_b, h_b, p_t, h_t", "156 mm from the antenna's axle", "which marker"))
    # the platform rolled 200 mm by the wheel encoder (R = 27.2 mm, eq. (1)), its p_b in metres under a 'mm' header
    roll = "t [s],theta_w [rad],p_b [mm]\n" + "".join(f"{0.01 * k:.2f},{-7.353 * k / 4:.6g},{0.05 * k:.6g}\n" for k in range(5))
    c.append(_log("log/p_b-m-under-mm", roll, "columns theta_w and p_b", "rolls the platform 200 mm", "'p_b [m]'"))
    for name, unit, v in (("theta_a", "theta_a [count]", "12.5"), ("theta_w", "theta_w [count]", "0.3"), ("theta_a_ref", "theta_a_ref [count]", "-7.25")):
        c.append(_log(f"log/fractional-count-{name}", f"t [s],{unit}\n0.0,0\n0.01,{v}\n", ":3:", f"column 2 ({name})", "whole number"))
    # metadata
    for fmt in ("mrhs-log 2", "mrhs-log", "rosbag2 csv export", "mrhs-log 1.1", "MRHS-LOG 1"):
        c.append(_log(f"log/format-{fmt.replace(' ', '_')}", f"# format: {fmt}\n{h}\n{rows}", ":1:", "format", "mrhs-log 1"))
    for key in ("control", "format", "fit"):
        val = {"control": '{"wheel_control.Vf_min": 0}', "format": "mrhs-log 1", "fit": "exact-only"}[key]
        c.append(_log(f"log/{key}-line-after-header", f"{h}\n# {key}: {val}\n{rows}", ":2:", f"'# {key}:'", "after the header"))
        c.append(_log(f"log/{key}-line-between-rows", f"{h}\n0.0,0,0,0\n# {key}: {val}\n0.01,1,0,0\n", ":3:", "after the header"))
    for name, val, words in (("bad-json", "{wheel_control.Vf_min: 0}", ("not valid JSON",)),
                             ("unknown-name", '{"wheel_control.nope": 0}', ("unknown parameter",)),
                             ("plant-parameter", '{"wheel_motor.A": 1.0}', ("not a controller constant",)),
                             ("out-of-range", '{"wheel_control.Vf_min": -5}', ("outside physics",)),
                             ("wrong-unit", '{"wheel_control.e_min": {"value": 1, "unit": "mm"}}', ("length", "angle")),
                             ("not-an-object", "[1, 2]", ("must be an object",)),
                             ("duplicate-key", '{"wheel_control.Vf_min": 0, "wheel_control.Vf_min": 10}', ("wheel_control.Vf_min given twice",)),
                             ("push-above-saturation", '{"wheel_control.Vf_min": 5000}', ("wheel_control.Vf_min = 5000 cu", "above the saturation"))):
        c.append(_log(f"log/control-{name}", f"# control: {val}\n{h}\n{rows}", ":1:", "control", *words))
    for typo in ("fomat", "controls", "fiit", "synthetik"):
        c.append(_log(f"log/metadata-typo-{typo}", f"# {typo}: x\n{h}\n{rows}", ":1:", "did you mean"))
    c.append(_log("log/metadata-twice", f"# fit: exact-only\n# fit: all\n{h}\n{rows}", ":2:", "given twice"))
    for mark in ("exact-ony", "all", "smooth-only"):  # a typo would change the fit silently
        c.append(_log(f"log/fit-mark-{mark}", f"# fit: {mark}\n{h}\n{rows}", ":1:", "not a mark the fit knows", "exact-only"))
    c.append(_log("log/fit-mark-ok-case", f"# fit: Exact-Only\n{h}\n{rows}", accept=True))
    # channels without a sample
    c.append(_log("log/all-empty-gamma_c", f"{h}\n0.0,0,,0\n0.01,1,,0.1\n0.02,2,nan,0.2\n", ":1:", "column 3 (gamma_c)", "no samples"))
    c.append(_log("log/all-nan-theta_a", f"{h}\n0.0,nan,0,0\n0.01,NaN,0,0.1\n", ":1:", "column 2 (theta_a)", "no samples"))
    # valid variants: accepted (the test compares them with GOOD_LOG)
    c.append(_log("log/ok-plain", GOOD_LOG, accept=True))
    c.append(_log("log/ok-utf8-bom", "\ufeff" + GOOD_LOG, accept=True))
    c.append(_log("log/ok-bom-on-header", "\ufeff" + f"{h}\n{rows}", accept=True))
    c.append(_log("log/ok-crlf", GOOD_LOG.replace("\n", "\r\n"), accept=True))
    c.append(_log("log/ok-cr-only", GOOD_LOG.replace("\n", "\r"), accept=True))
    c.append(_log("log/ok-two-utf8-boms", "\ufeff\ufeff" + GOOD_LOG, accept=True))
    c.append(_log("log/ok-bom-crlf", "\ufeff" + GOOD_LOG.replace("\n", "\r\n"), accept=True))
    c.append(_log("log/ok-quoted-header", "# format: mrhs-log 1\n" + ",".join(f'"{x}"' for x in h.split(",")) + "\n" + rows, accept=True))
    c.append(_log("log/ok-spaces-and-blank-lines", "# format: mrhs-log 1\n\n" + h.replace(",", " , ") + "\n" + rows.replace(",", ", ") + "\n\n", accept=True))
    c.append(_log("log/ok-comment-after-header", f"# format: mrhs-log 1\n{h}\n# battery swapped here\n{rows}", accept=True))
    c.append(_log("log/ok-time-in-ms", "# format: mrhs-log 1\nt [ms],theta_a [count],gamma_c [mN m],p_b [m]\n0,0,5.8,0.0\n10,1,5.9,0.0001\n20,2,5.7,0.0002\n",
                  accept=True))
    return c


PAPER_LIKE = Path(__file__).resolve().parents[2] / "data" / "logs" / "paper_like_synthetic.csv"


def _rescaled(channel, factor, unit=None):
    """The shipped paper-like log with one column's values times `factor` and, with `unit`,
    its header's unit replaced: one channel in the wrong unit, the others right."""
    lines = PAPER_LIKE.read_text().splitlines(keepends=True)
    i = next(k for k, line in enumerate(lines) if not line.startswith("#"))
    head = lines[i].rstrip("\n").split(",")
    j = next(k for k, h in enumerate(head) if h.split(" [")[0] == channel)
    if unit:
        head[j] = f"{channel} [{unit}]"
    out = lines[:i] + [",".join(head) + "\n"]
    for line in lines[i + 1:]:
        cells = line.rstrip("\n").split(",")
        if cells[j] not in ("", "nan"):
            cells[j] = repr(float(cells[j]) * factor)
        out.append(",".join(cells) + "\n")
    return "".join(out)


def cross_channel_cases():
    """A single channel of a real-sized log in the wrong unit, each value plausible alone:
    refused by its relation to the other channels (identification/_plausibility.py), the
    message naming the channel, the check and the unit that fits."""
    rad_per_count_a = 0.007 * 3.141592653589793 / 180  # antenna encoder (Table II), as the log's counts
    c = []  # (the shipped log itself is read, accepted, by tests/test_log.py and the fits)
    for name, args, words in (
        ("h_b-m-under-mm", ("h_b", 1e-3), ("column h_b", "eq. (2)", "'h_b [m]'")),
        ("p_t-m-under-mm", ("p_t", 1e-3), ("p_b, h_b, p_t, h_t", "within 15%", "'p_t [m]'")),
        ("h_t-m-under-mm", ("h_t", 1e-3), ("p_t, h_t and theta_a", "turns with theta_a", "'h_t [m]'")),
        ("gamma_c-Nm-under-mNm", ("gamma_c", 1.0, "mN m"), ("column gamma_c", "rho g L^2/2 cos theta_a", "'gamma_c [N m]'")),
        ("theta_a-rad-under-deg", ("theta_a", rad_per_count_a, "deg"), ("theta_a and theta_a_ref", "tracks its reference", "'theta_a [rad]'")),
        ("theta_a_ref-rad-under-deg", ("theta_a_ref", 1.0, "deg"), ("theta_a and theta_a_ref", "'theta_a_ref [rad]'")),
        ("theta_w_ref-deg-under-rad", ("theta_w_ref", 57.29577951308232), ("theta_w and theta_w_ref", "'theta_w_ref [deg]'")),
        ("p_b_ref-mm-under-m", ("p_b_ref", 1e3), ("column 11 (p_b_ref)", "'p_b_ref [mm]'")),  # caught per value (300 m)
        ("V_w-10x", ("V_w", 10.0), ("column V_w", "wheel_control.V_sat = 3567.2 cu", "saturation")),
    ):
        c.append(_log(f"log/one-channel-{name}", _rescaled(*args), *words))
    return c


def params_cases():
    c = []
    c.append(Case("params/directory", "params", {"p.toml/": None}, "p.toml", ("is a directory",)))
    c.append(Case("params/missing", "params", {}, "p.toml", ("not found",)))
    c.append(_par("params/undecodable", "[antenna]\n# Young\xe9\nE = 1.2e11\n".encode("latin-1"), "not a text file in UTF-8"))
    c.append(_par("params/binary", bytes(range(256)), "not a text file in UTF-8"))
    c.append(_par("params/utf16", "[antenna]\nE = 1.2e11\n".encode("utf-16"), "UTF-16"))
    c.append(_par("params/huge-file", "# " + "x" * (2**20 + 10) + "\n", "too large"))
    for name, text in (("unclosed-section", "[platform\n"), ("missing-value", "[antenna]\nE =\n"), ("duplicate-key", "[antenna]\nE = 1.0\nE = 2.0\n"),
                       ("ini-style", "[antenna]\nE: 1.2e11\n"), ("decimal-comma", "[antenna]\nE = 1,2e11\n")):
        c.append(_par(f"params/invalid-toml-{name}", text, "not valid TOML"))
    c.append(_par("params/unknown-key", "[antenna]\nEE = 1.0\n", "antenna.EE", "unknown key"))
    c.append(_par("params/unknown-model-key", "[model]\nmodes = 2\n", "model.modes", "unknown key"))
    c.append(_par("params/unknown-section", "[antena]\nE = 1.0\n", "[antena]", "unknown section"))
    c.append(_par("params/key-outside-section", "E = 115\n", "outside any section", "[antenna]"))
    c.append(_par("params/section-not-table", "antenna = 3\n", "[antenna] must be a table"))
    for name, text, words in (
        ("string", 'E = "stiff"', ("antenna.E", "must be a number")), ("bool", "E = true", ("must be a number",)),
        ("list", "E = [1.0, 2.0]", ("must be a number",)), ("date", "E = 1979-05-27", ("must be a number",)),
        ("table-no-value", "E = { val = 1.0 }", ("must be a number or",)), ("table-extra-key", 'E = { value = 1e11, units = "Pa" }', ("got keys",)),
        ("unit-not-string", "E = { value = 1e11, unit = 5 }", ("unit must be a string",)), ("value-string", 'E = { value = "1e11" }', ("must be a number",)),
        ("zeta-strings", 'zeta = ["a", "b"]', ("zeta", "list of numbers")), ("zeta-nested", "zeta = [[0.1]]", ("zeta",)),
        ("zeta-empty", "zeta = []", ("zeta", "0 values")),
    ):
        c.append(_par(f"params/wrong-type-{name}", f"[antenna]\n{text}\n", *words))
    for name, text, words in (
        ("n_modes-float", "n_modes = 4.5", ("model.n_modes", "must be int")), ("n_modes-string", 'n_modes = "4"', ("must be int",)),
        ("n_modes-bool", "n_modes = true", ("must be int",)), ("Ts-string", 'Ts = "0.01"', ("model.Ts", "must be float")),
        ("wheel_load-int", "wheel_load = 1", ("model.wheel_load",)), ("angle_unit-radians", 'angle_unit = "radians"', ("model.angle_unit", "'counts'")),
        ("n_modes-0", "n_modes = 0", ("n_modes", "[1, 12]")), ("n_modes-13", "n_modes = 13", ("n_modes", "[1, 12]")),
        ("Ts-0", "Ts = 0.0", ("model.Ts", "allowed range")), ("Ts-1e-9", "Ts = 1e-9", ("model.Ts", "allowed range")),
        ("Ts-2", "Ts = 2.0", ("model.Ts",)), ("Ts-negative", "Ts = -0.01", ("model.Ts",)), ("Ts-nan", "Ts = nan", ("model.Ts",)),
    ):
        c.append(_par(f"params/model-{name}", f"[model]\n{text}\n", *words))
    # units
    for name, text, words in (("e-in-deg", '[platform]\ne = { value = 5, unit = "deg" }', ("platform.e", "'deg'", "angle", "length")),
                              ("e-unknown-unit", '[platform]\ne = { value = 5, unit = "furlong" }', ("unknown unit",)),
                              ("E-in-m", '[antenna]\nE = { value = 1, unit = "m" }', ("length", "pressure")),
                              ("A-with-unit", '[wheel_motor]\nA = { value = 8.7, unit = "m" }', ("must be in",)),
                              ("rho-in-kg", '[antenna]\nrho = { value = 5.3, unit = "kg" }', ("mass", "linear density"))):
        c.append(_par(f"params/unit-{name}", text + "\n", *words))
    # values a lab writes without their unit: refused with the unit they meant
    for name, text, words in (
        ("E-115-Pa", "[antenna]\nE = 115", ("antenna.E = 115 Pa", "did you mean 115 GPa?")),
        ("E-115e3", "[antenna]\nE = 115e3", ("antenna.E", "did you mean")),
        ("E-explicit-Pa", '[antenna]\nE = { value = 115, unit = "Pa" }', ("did you mean 115 GPa?",)),
        ("I-754", "[antenna]\nI = 754", ("antenna.I", "mm^4")), ("R-27.2", "[platform]\nR = 27.2", ("platform.R", "27.2 mm")),
        ("L-474", "[antenna]\nL = 474", ("antenna.L", "474 mm")), ("M_b-3500", "[platform]\nM_b = 3500", ("platform.M_b", "3500 g")),
        ("e-5", "[platform]\ne = 5", ("platform.e", "5 mm")),
    ):
        c.append(_par(f"params/unit-slip-{name}", text + "\n", *words))
    # outside physics
    for sec, key, v in (("platform", "M_b", "-3.5"), ("antenna", "rho", "-1.0"), ("antenna", "E", "-1.0"), ("antenna", "L", "0.0"),
                        ("platform", "R", "0.0"), ("platform", "g", "0.0"), ("wheel_motor", "B", "-1.0"), ("wheel_motor", "A", "0.0"),
                        ("wheel_control", "V_sat", "0.0"), ("antenna_motor", "deg_per_count", "0.0"), ("antenna", "zeta", "-0.1"),
                        ("antenna", "zeta", "1.0"), ("antenna", "E", "nan"), ("antenna", "E", "inf"), ("platform", "M_b", "-inf"),
                        ("antenna_motor", "L", "-0.01"), ("platform", "varphi", "1e4"), ("wheel_motor", "VfS", "-1.0")):
        c.append(_par(f"params/outside-physics-{sec}.{key}={v}", f"[{sec}]\n{key} = {v}\n", f"{sec}.{key}", "outside physics"))
    # cross-field
    c.append(_par("params/e-equals-R", "[platform]\ne = 0.0272\n", "platform.e", "smaller than platform.R"))
    c.append(_par("params/e-above-R", "[platform]\ne = 0.03\n", "platform.e", "smaller than platform.R"))
    c.append(_par("params/R-below-default-e", "[platform]\nR = 0.004\n", "platform.e", "smaller than platform.R"))
    c.append(_par("params/VfK-above-VfS", "[wheel_motor]\nVfK = 400.0\n", "wheel_motor.VfK", "stiction"))
    c.append(_par("params/platform-1e-6-kg", "[platform]\nM_b = 1e-6\n", "platform.M_b = 1e-06 kg", "implausible"))
    c.append(_par("params/VfS-beyond-saturation", "[wheel_motor]\nVfS = 1e6\n", "wheel_motor.VfS = 1e+06 cu", "never break away"))
    c.append(_par("params/rod-10-m-sags", "[antenna]\nL = 10.0\n", "{d}/p.toml", "sags", "small deflections", "antenna.L"))
    c.append(_par("params/rod-too-soft", "[antenna]\nE = 5e9\n", "{d}/p.toml", "sags 87.0", "0.184 of its length"))
    c.append(_par("params/delay-not-whole", "[wheel_motor]\nL = 0.015\n", "wheel_motor.L", "whole number of control periods"))
    # the user changed Ts: the message names the user's file and model.Ts (not only the shipped file)
    c.append(_par("params/Ts-changed-delay-mismatch", "[model]\nTs = 0.015\n", "{d}/p.toml:", "model.Ts = 0.015 s (from {d}/p.toml)", "wheel_motor.L"))
    c.append(_par("params/Ts-changed-antenna-delay", "[model]\nTs = 0.02\n[wheel_motor]\nL = 0.02\n", "{d}/p.toml:", "antenna_motor.L", "model.Ts = 0.02 s"))
    # valid: accepted
    c.append(_par("params/ok-empty-file", "", accept=True))
    c.append(_par("params/ok-units", '[antenna]\nE = { value = 115, unit = "GPa" }\n[platform]\ne = { value = 4.5, unit = "mm" }\n', accept=True))
    c.append(_par("params/ok-bom-crlf", "\ufeff[antenna]\r\nE = 1.2e11\r\n", accept=True))
    c.append(_par("params/ok-Ts-and-delays", "[model]\nTs = 0.005\n", accept=True))
    return c


def reference_cases():
    c = []
    H = REF_HEADER
    c.append(Case("reference/directory", "reference", {"ref.csv/": None}, "ref.csv", ("is a directory",)))
    c.append(Case("reference/missing", "reference", {}, "ref.csv", ("not found",)))
    c.append(_ref("reference/undecodable", f"# caf\xe9\n{H}\n0,0,0\n1,0,0\n".encode("latin-1"), "not a UTF-8 text file"))
    c.append(_ref("reference/utf16", GOOD_REF.encode("utf-16"), "UTF-16"))
    c.append(_ref("reference/empty", "", "no header line"))
    c.append(_ref("reference/header-only", f"{H}\n", "at least two rows"))
    c.append(_ref("reference/one-row", f"{H}\n0,0,0\n", "at least two rows"))
    c.append(_ref("reference/no-unit", "t [s],p_b,theta_a [deg]\n0,0,0\n1,0,0\n", ":1:", "column 2", "has no unit"))
    c.append(_ref("reference/unknown-column", "t [s],p_b [m],theta_x [deg]\n0,0,0\n1,0,0\n", ":1:", "'theta_x'"))
    c.append(_ref("reference/duplicate-column", "t [s],p_b [m],theta_a [deg],theta_a [rad]\n0,0,0,0\n1,0,0,0\n", ":1:", "appears twice"))
    c.append(_ref("reference/no-theta_a", "t [s],p_b [m]\n0,0\n1,0\n", ":1:", "theta_a"))
    c.append(_ref("reference/p_b-and-theta_w", "t [s],p_b [m],theta_w [rad],theta_a [deg]\n0,0,0,0\n1,0,0,0\n", ":1:", "one of p_b or theta_w"))
    c.append(_ref("reference/time-not-first", "p_b [m],t [s],theta_a [deg]\n0,0,0\n0,1,0\n", ":1:", "t (first)"))
    c.append(_ref("reference/nan-value", f"{H}\n0,0,0\n1,nan,0\n", ":3:", "column 2 (p_b)", "every reference value"))
    c.append(_ref("reference/empty-value", f"{H}\n0,0,0\n1,,0\n", ":3:", "column 2 (p_b)", "every reference value"))
    c.append(_ref("reference/inf-value", f"{H}\n0,0,0\n1,0,inf\n", ":3:", "column 3 (theta_a)", "not finite"))
    c.append(_ref("reference/huge-cell", f"{H}\n0,0,0\n1,0,{'1' * 200_000}\n", ":3:", "characters"))
    c.append(_ref("reference/not-a-number", f"{H}\n0.0,0.0,0.0\n0.1,0.0,oops\n", ":3:", "column 3 (theta_a)", "'oops' is not a number"))
    c.append(_ref("reference/semicolons", H.replace(",", ";") + "\n0;0;0\n1;0;0\n", ":1:", "';'"))
    c.append(_ref("reference/row-length", f"{H}\n0,0,0\n1,0\n", ":3:", "2 values"))
    c.append(_ref("reference/span-1e9", f"{H}\n0,0,0\n1e9,0,0\n", "reference span", "GiB", "bound"))
    c.append(_ref("reference/span-1e5", f"{H}\n0,0,0\n1e5,0,0\n", "reference span", "GiB", "bound"))
    c.append(_ref("reference/span-1e9-ms", "t [ms],p_b [m],theta_a [deg]\n0,0,0\n1e12,0,0\n", "reference span", "GiB"))
    c.append(_ref("reference/span-below-one-period", f"{H}\n0,0,0\n0.001,0,0\n", "shorter than one control period"))
    c.append(_ref("reference/time-not-increasing", f"{H}\n0,0,0\n1,0,0\n1,0,0\n", ":4:", "does not increase"))
    c.append(_ref("reference/theta_a-rad-45", "t [s],p_b [m],theta_a [rad]\n0,0,0\n1,0,45\n", ":3:", "implausible"))
    c.append(_ref("reference/p_b-m-300", f"{H}\n0,0,0\n100,300,0\n", ":3:", "implausible"))
    c.append(_ref("reference/too-fast", f"{H}\n0.0,0.0,0.0\n0.1,1.0,0.0\n", "top speed"))
    c.append(_ref("reference/wrong-dimension", "t [s],p_b [deg],theta_a [deg]\n0,0,0\n1,0,0\n", ":1:", "angle", "length"))
    c.append(_ref("reference/time-in-m", "t [m],p_b [m],theta_a [deg]\n0,0,0\n1,0,0\n", ":1:", "length", "time"))
    c.append(_ref("reference/ok-plain", GOOD_REF, accept=True))
    c.append(_ref("reference/ok-bom-crlf", "\ufeff" + GOOD_REF.replace("\n", "\r\n"), accept=True))
    c.append(_ref("reference/ok-ms-mm", "t [ms],p_b [mm],theta_a [deg]\n0,0,0\n500,1,1\n1000,2,2\n", accept=True))
    return c


def cli_cases():
    c = []
    ok_ref = {"ref.csv": GOOD_REF}
    log = {"log.csv": GOOD_LOG}
    out = ["--out", "{d}/out.csv"]
    sim = ["simulate", "--preset", "rest"]
    for v in ("inf", "-inf", "nan", "-1", "0", "abc", "1e400"):
        c.append(_cli(f"cli/simulate-duration={v}", [*sim, f"--duration={v}", *out], "--duration", "positive finite duration"))
    c.append(_cli("cli/simulate-duration-space--inf", [*sim, "--duration", "-inf", *out], "--duration", "expected one argument"))
    for v, words in (("1e9", ("1e+09 s", "GiB", "bound")), ("1e5", ("100000 s", "GiB", "bound")), ("1e-5", ("shorter than one control period",))):
        c.append(_cli(f"cli/simulate-duration-{v}", [*sim, "--duration", v, *out], *words))
    c.append(_cli("cli/simulate-substeps-memory", [*sim, "--duration", "100", "--output-substeps", "1000", *out], "1000 substeps", "GiB"))
    c.append(_cli("cli/simulate-substeps-0", [*sim, "--output-substeps", "0", *out], "--output-substeps", "integer >= 1"))
    c.append(_cli("cli/simulate-out-directory", [*sim, "--duration", "0.05", "--out", "{d}/outdir"], "--out", "is a directory",
                  files={"outdir/": None}, outputs=()))
    c.append(_cli("cli/simulate-out-dev-null", [*sim, "--duration", "0.05", "--out", "/dev/null"], "not a regular file", outputs=()))
    c.append(_cli("cli/simulate-out-empty", [*sim, "--duration", "0.05", "--out", ""], "is a directory", outputs=()))
    c.append(_cli("cli/simulate-out-under-a-file", [*sim, "--duration", "0.05", "--out", "{d}/afile/out.csv"], "cannot write in",
                  files={"afile": "x"}, outputs=("afile/out.csv",)))
    c.append(_cli("cli/simulate-out-is-params", [*sim, "--duration", "0.05", "--params", "{d}/p.toml", "--out", "{d}/p.toml"], "also an input",
                  files={"p.toml": "[model]\nn_modes = 1\n"}, outputs=()))
    c.append(_cli("cli/simulate-out-is-reference", ["simulate", "--reference", "{d}/ref.csv", "--out", "{d}/ref.csv"], "also an input",
                  files=ok_ref, outputs=()))
    c.append(_cli("cli/simulate-plot-directory", [*sim, "--duration", "0.05", *out, "--plot", "{d}/figs"], "--plot", "is a directory",
                  files={"figs/": None}))
    c.append(_cli("cli/simulate-plot-without-matplotlib", [*sim, "--duration", "0.05", *out, "--plot", "{d}/run.png"], "matplotlib",
                  setup="no_matplotlib", outputs=("out.csv", "run.png")))
    c.append(_cli("cli/simulate-reference-directory", ["simulate", "--reference", "{d}/refdir", *out], "is a directory", files={"refdir/": None}))
    c.append(_cli("cli/simulate-reference-missing", ["simulate", "--reference", "{d}/nope.csv", *out], "not found"))
    c.append(_cli("cli/simulate-reference-span-1e9", ["simulate", "--reference", "{d}/ref.csv", *out], "reference span", "GiB",
                  files={"ref.csv": f"{REF_HEADER}\n0,0,0\n1e9,0,0\n"}))
    c.append(_cli("cli/simulate-reference-and-duration", ["simulate", "--reference", "{d}/ref.csv", "--duration", "2", *out], "--duration applies to a preset",
                  files=ok_ref))
    c.append(_cli("cli/simulate-reference-and-preset", ["simulate", "--reference", "{d}/ref.csv", "--preset", "rest", *out], "not allowed with",
                  files=ok_ref))
    c.append(_cli("cli/simulate-unknown-preset", ["simulate", "--preset", "nonsense", *out], "unknown preset"))
    c.append(_cli("cli/simulate-params-directory", [*sim, "--params", "{d}/pdir", *out], "is a directory", files={"pdir/": None}))
    c.append(_cli("cli/simulate-params-undecodable", [*sim, "--params", "{d}/p.toml", *out], "not a text file", files={"p.toml": b"\x80\x81[a"}))
    c.append(_cli("cli/simulate-params-E-115", [*sim, "--params", "{d}/p.toml", *out], "did you mean 115 GPa?", files={"p.toml": "[antenna]\nE = 115\n"}))
    c.append(_cli("cli/simulate-params-Ts-changed", [*sim, "--params", "{d}/p.toml", *out], "model.Ts = 0.015 s (from {d}/p.toml)",
                  files={"p.toml": "[model]\nTs = 0.015\n"}))
    for name, js, words in (("nan", '{"wheel_control.Kc": NaN}', ("outside physics",)), ("bool", '{"wheel_control.Kc": true}', ("must be a number",)),
                            ("bad-json", "{Vf_min: 0}", ("--control", "not valid JSON")), ("list", "[1, 2]", ("must be an object",)),
                            ("unknown", '{"wheel_control.nope": 1}', ("unknown parameter",)),
                            ("plant", '{"antenna.E": 1}', ("not a controller constant",)),
                            ("range", '{"wheel_control.Kc": -1}', ("outside physics",)),
                            ("duplicate-key", '{"wheel_control.Kc": 30, "wheel_control.Kc": 50}', ("--control", "wheel_control.Kc given twice"))):
        c.append(_cli(f"cli/simulate-control-{name}", [*sim, "--duration", "0.05", "--control", js, *out], *words))
    c.append(_cli("cli/simulate-friction-unknown", [*sim, "--friction", "magic", *out], "invalid choice"))
    c.append(_cli("cli/simulate-unknown-option", [*sim, "--durration", "1", *out], "unrecognized arguments"))
    c.append(_cli("cli/simulate-no-out", [*sim], "--out"))
    # fit: the parameter names are checked before any log is read or any simulation compiled
    fit = ["fit", "{d}/log.csv", *out]
    for v, words in ((",", ("--free", "no parameter to fit")), ("", ("--free", "no parameter to fit")), ("EI,EI", ("'EI' is named twice",)),
                     ("EI,antenna.EI", ("named twice", "as 'EI'")), ("rho,antenna.rho", ("named twice",)),
                     ("antenna.E,antenna.I", ("inseparable", "EI")), ("E,I", ("inseparable",)), ("E,EI", ("inseparable",)),
                     ("I,EI", ("inseparable",)), ("EI,,rho", ("empty name",)), ("EI,", ("empty name",)), ("nonsense", ("unknown parameter",)),
                     ("A", ("ambiguous",)), ("wheel_motor.L", ("whole number of control periods",)),
                     ("wheel_control.Kc", ("not fitted",)), ("antenna_motor.deg_per_count", ("not fitted",)),
                     ("platform.g", ("gravity", "not a property of the robot"))):
        c.append(_cli(f"cli/fit-free-{v or 'empty'}", [*fit, "--free", v], *words, files=log))
    # --init gives start values of the fitted parameters only (held values come from --params)
    for name, text, extra, words in (("n-modes", "[model]\nn_modes = 6\n", [], ("changes model.n_modes (4 -> 6)", "--params")),
                                     ("controller-constant", "[wheel_control]\nKc = 30.0\n", [], ("wheel_control.Kc = 30", "controller constant")),
                                     ("held-parameter", "[antenna]\nL = 0.5\n", [], ("antenna.L = 0.5 m", "not fitted", "--params")),
                                     ("held-by-free", "[antenna]\nrho = 6e-3\n", ["--free", "EI"], ("antenna.rho", "not fitted (--free: antenna.EI)"))):
        c.append(_cli(f"cli/fit-init-{name}", [*fit, "--init", "{d}/init.toml", *extra], "--init", *words, files={**log, "init.toml": text}))
    for v in ("nonsense", ",", "gamma_c,gamma_c", "theta_a_ref"):
        c.append(_cli(f"cli/fit-channels-{v}", [*fit, "--channels", v], "--channels", files=log))
    for opt in ("--max-steps", "--starts"):
        c.append(_cli(f"cli/fit{opt}-0", [*fit, opt, "0"], opt, "integer >= 1", files=log))
    c.append(_cli("cli/fit-stage1-steps-negative", [*fit, "--stage1-steps", "-1"], "integer >= 0", files=log))
    c.append(_cli("cli/fit-same-log-twice", ["fit", "{d}/log.csv", "{d}/log.csv", *out], "given twice (as LOG and as LOG)", files=log))
    c.append(_cli("cli/fit-log-and-exact-only", [*fit, "--exact-only", "{d}/log.csv"], "given twice (as LOG and as --exact-only)", files=log))
    c.append(_cli("cli/fit-log-directory", ["fit", "{d}/logdir", *out], "is a directory", files={"logdir/": None}))
    c.append(_cli("cli/fit-log-missing", ["fit", "{d}/nope.csv", *out], "not found"))
    c.append(_cli("cli/fit-log-bad-format", ["fit", "{d}/log.csv", *out], "mrhs-log 2", files={"log.csv": GOOD_LOG.replace("log 1", "log 2")}))
    c.append(_cli("cli/fit-log-all-empty-gamma_c", ["fit", "{d}/log.csv", *out], "no samples",
                  files={"log.csv": f"{LOG_HEADER}\n0.0,0,,0\n0.01,1,,0.1\n"}))
    c.append(_cli("cli/fit-log-bom-then-bad", ["fit", "{d}/log.csv", *out], ":3:", "does not increase",
                  files={"log.csv": "\ufeff" + f"{LOG_HEADER}\n0.0,0,0,0\n0.0,0,0,0\n"}))
    c.append(_cli("cli/fit-out-directory", ["fit", "{d}/log.csv", "--out", "{d}/od"], "is a directory", files={**log, "od/": None}, outputs=()))
    c.append(_cli("cli/fit-out-is-log", ["fit", "{d}/log.csv", "--out", "{d}/log.csv"], "also an input", files=log, outputs=()))
    c.append(_cli("cli/fit-report-is-file", [*fit, "--report", "{d}/rep"], "--report", "not a folder", files={**log, "rep": "x"}))
    c.append(_cli("cli/fit-init-directory", [*fit, "--init", "{d}/idir"], "is a directory", files={**log, "idir/": None}))
    c.append(_cli("cli/fit-validate-missing", [*fit, "--validate", "{d}/nope.csv", "--free", "EI"], "not found", files=log))
    # synth
    syn = ["synth", "--preset", "rest", "--seed", "1", *out]
    c.append(_cli("cli/synth-seed-negative", ["synth", "--preset", "rest", "--seed", "-1", *out], "--seed", "integer >= 0"))
    for name, js, words in (("string", '{"ft_noise": "abc"}', ("ft_noise", "finite number")), ("unknown", '{"nope": 1}', ("unknown name",)),
                            ("list", "[1]", ("JSON object",)), ("negative", '{"mocap_noise": -1}', (">= 0",)),
                            ("drop-1", '{"ft_drop": 1.5}', ("[0, 1)",)), ("bad-json", "{ft_noise: 1}", ("not valid JSON",)),
                            ("rate-0", '{"mocap_rate": 0}', ("mocap_rate",)), ("nan", '{"ft_noise": NaN}', ("finite",)),
                            ("rate-1e9", '{"mocap_rate": 1e9}', ("mocap_rate", "[1, 2000] Hz")), ("noise-1e300", '{"ft_noise": 1e300}', ("ft_noise", "[0, 0.1] N m")),
                            ("offset-in-mN-m", '{"ft_offset": 20}', ("ft_offset", "[-1, 1] N m")),
                            ("duplicate-key", '{"ft_noise": 1e-4, "ft_noise": 2e-4}', ("given twice",))):
        c.append(_cli(f"cli/synth-sensors-{name}", [*syn, "--sensors", js], "--sensors", *words))
    c.append(_cli("cli/synth-duration-inf", ["synth", "--preset", "rest", "--duration", "inf", "--seed", "1", *out], "positive finite"))
    c.append(_cli("cli/synth-duration-1e9", ["synth", "--preset", "rest", "--duration", "1e9", "--seed", "1", *out], "GiB"))
    c.append(_cli("cli/synth-out-directory", ["synth", "--preset", "rest", "--seed", "1", "--out", "{d}/od"], "is a directory", files={"od/": None}, outputs=()))
    c.append(_cli("cli/synth-reference-and-duration", ["synth", "--reference", "{d}/ref.csv", "--duration", "1", "--seed", "1", *out],
                  "--duration applies", files=ok_ref))
    c.append(_cli("cli/synth-no-seed", ["synth", "--preset", "rest", *out], "--seed"))
    # params, modes
    c.append(_cli("cli/params-directory", ["params", "--params", "{d}/pdir"], "is a directory", files={"pdir/": None}, outputs=()))
    c.append(_cli("cli/params-E-115", ["params", "--params", "{d}/p.toml"], "did you mean 115 GPa?", files={"p.toml": "[antenna]\nE = 115\n"}, outputs=()))
    c.append(_cli("cli/params-bad-toml", ["params", "--params", "{d}/p.toml"], "not valid TOML", files={"p.toml": "[a\n"}, outputs=()))
    for v, words in (("0", ("integer >= 1",)), ("-2", ("integer >= 1",)), ("abc", ("integer >= 1",)), ("40", ("[1, 12]",))):
        c.append(_cli(f"cli/modes-n-{v}", ["modes", "--n", v], *words, outputs=()))
    # batch commands
    spec_ok = 'preset = "rest"\nduration = 0.05\n[grid]\n"antenna.E" = [1.0e11]\n'
    for name, spec, words in (
        ("duration-string", 'duration = "abc"\n[grid]\n"antenna.E" = [1e11]\n', ("duration", "wrong type")),
        ("chunk-0", 'chunk_size = 0\n[grid]\n"antenna.E" = [1e11]\n', ("chunk_size",)),
        ("grid-string", '[grid]\n"antenna.E" = "abc"\n', ("list of numbers",)),
        ("grid-empty", '[grid]\n"antenna.E" = []\n', ("non-empty list",)),
        ("random-n-negative", '[random]\nn = -1\n"antenna.rho" = { low = 1e-3, high = 2e-3 }\n', ("n must be an integer",)),
        ("random-low-string", '[random]\nn = 2\n"antenna.rho" = { low = "a", high = 2e-3 }\n', ("low and high",)),
        ("friction-magic", 'friction = "magic"\n[grid]\n"antenna.E" = [1e11]\n', ("friction",)),
        ("unknown-key", 'durration = 1.0\n[grid]\n"antenna.E" = [1e11]\n', ("unknown key",)),
        ("unknown-parameter", '[grid]\n"antenna.EE" = [1e11]\n', ("unknown parameter",)),
        ("E-115", '[grid]\n"antenna.E" = [115.0]\n', ("did you mean 115 GPa?",)),
        ("too-many-runs", 'duration = 10.0\n[random]\nn = 1000000\n"antenna.rho" = { low = 1e-3, high = 2e-3 }\n', ("GiB", "runs")),
        ("invalid-toml", "[grid\n", ("sweep.toml",)),
        ("duration-inf", 'duration = inf\n[grid]\n"antenna.E" = [1e11]\n', ("positive, finite",)),
        ("e-above-R", '[grid]\n"platform.e" = [0.004, 0.03]\n', ("run 2 of 2", "platform.e = 0.03", "smaller than platform.R")),
        ("delay-not-whole", '[grid]\n"wheel_motor.L" = [0.02, 0.015]\n', ("run 2 of 2", "whole number of control periods")),
        ("name-and-alias", '[grid]\n"EI" = [0.08]\n"antenna.EI" = [0.09]\n', ("'EI' and 'antenna.EI' name one parameter",)),
        ("random-VfK-above-VfS", '[random]\nn = 4\n"wheel_motor.VfK" = { low = 400, high = 500 }\n', ("run 1 of 4", "kinetic friction cannot exceed stiction")),
        ("rod-sags", '[grid]\n"antenna.L" = [0.474, 2.0]\n', ("run 2 of 2", "sags", "small deflections")),
    ):
        c.append(_cli(f"cli/sweep-{name}", ["sweep", "{d}/sweep.toml", "--out", "{d}/sw"], *words, files={"sweep.toml": spec}, outputs=("sw",)))
    c.append(_cli("cli/sweep-reference-beside-the-spec", ["sweep", "{d}/sub/sw.toml", "--out", "{d}/sw"], "{d}/sub/missing.csv",
                  files={"sub/sw.toml": 'reference = "missing.csv"\n[grid]\n"antenna.E" = [1.0e11]\n'}, outputs=("sw",)))
    c.append(_cli("cli/sweep-spec-directory", ["sweep", "{d}/sdir", "--out", "{d}/sw"], "is a directory", files={"sdir/": None}, outputs=("sw",)))
    c.append(_cli("cli/sweep-out-is-file", ["sweep", "{d}/sweep.toml", "--out", "{d}/sw"], "not a folder", files={"sweep.toml": spec_ok, "sw": "x"}, outputs=()))
    c.append(_cli("cli/sweep-cpu-devices-negative", ["sweep", "{d}/sweep.toml", "--out", "{d}/sw", "--cpu-devices", "-1"], "integer >= 0",
                  files={"sweep.toml": spec_ok}, outputs=("sw",)))
    se = ["sensitivity", "--out", "{d}/se"]
    for v, words in ((",", ("empty name",)), ("EI,EI", ("named twice",)), ("EI,nonsense", ("unknown parameter",))):
        c.append(_cli(f"cli/sensitivity-names-{v}", [*se, "--names", v], *words, outputs=("se",)))
    c.append(_cli("cli/sensitivity-duration-inf", [*se, "--duration", "inf"], "positive finite", outputs=("se",)))
    c.append(_cli("cli/sensitivity-out-is-file", ["sensitivity", "--out", "{d}/se"], "not a folder", files={"se": "x"}, outputs=()))
    mc = ["montecarlo", "--fit", "{d}/fit.json", "--out", "{d}/mc"]
    fitjson = {"fit.json": '{"parameters": {}, "correlation": {"names": [], "matrix": []}}'}
    c.append(_cli("cli/montecarlo-fit-directory", ["montecarlo", "--fit", "{d}/fdir", "--out", "{d}/mc"], "fdir", files={"fdir/": None}, outputs=("mc",)))
    c.append(_cli("cli/montecarlo-fit-missing", mc, "fit.json", outputs=("mc",)))
    c.append(_cli("cli/montecarlo-fit-not-json", mc, "cannot read a fit.json", files={"fit.json": "{nope"}, outputs=("mc",)))
    c.append(_cli("cli/montecarlo-n-0", [*mc, "--n", "0"], "integer >= 1", files=fitjson, outputs=("mc",)))
    c.append(_cli("cli/montecarlo-chunk-0", [*mc, "--chunk-size", "0"], "integer >= 1", files=fitjson, outputs=("mc",)))
    c.append(_cli("cli/montecarlo-out-is-file", mc, "not a folder", files={**fitjson, "mc": "x"}, outputs=()))

    def fj(pars, matrix):
        import json as _json

        return {"fit.json": _json.dumps({"parameters": pars, "correlation": {"names": list(pars), "matrix": matrix}})}

    two = {"antenna.EI": {"value": 0.0867, "stderr": 5e-5, "unit": "N m^2"}, "antenna.rho": {"value": 5.3e-3, "stderr": 3e-6, "unit": "kg/m"}}
    for name, files, words in (
            ("asymmetric", fj(two, [[1, 0.5], [0.2, 1]]), ("not symmetric",)),
            ("not-psd", fj({**two, "wheel_motor.A": {"value": 8.7, "stderr": 0.03, "unit": "u/s^2/cu"}},
                           [[1, 0.99, -0.99], [0.99, 1, 0.99], [-0.99, 0.99, 1]]), ("not positive semi-definite",)),
            ("correlation-above-1", fj(two, [[1, 1.5], [1.5, 1]]), ("[-1, 1]",)),
            ("negative-EI", fj({"antenna.EI": {"value": -0.0867, "stderr": 5e-5}}, [[1]]), ("outside physics",)),
            ("unit-mismatch", fj({"antenna.rho": {"value": 5.3, "stderr": 0.003, "unit": "g/m"}}, [[1]]), ("unit 'g/m'", "kg/m")),
            ("stderr-above-value", fj({"antenna.EI": {"value": 0.0867, "stderr": 0.2}}, [[1]]), ("not below its value",)),
            ("unknown-name", fj({"antenna.nope": {"value": 1.0, "stderr": 0.1}}, [[1]]), ("unknown parameter",)),
            ("key-twice", {"fit.json": '{"parameters": {}, "parameters": {}, "correlation": {"names": [], "matrix": []}}'}, ("parameters given twice",)),
            ("kinetic-above-stiction", fj({"wheel_motor.VfK": {"value": 400.0, "stderr": 5.0, "unit": "cu"}}, [[1]]),
             ("its estimates on the parameters of --params", "kinetic friction cannot exceed stiction"))):
        c.append(_cli(f"cli/montecarlo-fit-{name}", mc, "fit.json", *words, files=files, outputs=("mc",)))
    c.append(_cli("cli/unknown-command", ["simulat"], "invalid choice", outputs=()))
    # numeric options of design and shape, refused by their argparse types before any work
    des, shp = ["design", "--out", "{d}/out.csv"], ["shape", "--theta1", "5", "--duration", "1", "--out", "{d}/out.csv"]
    for opt, v, words in (("--starts", "0", "integer >= 1"), ("--starts", "-3", "integer >= 1"), ("--steps", "0", "integer >= 1"),
                          ("--speed-fraction", "0", "(0, 1]"), ("--speed-fraction", "2", "(0, 1]"), ("--speed-fraction", "nan", "(0, 1]"),
                          ("--platform-travel", "0", "m"), ("--learning-rate", "-1", "positive finite"), ("--learning-rate", "nan", "positive finite"),
                          ("--duration", "0", "positive finite duration"), ("--antenna-acceleration", "inf", "rad/s^2")):
        c.append(_cli(f"cli/design{opt}={v}", [*des, f"{opt}={v}"], opt, words, outputs=()))
    for opt, v, words in (("--theta1", "1e6", "[-180, 180] deg"), ("--theta1", "nan", "[-180, 180] deg"), ("--duration", "0", "positive finite"),
                          ("--settle", "-1", "positive finite"), ("--steps", "0", "integer >= 1"), ("--dp", "1e3", "m")):
        c.append(_cli(f"cli/shape{opt}={v}", [*shp, f"{opt}={v}"], opt, words, outputs=()))
    # names resolved once as the fit resolves them; a range whose high is below its low
    c.append(_cli("cli/design-free-twice", [*des, "--free", "EI,EI"], "--free", "named twice", outputs=()))
    c.append(_cli("cli/design-free-E-and-I", [*des, "--free", "antenna.E,antenna.I"], "--free", "inseparable", outputs=()))
    c.append(_cli("cli/design-worst-of-without-worst", [*des, "--worst-of", "EI"], "--worst-of", "--criterion worst", outputs=()))
    c.append(_cli("cli/sensitivity-names-a-delay", ["sensitivity", "--names", "EI,wheel_motor.L", "--out", "{d}/sens"], "--names",
                  "whole number of control periods", outputs=()))
    c.append(_cli("cli/sweep-random-high-below-low", ["sweep", "{d}/sw.toml", "--out", "{d}/sw"], "low 0.006 is above high 0.0045",
                  files={"sw.toml": '[random]\nn = 2\n"antenna.rho" = { low = 6e-3, high = 4.5e-3 }\n'}, outputs=()))
    # outputs checked before the work: a figure format, a place that cannot be written, one output onto another
    c.append(_cli("cli/simulate-plot-unknown-format", [*sim, "--duration", "0.05", *out, "--plot", "{d}/fig.xyz"], "--plot", ".xyz is not a figure format",
                  outputs=()))
    c.append(_cli("cli/simulate-out-under-proc", [*sim, "--duration", "0.05", "--out", "/proc/out.csv"], "cannot write in /proc", outputs=()))
    twice = '# synthetic: true\n# params: {"antenna.rho": 0.0053, "antenna.rho": 0.006}\n' + GOOD_LOG
    c.append(_cli("cli/fit-synthetic-params-key-twice", ["fit", "{d}/log.csv", "--out", "{d}/fit.json"], "# params:", "antenna.rho given twice",
                  files={"log.csv": twice}, outputs=("fit.json",)))
    c.append(_cli("cli/simulate-control-saturation-below-stiction", ["simulate", "--duration", "0.05", "--control", '{"antenna_control.V_sat": 10}',
                                                                     "--out", "{d}/out.csv"], "antenna_control.V_sat = 10 cu", "never break away"))
    cut = '# synthetic: true\n# params: {"antenna.E": 1.15e11, "antenna.rh\n' + GOOD_LOG
    c.append(_cli("cli/fit-synthetic-params-cut", ["fit", "{d}/log.csv", "--out", "{d}/fit.json"], "# params:", "not valid JSON",
                  files={"log.csv": cut}, outputs=()))
    c.append(_cli("cli/fit-report-is-out", ["fit", "{d}/log.csv", "--out", "{d}/fit.json", "--report", "{d}/fit.json"], "--report", "is --out's file",
                  files=log, outputs=()))
    c.append(_cli("cli/shape-json-is-out", [*shp, "--json", "{d}/out.csv"], "--json", "another output", outputs=()))
    # accepted command lines (cheap: no simulation but one of 0.05 s with one mode)
    c.append(_cli("cli/ok-params", ["params", "--params", "{d}/p.toml"], files={"p.toml": '[antenna]\nE = { value = 115, unit = "GPa" }\n'},
                  accept=True, outputs=()))
    c.append(_cli("cli/ok-params-bom-crlf", ["params", "--params", "{d}/p.toml"], files={"p.toml": "\ufeff[antenna]\r\nrho = 6e-3\r\n"}, accept=True, outputs=()))
    c.append(_cli("cli/ok-modes", ["modes", "--n", "2", "--json"], accept=True, outputs=()))
    c.append(_cli("cli/ok-simulate-tiny", ["simulate", "--preset", "rest", "--duration", "0.05", "--friction", "smooth", "--params", "{d}/p.toml",
                                           "--out", "{d}/out.csv"], files={"p.toml": "[model]\nn_modes = 1\n"}, accept=True, outputs=()))
    return c


def cases() -> list[Case]:
    out = log_cases() + cross_channel_cases() + params_cases() + reference_cases() + cli_cases()
    ids = [c.id for c in out]
    dup = [k for k, n in Counter(ids).items() if n > 1]
    assert not dup, dup
    return out


def materialize(case: Case, d: Path) -> None:
    """Write the case's files into the folder `d`."""
    for name, content in case.files.items():
        f = d / name.rstrip("/")
        f.parent.mkdir(parents=True, exist_ok=True)
        if name.endswith("/"):
            f.mkdir(exist_ok=True)
        elif isinstance(content, bytes):
            f.write_bytes(content)
        else:
            f.write_bytes(content.encode("utf-8"))  # exactly as written: no newline translation


def expand(x, d: Path):
    return [expand(a, d) for a in x] if isinstance(x, list) else str(x).replace("{d}", str(d))


if __name__ == "__main__":
    root = Path(sys.argv[1] if len(sys.argv) > 1 else "bad_input_corpus")
    all_cases = cases()
    for cs in all_cases:
        d = root / cs.id.replace("/", "__")
        d.mkdir(parents=True, exist_ok=True)
        materialize(cs, d)
        if cs.entry == "cli":
            (d / "command.txt").write_text("mrhs " + " ".join(expand(cs.args, d)) + "\n")
    by = Counter((c.cls.split("/")[0], "valid" if c.accept else "malformed") for c in all_cases)
    for (k, v), n in sorted(by.items()):
        print(f"{k:10s} {v:9s} {n}")
    print(f"total      {len(all_cases)} -> {root}")
