"""Compilation ahead: the programs of the later steps of a fit compiled in a background thread.

A fit's steps run one after the other, and each compiles its programs when it first runs
them (or, with the persistent compilation cache, reads them back: traced, for the programs
kept traced (mrhs_jax/_programs.py), else after tracing them again, which for the exact
replay's Jacobian over two logs takes about 10 s). Tracing and
compiling hold one core; the stages before run their own compiled programs, which
release Python's lock. So while they run, :class:`CompileAhead` runs the jobs of the
later steps in a daemon thread, one after the other in the order given (each stage's
:meth:`~identification.Stage.compile_ahead`, the closed-loop simulation of the report),
and the driver waits for a step's job before that step runs (:meth:`CompileAhead.wait`):
what it compiled is then in JAX's caches, and the step's first call runs it. The results
are the same as without it (the same programs, called with arguments of the same
structure). An error in the background is not raised there: the step meets it again
when it runs, in the main thread, and reports it.
"""

from __future__ import annotations

import threading
import time


class CompileAhead:
    """Run `jobs`, ``(key, label, job)`` with ``job() -> bool`` (whether it compiled
    anything), in a background thread; :meth:`wait` for one by its key."""

    def __init__(self, jobs=()):
        self._jobs = list(jobs)
        self._done = {key: threading.Event() for key, _, _ in self._jobs}
        self._out = {}
        self._thread = None
        if self._jobs:
            self._thread = threading.Thread(target=self._work, daemon=True, name="mrhs-compile-ahead")
            self._thread.start()

    def _work(self):
        for key, _, job in self._jobs:
            t = time.perf_counter()
            try:
                compiled = bool(job())
            except Exception:  # noqa: BLE001 - the step meets it again in the main thread and raises it there
                compiled = False
            self._out[key] = (compiled, time.perf_counter() - t)
            self._done[key].set()

    def wait(self, key, progress) -> None:
        """Before the step `key` runs: wait until its job is done (a line says how long it
        took, beside the steps before); nothing for a key without a job."""
        ev = self._done.get(key)
        if ev is None:
            return
        label = next(lb for k, lb, _ in self._jobs if k == key)
        t = time.perf_counter()
        if not ev.is_set():
            progress.doing(f"  waiting for {label}, compiling in the background")
            ev.wait()
        compiled, seconds = self._out[key]
        if compiled:
            waited = time.perf_counter() - t
            progress.line(f"  {label} compiled in the background in {seconds:.1f} s"
                          + (f" (waited {waited:.1f} s for them)" if waited >= 0.05 else " (beside the steps before)"))


    def done(self, key) -> bool:
        """Whether the job `key` has finished (True for a key without a job): a step that
        can go on without a program (the profile scans replay one point at a time until
        their batched program is ready) asks instead of waiting."""
        ev = self._done.get(key)
        return ev is None or ev.is_set()

    def close(self, progress=None) -> None:
        """Wait for the jobs still running (a fit that ended, or failed, before a step it
        compiled for: a compilation must not be left running while the interpreter exits);
        `progress` says what it waits for."""
        if self._thread is None:
            return
        left = [label for key, label, _ in self._jobs if not self._done[key].is_set()]
        if left and progress is not None:
            progress.doing(f"waiting for {', '.join(left)}, compiling in the background, before returning")
        self._thread.join()


NONE = CompileAhead()
