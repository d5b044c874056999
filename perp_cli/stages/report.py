"""``perp report``: the paper's tables and figures from eval artifacts (never simulates).

Writes a ``report`` artifact holding the tables in every format, the figures and the eval
ids it used; prints the tables in the format asked for.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from perp_cli.errors import ArtifactError, UserError
from perp_cli.runtime import Run
from perp_cli.stages.common import build
from perp_cli.store import Artifact, artifact_id

FORMATS = {
    "markdown": "tables.md",
    "latex": "tables.tex",
    "csv": "tables.csv",
    "json": "tables.json",
    "rich": "tables.txt",
}


def latest_evals(run: Run) -> list[Artifact]:
    """The newest eval of each δ run on this config's scenario (any scenario if none was),
    so that one table never mixes, say, two ego safety modes."""
    scenario = run.cfg.scenario.model_dump(mode="json")
    manifests = run.store.manifests("eval")
    same = [m for m in manifests if m.config.get("scenario") == scenario] or manifests
    newest: dict[int, str] = {}
    for manifest in same:
        newest[int(manifest.config["delta"])] = manifest.id
    return [run.store.open("eval", aid) for _, aid in sorted(newest.items())]


def run(
    run: Run,
    eval_ids: list[str],
    latest: bool = False,
    fmt: str = "rich",
    out: Path | None = None,
    compare_paper: bool = False,
    source: list[Artifact] | None = None,
) -> Artifact:
    if source is not None:
        evals = source
    elif eval_ids:
        evals = [run.store.get(i) for i in eval_ids]
        wrong = [a.id for a in evals if a.kind != "eval"]
        if wrong:
            raise UserError(f"{', '.join(wrong)} is not an eval artifact: pass eval ids.")
    elif latest:
        evals = latest_evals(run)
    else:
        raise UserError("say which evals to report: pass eval ids or --latest.")
    if not evals:
        raise UserError(f"no eval artifact in {run.store.root}: run `perp eval` first.")
    config = {
        "evals": sorted(a.id for a in evals),
        "compare_paper": compare_paper,
        "bootstrap_resamples": run.cfg.eval.bootstrap_resamples,
        "confidence": run.cfg.eval.confidence,
        "seed": run.cfg.seed,
    }
    aid = artifact_id("report", config, evals, "report")
    artifact, _ = build(
        run,
        "report",
        aid,
        config,
        evals,
        lambda directory: _render(run, evals, compare_paper, directory),
    )
    _print(artifact, fmt)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for record in artifact.manifest.files:
            shutil.copy2(artifact.path / record.path, out / Path(record.path).name)
        run.log(f"wrote the report's tables and figures to {out}")
    run.log(f"report {aid}: tables and figures in {artifact.path}")
    return artifact


def _print(artifact: Artifact, fmt: str) -> None:
    # The rich format is stored as its plain-text rendering, so a report prints the same
    # whether it was just made or found in the store.
    print(artifact.file(FORMATS[fmt]).read_text(), end="")


def _load_table(artifact: Artifact, name: str):
    import pyarrow.parquet as pq

    path = artifact.file(name)
    try:
        return pq.read_table(path).to_pandas()
    except Exception as exc:  # pyarrow raises several types for a damaged file
        raise ArtifactError(
            f"eval artifact {artifact.id}: {name} cannot be read ({type(exc).__name__}): "
            f"rerun `perp eval --force`."
        ) from None


def _render(run: Run, evals: list[Artifact], compare_paper: bool, directory: Path) -> dict:
    import pandas as pd

    from perp_cli.config import ScenarioConfig
    from perp_cli.policies.osl import equilibrium_speed
    from perp_cli.report import figures
    from perp_cli.report.render import build_tables, render
    from perp_cli.report.tables import by_trait, paired_differences, summarize
    from perp_cli.stages.evaluate import TRAJECTORIES_FILE

    e = run.cfg.eval
    rollouts = pd.concat([_load_table(a, "rollouts.parquet") for a in evals], ignore_index=True)
    scenario = ScenarioConfig.model_validate(evals[0].config["scenario"])
    optimal = equilibrium_speed(scenario)
    stats = {"confidence": e.confidence, "resamples": e.bootstrap_resamples, "seed": run.cfg.seed}
    summary = summarize(rollouts, **stats)
    diffs = pd.concat(
        [paired_differences(rollouts, metric=m, **stats) for m in ("avg_speed", "speed_std")],
        ignore_index=True,
    )
    osl_diffs = None
    if (rollouts["policy"] == "osl").any():
        osl_diffs = paired_differences(rollouts, baseline="osl", metric="avg_speed", **stats)
    tables = build_tables(
        summary,
        diffs,
        optimal,
        compare_paper,
        step_length=scenario.step_length,
        traits=by_trait(rollouts),
        osl_diffs=osl_diffs,
    )
    for fmt, name in FORMATS.items():
        (directory / name).write_text(render(tables, fmt))
    summary.to_csv(directory / "summary.csv", index=False)
    figures.speed_vs_delta(
        summary, directory / "speed_vs_delta.png", optimal, step_length=scenario.step_length
    )
    for artifact in evals:
        if any(r.path == TRAJECTORIES_FILE for r in artifact.manifest.files):
            delta = int(artifact.config["delta"])
            figures.time_space(
                _load_table(artifact, TRAJECTORIES_FILE),
                directory / f"time_space_d{delta}.png",
                scenario.circumference,
                f"Time–space diagram, δ = {delta}",
                step_length=scenario.step_length,
                delta=delta,
            )
    latent = _latent_figure(run, evals)
    if latent is not None:
        shutil.copy2(latent, directory / "dti_latent.png")
    return {
        "evals": [a.id for a in evals],
        "deltas": sorted({int(a.config["delta"]) for a in evals}),
        "optimal_speed": optimal,
    }


def _latent_figure(run: Run, evals: list[Artifact]) -> Path | None:
    """The latent plot of the DTI behind the first PeRP evaluated, if any."""
    for evaluation in evals:
        for record in evaluation.manifest.inputs:
            if record.kind != "residual":
                continue
            residual = run.store.open("residual", record.id)
            for upstream in residual.manifest.inputs:
                if upstream.kind == "dti":
                    return run.store.open("dti", upstream.id).file("latent.png")
    return None
