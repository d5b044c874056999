"""Headroom studies (design §6.6): a study file with driver cells, ``[study.drivers]``.

Such a study asks what advice *could* do before any policy is trained: per ego, count of
advised cars and δ, one eval of no advice and, per driver cell (a driver model and its
parameters, as ``--set`` items), one eval of the advice that learns nothing (OSL and the
oracles) judged under that driver, every eval on the same episodes (``eval.seed``) so that
each advice pairs with the one no-advice eval. No driver acts on no advice, so one eval of it
serves every cell. ``plan`` gives the jobs (plain ``perp eval`` commands, like every study's)
and ``report`` the headroom tables (``perp_cli.report.headroom``) from the store.
"""

from __future__ import annotations

from collections.abc import Sequence

from perp_cli.errors import UserError
from perp_cli.names import POLICIES
from perp_cli.pipeline.runtime import Run
from perp_cli.runs.study import Ego, Study, config_args, ego_run, prefix
from perp_cli.runs.sweep import BASELINES_SEED, Job

#: The key of a no-advice eval's cell in the job keys.
NO_ADVICE = "no-advice"


def plan(run: Run, study: Study) -> list[Job]:
    """Every eval of the headroom study (the module docstring), keyed
    ``<ego>[-k<k>]/<cell>/eval-d<δ>``."""
    from perp_cli import pipeline

    jobs: list[Job] = []
    advice = [p for p in POLICIES if p in study.baselines and p != "human"]
    for ego in study.egos:
        for k in study.advised:
            for d in study.deltas:
                cells = [(NO_ADVICE, (), ["human"])] if "human" in study.baselines else []
                cells += [(name, sets, advice) for name, sets in study.drivers if advice]
                for cell, sets, policies in cells:
                    r = ego_run(run, study, ego, k, sets)
                    node = pipeline.evaluation(d, policies)
                    argv = (*pipeline.argv(r, node), *config_args(study, ego, k, sets))
                    key = job_key(ego, k, cell, d)
                    aid = pipeline.artifact_id(r, node)
                    jobs.append(Job(key, "eval", aid, argv, (), BASELINES_SEED, d))
    return jobs


def job_key(ego: Ego, advised: int, cell: str, delta: int) -> str:
    return f"{prefix(ego, advised)}/{cell}/eval-d{delta}"


def gains(run: Run, study: Study, jobs: Sequence[Job], ego: Ego, delta: int):
    """Per driver cell and k on ``ego`` at ``delta``: each advice's gain over no advice
    (``report.headroom.headroom_gains``), the uniform-flow bound per k, v_eq and the evals
    read; every eval must be built."""
    import pandas as pd

    from perp_cli.policies.osl import equilibrium_speed
    from perp_cli.report.builders import bootstrap_resamples
    from perp_cli.report.headroom import headroom_gains, uniform_flow_bound
    from perp_cli.runs.study import _rollouts

    by_key = {job.key: job for job in jobs}

    def read(cell: str, k: int):
        job = by_key[job_key(ego, k, cell, delta)]
        if not run.store.exists("eval", job.artifact_id):
            raise UserError(
                f"study {study.name}: eval {job.artifact_id} ({job.key}) is not in "
                f"{run.store.root}: run `perp study {study.path}"
                f"{' --quick' if study.quick else ''}` to build it (with the same --artifacts)."
            )
        artifact = run.store.open("eval", job.artifact_id)
        return artifact, _rollouts(artifact)

    cells, no_advice, evals = {}, {}, []
    for k in study.advised:
        artifact, human = read(NO_ADVICE, k)
        no_advice[k] = human
        evals.append(artifact)
        for name, _ in study.drivers:
            artifact, advised = read(name, k)
            evals.append(artifact)
            cells[(name, k)] = pd.concat([human, advised], ignore_index=True)
    optimal = equilibrium_speed(ego_run(run, study, ego).cfg.scenario)
    e = run.cfg.eval
    # The evals' scale sets the resamples where the config leaves them unset, as in every report.
    resamples = bootstrap_resamples(e.bootstrap_resamples, [a.config for a in evals])
    stats = {"confidence": e.confidence, "resamples": resamples, "seed": run.cfg.seed}
    return headroom_gains(cells, **stats), uniform_flow_bound(no_advice, optimal), optimal, evals


def report(run: Run, study: Study, jobs: Sequence[Job], fmt: str) -> str:
    """The headroom table of each ego and δ of a built study, in ``fmt``."""
    from dataclasses import replace

    from perp_cli.report.builders import QUICK_SCALE_BANNER, quick_scale
    from perp_cli.report.formats import render
    from perp_cli.report.headroom import headroom_table

    if "human" not in study.baselines:
        raise UserError(f"study {study.name}: a headroom study needs 'human' among its baselines.")
    drivers = [(name, ", ".join(sets) or "the config's driver") for name, sets in study.drivers]
    tables = []
    for ego in study.egos:
        for d in study.deltas:
            found, bound, optimal, evals = gains(run, study, jobs, ego, d)
            quick = quick_scale([a.config for a in evals])
            banner = QUICK_SCALE_BANNER if quick is not None else ""
            sources = [a.id for a in evals]
            table = headroom_table(found, drivers, bound, optimal, d, sources, banner)
            title = f"{table.title}, ego {ego.name}"
            tables.append(replace(table, key=f"headroom-{ego.name}-d{d}", title=title))
    return render(tables, fmt)
