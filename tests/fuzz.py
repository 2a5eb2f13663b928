"""Helpers for the property-based fuzz tests of bklva's readers.

Every reader, given any input, must give a result or one `BklvaError` (the CLI turns it into
one line and exit 2): never another exception, never a hang. `no_hang` bounds one example by a
limit that only a hang reaches (a timer signal in the main thread), so it cannot flake on a
slow or loaded machine the way a tight deadline would.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

HANG_SECONDS = 60.0


class Hang(AssertionError):
    """An example ran past HANG_SECONDS: the reader hangs on it."""


@contextlib.contextmanager
def no_hang(seconds: float = HANG_SECONDS) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield  # signals only reach the main thread; pytest runs tests there
        return

    def _raise(signum, frame):  # noqa: ARG001
        raise Hang(f"one example ran past {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, _raise)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
