"""The signals that stop a run, and a block in which they wait.

SIGINT and SIGTERM stop every run of the project (a trial, a learn, a serve): their handlers
raise (``KeyboardInterrupt``, the run's own stop exception) to end the run where it is.
Some steps must not be cut in half by that — a message half sent to a bag writer or a
learner agent, a compiled batch of episodes whose count must match the weights it changed —
so they run inside :func:`signals_deferred`, and a stop signal that arrives meanwhile takes
effect right after the step.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from typing import Any

#: The signals that stop a run.
STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)

_deferring = False  # signals_deferred() is active (nested use is a no-op)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM arriving inside take effect at its end (in the main thread).

    Python runs a signal's handler between bytecodes, in the main thread, whichever thread
    the signal was delivered to. Inside, the handlers are replaced by ones that only note
    the signal; at the end the real handlers are back and a noted signal is raised again.
    Outside the main thread, where no Python handler runs, this does nothing. Costs four
    ``signal.signal`` calls (a few microseconds): for steps, not for inner loops.
    """
    global _deferring
    if _deferring or threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous: list[tuple[int, Any]] = []
    _deferring = True
    try:
        for sig in STOP_SIGNALS:
            handler = signal.getsignal(sig)
            if handler is None:  # installed outside Python: it could not be put back
                continue
            previous.append((sig, handler))  # first, so that it is put back whatever comes
            signal.signal(sig, lambda signum, _frame: caught.append(signum))
        yield
    finally:
        # A real handler put back may fire (and raise) at once: put them all back again
        # until one pass completes, then raise what fired.
        fired: BaseException | None = None
        while True:
            try:
                for signum, handler in previous:
                    signal.signal(signum, handler)
                break
            except BaseException as exc:
                fired = fired or exc
        _deferring = False
        if fired is not None:
            raise fired
        if caught:
            signal.raise_signal(caught[0])
