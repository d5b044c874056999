"""The table model of ``model`` written out: rich text, markdown, CSV, JSON; and ``render``,
which writes the tables in any format of ``names.FORMATS``.

``render(tables, fmt)`` dispatches to every renderer in one place: the four here (CSV: one long
table for all tables), LaTeX (``latex``) and HTML (a self-contained page, ``html``, which the
report stage also gives its figures). A renderer prints what the cells say: it never computes
a number or decides what is bold (the builders do), so the formats cannot disagree.

Nothing here simulates or reads the artifact store.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Sequence
from typing import Any, Literal

from rich.console import Console
from rich.table import Table as RichTable
from rich.text import Text

from perp_cli.errors import UserError
from perp_cli.names import FORMATS
from perp_cli.report.latex import latex_tables
from perp_cli.report.model import MISSING, Table, first_banner, json_number

Format = Literal["rich", "markdown", "latex", "csv", "json", "html"]


# --------------------------------------------------------------------------- renderers


def _rich_table(table: Table) -> RichTable:
    out = RichTable(title=table.title, caption=table.footnote or None, caption_justify="left")
    for index, column in enumerate(table.columns):
        out.add_column(column, justify="left" if index == 0 else "right", overflow="fold")
    for row in table.rows:
        row_style = "dim italic" if row.source == "paper" else ""
        cells = [Text(row.label, style=row_style)]
        for cell in row.cells:
            style = " ".join(part for part in (row_style, "bold" if cell.bold else "") if part)
            cells.append(Text(cell.text, style=style))
        out.add_row(*cells)
    return out


def render_rich(tables: Iterable[Table], console: Console) -> None:
    """Print the tables to a rich console (bold for the best, the paper's rows dimmed)."""
    tables = list(tables)
    banner = first_banner(tables)
    if banner:
        console.print(Text(banner, style="bold"))
        console.print()
    for table in tables:
        console.print(_rich_table(table))
        console.print()


def _markdown_escape(text: str) -> str:
    return text.replace("|", "\\|")


def _markdown(tables: Sequence[Table]) -> str:
    parts: list[str] = []
    banner = first_banner(tables)
    if banner:
        parts.append(f"**{_markdown_escape(banner)}**")
    for table in tables:
        lines = [f"### {table.title}", ""]
        lines.append("| " + " | ".join(_markdown_escape(c) for c in table.columns) + " |")
        lines.append("|" + "|".join(["---"] + ["---:"] * (len(table.columns) - 1)) + "|")
        for row in table.rows:
            cells = [_markdown_escape(row.label)]
            for cell in row.cells:
                text = _markdown_escape(cell.text)
                cells.append(f"**{text}**" if cell.bold and text != MISSING else text)
            lines.append("| " + " | ".join(cells) + " |")
        if table.footnote:
            lines += ["", f"_{table.footnote}_"]
        parts.append("\n".join(lines))
    return "\n\n".join(parts) + "\n"


# --------------------------------------------------------------------------- CSV, JSON

CSV_COLUMNS: tuple[str, ...] = (
    "banner",
    "table",
    "title",
    "row",
    "source",
    "column",
    "text",
    "value",
    "ci_low",
    "ci_high",
    "std",
    "bold",
)


def _csv_number(value: float | int | None) -> str:
    cleaned = json_number(value)
    return "" if cleaned is None else repr(float(cleaned))


def _csv(tables: Sequence[Table]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for table in tables:
        for row in table.rows:
            for column, cell in zip(table.columns[1:], row.cells, strict=True):
                writer.writerow(
                    [
                        table.banner,
                        table.key,
                        table.title,
                        row.label,
                        row.source,
                        column,
                        cell.text,
                        _csv_number(cell.value),
                        _csv_number(cell.ci_low),
                        _csv_number(cell.ci_high),
                        _csv_number(cell.std),
                        "true" if cell.bold else "false",
                    ]
                )
        if table.footnote:
            # One row per table (source "note") keeps the footnote, and with it the eval ids
            # the table came from, beside the numbers it explains.
            note = [table.banner, table.key, table.title, "", "note", "footnote"]
            writer.writerow([*note, table.footnote, "", "", "", "", "false"])
    return buffer.getvalue()


def table_to_dict(table: Table) -> dict[str, Any]:
    """A table as plain JSON-safe data (NaN becomes null; no banner is null)."""
    return {
        "banner": table.banner or None,
        "key": table.key,
        "title": table.title,
        "columns": list(table.columns),
        "footnote": table.footnote,
        "rows": [
            {
                "label": row.label,
                "source": row.source,
                "cells": [
                    {
                        "text": cell.text,
                        "value": json_number(cell.value),
                        "ci_low": json_number(cell.ci_low),
                        "ci_high": json_number(cell.ci_high),
                        "std": json_number(cell.std),
                        "bold": cell.bold,
                    }
                    for cell in row.cells
                ],
            }
            for row in table.rows
        ],
    }


def _json(tables: Sequence[Table]) -> str:
    data = [table_to_dict(table) for table in tables]
    return json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def render(tables: Iterable[Table], fmt: Format, width: int = 200) -> str:
    """The tables as one string in ``fmt`` (rich: plain text of the rich tables, ``width`` wide).

    A table's ``banner`` (the quick-scale warning) opens every format: a bold first line in
    rich and markdown, a comment and a bold line in LaTeX, a field in CSV and JSON, a
    highlighted first paragraph in HTML.
    """
    tables = list(tables)
    if fmt == "rich":
        buffer = io.StringIO()
        console = Console(file=buffer, width=width, color_system=None, force_terminal=False)
        render_rich(tables, console)
        return buffer.getvalue()
    if fmt == "markdown":
        return _markdown(tables)
    if fmt == "latex":
        return latex_tables(tables)
    if fmt == "csv":
        return _csv(tables)
    if fmt == "json":
        return _json(tables)
    if fmt == "html":
        from perp_cli.report.html import html_document

        return html_document(tables)
    raise UserError(f"unknown report format '{fmt}': use one of {', '.join(FORMATS)}.")
