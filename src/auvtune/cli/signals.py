"""Ctrl-C and SIGTERM: one line on stderr and exit code 128 + the signal's number, and a
second signal within a grace period cannot break the first one's clean-up."""

from __future__ import annotations

import signal
import sys
import time

from rich.markup import escape

from .output import say_err


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C raises KeyboardInterrupt (:func:`~auvtune.cli.app.main`
    installs it): a sweep stops the same way, its committed chunks kept and its run
    recorded as interrupted."""


#: Seconds after a signal during which the next one is ignored: long enough for the
#: clean-up the first one began (claims given back, the run recorded), short enough that a
#: Ctrl-C pressed again later still stops a command that went on.
SIGNAL_GRACE = 2.0


last_signal: list[float] = []


def _first_signal(exc_type):
    """A handler that raises ``exc_type``, but not again within :data:`SIGNAL_GRACE` s of
    the last signal it raised for: a second Ctrl-C cannot break the first one's clean-up
    into a traceback, and one that comes later (the first was lost, say in a library's
    callback) still stops the command."""

    def handler(signum, frame):
        now = time.monotonic()
        if last_signal and now - last_signal[-1] < SIGNAL_GRACE:
            return
        last_signal[:] = [now]
        raise exc_type

    return handler


terminate = _first_signal(Terminated)


interrupt = _first_signal(KeyboardInterrupt)


def _interrupt_code(exc: BaseException) -> int:
    """128 + the signal's number, as a shell reports a process the signal ended: 130 for
    Ctrl-C (SIGINT), 143 for SIGTERM."""
    return 128 + (signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)


def stop(exc: KeyboardInterrupt, text: str = "interrupted"):
    """Answer an interrupt with one line on stderr and its exit code."""
    say_err(escape(text))
    sys.exit(_interrupt_code(exc))
