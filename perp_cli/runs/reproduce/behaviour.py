"""``perp artifacts reproduce ID --behaviour``: does a rebuilt artifact behave as the stored one?

Native floats differ across machines, and training turns a last bit into other weights
(design §8.1); when the bytes cannot match, what a reader needs to know is whether the
rebuilt artifact does the same thing. Judged, per kind:

- **a policy** (PCP, residual): the stored and the rebuilt policy each drive the same N
  SUMO episodes (an eval's protocol: ``stages/evaluate.rollout_tasks``, its seeds and traits),
  and each metric is paired by episode: average speed and speed std (the report's
  ``paired_differences``, its bootstrap interval, colliding pairs dropped as the report
  drops them) and the collision rate (the bootstrap interval of the per-episode change).
- **an eval**: per policy, the rebuilt eval's rollouts against the stored eval's, paired in
  the same way (its episodes are its own: ``--rollouts`` does not apply).
- **a DTI**: the two encoders' k-NN trait accuracy (as ``dti.training.separability`` scores
  it: fit on the train windows' latents, scored on the validation windows') on the windows
  of the stored DTI's datasets, paired by window, with a t interval.

The verdict is ``behaves the same`` when every interval includes 0 within the metric's
tolerance (``tolerance``: half the last digit its tables print, so that a difference no
table shows, or a degenerate interval of identical tiny shifts, is not called a
difference), else ``behaves differently``. Both sides run in this one process, natively
(a portable artifact too): a difference found is the artifacts', not the hosts'. Nothing
here builds an artifact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from perp_cli.errors import UserError
from perp_cli.names import ROLLOUT_METRICS
from perp_cli.report.intervals import bootstrap_mean_ci, cell_rng, t_interval
from perp_cli.runs.reproduce.compare import BEHAVES_DIFFERENTLY, BEHAVES_SAME
from perp_cli.runs.reproduce.config import config_of
from perp_cli.store import Artifact, ArtifactStore

if TYPE_CHECKING:
    import pandas as pd

    from perp_cli.config import EvalConfig, PerpConfig

POLICY_KINDS = ("pcp", "residual")
KINDS = (*POLICY_KINDS, "eval", "dti")
#: The paired metrics of a rollout, besides collisions.
METRICS = ("avg_speed", "speed_std")
STORED, REBUILT = "stored", "rebuilt"
#: A k-NN accuracy is printed with three decimals (``stages/train_dti``'s line).
ACCURACY_DECIMALS = 3
_KEYS = ["delta", "rollout", "seed"]


def check_kind(artifact: Artifact) -> None:
    """One sentence, before anything is rebuilt, for a kind whose behaviour is not judged."""
    if artifact.kind not in KINDS:
        raise UserError(
            f"--behaviour judges a policy (PCP, residual), an eval or a DTI; {artifact.id} "
            f"is a {artifact.kind}: drop --behaviour to compare its bytes."
        )


def tolerance(decimals: int, scale: float = 1.0) -> float:
    """Half the last printed digit, in the metric's unit."""
    return 0.5 * 10.0**-decimals * scale


@dataclass(frozen=True)
class Judged:
    """One metric's rebuilt − stored paired difference, its interval and tolerance."""

    label: str
    text: str  # the figures: the two sides and the difference
    low: float
    high: float
    tol: float

    @property
    def same(self) -> bool:
        # No interval (fewer than two clean pairs) is no evidence of a difference; the
        # collision rate, over every pair, still judges those episodes.
        if math.isnan(self.low) or math.isnan(self.high):
            return True
        return self.low - self.tol <= 0.0 <= self.high + self.tol

    def line(self) -> str:
        interval = "no interval" if math.isnan(self.low) else f"[{self.low:+.4g}, {self.high:+.4g}]"
        mark = "includes 0" if self.same else "excludes 0"
        return f"{self.label}: {self.text} {interval} {mark} (tolerance ±{self.tol:g})"


def judge_rollouts(
    rows: pd.DataFrame, confidence: float, resamples: int, seed: int, key: str
) -> list[Judged]:
    """Rebuilt − stored per metric over ``rows`` (policy ``STORED`` or ``REBUILT``, an eval's
    rollout columns), paired by (δ, rollout, seed)."""
    from perp_cli.report.tables import paired_differences

    judged = []
    for metric in METRICS:
        declared = ROLLOUT_METRICS[metric]
        diffs = paired_differences(
            rows, STORED, metric, confidence, resamples, seed, policies=[REBUILT]
        )
        tol = tolerance(declared.decimals, declared.scale)
        if diffs.empty:
            judged.append(Judged(metric, "no paired rollouts", math.nan, math.nan, tol))
            continue
        r = diffs.iloc[0]
        text = (
            f"stored {r.baseline_mean:.4f}, rebuilt {r.policy_mean:.4f} {declared.unit}, "
            f"Δ {r.mean_diff:+.4g} over {int(r.n_pairs)} collision-free pairs"
        )
        judged.append(Judged(metric, text, float(r.ci_low), float(r.ci_high), tol))
    pairs = rows.loc[rows.policy == STORED, [*_KEYS, "collided"]].merge(
        rows.loc[rows.policy == REBUILT, [*_KEYS, "collided"]], on=_KEYS, suffixes=("_s", "_r")
    )
    change = pairs.collided_r.astype(float).to_numpy() - pairs.collided_s.astype(float).to_numpy()
    low, high = bootstrap_mean_ci(
        change, confidence, resamples, cell_rng(seed, "behaviour", key, "collisions")
    )
    text = (
        f"stored {int(pairs.collided_s.sum())}/{len(pairs)}, rebuilt "
        f"{int(pairs.collided_r.sum())}/{len(pairs)} episodes, Δ rate {change.mean():+.3g}"
    )
    # A rate of whole episodes: any change counts, so no tolerance.
    judged.append(Judged("collisions", text, low, high, 0.0))
    return judged


def _verdict(judged: list[Judged]) -> str:
    return BEHAVES_SAME if all(j.same for j in judged) else BEHAVES_DIFFERENTLY


def _tolerance_line(confidence: float) -> str:
    return (
        f"each interval is {confidence:.0%} (rebuilt − stored, paired); it includes 0 within "
        "its tolerance, half the last digit a table prints, or the artifact behaves differently"
    )


def judge(
    store: ArtifactStore,
    artifact: Artifact,
    scratch: Path,
    episodes: EvalConfig | None,
) -> tuple[str, list[str]]:
    """The verdict on behaviour of ``artifact`` against its rebuild in ``scratch``, and the
    lines that give its figures."""
    rebuilt_store = ArtifactStore(scratch, read_only=[store.root, *store.read_only])
    rebuilt = rebuilt_store.open(artifact.kind, artifact.id)
    cfg, _ = config_of(store, artifact)
    if artifact.kind == "dti":
        return _dti(store, rebuilt_store, artifact, rebuilt, cfg)
    if artifact.kind == "eval":
        return _eval(artifact, rebuilt, cfg)
    if episodes is not None:
        cfg = cfg.model_copy(update={"eval": episodes})
    return _policy(store, rebuilt_store, artifact, cfg)


def _policy(
    store: ArtifactStore, rebuilt_store: ArtifactStore, artifact: Artifact, cfg: PerpConfig
) -> tuple[str, list[str]]:
    import pandas as pd

    from perp_cli.pipeline import node_of
    from perp_cli.pipeline.rollouts import run_rollouts
    from perp_cli.pipeline.runtime import Run
    from perp_cli.progress import progress_bar
    from perp_cli.stages import evaluate, plan

    delta = int(artifact.config["delta"])
    name = "pcp" if artifact.kind == "pcp" else str(artifact.config["variant"])
    specs = []
    for label, where in ((STORED, store), (REBUILT, rebuilt_store)):
        run = Run(cfg=cfg, store=where)
        # The artifact itself, by the id its config gives (the rebuild checked it), and
        # its inputs (a residual's PCP and DTI) from the same side.
        assert plan.need(run)(node_of(artifact.kind, artifact.config)).id == artifact.id
        (spec,), _ = evaluate.policy_specs(run, delta, [name], plan.need(run))
        spec.name = label
        specs.append(spec)
    e = cfg.eval
    _, tasks = evaluate.rollout_tasks(Run(cfg=cfg, store=store), delta, specs)
    with progress_bar(True, f"behaviour of {artifact.id}", len(tasks)) as advance:
        results = run_rollouts(tasks, e.jobs, on_done=advance)
    rows = pd.DataFrame([row for row, _ in results])
    judged = judge_rollouts(rows, e.confidence, _resamples(e), cfg.seed, artifact.id)
    head = (
        f"the stored and the rebuilt {name} on the same {e.rollouts} SUMO episodes at "
        f"δ = {delta} ({e.warmup_steps} warm-up + {e.horizon} steps each, the eval's seeds "
        "and traits)"
    )
    lines = [head, *(j.line() for j in judged), _tolerance_line(e.confidence)]
    return _verdict(judged), lines


def _resamples(e) -> int:
    """The intervals' resamples: ``eval.bootstrap_resamples``, or as a report of episodes at
    this scale would take them (``builders.bootstrap_resamples``)."""
    from perp_cli.report.builders import bootstrap_resamples

    return bootstrap_resamples(e.bootstrap_resamples, [{"eval": e.model_dump()}])


def _eval(artifact: Artifact, rebuilt: Artifact, cfg: PerpConfig) -> tuple[str, list[str]]:
    import pandas as pd

    from perp_cli.pipeline import ordered_policies
    from perp_cli.stages.evaluate import ROLLOUTS_FILE

    stored_rows = pd.read_parquet(artifact.file(ROLLOUTS_FILE))
    rebuilt_rows = pd.read_parquet(rebuilt.file(ROLLOUTS_FILE))
    e = cfg.eval
    lines = [f"each policy of the eval, rebuilt against stored, on its {e.rollouts} episodes"]
    every: list[Judged] = []
    for policy in ordered_policies(list(stored_rows.policy.unique())):
        rows = pd.concat(
            [
                stored_rows.loc[stored_rows.policy == policy].assign(policy=STORED),
                rebuilt_rows.loc[rebuilt_rows.policy == policy].assign(policy=REBUILT),
            ],
            ignore_index=True,
        )
        judged = judge_rollouts(rows, e.confidence, _resamples(e), cfg.seed, policy)
        every += judged
        lines.append(f"{policy}:")
        lines += [f"  {j.line()}" for j in judged]
    lines.append(_tolerance_line(e.confidence))
    return _verdict(every), lines


def _dti(
    store: ArtifactStore,
    rebuilt_store: ArtifactStore,
    artifact: Artifact,
    rebuilt: Artifact,
    cfg: PerpConfig,
) -> tuple[str, list[str]]:
    import pyarrow as pa
    from sklearn.neighbors import KNeighborsClassifier

    from perp_cli import dti
    from perp_cli.dti.windows import arrays, read_dataset
    from perp_cli.stages.collect import DATASET_FILE

    # The stored DTI's own datasets, from the store first (a rebuilt one, under
    # --inputs-too, only where the store has none): the same windows for both encoders.
    datasets = []
    for record in artifact.manifest.inputs:
        where = store if store.exists(record.kind, record.id) else rebuilt_store
        if not where.exists(record.kind, record.id):
            raise UserError(
                f"the windows of {artifact.id} are its datasets, and {record.id} is in no "
                "store here: rebuild it with `perp artifacts reproduce "
                f"{artifact.id} --inputs-too --behaviour`."
            )
        datasets.append(where.open(record.kind, record.id))
    window = cfg.collect.window
    tables = [read_dataset(a.file(DATASET_FILE), a.id, window) for a in datasets]
    table = pa.concat_tables([t.replace_schema_metadata(None) for t in tables])
    train_x, train_y = arrays(table, "train")
    val_x, val_y = arrays(table, "val")
    k = min(cfg.dti.knn_k, len(train_y))  # as separability caps it
    correct = {}
    for label, side in ((STORED, artifact), (REBUILT, rebuilt)):
        encoder = dti.load(side)
        knn = KNeighborsClassifier(n_neighbors=k).fit(encoder.encode_batch(train_x), train_y)
        correct[label] = knn.predict(encoder.encode_batch(val_x)) == val_y
    change = correct[REBUILT].astype(float) - correct[STORED].astype(float)
    confidence = cfg.eval.confidence
    low, high = t_interval(change, confidence)
    text = (
        f"stored {correct[STORED].mean():.4f}, rebuilt {correct[REBUILT].mean():.4f}, "
        f"Δ {change.mean():+.4g} over {len(val_y)} validation windows"
    )
    judged = Judged("k-NN trait accuracy", text, low, high, tolerance(ACCURACY_DECIMALS))
    head = (
        f"the stored and the rebuilt DTI's k-NN trait accuracy (k = {k}, fit on "
        f"{len(train_y)} train windows) on the windows of {', '.join(a.id for a in datasets)}"
    )
    lines = [
        head,
        judged.line(),
        f"the interval is a {confidence:.0%} t interval of the per-window change, paired; it "
        "includes 0 within half the last printed digit, or the DTI behaves differently",
    ]
    return _verdict([judged]), lines
