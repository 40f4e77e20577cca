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


#: Seconds after a signal during which the next one is ignored while the first one's
#: interrupt is being handled: long enough for the clean-up it began (claims given back,
#: the run recorded), short enough that a Ctrl-C pressed again later still stops a command
#: whose clean-up went on.
SIGNAL_GRACE = 2.0


#: The last signal that raised: ``(when, the interrupt it raised)``, time.monotonic's time.
last_signal: list[tuple[float, BaseException]] = []


def _being_handled(exc: BaseException) -> bool:
    """Whether ``exc`` is being handled on this thread: in an ``except`` or ``finally``
    block, or behind the one being handled there (its context or cause), as the
    ``SystemExit`` of :func:`stop` is."""
    seen, e = set(), sys.exc_info()[1]
    while e is not None and id(e) not in seen:
        if e is exc:
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _first_signal(exc_type):
    """A handler that raises ``exc_type``, but not again while the interrupt it last raised
    is being handled, within :data:`SIGNAL_GRACE` s of its signal: a second Ctrl-C cannot
    break the first one's clean-up into a traceback. One whose interrupt is not being
    handled (a library swallowed it, in a callback whose errors it ignores) raises again at
    once, and so does one after the grace."""

    def handler(signum, frame):
        now = time.monotonic()
        if last_signal:
            when, raised = last_signal[-1]
            if now - when < SIGNAL_GRACE and _being_handled(raised):
                return
        exc = exc_type()
        last_signal[:] = [(now, exc)]
        raise exc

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
