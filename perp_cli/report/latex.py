r"""The table model of ``model`` as LaTeX: booktabs tables, in ASCII, that pdflatex compiles.

``latex_tables`` is the ``latex`` format of ``formats.render`` (a fragment to ``\input``);
``latex_document`` wraps it in a document that pdflatex compiles as it is. Every character the
report can print leaves as ASCII LaTeX (``latex_escape``), and a table with several column
groups is split into one tabular per quantity (``LATEX_SPLIT_GROUPS``) so that it fits a page.
As every format, it prints what the cells say: it never computes a number or decides what is
bold. Nothing here simulates or reads the artifact store.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Iterable, Sequence

from perp_cli.report.model import MISSING, Cell, Row, Table, first_banner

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


def latex_tables(tables: Sequence[Table]) -> str:
    """The tables as a LaTeX fragment: a comment naming the packages it needs, then a float
    per table."""
    parts: list[str] = [
        "% perp report tables; needs \\usepackage{booktabs} and \\usepackage{graphicx}",
    ]
    banner = first_banner(tables)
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
    body = latex_tables(list(tables))
    return LATEX_PREAMBLE + "\\begin{document}\n\n" + body + "\n\\end{document}\n"
