"""``perp tune``: an Optuna search over a PCP's recipe (design §4.8).

Each trial is a config layer, its values sampled from the tune file's space; its PCP is the
pipeline's own (``stages.train_pcp``, an artifact with its own id: a rerun finds it), and
its score is a twin eval of that PCP on held-out episodes: the fleet's mean speed over
``rollouts`` episodes under the tune's ``driver``, episode seeds from the tune's seed and a
stream no training draws from. A median pruner stops a trial whose score so far (the same
twin score of the model as it trains, every ``prune_every`` iterations) is below the
median of the finished trials' at the same iteration, after ``prune_after`` iterations and
``prune_startup`` complete trials.

The same search every time. The sampler (TPE) is built anew for each trial with a seed
derived from the tune's seed and the number of trials already finished, so a trial's
values depend on the finished trials alone, never on the sampler's state in one process.
A study interrupted (Ctrl-C, a kill) keeps its journal in the tune's resume directory; a
rerun loads it, marks the trial that was running as failed and asks again with the same
seed, so it gets the same values, and the finished trials are not run again. When every
trial is finished the journal, the trials table, the best trial as a config layer and
Optuna's history and importance plots are published as the ``tune`` artifact.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from perp_cli import pipeline
from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import Run
from perp_cli.seeding import derive_seed
from perp_cli.store import Artifact
from perp_cli.tune.space import TuneSpec

JOURNAL_FILE = "study.journal"
TRIALS_FILE = "trials.parquet"
BEST_FILE = "best.toml"
HISTORY_FILE = "history.png"
IMPORTANCE_FILE = "importance.png"
#: The config sections a PCP's id reads: a key elsewhere would change nothing it trains.
SECTIONS = ("pcp", "scenario", "driver")


def tune_id(run: Run, spec: TuneSpec) -> str:
    from perp_cli.store.manifest import artifact_id

    return artifact_id("tune", tune_config(run, spec), [], "tune")


def tune_config(run: Run, spec: TuneSpec) -> dict[str, Any]:
    """What the tune's id hashes: the search, and the base PCP's own id config."""
    return {"tune": spec.hashed(), "base": pipeline.pcp_config(run, spec.delta)}


def check(config_of, spec: TuneSpec) -> None:
    """Every key a config key a PCP reads, every bound and choice a value it accepts: one
    sentence otherwise, before anything is trained or written. ``config_of(sets)`` resolves
    the base config with more ``--set`` items."""
    for parameter in spec.space:
        section = parameter.key.split(".", 1)[0]
        if section not in SECTIONS:
            raise UserError(
                f"tune file {spec.path}: tune.space.{parameter.key} is not a key a PCP reads: "
                f"perp tune trains PCPs, whose ids read [{'], ['.join(SECTIONS)}]."
            )
        for text in parameter.extremes():
            try:
                config_of([f"{parameter.key}={text}"])
            except UserError as exc:
                raise UserError(
                    f"tune file {spec.path}: tune.space.{parameter.key}: {exc}"
                ) from None


def tune(run: Run, spec: TuneSpec, run_of) -> tuple[Artifact, bool]:
    """The tune artifact of ``spec`` over ``run``'s config (built, or found; ``check`` it
    first); ``run_of(sets)`` is ``run`` with more ``--set`` items, for each trial."""
    from perp_cli.stages.common import build

    aid = tune_id(run, spec)
    pcps: list[Artifact] = []
    return build(
        run, "tune", aid, tune_config(run, spec), pcps,
        lambda directory: _search(run, spec, run_of, aid, directory, pcps),
    )  # fmt: skip


def _search(run, spec, run_of, aid, directory: Path, pcps: list) -> dict[str, Any]:
    """Run the study to ``spec.trials`` finished trials, then write the artifact's files.
    Long because it is the ask/train/score/tell loop with its resume and pruning."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    journal = run.store.resume_dir(aid) / JOURNAL_FILE
    journal.parent.mkdir(parents=True, exist_ok=True)
    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(journal))
    )
    pruner = optuna.pruners.MedianPruner(
        n_startup_trials=spec.prune_startup, n_warmup_steps=spec.prune_after
    )
    study = optuna.create_study(study_name=spec.name, storage=storage, direction="maximize",
                                pruner=pruner, load_if_exists=True)  # fmt: skip
    from perp_cli.policies import pcp as pcp_policy
    from perp_cli.stages.train_pcp import pcp_id, train_pcp

    states = optuna.trial.TrialState
    for stale in study.get_trials(deepcopy=False, states=(states.RUNNING,)):
        study.tell(stale.number, state=states.FAIL)
        run.log(f"trial {stale.number} was cut off by an interruption: asked again")
    finished = len(study.get_trials(deepcopy=False, states=(states.COMPLETE, states.PRUNED)))
    while finished < spec.trials:
        # A sampler seeded by the count of finished trials: the values a trial is asked
        # for depend on those trials alone, not on a sampler's state in this process.
        study.sampler = optuna.samplers.TPESampler(seed=derive_seed(spec.seed, "tune", finished))
        trial = study.ask()
        sets = [f"{p.key}={p.suggest(trial)}" for p in spec.space]
        trial_run = run_of(sets)
        trial_run.observe_training = _pruning(trial, trial_run, spec)
        finished += 1
        label = f"trial {finished}/{spec.trials}"
        cached = run.store.servable("pcp", pcp_id(trial_run, spec.delta)) is not None
        try:
            pcp = train_pcp(trial_run, spec.delta)
        except optuna.TrialPruned:
            study.tell(trial, state=states.PRUNED)
            run.log(f"{label}: pruned ({', '.join(sets)})")
            continue
        score = twin_score(trial_run, spec, pcp_policy.load(pcp))
        trial.set_user_attr("pcp", pcp.id)
        trial.set_user_attr("cached", cached)
        study.tell(trial, score)
        run.log(f"{label}: fleet {score:.3f} m/s, {pcp.id}{' (cached)' if cached else ''} "
                f"({', '.join(sets)})")  # fmt: skip
    # The inputs: every complete trial's PCP, those of a run before an interruption too.
    complete = study.get_trials(deepcopy=False, states=(states.COMPLETE,))
    pcps[:] = [run.store.open("pcp", t.user_attrs["pcp"]) for t in complete]
    return _write(study, spec, journal, directory)


def _pruning(trial, run: Run, spec: TuneSpec):
    """A training hook that, every ``prune_every`` iterations, scores the model as it is on
    the tune's held-out twin episodes (the objective itself, not the trial's own reward,
    which differs between trials) and stops a trial the median pruner gives up on; the
    exception leaves the PCP's staging, as any failure does."""
    import optuna

    from perp_cli.policies.pcp import advisor_from_model

    iteration = 0

    def observe(row: dict, model) -> None:
        nonlocal iteration
        iteration += 1
        if iteration % spec.prune_every:
            return
        pcp = run.cfg.pcp
        advisor = advisor_from_model(model, run.cfg.scenario.max_speed, levels=pcp.levels,
                                     speed_range=pcp.speed_range)  # fmt: skip
        trial.report(twin_score(run, spec, advisor), iteration)
        if trial.should_prune():
            raise optuna.TrialPruned()

    return observe


def twin_score(run: Run, spec: TuneSpec, advisor) -> float:
    """The fleet's mean speed (m/s) over ``spec.rollouts`` twin episodes of a PCP's advice
    (``advisor.action``), under ``spec.driver``, on episode seeds no training draws from."""
    from perp_cli.twin import TwinVecEnv

    cfg = run.cfg
    env = TwinVecEnv(
        spec.rollouts, hold_length=spec.delta, driver=spec.driver, driver_params=cfg.driver,
        action="pcp", pcp_levels=cfg.pcp.levels, pcp_speed_range=cfg.pcp.speed_range,
        record="ego", scenario=cfg.scenario, reward="fleet",
        warmup_steps=cfg.eval.warmup_steps, horizon=cfg.eval.horizon,
    )  # fmt: skip
    env.seed(derive_seed(spec.seed, "tune-held-out-episodes"))
    obs = env.reset()
    means = np.zeros(spec.rollouts)
    decisions = np.zeros(spec.rollouts)
    open_ = np.ones(spec.rollouts, dtype=bool)
    while open_.any():
        actions = np.array([advisor.action(o) for o in obs])
        obs, rewards, dones, _ = env.step(actions)
        means += np.where(open_, rewards, 0.0)
        decisions += open_
        open_ &= ~dones
    env.close()
    return float(np.mean(means / decisions) * cfg.scenario.max_speed)


def _write(study, spec: TuneSpec, journal: Path, directory: Path) -> dict[str, Any]:
    import shutil

    import optuna
    import pandas as pd

    from perp_cli.tune.figures import plot_history, plot_importance

    shutil.copyfile(journal, directory / JOURNAL_FILE)
    # A trial cut off by an interruption was asked again: "trial" counts finished trials
    # only, so a resumed search numbers its trials as an uninterrupted one does.
    finished = [t for t in study.get_trials(deepcopy=False)
                if t.state != optuna.trial.TrialState.FAIL]  # fmt: skip
    rows = []
    for position, t in enumerate(finished):
        # A pruned trial has no score: its value is the curve's last ego speed, no eval.
        score = t.value if t.state == optuna.trial.TrialState.COMPLETE else None
        rows.append({"trial": position, "optuna_number": t.number, "state": t.state.name.lower(),
                     "score_fleet_speed": score, "pcp": t.user_attrs.get("pcp"),
                     **{f"param {k}": str(v) for k, v in t.params.items()}})  # fmt: skip
    pd.DataFrame(rows).to_parquet(directory / TRIALS_FILE, index=False)
    complete = [t for t in study.get_trials(deepcopy=False)
                if t.state == optuna.trial.TrialState.COMPLETE]  # fmt: skip
    if not complete:
        raise UserError(
            f"every trial of tune {spec.name} was pruned: lower tune.prune_after or widen the "
            "space, and rerun."
        )
    best = study.best_trial
    position = finished.index(next(t for t in finished if t.number == best.number))
    (directory / BEST_FILE).write_text(best_layer(spec, best.params, best.value, position))
    plot_history(study, directory / HISTORY_FILE)
    importances = plot_importance(study, directory / IMPORTANCE_FILE)
    return {
        "trials": len(rows),
        "complete": len(complete),
        "pruned": sum(r["state"] == "pruned" for r in rows),
        "best_trial": position,
        "best_score_fleet_speed": best.value,
        "best_pcp": best.user_attrs.get("pcp"),
        "importances": importances,
    }


def best_layer(spec: TuneSpec, params: dict[str, str], score: float, number: int) -> str:
    """The best trial as a config layer (``--config best.toml``): its values by section."""
    sections: dict[str, list[str]] = {}
    for key, text in params.items():
        section, name = key.split(".", 1)
        sections.setdefault(section, []).append(f"{name} = {text}")
    lines = [
        f"# The best trial ({number}) of `perp tune {spec.path.name}`: the fleet's mean speed",
        f"# {score:.3f} m/s over {spec.rollouts} twin episodes under the '{spec.driver}' driver.",
        "# Judge it in SUMO (perp eval) before shipping it as a recipe.",
    ]
    for section, items in sections.items():
        lines += ["", f"[{section}]", *items]
    return "\n".join(lines) + "\n"
