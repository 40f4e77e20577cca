"""Rendering of the report: sections, number formats, Markdown, self-contained HTML and JSON."""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import re
from pathlib import Path

import numpy as np

from ..search import format_values


@dataclasses.dataclass
class Section:
    """One section of the report: paragraphs, then tables ``(caption, header, rows)``, then
    figures ``(caption, path of the PNG)``."""

    title: str
    paragraphs: list[str] = dataclasses.field(default_factory=list)
    tables: list[tuple[str, list[str], list[list[str]]]] = dataclasses.field(default_factory=list)
    images: list[tuple[str, Path]] = dataclasses.field(default_factory=list)


def fmt(x, nd=2) -> str:
    """A number with ``nd`` decimals; ``-`` for None, ``n/a`` for NaN, strings as they are."""
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if isinstance(x, float) and not math.isfinite(x):
        return "n/a" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return f"{x:.{nd}f}"


def fmt_amount(x) -> str:
    """A thrust amount (a total variation, an effort) for a column of them: one decimal and
    thousands separators from 1 up (``13,899.7``, ``650.0``), three digits below (``0.0421``)."""
    if x is None:
        return "-"
    return f"{x:,.1f}" if abs(x) >= 1 else f"{x:.3g}"


def fmt_params(p) -> str:
    """A parameter set as Table 2 writes it, ``[-0, -39, -40]`` (the sign of a zero kept).

    The search's formatter (:func:`auvtune.search.format_values`), so the report
    and the CLI print a parameter set the same way.
    """
    return format_values(p, negative=None, short=True)


def _cell(text: str) -> str:
    """A table cell's text for Markdown: a ``|`` (``|f|``, ``|h^T e|``) would end the cell."""
    return str(text).replace("|", "\\|")


def render_markdown(title: str, sections: list[Section], base: Path | None = None) -> str:
    """The report as Markdown; the figures are linked relative to ``base``, the folder the
    Markdown file is written to (default: by file name)."""
    lines = [f"# {title}", "", "Contents:", ""]
    lines += [f"{i + 1}. {s.title}" for i, s in enumerate(sections)] + [""]
    for s in sections:
        lines += [f"## {s.title}", ""]
        for p in s.paragraphs:
            lines += [p, ""]
        for caption, header, rows in s.tables:
            if caption:
                lines += [f"**{caption}**", ""]
            lines.append("| " + " | ".join(map(_cell, header)) + " |")
            lines.append("|" + "|".join("---" for _ in header) + "|")
            for r in rows:
                lines.append("| " + " | ".join(map(_cell, r)) + " |")
            lines.append("")
        for caption, path in s.images:
            link = Path(path).name if base is None else _relative(Path(path), Path(base))
            lines += [f"![{caption}]({link})", "", f"*{caption}*", ""]
    return "\n".join(lines)


def _relative(path: Path, base: Path) -> str:
    """``path`` relative to ``base`` in URL form (``figures/fig2_heading.png``)."""
    try:
        return path.resolve().relative_to(base.resolve()).as_posix()
    except ValueError:  # a figure outside the report's folder: by absolute path
        return path.resolve().as_uri()


_CSS = (
    "\n"
    "body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;"
    "margin:2em auto;padding:0 1em;color:#222;line-height:1.45}\n"
    "h1{font-size:1.7em;border-bottom:2px solid #345;padding-bottom:.2em}"
    "h2{font-size:1.3em;margin-top:1.8em;color:#234}\n"
    "table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.92em}"
    "th,td{border:1px solid #bbb;padding:.3em .6em;text-align:left}td.num{text-align:right}\n"
    "th{background:#e8eef4}td:first-child,th:first-child{text-align:left}"
    "caption{caption-side:top;text-align:left;font-weight:600;padding:.3em 0}\n"
    "tr:nth-child(even) td{background:#f7f9fb}img{max-width:100%;border:1px solid #ccc}"
    "figure{margin:1em 0}figcaption{font-style:italic;color:#555}\n"
    ".ok{color:#176c2a;font-weight:600}.no{color:#a31b1b;font-weight:600}"
    "code{background:#f2f2f2;padding:0 .2em}\n"
    "nav.toc{border:1px solid #ccd;background:#f6f8fa;padding:.4em 1.2em;margin:1em 0}"
    "nav.toc ol{margin:.3em 0;padding-left:1.4em}\n"
    # on paper: no page width, tables and figures kept whole, links' targets not needed
    "@media print{body{max-width:none;margin:0;font-size:10pt;color:#000}"
    "nav.toc{display:none}h2{page-break-after:avoid;break-after:avoid}"
    "table,figure{page-break-inside:avoid;break-inside:avoid}"
    "tr:nth-child(even) td,th{background:none}img{border:none;max-width:100%}"
    "a{color:#000;text-decoration:none}}\n"
)


def _anchor(title: str, i: int) -> str:
    """A section's id: its number and its title's words (stable, ASCII)."""
    words = re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")
    return f"s{i + 1}-{words}"[:60]


#: ``*emphasis*`` as CommonMark reads it in the report's text: a star against a word on
#: each side (``a * b`` and ``|d - a|*`` are left alone).
_EMPHASIS = re.compile(r"(?<![\w*])\*(?=[^\s*])([^*\n]*?[^\s*])\*(?![\w*])")


def _inline(text: str) -> str:
    t = html.escape(text)
    # `code` spans, **bold** and *emphasis*, the inline forms the report uses
    parts = t.split("`")
    t = "".join(
        f"<code>{p}</code>" if i % 2 else _EMPHASIS.sub(r"<em>\1</em>", p.replace("**", "\0"))
        for i, p in enumerate(parts)
    )
    parts = t.split("\0")
    t = "".join(f"<strong>{p}</strong>" if i % 2 else p for i, p in enumerate(parts))
    return t.replace("HOLDS", '<span class="ok">holds</span>').replace(
        "FAILS", '<span class="no">does not hold</span>'
    )


_NUMERIC = re.compile(r"^\s*[-+]?(\d|\[|inf|n/a)")
# A sentence that happens to open with a number ("4 of 12 cells raised; ...") reads as text.
_NUMERIC_MAX = 40


def _cell_class(c: str) -> str:
    return "num" if _NUMERIC.match(c) and len(c) <= _NUMERIC_MAX else "txt"


def render_html(title: str, sections: list[Section]) -> str:
    """The report as one HTML page that opens offline: the figures are embedded as base64 PNG."""
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        '<nav class="toc"><b>Contents</b><ol>',
        *(
            f'<li><a href="#{_anchor(s.title, i)}">{html.escape(s.title)}</a></li>'
            for i, s in enumerate(sections)
        ),
        "</ol></nav>",
    ]
    for i, s in enumerate(sections):
        out.append(f'<h2 id="{_anchor(s.title, i)}">{html.escape(s.title)}</h2>')
        for p in s.paragraphs:
            out.append(f"<p>{_inline(p)}</p>")
        for caption, header, rows in s.tables:
            out.append("<table>")
            if caption:
                out.append(f"<caption>{_inline(caption)}</caption>")
            out.append("<tr>" + "".join(f"<th>{_inline(h)}</th>" for h in header) + "</tr>")
            for r in rows:
                out.append(
                    "<tr>"
                    + "".join(f'<td class="{_cell_class(c)}">{_inline(c)}</td>' for c in r)
                    + "</tr>"
                )
            out.append("</table>")
        for caption, path in s.images:
            data = base64.b64encode(Path(path).read_bytes()).decode()
            out.append(
                f'<figure><img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(caption)}</figcaption></figure>"
            )
    out.append("</body></html>")
    return "\n".join(out)


def jsonable(o):
    """Plain, strict-JSON data: numpy values to Python, NaN and infinities to null, keys to str."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.generic):
        return jsonable(o.item())
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    return o


def write_json(path: Path, obj) -> None:
    """Write ``obj`` as indented strict JSON (see :func:`jsonable`)."""
    Path(path).write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False), encoding="utf-8")
