"""The paper's tables built from our aggregates, and their renderers.

``build_tables`` turns the output of ``tables.summarize`` and ``tables.paired_comparisons``
into a neutral table model (``Table`` → ``Row`` → ``Cell``: text as printed, the raw numbers
behind it, a bold flag). ``render`` writes that model as rich text, markdown, LaTeX (booktabs),
CSV (one long table for all tables) or JSON; ``latex_document`` wraps the LaTeX in a document
that pdflatex compiles as it is. The paper's own numbers (``paper``) are only ever added as
rows labelled "(paper)", never mixed into ours.

This module only gathers the public names of three: the table model is in ``model``, the
builders (and the paper's rows) in ``builders``, the renderers in ``formats``. Nothing here
simulates or reads the artifact store.
"""

from __future__ import annotations

from perp_cli.names import FORMATS
from perp_cli.report.builders import (
    EMISSIONS_E8_DECIMALS,
    EMISSIONS_G_DECIMALS,
    FEW_KEPT,
    METRIC_LABELS,
    PAPER_SUFFIX,
    QUICK_MAX_HORIZON,
    QUICK_MAX_ROLLOUTS,
    QUICK_SCALE_BANNER,
    SPEED_DECIMALS,
    build_tables,
    delta_label,
    quick_scale,
)
from perp_cli.report.formats import (
    CSV_COLUMNS,
    LATEX_PREAMBLE,
    LATEX_SPLIT_GROUPS,
    Format,
    latex_document,
    latex_escape,
    render,
    render_rich,
    table_to_dict,
)
from perp_cli.report.model import MISSING, Cell, Row, Table

__all__ = [
    "CSV_COLUMNS",
    "EMISSIONS_E8_DECIMALS",
    "EMISSIONS_G_DECIMALS",
    "FEW_KEPT",
    "FORMATS",
    "LATEX_PREAMBLE",
    "LATEX_SPLIT_GROUPS",
    "METRIC_LABELS",
    "MISSING",
    "PAPER_SUFFIX",
    "QUICK_MAX_HORIZON",
    "QUICK_MAX_ROLLOUTS",
    "QUICK_SCALE_BANNER",
    "SPEED_DECIMALS",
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
