"""The paper's tables built from our aggregates, and their renderers, under one name.

``build_tables`` turns the output of ``tables.summarize`` and ``tables.paired_comparisons``
into a neutral table model (``Table`` → ``Row`` → ``Cell``: text as printed, the raw numbers
behind it, a bold flag). ``render`` writes that model as rich text, markdown, LaTeX (booktabs),
CSV (one long table for all tables), JSON or HTML; ``latex_document`` wraps the LaTeX in a
document that pdflatex compiles as it is. The paper's own numbers (``paper``) are only ever
added as rows labelled "(paper)", never mixed into ours.

This module only gathers the public names of the others: the table model is in ``model``, the
order of the tables in ``builders``, the tables themselves in ``delta_tables`` and
``paired_tables`` (their shared heads and rows in ``common``), the renderers in ``formats``
and ``latex``. Nothing here simulates or reads the artifact store.
"""

from __future__ import annotations

from perp_cli.names import FORMATS
from perp_cli.report.builders import (
    QUICK_MAX_HORIZON,
    QUICK_MAX_ROLLOUTS,
    QUICK_SCALE_BANNER,
    build_tables,
    quick_scale,
)
from perp_cli.report.common import FEW_KEPT, PAPER_SUFFIX, delta_label
from perp_cli.report.formats import CSV_COLUMNS, Format, render, render_rich, table_to_dict
from perp_cli.report.latex import (
    LATEX_PREAMBLE,
    LATEX_SPLIT_GROUPS,
    latex_document,
    latex_escape,
)
from perp_cli.report.model import MISSING, Cell, Row, Table

__all__ = [
    "CSV_COLUMNS",
    "FEW_KEPT",
    "FORMATS",
    "LATEX_PREAMBLE",
    "LATEX_SPLIT_GROUPS",
    "MISSING",
    "PAPER_SUFFIX",
    "QUICK_MAX_HORIZON",
    "QUICK_MAX_ROLLOUTS",
    "QUICK_SCALE_BANNER",
    "Cell",
    "Format",
    "Row",
    "Table",
    "build_tables",
    "delta_label",
    "latex_document",
    "latex_escape",
    "quick_scale",
    "render",
    "render_rich",
    "table_to_dict",
]
