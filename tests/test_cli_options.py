"""Every numeric option of every command is checked by one of the shared argparse types of
mrhs_cli/_common.py (a range, refused before the work with ``mrhs CMD: error:`` and exit
2), so that a command cannot be added with an unchecked number: the parser is walked, not
a list kept by hand."""

from __future__ import annotations

import argparse
import math

import pytest

from mrhs_cli import build_parser, main


def _options():
    ap = build_parser()
    subs = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction)).choices
    for cmd, sp in sorted(subs.items()):
        for a in sp._actions:
            if a.option_strings and not isinstance(a, (argparse._HelpAction, argparse._StoreTrueAction, argparse._StoreFalseAction)):
                yield cmd, a


def _numeric(a) -> bool:
    return (isinstance(a.default, (int, float)) and not isinstance(a.default, bool)) or a.type in (int, float)


def test_every_numeric_option_has_a_shared_ranged_type():
    bare = []
    numeric = 0
    for cmd, a in _options():
        if not _numeric(a) and not (a.type is not None and getattr(a.type, "__module__", "") == "mrhs_cli._common"):
            continue
        numeric += 1
        if a.type in (None, int, float) or getattr(a.type, "__module__", "") != "mrhs_cli._common":
            bare.append(f"mrhs {cmd} {a.option_strings[0]} (type {getattr(a.type, '__name__', a.type)})")
    assert numeric >= 25  # the walk found the options (fit, design, shape, sweep, synth, ...)
    assert not bare, "numeric options without a shared ranged type: " + "; ".join(bare)


@pytest.mark.parametrize("bad", ["nan", "inf", "-1e9", "abc"])
def test_every_numeric_option_refuses_what_is_not_a_number_in_range(bad, capsys):
    """Each numeric option's type refuses nan, inf, a huge negative and a word (every range
    of the shared types is finite-valued and above -1e9)."""
    for cmd, a in _options():
        if a.type is None or getattr(a.type, "__module__", "") != "mrhs_cli._common" or a.choices:
            continue
        with pytest.raises((ValueError, argparse.ArgumentTypeError)):
            v = a.type(bad)
            if isinstance(v, float) and not math.isfinite(v):  # a type that lets a non-finite number through
                raise AssertionError(f"mrhs {cmd} {a.option_strings[0]} accepted {bad}")
            raise AssertionError(f"mrhs {cmd} {a.option_strings[0]} accepted {bad!r} as {v!r}")


def test_a_refusal_is_one_line_and_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["design", "--starts", "0", "--out", "x.json"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("mrhs design: error: argument --starts: invalid integer >= 1 value: '0'"), err


def test_a_log_after_an_option_is_a_further_log():
    """`mrhs fit A.csv --out f.json B.csv` reads both logs (argparse alone would refuse
    B.csv as an unrecognized argument); an unknown option is still refused in one line."""
    from mrhs_cli import parse_args

    assert parse_args(["fit", "A.csv", "--out", "f.json", "B.csv"]).logs == ["A.csv", "B.csv"]
    assert parse_args(["fit", "A.csv", "B.csv", "--out", "f.json"]).logs == ["A.csv", "B.csv"]
    with pytest.raises(SystemExit) as e:
        parse_args(["fit", "A.csv", "--out", "f.json", "--nope"])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        parse_args(["simulate", "--out", "x.csv", "stray"])
