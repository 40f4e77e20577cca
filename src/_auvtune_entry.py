"""The ``auvtune`` command's entry point, outside the package.

Importing :mod:`auvtune.cli` takes a second or more (numpy, numba, matplotlib, the
kernels), and nothing in the package can catch a Ctrl-C in that second: the package is
what is being imported. Raised in the middle of an import, the interrupt gives a
traceback, or is swallowed where a library ignores errors (a weakref callback of the
import machinery) and the command runs on. So this module, with only the standard
library, holds SIGINT and SIGTERM back while it imports the command line, and then
answers one that came as :func:`auvtune.cli.main` answers one later: one line on stderr
and exit code 128 + the signal's number (130 for Ctrl-C, 143 for SIGTERM).
"""

import signal
import sys

_held: list[int] = []


def _hold(signum, frame):
    _held.append(signum)


# a signal the parent made us ignore (a background job) stays ignored
_previous = {
    s: signal.signal(s, _hold)
    for s in (signal.SIGINT, signal.SIGTERM)
    if signal.getsignal(s) is not signal.SIG_IGN
}
try:
    from auvtune.cli import main as _main
finally:
    for _signum, _handler in _previous.items():
        signal.signal(_signum, _handler)
if _held:
    sys.stderr.write("interrupted while starting: nothing was run\n")
    raise SystemExit(128 + _held[0])


def main() -> None:
    """The ``auvtune`` command: the process ends when it returns."""
    _main(program=True)


__all__ = ["main"]

if __name__ == "__main__":
    main()
