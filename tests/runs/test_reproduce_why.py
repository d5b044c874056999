"""`perp artifacts reproduce`'s two judgements as pure logic: why a rebuild differs (the
recorded environment against the rebuild's) and the verdict on behaviour from paired
rollouts (every interval includes 0 within its tolerance); which mode built an artifact, as
`perp artifacts show` and the shipped stores' READMEs say it. No SUMO, no training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.runs.reproduce import BEHAVES_DIFFERENTLY, BEHAVES_SAME, behaviour, why
from perp_cli.store import ArtifactStore
from perp_cli.store.manifest import Environment, GitInfo, Manifest

RESULTS = Path(__file__).resolve().parents[2] / "experiments" / "results"

_HOST = dict(
    python="3.11.7",
    platform="Linux-6.1-x86_64-with-glibc2.36",
    sumo="1.28.0",
    torch="2.13.0+cpu",
    numpy="2.4.6",
    cpu="AMD EPYC; numpy SIMD X86_V3",
)


def _manifest(portable: bool = False, aid: str = "pcp-d20-000000000000", **environment) -> Manifest:
    config = {"delta": 20, **({"runtime": {"portable": True}} if portable else {})}
    return Manifest(
        kind="pcp",
        id=aid,
        created_utc="2026-12-23T00:00:00Z",
        perp_version="0",
        command=["perp", "train-pcp"],
        git=GitInfo(commit="0123456789abcdef", dirty=False),
        config=config,
        config_sha256="0" * 64,
        seed=0,
        inputs=[],
        files=[],
        environment=Environment(**{**_HOST, **environment}),
        metrics={},
    )


def test_another_simd_level_is_named_with_both_levels_and_the_remedy():
    built = _manifest(cpu="AMD EPYC; numpy SIMD X86_V3")
    here = Environment(**{**_HOST, "cpu": "AMD EPYC; numpy SIMD X86_V3 X86_V4 AVX512_ICL"})
    (reason,) = why.explain(built, here)
    assert reason.startswith("built natively at X86_V3, this host is X86_V4 (AVX512_ICL):")
    assert "native floats differ across instruction sets" in reason
    assert "runtime.portable = true rebuilds bit for bit" in reason


@pytest.mark.parametrize(
    ("cpu", "level"),
    [
        ("AMD EPYC; numpy SIMD X86_V3", "X86_V3"),
        ("AMD EPYC; numpy SIMD X86_V3 X86_V4 AVX512_ICL", "X86_V4 (AVX512_ICL)"),
        ("Neoverse; numpy SIMD ASIMD ASIMDHP", "ASIMDHP"),  # no x86-64 level: the top target
        ("AMD EPYC", None),
        (None, None),
    ],
)
def test_the_simd_level_is_the_x86_64_level_and_the_targets_above_it(cpu, level):
    assert why.simd_level(cpu) == level


def test_the_mode_says_native_at_which_level_or_portable():
    assert why.mode(_manifest()).startswith(
        "native, at numpy SIMD X86_V3: rebuilds bit for bit on an x86-64 host at X86_V3"
    )
    assert "does not record" in why.mode(_manifest(cpu=None))
    assert why.mode(_manifest(portable=True)).startswith(
        "portable (runtime.portable = true, x86-64-v2, 1 thread): rebuilds bit for bit on any "
        "x86-64 host"
    )


def test_a_store_says_which_mode_built_its_artifacts():
    native = [_manifest(aid=f"pcp-d20-00000000000{i}") for i in range(4)]
    old = _manifest(aid="pcp-d20-0000000000aa", cpu=None)
    text = why.store_mode([*native, old])
    assert text.startswith("4 of the 5 artifacts were built natively at numpy SIMD X86_V3 (AMD")
    assert "One of the 5 artifacts (`pcp-d20-0000000000aa`) was built natively before" in text
    assert "`--behaviour` judges" in text
    portable = why.store_mode([_manifest(portable=True)])
    assert (
        portable.startswith("The artifact was built in portable mode")
        and "--behaviour" not in portable
    )


@pytest.mark.parametrize(
    "name", ["paper", "twin", "claims", "penetration", "headroom", "tune", "tuned"]
)
def test_each_shipped_store_readme_says_which_mode_built_it(name):
    store = RESULTS / name
    expected = why.store_mode(ArtifactStore(store).manifests())
    assert expected in (store / "README.md").read_text()


def test_artifacts_show_says_which_mode_built_it():
    shown = CliRunner().invoke(app, ["artifacts", "show", "pcp-d20-05c25f7b5d57"])
    assert shown.exit_code == 0, shown.output
    assert "built: native, at numpy SIMD X86_V3: rebuilds bit for bit" in shown.output
    plain = CliRunner().invoke(app, ["artifacts", "show", "pcp-d20-05c25f7b5d57", "--json"])
    assert plain.output.rstrip().endswith("}")  # --json stays the manifest alone


def test_a_portable_artifact_is_not_explained_by_the_cpu():
    built = _manifest(portable=True, cpu="Intel Xeon; numpy SIMD X86_V4")
    reasons = why.explain(built, Environment(**_HOST))
    assert len(reasons) == 1 and reasons[0].startswith("nothing the manifest records that")


def test_library_versions_and_glibc_are_named():
    built = _manifest(torch="2.12.0+cpu", platform="Linux-6.1-x86_64-with-glibc2.35")
    reasons = why.differences(built, Environment(**_HOST))
    assert any("glibc 2.35, this host has glibc 2.36" in r for r in reasons)
    assert any("torch 2.12.0+cpu, this host has torch 2.13.0+cpu" in r for r in reasons)


def test_nothing_recorded_differs_points_at_the_code_or_the_artifact():
    (reason,) = why.explain(_manifest(), Environment(**_HOST))
    assert reason.startswith("nothing the manifest records (built natively at X86_V3")
    assert "0123456789ab" in reason and "artifact's files" in reason


def _rows(shift: float = 0.0, noise: float = 0.0, collide: tuple[int, ...] = ()) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    speed = rng.uniform(6.0, 9.0, 20)
    std = rng.uniform(1.0, 3.0, 20)
    frames = []
    for side, extra in ((behaviour.STORED, 0.0), (behaviour.REBUILT, shift)):
        wiggle = rng.normal(0.0, noise, 20) if side == behaviour.REBUILT else 0.0
        frames.append(
            pd.DataFrame(
                {
                    "policy": side,
                    "delta": 20,
                    "rollout": np.arange(20),
                    "seed": np.arange(20) + 100,
                    "collided": [side == behaviour.REBUILT and i in collide for i in range(20)],
                    "avg_speed": speed + extra + wiggle,
                    "speed_std": std,
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


def _verdict(rows: pd.DataFrame) -> str:
    judged = behaviour.judge_rollouts(rows, 0.95, 500, 0, "test")
    return BEHAVES_SAME if all(j.same for j in judged) else BEHAVES_DIFFERENTLY


def test_identical_rollouts_behave_the_same():
    judged = behaviour.judge_rollouts(_rows(), 0.95, 500, 0, "test")
    assert [j.label for j in judged] == ["avg_speed", "speed_std", "collisions"]
    assert all(j.same and j.low == j.high == 0 for j in judged)


def test_a_shift_no_table_prints_behaves_the_same():
    # Every pair 1e-6 m/s apart: a degenerate interval that excludes 0, within tolerance.
    assert _verdict(_rows(shift=1e-6)) == BEHAVES_SAME


def test_noise_around_zero_behaves_the_same_and_a_real_shift_differently():
    assert _verdict(_rows(noise=0.05)) == BEHAVES_SAME
    assert _verdict(_rows(shift=0.3, noise=0.05)) == BEHAVES_DIFFERENTLY


def test_more_collisions_behave_differently():
    assert _verdict(_rows(collide=tuple(range(10)))) == BEHAVES_DIFFERENTLY


def test_behaving_differently_exits_5_and_is_in_the_last_line():
    from perp_cli.runs.reproduce import DIVERGED, EXIT_CODES, Outcome

    outcome = Outcome("pcp-d20-000000000000", "pcp", DIVERGED, [], reasons=["built natively"])
    assert outcome.exit_code == EXIT_CODES[DIVERGED]
    outcome.behaviour_verdict, outcome.behaviour = BEHAVES_DIFFERENTLY, ["avg_speed: …"]
    assert outcome.exit_code == EXIT_CODES[BEHAVES_DIFFERENTLY] == 5
    report = outcome.report()
    assert report.endswith("pcp-d20-000000000000: diverged; behaves differently")
    assert "  why it differs:\n    built natively\n  behaviour:\n" in report
