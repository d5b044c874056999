"""The byte check in the repository: the quick chain's every data file against its sha256 in
``tests/golden/quick_chains.json``, on SUMO and on the twin with the fast update.

Each chain is ``perp eval --quick`` from an empty store (a PCP, a dataset, a DTI, the three
residuals, the eval and its report) built in portable mode (``runtime.portable = true``,
design §8.1), so the same bytes come out on any x86-64 host with the recorded glibc and
wheels: a change that moves one byte of a result fails here, whichever machine runs it.
What is hashed (``digest``): every file of every artifact but its manifest (which records
when and where it was built: its id is checked instead), TensorBoard's event files (they
hold wall-clock times), the report's figures and page (matplotlib's and the fonts' bytes,
not perp's), and in a Parquet table the columns that measure the machine
(``reproduce.compare``'s wall-clock columns), which are dropped before the table is hashed.

A deliberate change of results updates the file with one command (the CHANGELOG names it):

    python tests/test_golden.py --update
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parent / "golden" / "quick_chains.json"
PORTABLE = ["--set", "runtime.portable=true"]
#: Each chain: the ``--set`` items on top of ``perp eval --quick`` in portable mode.
CHAINS: dict[str, list[str]] = {
    "sumo": [],
    "twin-fast": [
        "--set", "pcp.backend=twin", "--set", "pcp.update=fast",
        "--set", "residual.backend=twin", "--set", "residual.update=fast",
    ],
}  # fmt: skip
#: Not data: when, where and how fast (see the module docstring).
SKIPPED_SUFFIXES = (".png", ".gif", ".html")
KINDS = ("pcp", "dataset", "dti", "vrp", "tarp", "perp", "residual", "eval", "report")


def build(chain: str, root: Path) -> None:
    """``perp eval --quick`` of ``chain`` into the empty store ``root``."""
    argv = ["eval", "--quick", "--no-progress", "--no-shipped", "--artifacts", str(root)]
    env = {**os.environ, "PERP_CACHE": str(root / ".cache")}
    done = subprocess.run(
        [sys.executable, "-m", "perp_cli", *argv, *PORTABLE, *CHAINS[chain]],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]


def _parquet_digest(path: Path) -> str:
    import pyarrow.parquet as pq

    from perp_cli.runs.reproduce.compare import _WALL_COLUMNS

    table = pq.read_table(path)
    table = table.drop_columns([c for c in table.column_names if c in _WALL_COLUMNS])
    digest = hashlib.sha256()
    for column in table.column_names:  # values, not the file's encoding of them
        digest.update(column.encode())
        digest.update(json.dumps(table.column(column).to_pylist(), default=str).encode())
    return digest.hexdigest()


def digest(root: Path) -> dict[str, str]:
    """``kind/id/file`` → sha256 of every data file in the store ``root`` (see the module)."""
    found = {}
    for kind_dir in sorted(p for p in root.iterdir() if p.is_dir() and p.name in KINDS):
        for path in sorted(kind_dir.rglob("*")):
            name = path.relative_to(root).as_posix()
            if not path.is_file() or path.name == "manifest.json":
                continue
            if path.suffix in SKIPPED_SUFFIXES or "tfevents" in path.name:
                continue
            if path.suffix == ".parquet":
                found[name] = _parquet_digest(path)
            else:
                found[name] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


def _x86_64() -> bool:
    return platform.machine() in ("x86_64", "AMD64")


@pytest.mark.slow
@pytest.mark.skipif(not _x86_64(), reason="portable mode pins an x86-64 level: another "
                    "architecture's libm and BLAS are other code")  # fmt: skip
@pytest.mark.skipif(not GOLDEN.is_file(), reason="no golden file: python tests/test_golden.py "
                    "--update writes it")  # fmt: skip
@pytest.mark.parametrize("chain", list(CHAINS))
def test_the_quick_chain_rebuilds_to_the_golden_bytes(chain, tmp_path):
    golden = json.loads(GOLDEN.read_text())[chain]
    build(chain, tmp_path)
    found = digest(tmp_path)
    # The ids first: an id that moved names the stage whose config or code version did.
    assert sorted({n.split("/")[1] for n in found}) == sorted({n.split("/")[1] for n in golden})
    moved = sorted(n for n in golden if found.get(n) != golden[n])
    assert not moved, f"{len(moved)} file(s) changed bytes: {moved[:5]}"
    assert set(found) == set(golden)


def update() -> None:
    """Rebuild every chain and write their digests (a deliberate change of results)."""
    import tempfile

    golden = {}
    for chain in CHAINS:
        with tempfile.TemporaryDirectory() as scratch:
            build(chain, Path(scratch))
            golden[chain] = digest(Path(scratch))
        print(f"{chain}: {len(golden[chain])} files", file=sys.stderr)
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}", file=sys.stderr)


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        raise SystemExit("usage: python tests/test_golden.py --update")
    update()
