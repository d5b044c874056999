"""The table model of ``model`` written out: rich text, markdown, LaTeX (booktabs), CSV, JSON,
HTML.

``render(tables, fmt)`` writes the tables in one format (CSV: one long table for all tables;
HTML: a self-contained page, ``html``, which the report stage also gives its figures);
``latex_document`` wraps the LaTeX in a document that pdflatex compiles as it is. A renderer
prints what the cells say: it never computes a number or decides what is bold (``builders``
does), so the formats cannot disagree.

Over 400 lines on purpose: half of it is LaTeX (the character tables pdflatex needs, the
booktabs layout, the split of a wide table); it stays beside the other four so that ``render``
dispatches to every renderer in one place (HTML's page is its own module, ``html``).

Nothing here simulates or reads the artifact store.
"""

from __future__ import annotations

import csv
import io
import json
import re
import unicodedata
from collections.abc import Iterable, Sequence
from typing import Any, Literal

from rich.console import Console
from rich.table import Table as RichTable
from rich.text import Text

from perp_cli.errors import UserError
from perp_cli.names import FORMATS
from perp_cli.report.model import MISSING, Cell, Row, Table, _clean

Format = Literal["rich", "markdown", "latex", "csv", "json", "html"]


# --------------------------------------------------------------------------- renderers


def _banner(tables: Sequence[Table]) -> str:
    return next((table.banner for table in tables if table.banner), "")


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
    banner = _banner(tables)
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
    banner = _banner(tables)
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


# --------------------------------------------------------------------------- LaTeX

# pdflatex reads UTF-8 but has a glyph for few characters beyond ASCII (it stops at "Unicode
# character Σ (U+03A3) not set up for use with LaTeX"), so every character the report can
# print leaves as ASCII LaTeX: text commands, or math set in $...$ (consecutive math merged,
# so "×10⁸" is one "$\times 10^{8}$" and never the "$$" of display math).
_LATEX_TEXT: dict[str, str] = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "–": "--",
    "—": "---",
    "…": r"\ldots{}",
    "‘": "`",
    "’": "'",
    "“": "``",
    "”": "''",
    "§": r"\S{}",
    "°": r"\ensuremath{^\circ}",
    "\u00a0": "~",
}
_LATEX_MATH: dict[str, str] = {
    "δ": r"\delta",
    "Δ": r"\Delta",
    "Σ": r"\Sigma",
    "σ": r"\sigma",
    "μ": r"\mu",
    "β": r"\beta",
    "γ": r"\gamma",
    "α": r"\alpha",
    "±": r"\pm",
    "×": r"\times",
    "·": r"\cdot",
    "−": "-",
    "≤": r"\leq",
    "≥": r"\geq",
    "≈": r"\approx",
    "→": r"\rightarrow",
    "↑": r"\uparrow",
    "↓": r"\downarrow",
    # In OT1 (pdflatex's default font encoding) these three print other glyphs in text.
    "<": "<",
    ">": ">",
    "|": "|",
}
_SUPERSCRIPTS: dict[str, str] = dict(zip("⁰¹²³⁴⁵⁶⁷⁸⁹⁻⁺", "0123456789-+", strict=True))
_SUBSCRIPTS: dict[str, str] = dict(zip("₀₁₂₃₄₅₆₇₈₉", "0123456789", strict=True))


def _latex_fallback(char: str) -> str:
    """A character perp does not expect: its ASCII decomposition (é → e), else "?"."""
    ascii_part = unicodedata.normalize("NFKD", char).encode("ascii", "ignore").decode()
    return "".join(_LATEX_TEXT.get(c, c) for c in ascii_part) or "?"


def latex_escape(text: str) -> str:
    """Text made safe for LaTeX, in ASCII: specials escaped, δ Δ Σ ± − × ⁸ … as math/commands."""
    pieces: list[tuple[bool, str]] = []  # (is math, LaTeX)

    def add(is_math: bool, latex: str) -> None:
        if pieces and pieces[-1][0] == is_math:
            previous = pieces[-1][1]
            # a control word followed by a letter or digit needs a space between
            word_end = is_math and re.search(r"\\[A-Za-z]+$", previous) is not None
            joiner = " " if word_end and latex[:1].isalnum() else ""
            pieces[-1] = (is_math, previous + joiner + latex)
        else:
            pieces.append((is_math, latex))

    index = 0
    while index < len(text):
        char = text[index]
        scripts = next((m for m in (_SUPERSCRIPTS, _SUBSCRIPTS) if char in m), None)
        if scripts is not None:
            end = index
            while end < len(text) and text[end] in scripts:
                end += 1
            run = "".join(scripts[c] for c in text[index:end])
            # the digits just before (the "10" of "10⁸") belong to the math
            base = ""
            if pieces and not pieces[-1][0]:
                match = re.search(r"\d+$", pieces[-1][1])
                if match:
                    base = match.group()
                    rest = pieces[-1][1][: match.start()]
                    pieces[-1] = (False, rest)
                    if not rest:
                        pieces.pop()
            add(True, f"{base}{'^' if scripts is _SUPERSCRIPTS else '_'}{{{run}}}")
            index = end
            continue
        if char in _LATEX_MATH:
            add(True, _LATEX_MATH[char])
        elif char in _LATEX_TEXT:
            add(False, _LATEX_TEXT[char])
        elif char.isascii():
            add(False, char)
        else:
            add(False, _latex_fallback(char))
        index += 1
    return "".join(f"${latex}$" if is_math else latex for is_math, latex in pieces)


_ROMAN_TITLE = re.compile(r"^Table ([IVXLC]+): (.+)$")


def _latex_caption(title: str) -> str:
    """LaTeX numbers its own tables ("Table 1: ..."), so "Table I: ..." becomes "... (the
    paper's Table I)"."""
    match = _ROMAN_TITLE.match(title)
    if match:
        roman, rest = match.groups()
        title = f"{rest[:1].upper()}{rest[1:]} (the paper's Table {roman})"
    return latex_escape(title)


LATEX_SPLIT_GROUPS = 3
"""A table with column groups (δs) and several quantities per group is set as one tabular per
quantity from this many groups on: Table I at four δs with CIs is ~780 pt wide in one tabular,
each of its two halves fits a page."""

# Shrink a tabular to the line width when (only when) it is wider: a narrow table keeps its
# size. \providecommand: the fragment may be \input more than once.
_LATEX_FIT = (
    r"\providecommand{\perpfit}[1]{\setbox0=\hbox{#1}"
    r"\ifdim\wd0>\linewidth\resizebox{\linewidth}{!}{\box0}\else\box0\fi}"
)


def _latex_cell(cell: Cell) -> str:
    text = latex_escape(cell.text)
    return rf"\textbf{{{text}}}" if cell.bold and cell.text != MISSING else text


def _latex_row(row: Row, columns: Sequence[int]) -> str:
    label = latex_escape(row.label)
    cells = [rf"\textit{{{label}}}" if row.source == "paper" else label]
    cells += [_latex_cell(row.cells[index]) for index in columns]
    return " & ".join(cells) + r" \\"


def _runs(labels: Sequence[str]) -> list[tuple[str, int, int]]:
    """(label, first, last) of each run of equal consecutive labels (1-based tabular columns
    after the row-label column)."""
    runs: list[tuple[str, int, int]] = []
    for offset, label in enumerate(labels):
        column = offset + 2
        if runs and runs[-1][0] == label:
            runs[-1] = (label, runs[-1][1], column)
        else:
            runs.append((label, column, column))
    return runs


def _latex_tabular(table: Table, columns: Sequence[int]) -> list[str]:
    """One booktabs tabular of ``table``'s data columns ``columns`` (indices into cells)."""
    lines = [r"\perpfit{%", rf"\begin{{tabular}}{{l{'c' * len(columns)}}}", r"\toprule"]
    if table.header:
        groups = [table.header[index][0] for index in columns]
        labels = [table.header[index][1] for index in columns]
        if len(set(labels)) == 1:
            top, bottom = _runs(labels), groups
        else:
            top, bottom = _runs(groups), labels
        spans = [rf"\multicolumn{{{b - a + 1}}}{{c}}{{{latex_escape(t)}}}" for t, a, b in top]
        lines.append(" & " + " & ".join(spans) + r" \\")
        lines.append("".join(rf"\cmidrule(lr){{{a}-{b}}}" for _, a, b in top))
        heads = [table.columns[0], *bottom]
    else:
        heads = [table.columns[0], *(table.columns[index + 1] for index in columns)]
    lines += [" & ".join(latex_escape(head) for head in heads) + r" \\", r"\midrule"]
    lines += [_latex_row(row, columns) for row in table.rows]
    lines += [r"\bottomrule", r"\end{tabular}}"]
    return lines


def _latex_parts(table: Table) -> list[list[int]]:
    """The data columns of each tabular the table is set as (see ``LATEX_SPLIT_GROUPS``)."""
    count = len(table.columns) - 1
    if not table.header:
        return [list(range(count))]
    groups = list(dict.fromkeys(group for group, _ in table.header))
    labels = list(dict.fromkeys(label for _, label in table.header))
    if len(labels) < 2 or len(groups) < LATEX_SPLIT_GROUPS:
        return [list(range(count))]
    return [[i for i in range(count) if table.header[i][1] == label] for label in labels]


def _latex_table(table: Table) -> str:
    lines = [
        r"\begin{table}[tbp]",
        r"\centering",
        rf"\caption{{{_latex_caption(table.title)}}}",
        rf"\label{{tab:perp-{table.key.replace('_', '-')}}}",
    ]
    if table.banner:
        # floats move away from the document's banner line: each carries its own
        lines.append(rf"{{\footnotesize\textbf{{{latex_escape(table.banner)}}}\par\smallskip}}")
    lines += [r"\small", r"\setlength{\tabcolsep}{4pt}"]
    for index, columns in enumerate(_latex_parts(table)):
        if index:
            lines.append(r"\par\medskip")
        lines += _latex_tabular(table, columns)
    if table.footnote:
        lines.append(
            rf"\par\smallskip{{\raggedright\footnotesize {latex_escape(table.footnote)}\par}}"
        )
    lines.append(r"\end{table}")
    return "\n".join(lines)


def _latex_comment(text: str) -> str:
    return "% " + "".join(
        char if char.isascii() else _LATEX_TEXT.get(char, _latex_fallback(char)) for char in text
    )


def _latex(tables: Sequence[Table]) -> str:
    parts: list[str] = [
        "% perp report tables; needs \\usepackage{booktabs} and \\usepackage{graphicx}",
    ]
    banner = _banner(tables)
    if banner:
        parts[0] += "\n" + _latex_comment(banner)
    parts[0] += "\n" + _LATEX_FIT
    if banner:
        parts.append(rf"\noindent\textbf{{{latex_escape(banner)}}}\par")
    parts += [_latex_table(table) for table in tables]
    return "\n\n".join(parts) + "\n"


LATEX_PREAMBLE = r"""\documentclass{article}
\usepackage[margin=2cm]{geometry}
\usepackage{booktabs}
\usepackage{graphicx}
"""
"""What ``latex_document`` needs: article, booktabs, graphicx (\resizebox) and geometry, all in
TeX Live's texlive-latex-base and texlive-latex-recommended."""


def latex_document(tables: Iterable[Table]) -> str:
    """A complete LaTeX document of the tables that ``pdflatex`` compiles as it is."""
    body = _latex(list(tables))
    return LATEX_PREAMBLE + "\\begin{document}\n\n" + body + "\n\\end{document}\n"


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
    cleaned = _clean(value)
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
                        "value": _clean(cell.value),
                        "ci_low": _clean(cell.ci_low),
                        "ci_high": _clean(cell.ci_high),
                        "std": _clean(cell.std),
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
        return _latex(tables)
    if fmt == "csv":
        return _csv(tables)
    if fmt == "json":
        return _json(tables)
    if fmt == "html":
        from perp_cli.report.html import html_document

        return html_document(tables)
    raise UserError(f"unknown report format '{fmt}': use one of {', '.join(FORMATS)}.")
