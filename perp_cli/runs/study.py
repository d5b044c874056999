"""``perp study FILE.toml``: a grid of egos × δ × training seeds × policies, built by the stages.

A study file names config files (the *egos*: what drives the advised car), the hold lengths,
the training seeds and the policies, plus config files every ego shares (how to train, the
eval's scale). Each ego is a ``perp sweep`` of its own (``perp_cli.runs.sweep.plan``: the same
jobs, ids and commands), with one change that makes the evaluation affordable: the
baselines that learn nothing (``human``, ``osl``, ``fs``, ``pi``) depend on no training
seed, so they are evaluated once per ego and δ, and every training seed's policies are
evaluated on the same episodes (``eval.seed``, which a study must set), so that rollout i of
a seed's PCP pairs with rollout i of the one baselines eval.

Every job is a plain ``perp`` command with the ego's ``--config`` files, so a job typed by
hand builds the same id; the grid is cached and resumable like a sweep's.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import tomllib
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from perp_cli.errors import UserError
from perp_cli.names import POLICIES, RESIDUAL_POLICIES, UNLEARNED_POLICIES, VARIANTS
from perp_cli.pipeline.runtime import QUICK_CONFIG, Run
from perp_cli.runs.sweep import BASELINES_SEED, Job, parse_seeds

#: The policies that learn nothing need no training seed: evaluated once per ego and δ.
UNTRAINED = UNLEARNED_POLICIES


class _Grid(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    egos: tuple[str, ...] | None = Field(None, description="ego names (file stems) to run")
    deltas: tuple[int, ...] | None = Field(None, description="hold lengths")
    seeds: str | None = Field(None, description="training seeds, e.g. '0-4'")
    advised: tuple[int, ...] | None = Field(None, description="advised cars a ring, e.g. [1, 4]")
    drivers: tuple[str, ...] | None = Field(None, description="driver cells (names) to run")


class StudyFile(_Grid):
    """The ``[study]`` table of a study file; paths are relative to the file."""

    name: str = Field(min_length=1, pattern=r"^[a-z0-9][a-z0-9-]*$")
    egos: tuple[str, ...] = Field(min_length=1)
    configs: tuple[str, ...] = ()
    deltas: tuple[int, ...] = Field(min_length=1)
    seeds: str = "0-4"
    variants: tuple[str, ...] = ("perp", "vrp", "tarp")
    baselines: tuple[str, ...] = UNTRAINED
    # Several counts make a penetration study (its report: perp_cli.penetration_study).
    advised: tuple[int, ...] = Field((1,), min_length=1)
    # Driver cells make a headroom study (design §6.6): name → the --set items of the driver
    # model that judges the baselines; only baselines are evaluated, nothing is trained.
    drivers: dict[str, tuple[str, ...]] = {}
    # Scenario cells make a robustness study (perp_cli.runs.robustness): name → --set items.
    scenarios: dict[str, tuple[str, ...]] = {}
    quick: _Grid = _Grid()


@dataclass(frozen=True)
class Ego:
    """One column of a study: a config file that says what drives the advised car."""

    name: str
    path: Path


@dataclass(frozen=True)
class Study:
    name: str
    path: Path
    egos: tuple[Ego, ...]
    configs: tuple[Path, ...]
    deltas: tuple[int, ...]
    seeds: tuple[int, ...]
    variants: tuple[str, ...]
    baselines: tuple[str, ...]
    quick: bool = False
    #: The counts of advised cars (``scenario.advised``) every ego is run at.
    advised: tuple[int, ...] = (1,)
    #: A headroom study's driver cells: (name, the --set items of its driver model).
    drivers: tuple[tuple[str, tuple[str, ...]], ...] = ()
    #: A robustness study's scenario cells: (name, the --set items of the ring judged on).
    scenarios: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def config_files(self, ego: Ego) -> list[Path]:
        """The config files of every job of ``ego``, in order: the ego, the shared ones,
        then (``--quick``) the tiny scale, which must win over the study's own scale."""
        return [ego.path, *self.configs, *([QUICK_CONFIG] if self.quick else [])]


def load(path: Path, quick: bool = False) -> Study:
    """The study of ``path`` (its ``[quick]`` grid under ``quick``), checked before any work."""
    if not path.is_file():
        raise UserError(f"study file {path} does not exist: check the path given to perp study.")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"study file {path} is not valid TOML: {exc}.") from None
    if set(raw) != {"study"}:
        raise UserError(f"study file {path}: expected one [study] table, found {sorted(raw)}.")
    try:
        spec = StudyFile.model_validate(raw["study"])
    except ValidationError as exc:
        first = exc.errors()[0]
        key = ".".join(str(p) for p in first["loc"])
        raise UserError(f"study file {path}: study.{key}: {first['msg']}.") from None
    base = path.resolve().parent
    egos = tuple(Ego(Path(e).stem, _existing(base / e, path, "ego")) for e in spec.egos)
    if len({e.name for e in egos}) != len(egos):
        raise UserError(f"study file {path}: two egos share a file name; rename one.")
    deltas, seeds, advised = spec.deltas, spec.seeds, spec.advised
    drivers = tuple(spec.drivers)
    if quick:
        wanted = spec.quick.egos or tuple(e.name for e in egos)
        unknown = sorted(set(wanted) - {e.name for e in egos})
        if unknown:
            raise UserError(f"study file {path}: study.quick.egos names no ego: {unknown}.")
        egos = tuple(e for e in egos if e.name in wanted)
        deltas = spec.quick.deltas or deltas
        seeds = spec.quick.seeds or seeds
        advised = spec.quick.advised or advised
        drivers = spec.quick.drivers or drivers
    unknown = sorted(set(drivers) - set(spec.drivers))
    if unknown:
        raise UserError(f"study file {path}: study.quick.drivers names no driver cell: {unknown}.")
    if spec.drivers and spec.variants:
        raise UserError(
            f"study file {path}: a study over driver cells evaluates its baselines only: "
            "set study.variants = [] (train the policies in a study of their own)."
        )
    for name in spec.variants:
        if name not in VARIANTS:
            raise UserError(f"study file {path}: unknown variant {name!r} ({', '.join(VARIANTS)}).")
    for name in spec.baselines:
        if name not in UNTRAINED:
            raise UserError(
                f"study file {path}: baseline {name!r} is not one of {', '.join(UNTRAINED)} "
                "(the trained policies are the PCP and study.variants)."
            )
    if any(d < 1 for d in deltas):
        raise UserError(f"study file {path}: every δ must be a positive integer.")
    if any(k < 1 for k in advised) or len(set(advised)) != len(advised):
        raise UserError(f"study file {path}: study.advised must be distinct counts ≥ 1.")
    return Study(
        name=spec.name,
        path=path.resolve(),
        egos=egos,
        configs=tuple(_existing(base / c, path, "config") for c in spec.configs),
        deltas=tuple(deltas),
        seeds=tuple(parse_seeds(seeds)),
        variants=spec.variants,
        baselines=spec.baselines,
        quick=quick,
        advised=tuple(sorted(advised)),
        drivers=tuple((name, tuple(spec.drivers[name])) for name in drivers),
        scenarios=tuple((name, tuple(sets)) for name, sets in spec.scenarios.items()),
    )


def _existing(path: Path, study: Path, what: str) -> Path:
    if not path.is_file():
        raise UserError(f"study file {study}: its {what} file {path} does not exist.")
    return path.resolve()


def ego_run(run: Run, study: Study, ego: Ego, advised: int = 1, sets: Sequence[str] = ()) -> Run:
    """``run`` (the study's store and flags) with the config of ``ego``'s jobs at
    ``advised`` advised cars (and a driver cell's ``sets``)."""
    from perp_cli.config import resolve_config

    cfg = resolve_config(study.config_files(ego), [*advised_sets(advised), *sets])
    if cfg.eval.seed is None:
        raise UserError(
            f"study {study.name}: its configs leave eval.seed unset, so each training seed "
            "would be evaluated on other episodes and could not pair with one eval of the "
            "baselines: set eval.seed in a shared config file."
        )
    return replace(run, cfg=cfg)


def config_args(
    study: Study, ego: Ego, advised: int = 1, sets: Sequence[str] = ()
) -> tuple[str, ...]:
    args: list[str] = []
    for path in study.config_files(ego):
        args += ["--config", str(path)]
    for item in (*advised_sets(advised), *sets):
        args += ["--set", item]
    return tuple(args)


def advised_sets(advised: int) -> tuple[str, ...]:
    """The ``--set`` of ``advised`` cars: none for one, so a one-car study keeps its ids."""
    return () if advised == 1 else (f"scenario.advised={advised}",)


def prefix(ego: Ego, advised: int = 1) -> str:
    """The key prefix of ``ego``'s jobs at ``advised`` cars: the ego's name for one car."""
    return ego.name if advised == 1 else f"{ego.name}-k{advised}"


def ego_jobs(jobs: Sequence[Job], ego: Ego, advised: int = 1) -> list[Job]:
    """The jobs of ``ego`` at ``advised`` cars: those under its key prefix and the slash, so
    that an ego ``a`` never takes the jobs of ``ab`` (nor of ``a-k2``)."""
    return [job for job in jobs if job.key.startswith(f"{prefix(ego, advised)}/")]


def plan(run: Run, study: Study) -> list[Job]:
    """Every job of the study, each after the jobs it needs (keys prefixed by the ego)."""
    from perp_cli import pipeline
    from perp_cli.runs import sweep

    if study.drivers or study.scenarios:
        raise UserError(f"study {study.name} has cells: perp_cli.runs.headroom or robustness.")
    jobs: list[Job] = []
    trained = [v for v in study.variants if v in RESIDUAL_POLICIES]
    for ego, advised in ((e, k) for e in study.egos for k in study.advised):
        r = ego_run(run, study, ego, advised)
        extra = config_args(study, ego, advised)
        name = prefix(ego, advised)
        for job in sweep.plan(r, study.deltas, study.seeds, trained, []):
            jobs.append(
                replace(
                    job,
                    key=f"{name}/{job.key}",
                    argv=(*job.argv, *extra),
                    needs=tuple(f"{name}/{n}" for n in job.needs),
                )
            )
        baselines = [p for p in POLICIES if p in study.baselines]
        if not baselines:
            continue
        for d in study.deltas:
            node = pipeline.evaluation(d, baselines)  # stands on nothing: needs no job
            argv = (*pipeline.argv(r, node), *extra)
            aid = pipeline.artifact_id(r, node)
            jobs.append(Job(f"{name}/baselines-d{d}", "eval", aid, argv, (), BASELINES_SEED, d))
    # Seed by seed over every ego (the baselines first): a study stopped part-way has whole
    # seeds of every ego rather than every seed of one. A job's needs share its seed, so the
    # stable sort keeps each after them.
    return sorted(jobs, key=lambda job: job.seed)


def evidence(run: Run, study: Study, jobs: Sequence[Job]) -> dict[str, object]:
    """Per ego, what its claims are computed from (``report.claims.Evidence``), read from
    the store: every eval and DTI of the study must be built."""
    import pandas as pd

    from perp_cli.report.claims import Evidence

    out: dict[str, object] = {}
    for ego in study.egos:
        frames, knn = [], {}
        for job in ego_jobs(jobs, ego):
            if job.kind not in ("eval", "dti"):
                continue
            if not run.store.exists(job.kind, job.artifact_id):
                raise UserError(
                    f"study {study.name}: {job.kind} {job.artifact_id} ({job.key}) is not in "
                    f"{run.store.root}: run `perp study {study.path}"
                    f"{' --quick' if study.quick else ''}` to build it (with the same --artifacts)."
                )
            artifact = run.store.open(job.kind, job.artifact_id)
            if job.kind == "dti":
                knn[job.seed] = float(artifact.manifest.metrics["knn_accuracy"])
                continue
            frame = _rollouts(artifact)
            # The baselines' one eval pairs with every seed's: the same episodes (eval.seed).
            for seed in study.seeds if job.seed == BASELINES_SEED else (job.seed,):
                frames.append(frame.assign(training_seed=seed))
        rollouts = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
        grid, source = _hold_lengths(run, study, ego, rollouts)
        out[ego.name] = Evidence(rollouts, knn, grid, source)
    return out


def _rollouts(artifact):
    """An eval's rollouts table, checked against its schema first (one sentence if not)."""
    from perp_cli.stages.evaluate import ROLLOUTS_FILE
    from perp_cli.store import table_schemas

    return table_schemas.read(
        artifact, ROLLOUTS_FILE, table_schemas.ROLLOUTS, f"perp eval --force ({artifact.id})"
    )


def _hold_lengths(run: Run, study: Study, ego: Ego, rollouts):
    """The PCP's rollouts at every paper δ: the study's own when it has them all, else the
    shipped paper store's (one eval per δ, unless --no-shipped left it out) where its
    scenario is this ego's."""
    from perp_cli.config import PAPER_DELTAS
    from perp_cli.pipeline.runtime import SHIPPED_STORE
    from perp_cli.store import ArtifactStore

    if set(PAPER_DELTAS) <= set(study.deltas):
        return rollouts.loc[rollouts.policy == "pcp"], "this study"
    import pandas as pd

    paper = [p for p in run.store.read_only if p.resolve() == SHIPPED_STORE.resolve()]
    if not paper:
        return None, ""
    paper_store = ArtifactStore(paper[0])
    from perp_cli.config import stage_config

    # The scenario as an eval's manifest holds it (its hashed keys: a key added later is
    # in a manifest only away from its default).
    scenario = stage_config(ego_run(run, study, ego).cfg, "scenario")["scenario"]
    newest: dict[int, object] = {}
    for manifest in paper_store.manifests("eval"):
        config = manifest.config
        if config.get("scenario") != scenario or "pcp" not in config.get("policies", ()):
            continue
        delta = config.get("delta")
        if delta in PAPER_DELTAS and (
            delta not in newest or manifest.created_utc > newest[delta].created_utc
        ):
            newest[delta] = manifest
    if set(newest) != set(PAPER_DELTAS):
        return None, ""
    frames = []
    for _delta, manifest in sorted(newest.items()):
        frame = _rollouts(paper_store.open("eval", manifest.id))
        seed = manifest.config.get("seed", -1)
        frames.append(frame.loc[frame.policy == "pcp"].assign(training_seed=seed))
    ids = ", ".join(m.id for _, m in sorted(newest.items()))
    return pd.concat(frames, ignore_index=True), f"the shipped paper store ({ids})"


def claims_report(run: Run, study: Study, jobs: Sequence[Job], fmt: str) -> str:
    """The claims table of a built study in ``fmt`` (``report.formats``); a study at
    several counts of advised cars gets its penetration tables instead."""
    from perp_cli.report.builders import QUICK_SCALE_BANNER, quick_scale
    from perp_cli.report.claims import claims_table
    from perp_cli.report.formats import render

    if study.advised != (1,):
        return penetration_report(run, study, jobs, fmt)

    found = evidence(run, study, jobs)
    # The manifests alone: ``evidence`` has just opened (and hash-checked) every eval.
    evals = [run.store.open("eval", j.artifact_id, verify=False) for j in jobs if j.kind == "eval"]
    configs = [artifact.config for artifact in evals]
    banner = QUICK_SCALE_BANNER if quick_scale(configs) is not None else ""
    sources = ", ".join(artifact.id for artifact in evals)
    table = claims_table(
        found,
        study.deltas,
        banner=banner,
        footnote=f"Study {study.name} ({study.path.name}); from {sources}.",
        compact=fmt == "rich",
    )
    if fmt == "rich":
        # A terminal's width, not the full table's 200: rich wraps the compact one to fit.
        return render([table], fmt, width=min(max(shutil.get_terminal_size().columns, 60), 200))
    return render([table], fmt)


def penetration_report(run: Run, study: Study, jobs: Sequence[Job], fmt: str) -> str:
    """Per ego and δ the penetration table (``report.penetration``) over the study's counts
    of advised cars, every training seed's rollouts pooled (each pairs with the one
    baselines eval on the same episodes)."""
    import pandas as pd

    from perp_cli.policies.osl import equilibrium_speed
    from perp_cli.report.builders import QUICK_SCALE_BANNER, bootstrap_resamples, quick_scale
    from perp_cli.report.formats import render
    from perp_cli.report.penetration import crash_table, penetration_summary, penetration_table

    e = run.cfg.eval
    tables = []
    for ego, d in ((ego, d) for ego in study.egos for d in study.deltas):
        by_k, found, configs = {}, [], []
        for k in study.advised:
            mine = [
                run.store.open("eval", j.artifact_id)
                for j in ego_jobs(jobs, ego, k)
                if j.kind == "eval" and j.delta == d
            ]
            rollouts = [_rollouts(a) for a in mine]
            by_k[k] = pd.concat(rollouts, ignore_index=True)
            found += [(a.id, k, r) for a, r in zip(mine, rollouts, strict=True)]
            configs += [a.config for a in mine]
        sources = tuple(eval_id for eval_id, _, _ in found)
        resamples = bootstrap_resamples(e.bootstrap_resamples, configs)
        stats = {"confidence": e.confidence, "resamples": resamples, "seed": run.cfg.seed}
        summary, diffs = penetration_summary(by_k, **stats)
        optimal = equilibrium_speed(ego_run(run, study, ego).cfg.scenario)
        banner = QUICK_SCALE_BANNER if quick_scale(configs) is not None else ""
        table = penetration_table(summary, diffs, optimal, d, sources, banner)
        title = f"{table.title}, ego {ego.name} (training seeds pooled)"
        tables.append(replace(table, key=f"penetration-{ego.name}-d{d}", title=title))
        crashes = crash_table(found, banner)
        if crashes is not None:
            title = f"{crashes.title}, ego {ego.name}"
            tables.append(replace(crashes, key=f"crashes-{ego.name}-d{d}", title=title))
    return render(tables, fmt)


def ego_tables(run: Run, study: Study, jobs: Sequence[Job], confidence: float = 0.95) -> str:
    """Per ego, as markdown: ``perp sweep``'s tables over the seeds (the baselines' one eval
    paired with every seed's), then the ego's speed std over seeds."""
    from perp_cli.report.formats import render
    from perp_cli.report.seed_tables import over_seeds_table
    from perp_cli.runs import sweep

    found = evidence(run, study, jobs)
    parts = []
    for ego in study.egos:
        paired = found[ego.name].rollouts
        # The baselines were evaluated once: over seeds they count once (no interval), while
        # the paired table pairs that one eval with every seed's PCP.
        once = paired.policy.isin(UNTRAINED)
        rollouts = paired.loc[~once | (paired.training_seed == study.seeds[0])].copy()
        rollouts.loc[rollouts.policy.isin(UNTRAINED), "training_seed"] = BASELINES_SEED
        evals = [j.artifact_id for j in ego_jobs(jobs, ego) if j.kind == "eval"]
        summary = sweep.summary_of(rollouts, evals, confidence, paired=paired)
        parts += [f"### Ego {ego.name}", "", summary]
        smoothness = over_seeds_table(
            rollouts,
            f"speed-std-{ego.name}",
            "Ego speed std (m/s, lower is smoother), mean of per-seed means "
            f"[{confidence:.0%} t CI]",
            "speed_std",
            confidence,
        )
        parts.append(render([smoothness], "markdown"))
        knn = found[ego.name].knn_accuracy
        parts += [
            "",
            "DTI k-NN trait accuracy per training seed (chance 0.2): "
            + ", ".join(f"seed {s}: {v:.3f}" for s, v in sorted(knn.items())),
            "",
        ]
    return "\n".join(parts)
