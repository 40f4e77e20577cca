"""What a user reads names no work item and no file outside the repository.

Work-item numbers belong in commit messages and notes; a user of a clone has neither the
project's issue list nor the folders beside the repository. Checked: the package's sources
and data files, the docs, the README, and the help text of every command. (The report is
checked in ``test_report.py``, on a reproduction it runs anyway.)
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import click
import pytest
from hypothesis import given
from hypothesis import strategies as st

from auvtune.cli import cli

ROOT = Path(__file__).resolve().parent.parent
#: Work-item numbers, the conventions file the docs restate, and folders outside the clone.
FORBIDDEN = re.compile(r"\b(issue|work item|ticket) #?\d+|model-conventions|\.\./shared", re.I)


def _files():
    yield ROOT / "README.md"
    yield from sorted((ROOT / "docs").glob("*.md"))
    for ext in ("py", "toml", "csv"):
        yield from sorted((ROOT / "src" / "auvtune").rglob(f"*.{ext}"))


@pytest.mark.parametrize("path", list(_files()), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_internal_reference_in_a_file_users_read(path):
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        assert not FORBIDDEN.search(line), f"{path.relative_to(ROOT)}:{n}: {line.strip()}"


def _commands(group: click.Group, prefix=()):
    for name, cmd in group.commands.items():
        yield (*prefix, name), cmd
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, (*prefix, name))


def test_no_internal_reference_in_any_help_text():
    ctx = click.Context(cli, info_name="auvtune")
    texts = {"auvtune": cli.get_help(ctx)}
    for path, cmd in _commands(cli):
        sub = click.Context(cmd, info_name=" ".join(path), parent=ctx)
        texts[" ".join(path)] = cmd.get_help(sub)
    assert len(texts) > 8
    for name, text in texts.items():
        m = FORBIDDEN.search(text)
        assert m is None, f"auvtune {name} --help: {m.group(0)!r}"


def test_the_html_report_renders_the_inline_markup_the_markdown_uses():
    """*emphasis*, **bold** and `code` become tags in report.html as CommonMark reads them in
    report.md (markdown-it-py, the Markdown check's parser, is the reference); a star between
    spaces stays a star."""
    from markdown_it import MarkdownIt

    from auvtune.report import Section, render_html

    text = "**The counts.** *Candidates* were run; *left out* sets, `a*b`, a * b and |d|*2."
    want = MarkdownIt("commonmark").renderInline(text)
    got = render_html("t", [Section("s", paragraphs=[text])])
    assert want in got, (want, got)


@given(
    st.floats(1e-6, 1.0),
    st.floats(1e-5, 0.5),
    st.booleans(),
)
def test_a_value_past_its_band_prints_past_it(band, excess, negative):
    """The whiteness warnings print the worst correlation and the band with digits enough
    to show the one past the other (0.0334 outside +-0.0333, not 0.03 outside +-0.033)."""
    from auvtune.cli.output import apart

    worst = band * (1 + excess) * (-1 if negative else 1)
    a, b = apart(worst, band)
    assert abs(float(a)) > float(b)
    assert math.isclose(float(a), worst, rel_tol=0.06) and math.isclose(
        float(b), band, rel_tol=0.06
    )


def test_tune_help_ends_with_each_subsystems_defaults(capsys):
    """The epilog is read from the packaged study files when the help is shown."""
    from cli_helpers import run

    from auvtune import search

    code, out, _ = run(["tune", "--help"], capsys)
    assert code == 0 and "Defaults (Table 2's rows):" in out
    for sub in ("surge", "heading", "diving"):
        g = search.default_config(sub).grid
        assert f"{sub}: accuracy {g.accuracy:g} over {g.range[0]:g}..{g.range[1]:g}" in out
