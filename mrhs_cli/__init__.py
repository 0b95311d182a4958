"""The ``mrhs`` command line: one layer above :mod:`mrhs_jax` and :mod:`identification`.

Subcommands, one module per family: ``params``, ``modes``, ``simulate`` (:mod:`._model`);
``synth``, ``fit`` (:mod:`._ident`); ``sweep``, ``sensitivity``, ``montecarlo``
(:mod:`._batch`); ``design``, ``shape`` (:mod:`._design`). The libraries never import this package.

Errors: anything the user can mend derives from :class:`mrhs_jax.MRHSError` (a parameter
file, a reference, a log, a unit, an option, a failed simulation or fit) and is reported
in one line, ``mrhs CMD: error: ...``, exit status 2. Any other exception is a bug: its
traceback is shown with a line that says so, exit status 70.
"""

from __future__ import annotations

import argparse
import sys
import traceback

from mrhs_jax import MRHSError

from . import _batch, _design, _ident, _model
from ._common import UsageError as UsageError

EXIT_USER_ERROR = 2
EXIT_BUG = 70  # EX_SOFTWARE (sysexits.h)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (no usage block): ``mrhs CMD: error: ...``, exit 2."""

    def error(self, message):
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from mrhs_jax import __version__

    ap = _Parser(prog="mrhs", description="MRHS simulator and identification (mrhs-jax)")
    ap.add_argument("--version", action="version", version=f"mrhs-jax {__version__}")
    ap.add_argument("--no-cache", action="store_true",
                    help="do not keep compiled programs on disk (default: kept in ~/.cache/mrhs-jax/jax, or $MRHS_JAX_CACHE; MRHS_JAX_CACHE=off also turns it off)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for family in (_model, _ident, _batch, _design):
        family.add_commands(sub)
    return ap


def _select_devices(args) -> None:
    if getattr(args, "cpu_devices", None) is None:
        return
    from mrhs_jax import use_cpu_cores

    try:
        use_cpu_cores(args.cpu_devices or None)
    except RuntimeError as exc:  # JAX already running in this process (e.g. called from Python)
        if args.cpu_devices:
            print(f"mrhs {args.cmd}: note: {exc}; using the existing devices", file=sys.stderr)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line as ``mrhs`` reads it (argparse's one-line errors, exit 2). A log
    after an option (``mrhs fit A.csv --out f.json B.csv``) is read as a further log:
    argparse ends the positionals at the first option and would refuse B.csv."""
    ap = build_parser()
    args, extra = ap.parse_known_args(argv)
    if extra and isinstance(getattr(args, "logs", None), list) and not any(x.startswith("-") for x in extra):
        args.logs += extra
    elif extra:
        ap.error(f"unrecognized arguments: {' '.join(extra)}")
    return args


def main(argv: list[str] | None = None) -> int:
    """Run ``mrhs`` with `argv` (default ``sys.argv[1:]``); returns the exit status."""
    args = parse_args(argv)
    _select_devices(args)
    if not args.no_cache:
        from mrhs_jax import enable_compilation_cache

        enable_compilation_cache()
    try:
        return args.func(args)
    except MRHSError as exc:
        print(f"mrhs {args.cmd}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"mrhs {args.cmd}: interrupted", file=sys.stderr)
        return 130
    except Exception:  # a bug: say so, with the traceback to report
        traceback.print_exc()
        print(f"mrhs {args.cmd}: internal error (a bug in mrhs-jax, not in your input): please report it with the command line "
              "and the traceback above", file=sys.stderr)
        return EXIT_BUG
