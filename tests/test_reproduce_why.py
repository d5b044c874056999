"""`perp artifacts reproduce`'s two judgements as pure logic: why a rebuild differs (the
recorded environment against the rebuild's) and the verdict on behaviour from paired
rollouts (every interval includes 0 within its tolerance). No SUMO, no training."""

from __future__ import annotations

import numpy as np
import pandas as pd

from perp_cli.manifest import Environment, GitInfo, Manifest
from perp_cli.reproduce import BEHAVES_DIFFERENTLY, BEHAVES_SAME, behaviour, why

_HOST = dict(
    python="3.11.7",
    platform="Linux-6.1-x86_64-with-glibc2.36",
    sumo="1.28.0",
    torch="2.13.0+cpu",
    numpy="2.4.6",
    cpu="AMD EPYC; numpy SIMD X86_V3",
)


def _manifest(portable: bool = False, **environment: str) -> Manifest:
    config = {"delta": 20, **({"runtime": {"portable": True}} if portable else {})}
    return Manifest(
        kind="pcp",
        id="pcp-d20-000000000000",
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
    assert reason.startswith("built natively at X86_V3, this host is AVX512_ICL:")
    assert "native floats differ across instruction sets" in reason
    assert "runtime.portable = true rebuilds bit for bit" in reason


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
    from perp_cli.reproduce import DIVERGED, EXIT_CODES, Outcome

    outcome = Outcome("pcp-d20-000000000000", "pcp", DIVERGED, [], reasons=["built natively"])
    assert outcome.exit_code == EXIT_CODES[DIVERGED]
    outcome.behaviour_verdict, outcome.behaviour = BEHAVES_DIFFERENTLY, ["avg_speed: …"]
    assert outcome.exit_code == EXIT_CODES[BEHAVES_DIFFERENTLY] == 5
    report = outcome.report()
    assert report.endswith("pcp-d20-000000000000: diverged; behaves differently")
    assert "  why it differs:\n    built natively\n  behaviour:\n" in report
