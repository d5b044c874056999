"""Why a rebuild differs: the manifest's recorded environment against the rebuild's.

An artifact's bytes follow from its id only on the same float kernels. When a rebuild
differs, a reader on another machine must tell a different CPU (expected of a native
artifact, design §8.1) from a wrong artifact; this module names, from what the two
manifests record, each difference that can explain it, or says that none does.

The rebuild's manifest, not this process, speaks for the host: it was written by the
process that rebuilt the artifact, so it records the environment the floats were computed
in (in portable mode, with the wider instructions hidden). Pure: it reads two manifests.
"""

from __future__ import annotations

import re

from perp_cli.manifest import Environment, Manifest

#: The libraries whose versions can change an artifact's floats or its files' bytes
#: (pyarrow writes the Parquet files, its version in their footer).
_LIBRARIES = (
    ("python", "python"),
    ("sumo", "SUMO"),
    ("torch", "torch"),
    ("numpy", "numpy"),
    ("stable_baselines3", "stable-baselines3"),
    ("sb3_contrib", "sb3-contrib"),
    ("gymnasium", "gymnasium"),
    ("pyarrow", "pyarrow"),
)


def portable(manifest: Manifest) -> bool:
    """Whether the artifact was built in portable mode (its config carries the tag)."""
    return bool(manifest.config.get("runtime", {}).get("portable"))


def simd_level(cpu: str | None) -> str | None:
    """numpy's highest SIMD dispatch target in a recorded ``cpu`` ("…; numpy SIMD X86_V3
    X86_V4" → "X86_V4"): the targets are listed lowest first."""
    if not cpu or "numpy SIMD " not in cpu:
        return None
    targets = cpu.split("numpy SIMD ", 1)[1].split()
    return targets[-1] if targets else None


def cpu_model(cpu: str | None) -> str | None:
    if not cpu:
        return None
    model = cpu.split(";", 1)[0].strip()
    return None if model.startswith("numpy SIMD") else model or None


def _glibc(platform: str) -> str | None:
    found = re.search(r"glibc([\d.]+)", platform)
    return found.group(1) if found else None


def _machine(platform: str) -> str | None:
    found = re.search(r"(x86_64|aarch64|arm64|ppc64le|s390x|riscv64)", platform)
    return found.group(1) if found else None


def differences(built: Manifest, rebuilt: Environment) -> list[str]:
    """One sentence per recorded fact that differs and can explain different floats."""
    recorded = built.environment
    out = []
    machine, here = _machine(recorded.platform), _machine(rebuilt.platform)
    if machine and here and machine != here:
        out.append(
            f"built on {machine}, this host is {here}: another architecture runs other "
            "float code (its libm and BLAS); no mode makes the bytes the same"
        )
    if recorded.cpu is None:
        out.append(
            "the manifest records no CPU (it predates the field): another instruction set "
            "on this host cannot be ruled out"
        )
    # Portable mode pins the kernels to one level (``perp_cli.portable``): there another
    # CPU of that level or above explains nothing, so it is not named.
    level, level_here = simd_level(recorded.cpu), simd_level(rebuilt.cpu)
    if level and level_here and level != level_here and not portable(built):
        out.append(
            f"built natively at {level}, this host is {level_here}: native floats differ "
            "across instruction sets; an artifact built with runtime.portable = true "
            "rebuilds bit for bit"
        )
    model, model_here = cpu_model(recorded.cpu), cpu_model(rebuilt.cpu)
    if model and model_here and model != model_here and not portable(built):
        out.append(
            f"built natively on {model}, this host is {model_here}: OpenBLAS and MKL pick "
            "their kernels per processor, even at one SIMD level"
        )
    glibc, glibc_here = _glibc(recorded.platform), _glibc(rebuilt.platform)
    if glibc and glibc_here and glibc != glibc_here:
        out.append(
            f"built with glibc {glibc}, this host has glibc {glibc_here}: libm's exp and pow "
            "(SUMO's) are other code in another glibc"
        )
    for field, name in _LIBRARIES:
        was, now = getattr(recorded, field), getattr(rebuilt, field)
        if was and now and was != now:
            out.append(
                f"built with {name} {was}, this host has {name} {now}: another version of a "
                "library the stage runs can change its floats and its files' bytes"
            )
    return out


def explain(built: Manifest, rebuilt: Environment) -> list[str]:
    """What explains a rebuild that differs: the differences, or that nothing recorded
    differs (which points at the code or the artifact)."""
    found = differences(built, rebuilt)
    if found:
        return found
    if portable(built):
        what = "that portable mode leaves to the host (architecture, glibc, library versions)"
    else:
        level = simd_level(built.environment.cpu) or "an unrecorded SIMD level"
        what = f"(built natively at {level}; the CPU, glibc and library versions)"
    commit = built.git.commit[:12] if built.git.commit else "an unrecorded commit"
    return [
        f"nothing the manifest records {what} differs from this host: the difference is "
        "in the code (built at "
        f"{commit}{' with uncommitted changes' if built.git.dirty else ''}; a change that "
        "`python -m perp_cli.versions check` does not see) or in the artifact's files, "
        "changed after it was built"
    ]
