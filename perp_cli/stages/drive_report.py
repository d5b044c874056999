"""``perp report --drive ID``: the report of a person's drive (design §12.4; never simulates).

A ``report`` artifact like any other (the tables in every format, the figures, the HTML
page), over one drive instead of evals: ``report.drive``'s table and figures, and, where a
DTI read the drive (``perp train-dti --drives``, the newest such), the trait it inferred and
its latent plot with the drive beside the five simulated traits. The report's config names
the drive (``drives``, with no evals), its inputs are the drive and that DTI.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import Run
from perp_cli.report.files import FORMAT_FILES, LATEX_DOCUMENT, figure_name
from perp_cli.stages.common import build
from perp_cli.stages.report import report_config
from perp_cli.store import Artifact, artifact_id, table_schemas

_REBUILD = "perp drive (a drive is recorded, never rebuilt)"


def reader(run: Run, drive_id: str) -> Artifact | None:
    """The newest DTI in the store that inferred the drive's trait, if any."""
    found = [m for m in run.store.manifests("dti") if drive_id in (m.metrics.get("drives") or {})]
    return run.store.open("dti", found[-1].id) if found else None


def run(
    run: Run, drive_id: str, fmt: str = "rich", out: Path | None = None, overwrite: bool = False
) -> Artifact:
    """Render (or find) the report of the drive ``drive_id`` (an id or a unique prefix) and
    print its table in ``fmt``; with ``out``, copy its files there."""
    if out is not None and out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file: give a directory for the tables and figures.")
    drive = run.store.get(drive_id)
    if drive.kind != "drive":
        raise UserError(f"--drive {drive.id} is a {drive.kind} artifact: pass a drive id.")
    dti = reader(run, drive.id)
    config = report_config(run, [], False) | {"drives": [drive.id]}
    inputs = [drive, *([dti] if dti is not None else [])]
    aid = artifact_id("report", config, inputs, "report")
    artifact, _ = build(
        run, "report", aid, config, inputs, lambda d: _render(drive, dti, d, aid, config)
    )
    path = artifact.file(FORMAT_FILES[fmt])
    print(path.read_text(), end="")
    if out is not None:
        from perp_cli.report.export import export

        files = [(record.path, artifact.file(record.path)) for record in artifact.manifest.files]
        try:
            export(files, out, overwrite=overwrite)
        except OSError as exc:
            raise UserError(
                f"cannot write the report to {out} ({exc.strerror or exc}): pass another --out."
            ) from None
        run.log(f"wrote the report's tables and figures to {out}")
    run.log(f"report {aid}: tables and figures in {artifact.path}")
    return artifact


def _render(drive: Artifact, dti: Artifact | None, directory: Path, aid: str, settings) -> dict:
    from perp_cli.report import drive as drive_report
    from perp_cli.report.html import Provenance, html_document
    from perp_cli.report.render import latex_document, render

    steps = table_schemas.read(drive, "steps.parquet", table_schemas.DRIVE_STEPS, _REBUILD)
    simulated = None
    if any(record.path == "simulated.parquet" for record in drive.manifest.files):
        simulated = table_schemas.read(
            drive, "simulated.parquet", table_schemas.DRIVE_SIMULATED, _REBUILD
        )
    inferred = None if dti is None else (dti.id, dti.manifest.metrics["drives"][drive.id])
    config, metrics = drive.config, drive.manifest.metrics
    tables = [drive_report.drive_table(drive.id, config, metrics, steps, simulated, inferred)]
    for fmt, name in FORMAT_FILES.items():
        if fmt != "html":
            (directory / name).write_text(render(tables, fmt))
    (directory / LATEX_DOCUMENT).write_text(latex_document(tables))
    figures = [directory / drive_report.OFFSET_FIGURE, directory / drive_report.RING_FIGURE]
    drive_report.offset_figure(steps, figures[0], f"{drive.id}: advice and command")
    drive_report.ring_speed_figure(steps, simulated, figures[1], f"{drive.id}: the ring's speed")
    if dti is not None:
        figures.append(directory / figure_name("dti_latent"))
        shutil.copy2(dti.file("latent.png"), figures[-1])
    policy = config.get("policy", "?")
    record = {
        "id": drive.id,
        "what": "Drive",
        "summary": f"{policy}, {metrics.get('duration_s', 0):.1f} s, "
        f"{'finished' if metrics.get('finished') else 'unfinished'}",
        "config": config,
        "inputs": [{"kind": i.kind, "id": i.id} for i in drive.manifest.inputs],
    }
    page = html_document(
        tables,
        figures=figures,
        provenance=Provenance(aid, settings, [record]),
        title=f"perp report: drive {drive.id}",
    )
    (directory / FORMAT_FILES["html"]).write_text(page, encoding="utf-8")
    return {"drives": [drive.id], "dti": None if dti is None else dti.id, "evals": []}
