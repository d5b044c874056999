"""`perp study` and the claims table: the plan, the verdict rules, and the real quick study.

The verdict tests feed the claims table a stand-in: synthetic rollouts (named as such), since
they test the rule that turns paired differences into a verdict, not a simulation. The study
itself runs for real: ``perp study experiments/claims.toml --quick`` trains on the twin and
evaluates in SUMO, as CI does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.config import resolve_config
from perp_cli.errors import UserError
from perp_cli.pipeline.runtime import EXPERIMENTS_DIR, Run
from perp_cli.report import claims
from perp_cli.runs import study
from perp_cli.stages import evaluate, train_pcp
from perp_cli.store import ArtifactStore

runner = CliRunner()
CLAIMS = EXPERIMENTS_DIR / "claims.toml"
SHIPPED_TWIN = EXPERIMENTS_DIR / "results" / "twin"


# --------------------------------------------------------------------------- verdict rules


def synthetic_rollouts(shift: float, seeds: int = 5, rollouts: int = 10, noise=0.05, rng=0):
    """A stand-in for a study's evals: PCP, PeRP and OSL on paired episodes, PeRP the
    PCP plus ``shift`` and noise; OSL far below."""
    gen = np.random.default_rng(rng)
    rows = []
    for s in range(seeds):
        for i in range(rollouts):
            base = 8.0 + gen.normal(0, 0.2)
            for policy, speed in (
                ("pcp", base),
                ("perp", base + shift + gen.normal(0, noise)),
                ("osl", 6.8 + gen.normal(0, 0.05)),
            ):
                rows.append(
                    dict(
                        policy=policy,
                        delta=20,
                        training_seed=s,
                        rollout=i,
                        seed=1000 + i,
                        collided=False,
                        avg_speed=speed,
                        speed_std=1.5,
                    )
                )
    return pd.DataFrame(rows)


def verdict_of(key: str, frame: pd.DataFrame, knn=None) -> claims.Finding:
    claim = next(c for c in claims.CLAIMS if c.key == key)
    return claim.test(claims.Evidence(frame, knn or {}), (20,))


@pytest.mark.parametrize(
    ("shift", "seeds", "expected"),
    [
        (0.1, 5, claims.HOLDS),
        (-0.1, 5, claims.FAILS),
        (0.0, 5, claims.NOT_SIGNIFICANT),
        (0.1, 2, claims.TOO_FEW),  # under MIN_SEEDS, whatever the difference
    ],
)
def test_a_difference_claim_reads_the_interval_over_seeds(shift, seeds, expected):
    found = verdict_of("2a", synthetic_rollouts(shift, seeds=seeds, noise=0.05 if shift else 0.2))
    assert found.verdict == expected, found
    assert found.value == pytest.approx(shift, abs=0.06)


def test_a_difference_claim_carries_its_test_and_the_probability_of_improvement():
    better = verdict_of("2a", synthetic_rollouts(0.3, noise=0.02))
    assert better.p_value < 0.001 and better.improvement.value > 0.5
    same = verdict_of("2a", synthetic_rollouts(0.0, noise=0.2))
    assert same.p_value > 0.05
    # 2c claims a lower std: PeRP's std equals the PCP's in the stand-in, a coin toss
    assert verdict_of("2c", synthetic_rollouts(0.1)).improvement.value == 0.5


def test_at_least_equal_fails_only_when_clearly_worse():
    same = synthetic_rollouts(0.0, noise=0.2).replace({"policy": {"perp": "perp", "pcp": "tarp"}})
    assert verdict_of("3c", same).verdict == claims.HOLDS
    worse = synthetic_rollouts(-0.2).replace({"policy": {"pcp": "tarp"}})
    assert verdict_of("3c", worse).verdict == claims.FAILS


def test_a_claim_over_several_pairs_holds_only_if_each_does():
    frame = synthetic_rollouts(0.1)
    # PCP and PeRP beat OSL by ~1.2 m/s; V-RP and TA-RP are not in this stand-in: not run.
    assert verdict_of("1", frame).verdict == claims.HOLDS
    collided = frame.assign(collided=(frame.policy == "perp") & (frame.rollout == 0))
    found = verdict_of("5", collided)
    assert found.verdict == claims.FAILS and "5 collisions" in found.detail


def test_the_dti_claim_compares_the_seeds_accuracy_with_chance():
    frame = synthetic_rollouts(0.0)
    assert verdict_of("4", frame, {s: 0.45 + 0.01 * s for s in range(5)}).verdict == "holds"
    assert verdict_of("4", frame, {s: 0.2 + 0.01 * (-1) ** s for s in range(5)}).verdict == (
        claims.NOT_SIGNIFICANT
    )
    assert verdict_of("4", frame, {0: 0.9, 1: 0.9}).verdict == claims.TOO_FEW


def test_too_few_pairs_is_not_a_verdict():
    found = verdict_of("2a", synthetic_rollouts(0.5, rollouts=1))  # 5 seeds, 5 pairs
    assert found.verdict == claims.TOO_FEW


# --------------------------------------------------------------------------- the study file


def _study(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[study]\nname = 'x'\negos = ['nope.toml']\ndeltas = [20]\n", "does not exist"),
        ("[study]\nname = 'x'\negos = []\ndeltas = [20]\n", "study.egos"),
        ("[study]\nname = 'x'\negos = ['e.toml']\ndeltas = [20]\nhorizon = 3\n", "horizon"),
        ("[study]\nname = 'x'\negos = ['e.toml']\ndeltas = [20]\nbaselines = ['pcp']\n", "pcp"),
        ("[study]\nname = 'x'\negos = ['e.toml']\ndeltas = [20]\n[pcp]\n", r"one \[study\]"),
        (
            "[study]\nname = 'x'\negos = ['e.toml']\ndeltas = [20]\n[study.quick]\negos = ['f']\n",
            "names no ego",
        ),
    ],
)
def test_a_bad_study_file_is_one_sentence(tmp_path, text, says):
    (tmp_path / "e.toml").write_text("")
    with pytest.raises(UserError, match=says):
        study.load(_study(tmp_path, text), quick=True)


def test_a_study_without_eval_seed_is_refused(tmp_path):
    (tmp_path / "e.toml").write_text("")
    spec = study.load(_study(tmp_path, "[study]\nname = 'x'\negos = ['e.toml']\ndeltas = [20]\n"))
    run = Run(cfg=resolve_config(), store=ArtifactStore(tmp_path / "store"))
    with pytest.raises(UserError, match=r"eval\.seed"):
        study.plan(run, spec)


def test_the_claims_plan_keeps_todays_ids(tmp_path):
    spec = study.load(CLAIMS)
    run = Run(cfg=resolve_config(), store=ArtifactStore(tmp_path / "store"))
    jobs = study.plan(run, spec)
    keys = {j.key for j in jobs}
    assert len(keys) == len(jobs)
    # per ego and seed: 2 PCPs, 2 datasets, a DTI, 6 residuals, 2 evals; per ego 2 baselines
    assert len(jobs) == 3 * (len(spec.seeds) * (2 + 2 + 1 + 6 + 2) + 2)
    baselines = [j for j in jobs if j.key.endswith("baselines-d20")]
    assert len({j.artifact_id for j in baselines}) == 3  # one per ego, none per seed
    # The authors-code ego is perp's defaults: its PCP is the one `perp train-pcp` builds
    # with the study's shared config, and seed 0's at δ = 20 is the twin store's shipped one.
    shared = resolve_config([EXPERIMENTS_DIR / "claims-config.toml"])
    pcp = next(j for j in jobs if j.key == "authors-code/pcp-d20-s0")
    assert pcp.artifact_id == train_pcp.pcp_id(Run(cfg=shared, store=run.store), 20)
    assert (SHIPPED_TWIN / "pcp" / pcp.artifact_id / "manifest.json").is_file()
    # Each job's command carries the ego's config files, so typed by hand it builds that id.
    assert "egos/human-gap.toml" in " ".join(
        next(j for j in jobs if j.key == "human-gap/pcp-d20-s0").argv
    )


def test_eval_seed_pairs_evals_across_training_seeds(tmp_path):
    store = ArtifactStore(tmp_path / "store")

    def eval_id(*sets: str) -> str:
        return evaluate.eval_id(Run(cfg=resolve_config([], list(sets)), store=store), 20, ["osl"])

    # Unset (every shipped eval): the root seed names the episodes, as before.
    assert eval_id("seed=0") != eval_id("seed=1")
    # Set: an eval of the baselines is one artifact for every training seed.
    assert eval_id("seed=0", "eval.seed=7") == eval_id("seed=1", "eval.seed=7")
    assert eval_id("eval.seed=7") != eval_id("eval.seed=8")


# --------------------------------------------------------------------------- the real study


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    argv = ["study", str(CLAIMS), "--quick", "--artifacts", str(root), "--format", "markdown"]
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    return root, result


@pytest.mark.slow
@pytest.mark.sumo
def test_the_quick_study_builds_its_grid_and_prints_the_claims(quick_study):
    root, result = quick_study
    assert "15/15 done (0 cached)" in result.stderr
    assert "The paper's claims, tested over training seeds on each ego" in result.stdout
    assert "| human-gap |" in result.stdout and "authors-code" not in result.stdout
    # Two seeds: every claim with a verdict says "too few" instead.
    assert "holds:" not in result.stdout and "too few" in result.stdout
    for line in result.stderr.splitlines():
        if ": built " in line:
            assert line.rstrip().endswith(" s")  # every job's wall time
    assert "jobs (0 cached, 15 built) in" in result.stderr
    again = runner.invoke(
        app, ["study", str(CLAIMS), "--quick", "--artifacts", str(root), "--format", "markdown"]
    )
    assert again.exit_code == 0 and "15/15 done (15 cached)" in again.stderr
    assert again.stdout == result.stdout
    report = runner.invoke(
        app,
        [
            "report",
            "--claims",
            str(CLAIMS),
            "--quick",
            "--artifacts",
            str(root),
            "--format",
            "markdown",
        ],
    )
    assert report.exit_code == 0 and report.stdout == result.stdout


@pytest.mark.slow
@pytest.mark.sumo
def test_every_seed_is_evaluated_on_the_baselines_episodes(quick_study):
    root, _ = quick_study
    store = ArtifactStore(root)
    spec = study.load(CLAIMS, quick=True)
    jobs = study.plan(Run(cfg=resolve_config(), store=store), spec)
    for ego in spec.egos:
        seeds = set()
        for job in jobs:
            if job.kind == "eval" and job.key.startswith(f"{ego.name}/"):
                frame = pd.read_parquet(
                    store.open("eval", job.artifact_id).file("rollouts.parquet")
                )
                seeds.add(tuple(frame.sort_values("rollout").drop_duplicates("rollout").seed))
        assert len(seeds) == 1  # two seeds' evals and the baselines': the same episodes


def test_a_penetration_study_plans_each_count_as_its_own_ego(tmp_path):
    # study.advised: every ego at every count; one car keeps the one-car study's jobs
    # exactly, the others add `--set scenario.advised=k` and so build that config's ids.
    from perp_cli import pipeline

    spec = study.load(EXPERIMENTS_DIR / "penetration.toml")
    assert spec.advised == (1, 2, 4, 8)
    run = Run(cfg=resolve_config(), store=ArtifactStore(tmp_path / "store"))
    jobs = study.plan(run, spec)
    one_car = study.plan(run, replace_advised(spec, (1,)))
    plain = {j.key: j for j in jobs if j.key.split("/")[0] in {e.name for e in spec.egos}}
    assert plain == {j.key: j for j in one_car}
    four = [j for j in jobs if j.key.startswith("human-gap-k4/")]
    assert four and all(j.argv[-2:] == ("--set", "scenario.advised=4") for j in four)
    ego = next(e for e in spec.egos if e.name == "human-gap")
    r = study.ego_run(run, spec, ego, 4)
    assert r.cfg.scenario.advised == 4
    (baselines,) = (j for j in four if j.key.endswith("baselines-d20"))
    node = pipeline.evaluation(20, ["human", "osl", "fs"])
    assert baselines.artifact_id == pipeline.artifact_id(r, node)
    one = next(j for j in one_car if j.key == "human-gap/baselines-d20")
    assert baselines.artifact_id != one.artifact_id
    bad = tmp_path / "bad.toml"
    text = (EXPERIMENTS_DIR / "penetration.toml").read_text()
    bad.write_text(text.replace("[1, 2, 4, 8]", "[0]"))
    (tmp_path / "egos").symlink_to(EXPERIMENTS_DIR / "egos")
    for name in ("claims-config.toml", "penetration-config.toml"):
        (tmp_path / name).symlink_to(EXPERIMENTS_DIR / name)
    with pytest.raises(UserError, match="advised"):
        study.load(bad)


def replace_advised(spec, advised):
    from dataclasses import replace

    return replace(spec, advised=advised)


@pytest.mark.slow
@pytest.mark.sumo
def test_the_quick_penetration_study_prints_a_penetration_table(quick_study):
    # experiments/penetration.toml --quick: one ego at k = 1 and 2, two seeds; PCP and PeRP
    # trained on the twin with a row per car, every eval in SUMO with each car advised. Run
    # on the quick claims study's store: its one-car PCPs, datasets, DTIs and PeRPs are the
    # same artifacts (the same ids), so only the evals at k = 1 and everything at k = 2 are
    # built.
    root, _ = quick_study
    argv = ["study", str(EXPERIMENTS_DIR / "penetration.toml"), "--quick", "--format", "markdown"]
    result = runner.invoke(app, [*argv, "--artifacts", str(root)])
    assert result.exit_code == 0, result.output
    assert "22/22 done (8 cached)" in result.stderr
    built = {line.split(":")[0] for line in result.stderr.splitlines() if ": built " in line}
    assert all(key.startswith("human-gap-k2/") or "/eval-" in key or "/baselines-" in key
               for key in built)  # fmt: skip
    assert "Penetration: several advised cars, ego human-gap" in result.stdout
    rows = [line.split("|") for line in result.stdout.splitlines() if line.startswith("| ")]
    counts = {(r[1].strip(), r[2].strip()) for r in rows if r[2].strip().isdigit()}
    for policy in ("No advice", "OSL", "FollowerStopper", "PCP", "PeRP"):
        assert {(policy, "1"), (policy, "2")} <= counts
    # Every seed's evals pair with the one baselines eval at each k: two seeds' rollouts.
    pcp = [r for r in rows if r[1].strip() == "PCP"]
    assert all(r[6].strip().endswith("/10") for r in pcp)


def test_an_ego_takes_only_its_own_jobs_never_those_of_an_ego_its_name_begins(tmp_path):
    # Egos `a` and `ab`: the evidence, tables and penetration reports of `a` read its jobs by
    # the key prefix with its slash, so none of `ab`'s evals are counted as `a`'s.
    for name in ("a", "ab"):
        (tmp_path / f"{name}.toml").write_text("[eval]\nseed = 7\n")
    text = "[study]\nname = 'x'\negos = ['a.toml', 'ab.toml']\ndeltas = [20]\nseeds = '0'\n"
    spec = study.load(_study(tmp_path, text))
    run = Run(cfg=resolve_config(), store=ArtifactStore(tmp_path / "store"))
    jobs = study.plan(run, spec)
    a, ab = spec.egos
    mine, theirs = study.ego_jobs(jobs, a), study.ego_jobs(jobs, ab)
    assert mine and all(j.key.startswith("a/") for j in mine)
    assert theirs and all(j.key.startswith("ab/") for j in theirs)
    assert len(mine) + len(theirs) == len(jobs)
    # The baselines' eval trains nothing: its seed is the named marker, below every seed.
    baselines = [j for j in mine if j.key == "a/baselines-d20"]
    assert [j.seed for j in baselines] == [study.BASELINES_SEED]
    assert jobs[0].seed == study.BASELINES_SEED
