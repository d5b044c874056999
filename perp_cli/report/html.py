"""The report as one self-contained HTML page: the tables, the figures and where every number
comes from, readable with no network and no other file.

``html_document`` writes the table model of ``model`` (as the other formats do: it prints what
the cells say, never computes a number or decides what is bold) with the figures embedded as
``data:`` URIs and a provenance section (the report's id and settings, and for each eval its
id, δ, policies, config and inputs). The page has no script, no font or style sheet from
elsewhere, and no link a reader needs to follow: opened from a mail attachment, it is whole.
The quick-scale banner opens the page as it opens every format.

Nothing here simulates or reads the artifact store: the stage hands in the figures' files
and the provenance.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from perp_cli.report.files import caption as figure_caption
from perp_cli.report.model import MISSING, Cell, Row, Table, first_banner, json_number


@dataclass(frozen=True)
class Provenance:
    """Where the page's numbers come from: the report's id and settings (``settings``), and
    one mapping per eval (``evals``: id, delta, policies, config, inputs)."""

    report_id: str = ""
    settings: Mapping[str, Any] = field(default_factory=dict)
    evals: Sequence[Mapping[str, Any]] = ()


_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2rem auto;
       max-width: 72rem; padding: 0 1rem; color: #1a1a1a; line-height: 1.45; }
h1 { font-size: 1.6rem; } h2 { font-size: 1.25rem; margin-top: 2.2rem; }
.banner { background: #fff3cd; border: 1px solid #e0b000; padding: .7rem 1rem; font-weight: 600; }
table { border-collapse: collapse; margin: 1rem 0 .3rem; font-size: .9rem; }
caption { caption-side: top; text-align: left; font-weight: 600; padding-bottom: .4rem; }
th, td { padding: .25rem .6rem; border-bottom: 1px solid #ddd; }
thead th { border-bottom: 2px solid #444; text-align: center; }
td { text-align: right; font-variant-numeric: tabular-nums; }
td:first-child, th:first-child, tbody th { text-align: left; }
tbody th { font-weight: normal; border-bottom: 1px solid #ddd; }
tr.paper td { font-style: italic; color: #555; }
.verdict-better { color: #0a6b1f; } .verdict-worse { color: #a11a1a; }
.footnote { font-size: .82rem; color: #444; max-width: 60rem; }
figure { margin: 1.5rem 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: .85rem; color: #444; }
details { margin: .4rem 0; } summary { cursor: pointer; }
pre { background: #f6f6f6; padding: .6rem; overflow-x: auto; font-size: .8rem; }
code { font-size: .85rem; }
"""


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _number_attributes(cell: Cell) -> str:
    """The numbers behind a cell, for a reader's tools (the text is what people read)."""
    parts = []
    for name in ("value", "ci_low", "ci_high", "std"):
        number = json_number(getattr(cell, name))
        if number is not None:
            parts.append(f' data-{name.replace("_", "-")}="{number!r}"')
    return "".join(parts)


def _cell(cell: Cell) -> str:
    text = _e(cell.text)
    if cell.bold and cell.text != MISSING:
        text = f"<strong>{text}</strong>"
    classes = []
    if cell.text in ("better", "worse"):
        classes.append(f"verdict-{cell.text}")
    klass = f' class="{" ".join(classes)}"' if classes else ""
    return f"<td{klass}{_number_attributes(cell)}>{text}</td>"


def _row(row: Row) -> str:
    klass = ' class="paper"' if row.source == "paper" else ""
    cells = "".join(_cell(cell) for cell in row.cells)
    return f'<tr{klass}><th scope="row">{_e(row.label)}</th>{cells}</tr>'


def _head(table: Table) -> str:
    if not table.header:
        heads = "".join(f'<th scope="col">{_e(c)}</th>' for c in table.columns)
        return f"<thead><tr>{heads}</tr></thead>"
    groups: list[tuple[str, int]] = []
    for group, _ in table.header:
        if groups and groups[-1][0] == group:
            groups[-1] = (group, groups[-1][1] + 1)
        else:
            groups.append((group, 1))
    top = "".join(f'<th scope="colgroup" colspan="{n}">{_e(g)}</th>' for g, n in groups)
    bottom = "".join(f'<th scope="col">{_e(label)}</th>' for _, label in table.header)
    first = f'<th scope="col" rowspan="2">{_e(table.columns[0])}</th>'
    return f"<thead><tr>{first}{top}</tr><tr>{bottom}</tr></thead>"


def html_table(table: Table) -> str:
    """One table as an HTML ``<table>`` (its footnote in a paragraph after it)."""
    body = "".join(_row(row) for row in table.rows)
    parts = [
        f'<section class="table" id="{_e(table.key)}">',
        f"<table><caption>{_e(table.title)}</caption>{_head(table)}<tbody>{body}</tbody></table>",
    ]
    if table.footnote:
        parts.append(f'<p class="footnote">{_e(table.footnote)}</p>')
    parts.append("</section>")
    return "\n".join(parts)


def _figure(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    caption = figure_caption(path.name)
    return (
        f'<figure id="{_e(path.stem)}"><img src="data:image/png;base64,{data}" '
        f'alt="{_e(caption)}"><figcaption>{_e(caption)} <code>{_e(path.name)}</code>'
        "</figcaption></figure>"
    )


def _json_block(data: Any) -> str:
    text = json.dumps(data, indent=2, sort_keys=True, ensure_ascii=False, default=str)
    return f"<pre>{_e(text)}</pre>"


def _provenance(provenance: Provenance) -> str:
    parts = ['<section id="provenance"><h2>Where the numbers come from</h2>']
    if provenance.report_id:
        parts.append(
            f"<p>Report <code>{_e(provenance.report_id)}</code>; <code>perp artifacts show "
            "ID</code> prints any artifact's manifest (config, seeds, code and library "
            "versions, commit).</p>"
        )
    if provenance.settings:
        parts.append("<details open><summary>The report's settings</summary>")
        parts.append(_json_block(dict(provenance.settings)) + "</details>")
    for record in provenance.evals:
        policies = ", ".join(str(p) for p in record.get("policies", ()))
        # A record that is no eval (a drive) says what it is and sums itself up.
        what = record.get("what", "Eval")
        summary = record.get("summary", f"δ = {record.get('delta', '?')}, {policies}")
        parts.append(
            f'<details class="{_e(what.lower())}" id="{_e(record.get("id", ""))}"><summary>'
            f"{_e(what)} <code>{_e(record.get('id', ''))}</code>: {_e(summary)}</summary>"
        )
        inputs = record.get("inputs") or []
        if inputs:
            items = []
            for item in inputs:
                line = f"{_e(item.get('kind', ''))} <code>{_e(item.get('id', ''))}</code>"
                if item.get("config") is not None:
                    line += f"<details><summary>its config</summary>{_json_block(item['config'])}"
                    line += "</details>"
                items.append(f"<li>{line}</li>")
            parts.append(f"<p>Built on:</p><ul>{''.join(items)}</ul>")
        parts.append("<p>Config:</p>" + _json_block(record.get("config", {})) + "</details>")
    parts.append("</section>")
    return "\n".join(parts)


def html_document(
    tables: Iterable[Table],
    figures: Sequence[Path] = (),
    provenance: Provenance | None = None,
    title: str = "perp report",
) -> str:
    """The whole page: the banner, every table, every figure (embedded), the provenance."""
    tables = list(tables)
    banner = first_banner(tables)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{_STYLE}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
    ]
    if banner:
        parts.append(f'<p class="banner" role="alert">{_e(banner)}</p>')
    parts.append('<section id="tables"><h2>Tables</h2>')
    parts += [html_table(table) for table in tables]
    parts.append("</section>")
    if figures:
        parts.append('<section id="figures"><h2>Figures</h2>')
        parts += [_figure(path) for path in figures]
        parts.append("</section>")
    if provenance is not None:
        parts.append(_provenance(provenance))
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
