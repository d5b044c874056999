"""Robustness studies (design §6.7): a study file with scenario cells, ``[study.scenarios]``.

Such a study judges the policies of its egos and training seeds, trained on the ring of its
configs, on other rings, without retraining them: a cell is a name and ``--set`` items,
``eval.scenario.*`` keys (two lanes, 30 or 50 cars). Per cell, ego, δ and training seed one
eval of the PCP and the study's variants, and per cell, ego and δ one eval of the
baselines on the same episodes (``eval.seed``). The trained policies are the jobs of every
cell alike (one id, built once, or found in a shipped store built from the same configs).
A cell whose items change the training itself (``scenario.lanes=2`` with ``pcp.backend=
sumo``: a PCP trained on that ring) trains its own PCP per seed and evaluates it alone,
since its residuals would train on SUMO too. ``plan`` gives the jobs (plain ``perp``
commands, like every study's) and ``report`` the robustness tables
(``perp_cli.report.robustness``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from perp_cli.errors import UserError
from perp_cli.names import POLICIES, RESIDUAL_POLICIES
from perp_cli.pipeline.runtime import Run
from perp_cli.runs.study import Ego, Study, config_args, ego_run
from perp_cli.runs.sweep import BASELINES_SEED, Job


def retrains(run: Run, study: Study, ego: Ego, sets: Sequence[str]) -> bool:
    """Whether a cell's items change what its PCPs are (another id than the configs' own)."""
    from perp_cli import pipeline

    base, cell = ego_run(run, study, ego), ego_run(run, study, ego, 1, sets)
    return any(
        pipeline.artifact_id(base, pipeline.pcp(d)) != pipeline.artifact_id(cell, pipeline.pcp(d))
        for d in study.deltas
    )


def plan(run: Run, study: Study) -> list[Job]:
    """Every job of the robustness study, keyed ``<ego>/<cell>/<job>``; a job two cells
    share (a PCP, a DTI) is built once, under the first cell's key."""
    from perp_cli import pipeline
    from perp_cli.runs import sweep

    jobs: list[Job] = []
    builder: dict[str, str] = {}  # artifact id → the key of the job that builds it
    alias: dict[str, str] = {}  # a cell's own key of a shared job → the builder's key

    def add(job: Job, key: str) -> None:
        if job.artifact_id in builder:
            alias[key] = builder[job.artifact_id]
            return
        builder[job.artifact_id] = key
        jobs.append(replace(job, key=key, needs=tuple(alias.get(n, n) for n in job.needs)))

    for ego in study.egos:
        for cell, sets in study.scenarios:
            r = ego_run(run, study, ego, 1, sets)
            extra = config_args(study, ego, 1, sets)
            own = retrains(run, study, ego, sets)
            variants = [] if own else [v for v in study.variants if v in RESIDUAL_POLICIES]
            for job in sweep.plan(r, study.deltas, study.seeds, variants, []):
                needs = tuple(f"{ego.name}/{cell}/{n}" for n in job.needs)
                job = replace(job, argv=(*job.argv, *extra), needs=needs)
                add(job, f"{ego.name}/{cell}/{job.key}")
            baselines = [p for p in POLICIES if p in study.baselines]
            for d in study.deltas if baselines else ():
                node = pipeline.evaluation(d, baselines)  # stands on nothing: needs no job
                argv = (*pipeline.argv(r, node), *extra)
                aid = pipeline.artifact_id(r, node)
                add(Job("", "eval", aid, argv, (), BASELINES_SEED, d), baselines_key(ego, cell, d))
    return sorted(jobs, key=lambda job: job.seed)


def baselines_key(ego: Ego, cell: str, delta: int) -> str:
    return f"{ego.name}/{cell}/baselines-d{delta}"


def cell_rollouts(run: Run, study: Study, jobs: Sequence[Job], ego: Ego, cell: str, delta: int):
    """A cell's rollouts at ``delta``: every eval of its jobs with a ``training_seed`` column
    (the baselines' eval repeated under each seed, as the claims table pairs them), and the
    evals read; every eval must be built."""
    import pandas as pd

    from perp_cli.runs.study import _rollouts

    prefix = f"{ego.name}/{cell}/"
    evals = [j for j in jobs if j.kind == "eval" and j.key.startswith(prefix) and j.delta == delta]
    frames, artifacts = [], []
    for job in evals:
        if not run.store.exists("eval", job.artifact_id):
            raise UserError(
                f"study {study.name}: eval {job.artifact_id} ({job.key}) is not in "
                f"{run.store.root}: run `perp study {study.path}` to build it (with the same "
                "--artifacts)."
            )
        artifact = run.store.open("eval", job.artifact_id)
        artifacts.append(artifact)
        frame = _rollouts(artifact)
        seeds = study.seeds if job.seed == BASELINES_SEED else (job.seed,)
        frames += [frame.assign(training_seed=s) for s in seeds]
    return pd.concat(frames, ignore_index=True), artifacts


def report(run: Run, study: Study, jobs: Sequence[Job], fmt: str) -> str:
    """The robustness table of each ego and δ of a built study, in ``fmt``."""
    from perp_cli.report.builders import QUICK_SCALE_BANNER, quick_scale
    from perp_cli.report.formats import render
    from perp_cli.report.robustness import robustness_table

    tables = []
    for ego in study.egos:
        for d in study.deltas:
            cells, evals = [], []
            for cell, sets in study.scenarios:
                rollouts, artifacts = cell_rollouts(run, study, jobs, ego, cell, d)
                trained_on = "its own ring" if retrains(run, study, ego, sets) else "the configs'"
                cells.append((cell, ", ".join(sets) or "the configs' ring", trained_on, rollouts))
                evals += artifacts
            quick = quick_scale([a.config for a in evals])
            banner = QUICK_SCALE_BANNER if quick is not None else ""
            sources = [a.id for a in evals]
            table = robustness_table(cells, d, sources, banner)
            tables.append(replace(table, key=f"robustness-{ego.name}-d{d}",
                                  title=f"{table.title}, ego {ego.name}"))  # fmt: skip
    return render(tables, fmt)
