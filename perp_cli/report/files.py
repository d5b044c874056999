"""The files of a report artifact, declared once: each one's name pattern, the format it is
written in and, for a figure, its caption and place on the HTML page.

Every reader takes names from here: the report stage (``stages/report.py``,
``stages/drive_report.py``) writes them, ``html`` captions and orders the figures, and
``export`` (``perp report --out``) copies exactly the names matched here. A figure drawn
per hold length is named ``<stem>_d<δ>.png``, and ``<stem>_d<δ>_k<k>.png`` where the eval
had k > 1 advised cars (a penetration report draws one per count). Pure: names only.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cached_property

from perp_cli.names import FORMATS

_DELTA = "{delta}"
_K = "{k}"


@dataclass(frozen=True)
class ReportFile:
    """One file a report makes. ``pattern`` is its name, with ``{delta}`` and ``{k}`` where
    it is drawn per hold length (``{k}`` reads ``_k<k>`` for k > 1 advised cars and nothing
    for one); ``format`` is what it holds: the tables in a ``perp report --format``
    (``names.FORMATS``), ``"document"`` (the tables as a LaTeX document), ``"summary"`` (the
    CSV the tables were built from) or ``"figure"`` (a PNG); ``caption`` is a figure's on
    the page and ``place`` its place there (figures sort by place, then δ, then name)."""

    pattern: str
    format: str
    caption: str = ""
    place: int = 0

    @property
    def stem(self) -> str:
        """The name without its δ, k and suffix: ``time_space``, ``tables_document``."""
        return self.pattern.partition("_d{")[0].partition(".")[0]

    @property
    def per_delta(self) -> bool:
        return _DELTA in self.pattern

    def name(self, delta: int | None = None, k: int = 1) -> str:
        """The file's name, for hold length ``delta`` and ``k`` advised cars where it is
        drawn per δ."""
        if not self.per_delta:
            return self.pattern
        if delta is None:
            raise ValueError(f"{self.pattern} is drawn per hold length: give its delta")
        return self.pattern.replace(_DELTA, str(int(delta))).replace(
            _K, "" if k == 1 else f"_k{int(k)}"
        )

    def match(self, name: str) -> dict[str, int] | None:
        """``{"delta": δ, "k": k}`` (empty for a file not drawn per δ) if ``name`` is this
        file's, else None."""
        found = self._regex.fullmatch(name)
        if found is None:
            return None
        return {key: int(value or 1) for key, value in found.groupdict().items()}

    @cached_property
    def _regex(self) -> re.Pattern[str]:
        number = "[1-9][0-9]*"
        text = re.escape(self.pattern)
        text = text.replace(re.escape(_DELTA), f"(?P<delta>{number})")
        text = text.replace(re.escape(_K), f"(?:_k(?P<k>{number}))?")
        return re.compile(text)


#: Every file a report makes, tables first (in the order of ``names.FORMATS``'s files), then
#: the figures in the order the page shows them.
REPORT_FILES: tuple[ReportFile, ...] = (
    ReportFile("tables.md", "markdown"),
    ReportFile("tables.tex", "latex"),
    ReportFile("tables.csv", "csv"),
    ReportFile("tables.json", "json"),
    # The rich format is stored as its plain-text rendering.
    ReportFile("tables.txt", "rich"),
    # The page with the figures embedded: the one file to open or send.
    ReportFile("index.html", "html"),
    ReportFile("tables_document.tex", "document"),
    ReportFile("summary.csv", "summary"),
    ReportFile(
        "speed_vs_delta.png",
        "figure",
        "Average speed of all vehicles against the hold length δ.",
        place=0,
    ),
    ReportFile(
        "speed_vs_advised.png",
        "figure",
        "Average speed of all vehicles against the number of advised cars k.",
        place=1,
    ),
    # A report of a person's drive (perp report --drive).
    ReportFile(
        "drive_offset.png",
        "figure",
        "The advice, what the person commanded and drove, and their offset from the advice "
        "over time.",
        place=1,
    ),
    ReportFile(
        "drive_ring_speed.png",
        "figure",
        "The ring's mean speed over time: the person's drive against the same episode with a "
        "simulated driver.",
        place=1,
    ),
    ReportFile(
        "time_space_d{delta}{k}.png",
        "figure",
        "Time–space diagram of one rollout per policy: stop-and-go waves are the red bands "
        "moving backwards.",
        place=2,
    ),
    ReportFile(
        "training_curves_d{delta}{k}.png",
        "figure",
        "Training curves of the policies evaluated at this δ.",
        place=2,
    ),
    ReportFile(
        "dti_latent.png",
        "figure",
        "The driver-trait inference's latent space, coloured by trait.",
        place=3,
    ),
)

#: Where each ``perp report --format`` is stored inside a report artifact.
FORMAT_FILES: dict[str, str] = {f.format: f.pattern for f in REPORT_FILES if f.format in FORMATS}
if sorted(FORMAT_FILES) != sorted(FORMATS):
    raise AssertionError(f"a report stores every format once: {sorted(FORMAT_FILES)}")
#: The LaTeX document of the tables, and the summary they were built from.
(LATEX_DOCUMENT,) = (f.pattern for f in REPORT_FILES if f.format == "document")
(SUMMARY,) = (f.pattern for f in REPORT_FILES if f.format == "summary")
#: The figures, by stem (``time_space``, ``dti_latent``, …).
FIGURES: dict[str, ReportFile] = {f.stem: f for f in REPORT_FILES if f.format == "figure"}


def find(name: str) -> tuple[ReportFile, dict[str, int]] | None:
    """The declared file ``name`` is (with its δ and k where it has them), or None."""
    for declared in REPORT_FILES:
        found = declared.match(name)
        if found is not None:
            return declared, found
    return None


def figure_name(stem: str, delta: int | None = None, k: int = 1) -> str:
    """The file name of the figure ``stem`` (per δ and k where it is drawn per δ)."""
    return FIGURES[stem].name(delta, k)


def caption(name: str) -> str:
    """A figure's caption on the page, with its δ (and k, for k > 1) where it has them."""
    found = find(name)
    if found is None or not found[0].caption:
        return name.rpartition(".")[0].replace("_", " ") or name
    declared, where = found
    if "delta" not in where:
        return declared.caption
    held = f"δ = {where['delta']}" + (f", k = {where['k']}" if where["k"] != 1 else "")
    return f"{declared.caption} ({held})"


def page_order(name: str) -> tuple[int, int, str]:
    """The sort key of a figure on the page: its place, then δ, then its name."""
    found = find(name)
    if found is None:
        return (len(REPORT_FILES), 0, name.rpartition(".")[0] or name)
    declared, where = found
    return (declared.place, where.get("delta", 0), name.rpartition(".")[0])
