"""Command-line interface: a thin layer over the library API.

Every deliberate error (:class:`~auvtune.errors.AuvtuneError`) becomes one line
on stderr and exit code 2; click's own usage errors also exit with 2; an interrupt
(Ctrl-C, SIGTERM) becomes one line and exit code 130 or 143.

One module per command group, over four shared ones:

* :mod:`~auvtune.cli.app`: the ``auvtune`` group and :func:`main`;
* :mod:`~auvtune.cli.options`: every option's constraint, checked once as click reads it,
  and the library's refusals named by the option the user typed;
* :mod:`~auvtune.cli.output`: consoles, tables never cut, progress lines, JSON and CSV;
* :mod:`~auvtune.cli.signals`: Ctrl-C and SIGTERM;
* the commands: :mod:`~auvtune.cli.vehicle` (``vehicle init``, ``vehicle show``),
  :mod:`~auvtune.cli.simulate`, :mod:`~auvtune.cli.reproduce` (``reproduce``,
  ``report``), :mod:`~auvtune.cli.tune`, :mod:`~auvtune.cli.results`,
  :mod:`~auvtune.cli.identify` (``experiment``, ``identify``, ``validate``),
  :mod:`~auvtune.cli.robust` (``robust``, ``scenarios show``).
"""

from __future__ import annotations

# the command modules register their commands on the group as they are imported
from . import identify, reproduce, results, robust, simulate, tune, vehicle  # noqa: F401
from .app import cli, main
from .output import console, err_console

__all__ = ["cli", "console", "err_console", "main"]
