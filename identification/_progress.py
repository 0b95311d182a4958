"""Progress lines with elapsed time, at least every few seconds while a fit runs.

A fit's long steps (compilation, profile scans, refits, the final simulation) print a
line when they start; a heartbeat thread prints the current step again, with the time
spent in it, whenever nothing else was printed for :attr:`Progress.every` seconds (the
compiler and the simulator release Python's lock, so the thread runs meanwhile).
:data:`QUIET` prints nothing.
"""

from __future__ import annotations

import sys
import threading
import time


class Progress:
    """Lines ``[  12.3 s] text`` on `stream`; a heartbeat every `every` seconds (s) of silence."""

    def __init__(self, stream=None, every: float = 3.0):
        self.stream = sys.stderr if stream is None else stream
        self.every = float(every)
        self.t0 = time.perf_counter()
        self._last = self.t0
        self._what, self._since = None, self.t0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None

    def line(self, text: str) -> None:
        """Print one line now."""
        with self._lock:
            now = time.perf_counter()
            print(f"[{now - self.t0:7.1f} s] {text}", file=self.stream, flush=True)
            self._last = now

    def doing(self, what: str | None) -> None:
        """Set the current step (printed now, and again by the heartbeat); None: idle."""
        self._what, self._since = what, time.perf_counter()
        if what is not None:
            self.line(what)
            if self._thread is None:
                self._thread = threading.Thread(target=self._beat, daemon=True)
                self._thread.start()

    def status(self, what: str) -> None:
        """Update the current step's text for the heartbeat, printing nothing now."""
        if self._what is not None:
            self._what = what

    def _beat(self):
        while not self._stop.wait(0.25):
            what = self._what
            now = time.perf_counter()
            if what is not None and now - self._last >= self.every:
                self.line(f"  ... {what} ({now - self._since:.0f} s in this step)")

    def close(self) -> None:
        """Stop the heartbeat."""
        self._what = None
        self._stop.set()


class _Quiet(Progress):
    def __init__(self):
        super().__init__(stream=None)

    def line(self, text):
        pass

    def doing(self, what):
        pass

    def status(self, what):
        pass


QUIET = _Quiet()


def as_progress(progress) -> Progress:
    """`progress` as a :class:`Progress`: one already, a stream (a new one on it), True (one on
    standard error), or None / False (:data:`QUIET`)."""
    if progress is None or progress is False:
        return QUIET
    if isinstance(progress, Progress):
        return progress
    if progress is True:
        return Progress()
    if not callable(getattr(progress, "write", None)):
        raise TypeError(f"progress: expected a Progress, a stream with write(), True, False or None; got {type(progress).__name__}")
    return Progress(progress)
