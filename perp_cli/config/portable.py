"""Portable floats (``runtime.portable = true``): the same bytes on every x86-64 host.

Native mode lets every library pick its kernels for the CPU it runs on (numpy's and
OpenBLAS's AVX2 or AVX-512 loops, torch's ATen and MKL paths, numba's LLVM target, glibc's
libm variants) and use every core. Each choice is deterministic on one host, but a float32
sum taken in another order differs in its last bit, and RL training turns a last bit into a
different policy (design §8.1). Portable mode pins each of those choices to one documented
level, ``LEVEL``, and one thread, in the environment of a fresh process: the libraries
read these variables once, when they load, so the stage is run again in a child process
started with them (``relaunch``) rather than set from inside.

The pins, and why each (``PINS``):

- ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS``, ``NUMBA_NUM_THREADS``
  = 1: a reduction split over threads adds in an order that depends on the thread count.
- ``ATEN_CPU_CAPABILITY=default``: torch's vectorised CPU kernels without AVX2/AVX-512.
- ``MKL_CBWR=COMPATIBLE`` and ``MKL_ENABLE_INSTRUCTIONS=SSE4_2``: torch's BLAS is MKL; its
  conditional numerical reproducibility mode gives the same results on every x86 CPU.
- ``ONEDNN_MAX_CPU_ISA=SSE41``: oneDNN (torch's other CPU backend) no wider than SSE4.1.
- ``NPY_DISABLE_CPU_FEATURES``: numpy's dispatched loops above its x86-64-v2 baseline off.
- ``OPENBLAS_CORETYPE=Nehalem``: numpy's OpenBLAS kernels for an SSE4.2 core.
- ``NUMBA_CPU_NAME=x86-64-v2``: the twin's kernel compiled for the level, not the host.
- ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX,-AVX2,-FMA``: glibc's libm (``exp``, ``pow``, as
  SUMO calls them) picks its FMA variants by CPU; these tunables hide them.

What it does not cover: another architecture (ARM's libm and BLAS are other code), another
glibc or other wheels (the versions every manifest records), and a CPU below the level
(x86-64-v2, 2009 on: SSE4.2 and POPCNT). It costs speed: one thread and no wide vectors
(``bench/portable_cost.py`` measures it).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence

from perp_cli.config import PerpConfig

#: The instruction-set level and threads every portable artifact was computed with.
LEVEL = "x86-64-v2, 1 thread"
#: numpy's dispatch targets above its x86-64-v2 baseline (numpy 2.x names them by level).
NUMPY_ABOVE_V2 = "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"
PINS: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "ATEN_CPU_CAPABILITY": "default",
    "MKL_CBWR": "COMPATIBLE",
    "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
    "NPY_DISABLE_CPU_FEATURES": NUMPY_ABOVE_V2,
    "OPENBLAS_CORETYPE": "Nehalem",
    "NUMBA_CPU_NAME": "x86-64-v2",
    "GLIBC_TUNABLES": "glibc.cpu.hwcaps=-AVX,-AVX2,-FMA",
}
#: Set in the child process, so that it knows its environment is already pinned.
ACTIVE_VARIABLE = "PERP_PORTABLE"


def tag(cfg: PerpConfig) -> dict:
    """What a stage adds to its artifact's config in portable mode ({} in native mode, so
    every native id stays what it was)."""
    if not cfg.runtime.portable:
        return {}
    return {"runtime": {"portable": True}, "portable_level": LEVEL}


def active() -> bool:
    """Whether this process runs with the pins of ``LEVEL``."""
    return os.environ.get(ACTIVE_VARIABLE) == LEVEL


def pinned_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    return {**(os.environ if base is None else base), **PINS, ACTIVE_VARIABLE: LEVEL}


def relaunch(argv: Sequence[str]) -> int:
    """Run ``perp *argv`` again in a child process with the pins; its exit code."""
    return subprocess.call([sys.executable, "-m", "perp_cli", *argv], env=pinned_environment())
