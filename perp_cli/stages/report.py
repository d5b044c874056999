"""``perp report``: the paper's tables and figures from eval artifacts (never simulates).

Writes a ``report`` artifact holding the tables in every format, the figures, one
self-contained HTML page of both (``index.html``) and the eval ids it used; prints the tables
in the format asked for. Which evals it covers is ``latest.select_evals``'s (the ids given, or
``--latest``). One eval prints one set of numbers whichever command prints it: the bootstrap
follows the evals where the config leaves it open (``statistics``), and the paper's rows
are printed by one rule (``paper_rows``).
"""

from __future__ import annotations

import dataclasses
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from perp_cli.errors import ArtifactValueError, UserError
from perp_cli.pipeline.runtime import Run
from perp_cli.report.files import FORMAT_FILES, LATEX_DOCUMENT, SUMMARY, figure_name, page_order
from perp_cli.stages.common import build
from perp_cli.stages.evaluate import ROLLOUTS_FILE, TRAJECTORIES_FILE
from perp_cli.stages.latest import advised_of
from perp_cli.stages.trials import CURVE_FILE  # what train-pcp and train-perp write
from perp_cli.store import Artifact, artifact_id

if TYPE_CHECKING:
    import pandas as pd

    from perp_cli.config import ScenarioConfig
    from perp_cli.report.model import Table


def statistics(run: Run, eval_configs: Sequence[dict]) -> dict:
    """How the report over evals with these configs bootstraps: ``eval.confidence``, the
    resamples ``builders.bootstrap_resamples`` decides, and the evals' own root seed (the
    run's where they have none or several). Taken from the evals wherever the config leaves
    it open, so that one eval prints one set of numbers whichever command prints it."""
    from perp_cli.report.builders import bootstrap_resamples

    e = run.cfg.eval
    seeds = {config.get("seed") for config in eval_configs}
    (seed,) = seeds if len(seeds) == 1 and None not in seeds else {run.cfg.seed}
    resamples = bootstrap_resamples(e.bootstrap_resamples, eval_configs)
    return {"confidence": e.confidence, "resamples": resamples, "seed": int(seed)}


def report_config(
    run: Run, eval_ids: list[str], compare_paper: bool, eval_configs: Sequence[dict] = ()
) -> dict:
    """What a report's id hashes (with the eval ids as its inputs): ``compare_paper`` as the
    tables apply it (``paper_rows``)."""
    stats = statistics(run, eval_configs)
    return {
        "evals": sorted(eval_ids),
        "compare_paper": compare_paper,
        "seed": stats["seed"],
        "bootstrap_resamples": stats["resamples"],
        "confidence": stats["confidence"],
    }


def paper_rows(run: Run, evals: list[Artifact], compare_paper: bool) -> bool:
    """Whether the tables print the paper's numbers: where asked and every eval ran the
    paper's ring; asked on another ring, the run says once why they are left out."""
    from perp_cli.report.builders import off_the_papers_ring

    if not compare_paper:
        return False
    differs = off_the_papers_ring(a.config for a in evals)
    if differs is not None:
        run.log(
            "the paper's numbers are left out of the tables: they are of its 40-car ring and "
            f"its driver, and these evals ran another ({differs})"
        )
    return differs is None


def run(
    run: Run,
    evals: list[Artifact],
    fmt: str = "rich",
    out: Path | None = None,
    compare_paper: bool = False,
    overwrite: bool = False,
) -> Artifact:
    """Render (or find) the report over ``evals`` and print its tables in ``fmt``; with
    ``out``, also copy its tables and figures there (``perp_cli.report.export``)."""
    if not evals:
        raise UserError(f"no eval artifact in {run.store.root}: run `perp eval` first.")
    if out is not None and out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file: give a directory for the tables and figures.")
    compare_paper = paper_rows(run, evals, compare_paper)
    config = report_config(run, [a.id for a in evals], compare_paper, [a.config for a in evals])
    aid = artifact_id("report", config, evals, "report")
    stats = {"confidence": config["confidence"], "resamples": config["bootstrap_resamples"],
             "seed": config["seed"]}  # fmt: skip

    def make(directory: Path) -> dict:
        return _render(run, evals, compare_paper, stats, directory, aid, config)

    artifact, _ = build(run, "report", aid, config, evals, make)
    if not any(record.path == FORMAT_FILES[fmt] for record in artifact.manifest.files):
        # Same id, older code: a report made before this format existed is made again (a
        # report is an input of nothing, so nothing goes stale).
        run.log(f"report {aid} was made before perp wrote {fmt}: rendering it again")
        again = dataclasses.replace(run, force=True)
        artifact, _ = build(again, "report", aid, config, evals, make)
    if not (fmt == "html" and out is not None):  # with --out, the page is said below
        _print(artifact, fmt)
    if out is not None:
        from perp_cli.report.export import export

        files = [(record.path, artifact.file(record.path)) for record in artifact.manifest.files]
        try:
            left_out = export(files, out, overwrite=overwrite)
        except OSError as exc:
            raise UserError(
                f"cannot write the report to {out} ({exc.strerror or exc}): pass another --out."
            ) from None
        if left_out:
            run.log(
                f"left out of {out}: {', '.join(left_out)} (report {aid} lists them, but no "
                "perp report makes such a file)"
            )
        run.log(f"wrote the report's tables and figures to {out}")
        if fmt == "html":
            # 230 KB of embedded PNGs on stdout helps nobody who asked for a folder.
            print(f"the HTML report: {out / FORMAT_FILES['html']} (open it in a browser)")
    run.log(f"report {aid}: tables and figures in {artifact.path}")
    return artifact


def _print(artifact: Artifact, fmt: str) -> None:
    # The rich format is stored as its plain-text rendering, so a report prints the same
    # whether it was just made or found in the store.
    path = artifact.file(FORMAT_FILES[fmt])
    if fmt == "html" and sys.stdout.isatty():
        # A page of embedded PNGs is for a browser, not a terminal; piped, it is printed.
        print(f"the HTML report: {path} (open it in a browser; --out DIR copies it there)")
        return
    print(path.read_text(), end="")


def _load_table(artifact: Artifact, name: str):
    """An eval's rollouts or trajectories, their columns checked before any is used."""
    from perp_cli.store import table_schemas

    schema = table_schemas.ROLLOUTS if name == ROLLOUTS_FILE else table_schemas.TRAJECTORIES
    delta = artifact.settings.delta
    return table_schemas.read(artifact, name, schema, f"perp eval --delta {delta} --force")


def _load_curve(upstream: Artifact, name: str):
    """A policy's training curve, its columns checked before the figure draws them."""
    from perp_cli.store import table_schemas

    config = upstream.settings
    rebuild = (
        f"perp train-perp --delta {config.delta} --variant {config.variant} --force"
        if upstream.kind == "residual"
        else f"perp train-pcp --delta {config.delta} --force"
    )
    return table_schemas.read(upstream, name, table_schemas.TRAINING_CURVE, rebuild)


def _render(
    run: Run,
    evals: list[Artifact],
    compare_paper: bool,
    stats: dict,
    directory: Path,
    report_id: str = "",
    settings: dict | None = None,
) -> dict:
    """Write the report's files into ``directory``: the tables in every format, the summary,
    the figures, then the HTML page of both; the report's metrics."""
    from perp_cli.config import ScenarioConfig
    from perp_cli.policies.osl import equilibrium_speed
    from perp_cli.report import figures
    from perp_cli.report.html import Provenance, html_document
    from perp_cli.report.penetration import crash_table
    from perp_cli.report.render import QUICK_SCALE_BANNER, quick_scale

    per_eval = {a.id: _load_table(a, ROLLOUTS_FILE) for a in evals}
    scenario = ScenarioConfig.model_validate(evals[0].config["scenario"])
    optimal = equilibrium_speed(scenario)
    # Judged from the evals' own configs, not this run's: `perp report` of a quick eval under
    # the paper config is still a smoke test.
    quick = quick_scale([a.config for a in evals])
    if quick is not None:
        run.log(f"these evals are at a quick scale ({quick}): the report's tables say so")
    if len({advised_of(a.config) for a in evals}) > 1:
        tables, summary = _penetration(evals, per_eval, stats, optimal, quick)
        figures.speed_vs_advised(summary, directory / figure_name("speed_vs_advised"), optimal)
    else:
        tables, summary = _tables(evals, per_eval, stats, compare_paper, optimal, scenario, quick)
        path = directory / figure_name("speed_vs_delta")
        figures.speed_vs_delta(summary, path, optimal, step_length=scenario.step_length)
    # Which cars crashed, where the evals had several advised cars (no table at k = 1).
    found = [(a.id, advised_of(a.config), per_eval[a.id]) for a in evals]
    crashes = crash_table(found, QUICK_SCALE_BANNER if quick is not None else "")
    tables += [crashes] if crashes is not None else []
    _write_tables(directory, tables, summary)
    curve_figures = []
    for artifact in evals:
        _time_space(artifact, per_eval[artifact.id], directory, scenario)
        curve_figures += _training_curves(run, artifact, directory)
    latent = _latent_figure(run, evals)
    if latent is not None:
        shutil.copy2(latent, directory / figure_name("dti_latent"))
    deltas = sorted({int(a.config["delta"]) for a in evals})
    page = html_document(
        tables,
        figures=_figure_order(directory),
        provenance=Provenance(report_id, settings or {}, [_eval_record(run, a) for a in evals]),
        title=f"perp report: δ = {', '.join(map(str, deltas))}",
    )
    (directory / FORMAT_FILES["html"]).write_text(page, encoding="utf-8")
    return {
        "evals": [a.id for a in evals],
        "deltas": deltas,
        "optimal_speed": optimal,
        "quick_scale": quick,
        "training_curves": curve_figures,
    }


def _tables(
    evals: list[Artifact],
    per_eval: dict[str, pd.DataFrame],
    stats: dict,
    compare_paper: bool,
    optimal_speed: float,
    scenario: ScenarioConfig,
    quick: str | None,
) -> tuple[list[Table], pd.DataFrame]:
    """The report's tables over the evals' rollouts (``per_eval``, by eval id), each opening
    with the quick-scale banner where the evals are ``quick``; and the summary behind them."""
    import pandas as pd

    from perp_cli.report.delta_tables import lane_change_table
    from perp_cli.report.render import QUICK_SCALE_BANNER, build_tables
    from perp_cli.report.tables import by_trait, paired_comparisons, summarize

    rollouts = pd.concat(list(per_eval.values()), ignore_index=True)
    summary = summarize(rollouts, **stats)
    tables = build_tables(
        summary,
        paired_comparisons(rollouts, **stats),
        optimal_speed,
        compare_paper,
        step_length=scenario.step_length,
        traits=by_trait(rollouts),
        sources=[a.id for a in evals],
        banner=QUICK_SCALE_BANNER if quick is not None else None,
    )
    lanes = lane_change_table(rollouts, scenario.step_length, stats["resamples"], stats["seed"])
    if lanes is not None:  # after collisions, where a reader looks for the ring's behaviour
        at = next(i + 1 for i, t in enumerate(tables) if t.key == "collisions")
        banner = QUICK_SCALE_BANNER if quick is not None else ""
        tables.insert(at, dataclasses.replace(lanes, banner=banner))
    return judged_by([a.config for a in evals], tables), summary


def judged_by(configs: list[dict], tables: list[Table]) -> list[Table]:
    """``tables`` with a footnote naming the driver model that judged the evals, where it is
    not the paper's (``eval.driver``), and the ring they were judged on, where it is not
    the one their policies were trained on (``eval.scenario``); a report of the paper's
    driver on the training ring keeps every byte."""
    from perp_cli.report.common import driver_label

    labels = sorted({driver_label(config) for config in configs} - {None})
    rings = sorted({_judged_ring(config) for config in configs} - {None})
    if not labels and not rings:
        return tables
    notes = []
    if labels:
        notes.append(f"Judged under the driver model {' and '.join(labels)} (eval.driver).")
    if rings:  # a robustness eval: the policies were trained on the config's own scenario
        notes.append(
            f"Judged on {' and on '.join(rings)} (eval.scenario); the trained policies are "
            "the ones of the config's scenario section, trained on its ring."
        )
    note = " ".join(notes)
    return [
        dataclasses.replace(t, footnote=f"{t.footnote} {note}" if t.footnote else note)
        for t in tables
    ]


def _judged_ring(config: dict) -> str | None:
    """ "scenario.lanes = 2, scenario.num_vehicles = 50" where an eval judged on another ring
    than its policies were trained on (``eval.scenario``), else None."""
    judged = (config.get("eval") or {}).get("scenario") or {}
    return ", ".join(f"scenario.{key} = {value!r}" for key, value in sorted(judged.items())) or None


def _penetration(
    evals: list[Artifact],
    per_eval: dict[str, pd.DataFrame],
    stats: dict,
    optimal_speed: float,
    quick: str | None,
) -> tuple[list[Table], pd.DataFrame]:
    """The penetration table over evals of several advised-car counts at one δ, and its
    summary (a column ``advised``)."""
    from perp_cli.report.penetration import penetration_summary, penetration_table
    from perp_cli.report.render import QUICK_SCALE_BANNER

    by_k = {advised_of(a.config): per_eval[a.id] for a in evals}
    summary, diffs = penetration_summary(by_k, **stats)
    banner = QUICK_SCALE_BANNER if quick is not None else ""
    delta = int(evals[0].config["delta"])
    sources = tuple(a.id for a in evals)
    table = penetration_table(summary, diffs, optimal_speed, delta, sources, banner)
    return judged_by([a.config for a in evals], [table]), summary


def _write_tables(directory: Path, tables: list[Table], summary: pd.DataFrame) -> None:
    """The tables in every format but HTML (written last, with the figures), the LaTeX
    document and the summary they were built from."""
    from perp_cli.report.render import latex_document, render

    for fmt, name in FORMAT_FILES.items():
        if fmt != "html":
            (directory / name).write_text(render(tables, fmt))
    (directory / LATEX_DOCUMENT).write_text(latex_document(tables))
    summary.to_csv(directory / SUMMARY, index=False)


def _time_space(
    artifact: Artifact, rollouts: pd.DataFrame, directory: Path, scenario: ScenarioConfig
) -> None:
    """The eval's time–space diagram, if it recorded trajectories."""
    from perp_cli.report import figures

    if not any(r.path == TRAJECTORIES_FILE for r in artifact.manifest.files):
        return
    from perp_cli.sim.network import advised_indices

    delta = int(artifact.config["delta"])
    rollout = int((artifact.config.get("eval") or {}).get("trajectory_rollout", 0))
    k = advised_of(artifact.config)
    # The advised cars after the ego are marked too; a k > 1 diagram is named by its k.
    name = figure_name("time_space", delta, k)
    figures.time_space(
        _load_table(artifact, TRAJECTORIES_FILE),
        directory / name,
        scenario.circumference,
        figures.time_space_title(delta, rollout, rollouts),
        step_length=scenario.step_length,
        delta=delta,
        advised=tuple(advised_indices(scenario.num_vehicles, k)[1:]),
    )


def _training_curves(run: Run, artifact: Artifact, directory: Path) -> list[str]:
    """The training curves of the policies the eval evaluated, as one figure: its name, or
    none where no input of the store has a curve."""
    from perp_cli.report import figures

    curves, kept_trials = {}, {}
    for record in artifact.manifest.inputs:
        if record.kind not in ("pcp", "residual"):
            continue
        if not run.store.exists(record.kind, record.id):
            run.debug(f"no training curve of {record.id}: it is not in the store")
            continue
        try:
            upstream = run.store.open(record.kind, record.id)
            if not any(r.path == CURVE_FILE for r in upstream.manifest.files):
                continue
            curve = _load_curve(upstream, CURVE_FILE)
        except ArtifactValueError:
            raise  # not damage: a table perp never writes is refused, as a bad manifest is
        except Exception as exc:  # a damaged input must not cost the report its tables
            run.log(f"left out the training curve of {record.id}: {exc}")
            continue
        policy = str(upstream.config.get("variant", record.kind))
        curves[policy] = curve
        if isinstance(upstream.manifest.metrics.get("best_trial"), int):
            kept_trials[policy] = upstream.manifest.metrics["best_trial"]
    if not curves:
        return []
    delta = int(artifact.config["delta"])
    k = advised_of(artifact.config)  # a penetration report draws one figure per count
    name = figure_name("training_curves", delta, k)
    figures.training_curves(curves, directory / name, delta, kept_trials)
    return [name]


def _figure_order(directory: Path) -> list[Path]:
    """The report's PNGs in reading order (``report.files.page_order``): speed against δ (or
    k), then per δ its time–space diagrams and training curves, then the latent plot."""
    return sorted(directory.glob("*.png"), key=lambda path: page_order(path.name))


def _eval_record(run: Run, evaluation: Artifact) -> dict:
    """An eval's id, δ, policies, config and inputs (with their configs where the store has
    them): the provenance the HTML page prints beside the tables."""
    inputs = []
    for record in evaluation.manifest.inputs:
        entry: dict = {"kind": record.kind, "id": record.id}
        if run.store.exists(record.kind, record.id):
            entry["config"] = run.store.open(record.kind, record.id, verify=False).config
        inputs.append(entry)
    return {
        "id": evaluation.id,
        "delta": int(evaluation.config["delta"]),
        "policies": list(evaluation.config.get("policies", [])),
        "config": evaluation.config,
        "inputs": inputs,
    }


def _latent_figure(run: Run, evals: list[Artifact]) -> Path | None:
    """The latent plot of the DTI behind the first PeRP evaluated, if any."""
    for evaluation in evals:
        for record in evaluation.manifest.inputs:
            # An input the store lacks (a shipped store keeps only what it needs) is skipped.
            if record.kind != "residual" or not run.store.exists("residual", record.id):
                continue
            residual = run.store.open("residual", record.id)
            for upstream in residual.manifest.inputs:
                if upstream.kind == "dti" and run.store.exists("dti", upstream.id):
                    return run.store.open("dti", upstream.id).file("latent.png")
    return None
