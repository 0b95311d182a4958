"""The bad-input corpus (tests/support/bad_input_corpus.py) through each entry point.

For a malformed input: the right error class (an MRHSError), a message of one or two
lines naming the file (for a log, line and column: the corpus' words say which), exit
status 2 from the command line (never 70, never a traceback), no file left behind, the
inputs byte for byte unchanged, and no hang (an alarm bounds each case). For a valid input:
acceptance (a log with the same values as the plain one).
"""

import signal
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent / "support"))

from bad_input_corpus import GOOD_LOG, cases, expand, materialize  # noqa: E402

import mrhs_jax as mj  # noqa: E402
from identification import LogError, read_log  # noqa: E402
from mrhs_cli import main  # noqa: E402
from mrhs_jax._params import ParameterError  # noqa: E402
from mrhs_jax._reference import ReferenceError, read_reference_csv  # noqa: E402

CASES = cases()
SECONDS_PER_CASE = 120  # a hang would be a bug: the alarm turns it into a failure


def test_corpus_size_and_classes():
    kinds = {c.cls.split("/")[0] for c in CASES}
    assert kinds == {"log", "params", "reference", "cli"}
    assert sum(not c.accept for c in CASES) >= 200
    ids = {c.id for c in CASES}
    for must in ("log/directory", "log/huge-cell-data", "cli/simulate-duration=inf", "cli/simulate-duration-1e9", "cli/simulate-duration-1e5",
                 "reference/span-1e9", "cli/simulate-out-directory", "cli/simulate-plot-without-matplotlib", "params/unit-slip-E-115-Pa",
                 "log/implausible-theta_a-deg-1e5", "log/implausible-theta_a-count--1e9", "log/implausible-p_b-mm-1e308",
                 "log/fractional-count-theta_a", "log/format-mrhs-log_2", "log/format-rosbag2_csv_export", "log/control-line-after-header",
                 "cli/fit-free-,", "cli/fit-free-EI,EI", "cli/fit-free-antenna.E,antenna.I", "log/ok-utf8-bom", "params/Ts-changed-delay-mismatch",
                 "log/undecodable-latin1", "params/undecodable", "reference/undecodable", "log/all-empty-gamma_c", "log/ok-crlf",
                 "log/semicolon-separated", "log/duplicate-column", "log/duplicate-time", "log/decreasing-time", "log/non-finite-cell-inf",
                 "log/empty-file", "log/header-only", "params/outside-physics-platform.M_b=-3.5", "params/e-above-R", "params/wrong-type-string",
                 "log/wrong-dimension-gamma_c-mm"):
        assert must in ids, must


def _snapshot(d: Path) -> dict:
    return {str(f.relative_to(d)): (f.read_bytes() if f.is_file() else None) for f in sorted(d.rglob("*"))}


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang(f"no answer within {SECONDS_PER_CASE} s")


@pytest.fixture(scope="module")
def good_log(tmp_path_factory):
    f = tmp_path_factory.mktemp("good") / "log.csv"
    f.write_text(GOOD_LOG)
    return read_log(f)


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_case(case, tmp_path, capsys, monkeypatch, good_log, params):
    d = tmp_path
    materialize(case, d)
    before = _snapshot(d)
    if case.setup == "no_matplotlib":
        for m in [m for m in sys.modules if m == "matplotlib" or m.startswith("matplotlib.")]:
            monkeypatch.delitem(sys.modules, m)
        monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(SECONDS_PER_CASE)
    exc, rc, result = None, None, None
    try:
        if case.entry == "cli":
            try:
                rc = main(expand(case.args, d))
            except SystemExit as e:  # argparse
                rc = e.code
        else:
            path = d / case.args
            try:
                if case.entry == "log":
                    result = read_log(path, params)
                elif case.entry == "params":
                    result = mj.load_params(path)
                else:
                    result = read_reference_csv(params, path)
            except mj.MRHSError as e:
                exc = e
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    out, err = capsys.readouterr()
    words = [w.replace("{d}", str(d)) for w in case.words]
    after = _snapshot(d)
    if case.accept:
        if case.entry == "cli":
            assert rc == 0, err
            new = set(after) - set(before)
            assert all(n in ("out.csv",) for n in new), new
            if "simulate" in case.args:
                assert (d / "out.csv").read_text().count("\n") > 5
        else:
            assert exc is None, str(exc)
            if case.entry == "log":
                np.testing.assert_allclose(result.t, good_log.t, rtol=1e-12, atol=1e-15)
                assert set(result.data) == set(good_log.data)
                for k in good_log.data:
                    np.testing.assert_allclose(result.data[k], good_log.data[k], rtol=1e-12, atol=1e-15)
            elif case.entry == "reference":
                assert result.n_ticks == 101
        for k, v in before.items():
            assert after[k] == v, f"input {k} changed"
        return
    # refused
    assert after == before, "an output was left behind or an input changed"
    if case.entry == "cli":
        assert rc == 2, (rc, err)
        assert "Traceback" not in err and "internal error" not in err, err
        msg = err.strip()
        assert len(msg.splitlines()) <= 2, msg
    else:
        assert exc is not None, f"accepted silently: {result!r}"[:300]
        want = {"log": LogError, "params": ParameterError, "reference": ReferenceError}[case.entry]
        assert isinstance(exc, want), type(exc)
        msg = str(exc)
        assert len(msg.splitlines()) <= 2, msg
    if case.names_file:
        assert str(d / (case.args if isinstance(case.args, str) else "")) in msg, msg
    for w in words:
        assert w in msg, (w, msg)


def _mutants(text: str, n: int, seed: int):
    """`n` copies of `text`, each with a few random edits: a character deleted, doubled,
    replaced by one that files hold by accident, or a line dropped or repeated."""
    rng = np.random.default_rng(seed)
    alphabet = list(",;.\t\n\r#[]-+eE0123456789 naif\"\ufeff\u2212\x00\xe9") + ["1e308", "inf", "nan", "1e-400", "99999999999"]
    for _ in range(n):
        s = text
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(0, max(1, len(s))))
            op = int(rng.integers(0, 5))
            if op == 0:
                s = s[:i] + s[i + 1:]
            elif op == 1:
                s = s[:i] + s[i:i + 1] * 2 + s[i + 1:]
            elif op == 2:
                s = s[:i] + str(rng.choice(alphabet)) + s[i + 1:]
            else:
                lines = s.split("\n")
                k = int(rng.integers(0, len(lines)))
                lines = lines[:k] + lines[k + 1:] if op == 3 else lines[:k + 1] + lines[k:]
                s = "\n".join(lines)
        yield s


@pytest.mark.parametrize("entry", ["log", "params", "reference"])
def test_random_mutants_never_escape_as_other_errors(entry, tmp_path, params):
    """A fresh corpus, not written by hand: 150 random mutants of a valid input each. Every
    one is accepted or refused with the reader's error, in at most two lines naming the file."""
    from bad_input_corpus import GOOD_REF

    good = {"log": GOOD_LOG, "params": '[antenna]\nE = { value = 115, unit = "GPa" }\nrho = 5.3e-3\n[platform]\ne = 0.005\n[model]\nn_modes = 2\n',
            "reference": GOOD_REF}[entry]
    want = {"log": LogError, "params": ParameterError, "reference": ReferenceError}[entry]
    f = tmp_path / "in.txt"
    refused = 0
    for k, text in enumerate(_mutants(good, 150, seed={"log": 1, "params": 2, "reference": 3}[entry])):
        f.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            if entry == "log":
                read_log(f, params)
            elif entry == "params":
                mj.load_params(f)
            else:
                read_reference_csv(params, f)
        except want as exc:
            refused += 1
            assert str(f) in str(exc) and len(str(exc).splitlines()) <= 2, (k, text, str(exc))
    assert refused > 20  # the mutants do reach the checks
