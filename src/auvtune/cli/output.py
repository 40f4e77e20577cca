"""What the commands print: the consoles, tables that are never cut, plain progress lines
for a pipe or a log, JSON, CSV."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import time

import click
from rich.console import Console
from rich.markup import escape
from rich.measure import Measurement
from rich.table import Table
from rich.text import Text

from .. import report


def _console(stderr: bool = False) -> Console:
    """A console that does not wrap at 80 columns where nobody reads it at 80 columns: a
    pipe or a log gets 200 (COLUMNS, when set, wins; a terminal gets its own width)."""
    stream = sys.stderr if stderr else sys.stdout
    piped = not (hasattr(stream, "isatty") and stream.isatty())
    return Console(stderr=stderr, width=200 if piped and "COLUMNS" not in os.environ else None)


console = _console()


err_console = _console(stderr=True)


class PlainLog:
    """Progress as plain lines on stderr where it is not a terminal (a pipe, a CI log): a
    line per stage, and per tenth of a sweep, each with the seconds since the start; a
    terminal gets the live bar instead."""

    def __init__(self):
        self.on = not err_console.is_terminal
        self.t0 = time.perf_counter()
        self.last = None

    def stage(self, text: str) -> None:
        if self.on and text != self.last:
            self.last = text
            # one line whatever its length: a log is read by lines, not at 80 columns
            err_console.print(
                f"[{time.perf_counter() - self.t0:7.1f} s] {escape(text)}", soft_wrap=True
            )

    def sweep(
        self, label: str, done: int, total: int, eta: float = math.inf, tail: str = ""
    ) -> None:
        """A line per tenth of ``total`` (per label: a refinement's levels each have theirs),
        with the time left at the current rate."""
        if self.on and total:
            tenth = min(10, int(10 * done / total))
            if (label, tenth) != getattr(self, "_tenth", None):
                self._tenth = (label, tenth)
                left = f"; {eta:,.1f} s left" if math.isfinite(eta) and done < total else ""
                self.stage(f"{label}: {10 * tenth} % ({done:,} of {total:,}{left}{tail})")


def _fits(table: Table, width: int) -> bool:
    """Whether ``table`` printed ``width`` columns wide shows every cell and every word of
    its headers: rich's own minimum can be short of what its layout then needs, and it cuts
    the last column rather than wrap a header."""
    wide = console.options.update_width(1_000_000)  # the table's own minimum, not clamped
    if Measurement.get(console, wide, table).minimum > width:
        return False
    probe = Console(width=width, record=True, file=io.StringIO(), color_system=None)
    probe.print(table)
    shown = probe.export_text()
    words = [w for c in table.columns for w in Text.from_markup(str(c.header)).plain.split()]
    cells = [Text.from_markup(str(x)).plain for c in table.columns for x in c.cells]
    return all(w in shown for w in words + cells)


def apart(value: float, limit: float) -> tuple[str, str]:
    """``value`` and ``limit`` with the fewest significant digits (at least 2) that tell
    their magnitudes apart, so that "0.034 outside +-0.033" never prints as 0.03 and 0.033."""
    for d in range(2, 8):
        a, b = f"{abs(value):.{d}g}", f"{limit:.{d}g}"
        if a != b:
            break
    return f"{value:.{d}g}", b


def show_table(table: Table) -> None:
    """Print a table whole: where the terminal is narrower than its narrowest layout, one
    block per row, ``column: value`` per line, so that no column or cell is cut."""
    if _fits(table, console.width):
        console.print(table)
        return
    if table.title:
        console.print(table.title)
    columns = [(c.header, list(c.cells)) for c in table.columns]
    for i in range(table.row_count):
        for header, cells in columns:
            console.print(f"  {header}: {cells[i] if i < len(cells) else ''}")
        console.print()


def emit_json(obj) -> None:
    """Print one strict JSON object (non-finite numbers as null)."""
    click.echo(json.dumps(report.jsonable(obj), allow_nan=False))


def say(text: str) -> None:
    """Print without wrapping: a result line stays one line (and greppable) in any terminal."""
    console.print(text, soft_wrap=True)


def say_err(text: str) -> None:
    err_console.print(text, soft_wrap=True)


def write_csv(path, header, rows) -> int:
    """Write a CSV file (one header row); return the number of data rows."""
    n = 0
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for row in rows:
            w.writerow(row)
            n += 1
    return n
