"""SIGTERM where it would kill the process: a batch system's time limit, `kill`, or a sweep's
process group stopped as one. Python takes signals only in the main thread, and only where
SIGTERM still has its default action does slswf take it: a program (or a case's own
checkpointing, `engines.checkpoint.stop_signals`) that handles SIGTERM itself keeps its handler."""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

from .errors import Interrupted


def is_default(sig: int) -> bool:
    """`sig` would take its default action here (it kills the process), on the main thread."""
    return threading.current_thread() is threading.main_thread() and signal.getsignal(sig) is signal.SIG_DFL


class Sigterm:
    """What sigterm_raises holds: the signals received, and a switch to ignore further ones."""

    def __init__(self, owned: tuple[int, ...]):
        self.received: list[int] = []
        self.owned = owned  # the signals whose handler is sigterm_raises' (they had their default action)

    def ignore(self) -> None:
        """From now on until the block's end, the signals taken are ignored (work that must finish
        once begun, such as removing a folder)."""
        for sig in self.owned:
            signal.signal(sig, signal.SIG_IGN)


@contextmanager
def sigterm_raises(message: Callable[[str], str], signals: tuple[int, ...] = (signal.SIGTERM,)) -> Iterator[Sigterm]:
    """SIGTERM (and the other `signals`, e.g. a batch system's SIGUSR1) raises
    Interrupted(message(name of the signal)) here, where it would kill the process (elsewhere it
    is left as it is); the default action is back after the block. The Sigterm yielded lists the
    signals received: an exception raised where Python ignores it (in a finalizer, `__del__`) is
    lost, and the caller raises again where it can."""
    term = Sigterm(tuple(sig for sig in signals if is_default(sig)))

    def stop(signum, frame):
        term.received.append(signum)
        raise Interrupted(message(signal.Signals(signum).name))

    for sig in term.owned:
        signal.signal(sig, stop)
    try:
        yield term
    finally:
        for sig in term.owned:
            signal.signal(sig, signal.SIG_DFL)
