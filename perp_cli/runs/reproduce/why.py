"""Why a rebuild differs: the manifest's recorded environment against the rebuild's.

An artifact's bytes follow from its id only on the same float kernels. When a rebuild
differs, a reader on another machine must tell a different CPU (expected of a native
artifact, design §8.1) from a wrong artifact; this module names, from what the two
manifests record, each difference that can explain it, or says that none does.

The rebuild's manifest, not this process, speaks for the host: it was written by the
process that rebuilt the artifact, so it records the environment the floats were computed
in (in portable mode, with the wider instructions hidden). It also says, for ``perp
artifacts show`` and the shipped stores' READMEs, which mode built an artifact (``mode``,
``store_mode``). Pure: it reads manifests.
"""

from __future__ import annotations

import re

from perp_cli.store.manifest import Environment, Manifest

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
    """numpy's SIMD level in a recorded ``cpu``: its highest x86-64 level, with the
    targets above it ("…; numpy SIMD X86_V3 X86_V4 AVX512_ICL" → "X86_V4 (AVX512_ICL)"),
    or elsewhere its highest target. The targets are listed lowest first, so two hosts
    with one name dispatch the same loops."""
    if not cpu or "numpy SIMD " not in cpu:
        return None
    targets = cpu.split("numpy SIMD ", 1)[1].split()
    levels = [i for i, target in enumerate(targets) if target.startswith("X86_V")]
    if not levels:
        return targets[-1] if targets else None
    above = targets[levels[-1] + 1 :]
    return targets[levels[-1]] + (f" ({' '.join(above)})" if above else "")


def cpu_model(cpu: str | None) -> str | None:
    if not cpu:
        return None
    model = cpu.split(";", 1)[0].strip()
    return None if model.startswith("numpy SIMD") else model or None


def mode(manifest: Manifest) -> str:
    """Which mode built an artifact and where it rebuilds bit for bit, in a sentence
    (``perp artifacts show`` prints it)."""
    from perp_cli.config.portable import LEVEL

    if portable(manifest):
        return (
            f"portable (runtime.portable = true, {LEVEL}): rebuilds bit for bit on any "
            "x86-64 host with the glibc and wheels its manifest records"
        )
    level = simd_level(manifest.environment.cpu)
    if level is None:
        return (
            "native, at a SIMD level its manifest does not record (it predates the field): "
            "rebuilds bit for bit on the host that built it, elsewhere up to the last bits"
        )
    return (
        f"native, at numpy SIMD {level}: rebuilds bit for bit on an x86-64 host at {level} "
        "with the glibc and wheels its manifest records; at another level its floats "
        "differ in the last bits (`perp artifacts reproduce ID --behaviour` judges what "
        "that changes)"
    )


def store_mode(manifests: list[Manifest]) -> str:
    """The stores' READMEs' paragraph: which mode built the artifacts that a rebuild
    compares (reports are renderings) and on which SIMD level they reproduce bit for bit.
    Read from the manifests, so a README that prints it cannot say another mode."""
    built = [m for m in manifests if m.kind != "report"]
    groups: dict[str, list[Manifest]] = {}
    for m in built:
        key = "portable" if portable(m) else simd_level(m.environment.cpu) or "unrecorded"
        groups.setdefault(key, []).append(m)
    out = []
    for key, members in sorted(groups.items(), key=lambda item: -len(item[1])):
        one = len(members) == 1
        if len(members) == len(built):
            share = "the artifact" if one else "all artifacts"
        else:
            share = f"{'one' if one else len(members)} of the {len(built)} artifacts"
        if len(members) <= 3 < len(built):
            share += f" ({', '.join(f'`{m.id}`' for m in members)})"
        were, they, rebuild = ("was", "it", "rebuilds") if one else ("were", "they", "rebuild")
        their = "its manifest records" if one else "their manifests record"
        if key == "portable":
            out.append(
                f"{share} {were} built in portable mode (`runtime.portable = true`): {they} "
                f"{rebuild} bit for bit on any x86-64 host with the glibc and wheels {their}."
            )
        elif key == "unrecorded":
            out.append(
                f"{share} {were} built natively before manifests recorded the CPU: the SIMD "
                f"level is unknown, and {they} {rebuild} bit for bit on the host that built "
                f"{'it' if one else 'them'}."
            )
        else:
            cpus = sorted({cpu_model(m.environment.cpu) or "an unnamed CPU" for m in members})
            out.append(
                f"{share} {were} built natively at numpy SIMD {key} ({', '.join(cpus)}): "
                f"{they} {rebuild} bit for bit on an x86-64 host at {key} with the glibc and "
                f"wheels {their}."
            )
    if any(key != "portable" for key in groups):
        out.append(
            "On another level a native artifact's floats differ in the last bits and "
            "training can grow them into other weights: `perp artifacts reproduce ID` says "
            "so, and `--behaviour` judges whether the rebuild behaves the same (design §8.1)."
        )
    return " ".join(line[0].upper() + line[1:] for line in out) or "No artifact here was built."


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
    # Portable mode pins the kernels to one level (``perp_cli.config.portable``): there another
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
        "`perp versions check` does not see) or in the artifact's files, "
        "changed after it was built"
    ]
