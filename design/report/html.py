"""The report page's building blocks: the page model, its HTML and the table and number formats.

Examples
--------
>>> fmt(0.000123), fmt(12.3456), fmt(None), fmt(True)
('1.230e-04', '12.35', '&ndash;', 'yes')
>>> page = ReportPage("t", "s", (Section("a", "A", "<p>x</p>"),))
>>> '<section id="a"><h2>A</h2><p>x</p></section>' in render_html(page)
True
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

import numpy as np

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:0;color:#222;
background:#fafafa;line-height:1.45}
header{background:#1f3b57;color:#fff;padding:1.2em 2em}header h1{margin:0 0 .2em 0}
header p{margin:.2em 0;opacity:.9}
nav{background:#e8edf2;padding:.5em 2em;position:sticky;top:0;font-size:.9em}
nav a{margin-right:1.1em;color:#1f3b57;text-decoration:none}
main{max-width:1100px;margin:0 auto;padding:0 2em 3em 2em}
section{background:#fff;border:1px solid #ddd;border-radius:6px;margin:1.5em 0;
padding:.5em 1.5em 1em}
h2{border-bottom:2px solid #1f3b57;padding-bottom:.2em}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #eee}
figcaption{font-size:.88em;color:#555}figcaption a{color:#1f6fb4}
table{border-collapse:collapse;margin:.8em 0;font-size:.88em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right;vertical-align:top}
th{background:#eef2f6}td{white-space:nowrap}
td.l,th.l{text-align:left;white-space:normal}
tr.agrees td.v{background:#d9f2dd}tr.rounding td.v{background:#fff1c6}
tr.inconsistent td.v{background:#f9d3d0}
.ok{color:#217a35;font-weight:bold}.bad{color:#b3261e;font-weight:bold}
.note{font-size:.88em;color:#555}.kpi{display:inline-block;margin:.3em 1.2em .3em 0}
.kpi b{font-size:1.25em}code{background:#f2f2f2;color:#222;padding:0 .2em}
"""


@dataclass(frozen=True)
class Section:
    """One section of the page: its anchor, heading and HTML body."""

    anchor: str
    heading: str
    body: str


@dataclass(frozen=True)
class ReportPage:
    title: str
    subtitle: str
    sections: tuple[Section, ...]
    footer: str = ""


def esc(x) -> str:
    return html.escape(str(x))


def fmt(x, digits: int = 4) -> str:
    """A number for a table: significant digits, '-' for None / NaN."""
    if x is None:
        return "&ndash;"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return esc(x)
    if not math.isfinite(xf):
        return "&ndash;"
    if xf == 0.0:
        return "0"
    if abs(xf) >= 1e5 or abs(xf) < 1e-3:
        return f"{xf:.{digits - 1}e}"
    return f"{xf:.{digits}g}"


def table(headers, rows, *, left: int = 1, row_classes=None, value_cols=(), text_cols=()
          ) -> str:
    """An HTML table; the first ``left`` columns and ``text_cols`` are left-aligned text, the
    others numbers (right-aligned, not wrapped); ``value_cols`` get the row's verdict colour."""
    out = ["<table><tr>"]
    lefts = set(range(left)) | set(text_cols)
    for i, h in enumerate(headers):
        out.append(f'<th class="{"l" if i in lefts else ""}">{h}</th>')
    out.append("</tr>")
    for r, row in enumerate(rows):
        cls = f' class="{row_classes[r]}"' if row_classes else ""
        out.append(f"<tr{cls}>")
        for i, cell in enumerate(row):
            c = []
            if i in lefts:
                c.append("l")
            if i in value_cols:
                c.append("v")
            out.append(f'<td class="{" ".join(c)}">{cell}</td>')
        out.append("</tr>")
    out.append("</table>")
    return "".join(out)


def figure_html(f) -> str:
    """A <figure> for a :class:`chairpilot.design.report.figures.FigureFile`."""
    return (f'<figure><img src="{esc(f.png)}" alt="{esc(f.name)}">'
            f'<figcaption>{esc(f.caption)} <a href="{esc(f.data)}">data</a></figcaption>'
            "</figure>")


def render_html(page: ReportPage) -> str:
    """The whole page as one self-contained HTML document (inline CSS, relative images)."""
    nav = "".join(f'<a href="#{s.anchor}">{esc(s.heading)}</a>' for s in page.sections)
    body = "".join(f'<section id="{s.anchor}"><h2>{esc(s.heading)}</h2>{s.body}</section>'
                   for s in page.sections)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{esc(page.title)}</title><style>{CSS}</style></head><body>"
            f"<header><h1>{esc(page.title)}</h1><p>{page.subtitle}</p></header>"
            f"<nav>{nav}</nav><main>{body}<p class=\"note\">{page.footer}</p></main>"
            "</body></html>\n")
