"""``perp report --out DIR``: a report's tables and figures copied into a folder of the user's.

The report artifact may come from a store written by someone else, and ``--out`` is often a
folder that holds other work (a paper's repository, say). So only the names the report
stage itself makes are written (``is_report_name``), each flat in ``DIR``, and a file
already there is replaced only if a perp report wrote it and nobody changed it since, as
the ledger ``.perp-report.json`` in ``DIR`` records by sha256; any other needs
``--overwrite``. Every file is written beside its target and renamed over it, so a link in
``DIR`` is replaced, never written through.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from perp_cli.errors import UserError
from perp_cli.report.files import find
from perp_cli.store.publisher import shared_mode

#: What a report writes into ``DIR`` besides its files: which of them it wrote, by sha256.
LEDGER = ".perp-report.json"


def is_report_name(path: str) -> bool:
    """Whether ``path`` (as a report's manifest lists it) is a file a report makes
    (``report.files.REPORT_FILES``)."""
    return find(path) is not None


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def _ledger(out: Path) -> dict[str, str]:
    """``{name: sha256}`` of what perp wrote into ``out``; nothing if absent or unreadable."""
    try:
        files = json.loads((out / LEDGER).read_text()).get("files", {})
    except (OSError, ValueError, AttributeError):
        return {}
    if not isinstance(files, dict):
        return {}
    return {k: v for k, v in files.items() if isinstance(k, str) and isinstance(v, str)}


def _replace(target: Path, data: bytes) -> None:
    handle, partial = tempfile.mkstemp(prefix=f".{target.name}-", dir=target.parent)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        # A report is for sharing: the umask's mode, not mkstemp's private 0600.
        os.chmod(partial, shared_mode())
        os.replace(partial, target)
    except BaseException:
        Path(partial).unlink(missing_ok=True)
        raise


def export(files: Iterable[tuple[str, Path]], out: Path, overwrite: bool = False) -> list[str]:
    """Write each ``(name, source)`` whose name a report makes into ``out``; the names left
    out (anything else the manifest lists). A file in ``out`` that no report wrote there,
    or that changed since, is refused in one sentence unless ``overwrite``."""
    chosen, skipped = [], []
    for name, source in files:
        (chosen if is_report_name(name) else skipped).append((name, source))
    out.mkdir(parents=True, exist_ok=True)
    ledger = _ledger(out)
    if not overwrite:
        for name, _ in chosen:
            target = out / name
            if target.is_symlink() or (target.exists() and ledger.get(name) != _sha256(target)):
                raise UserError(
                    f"--out {out} already has {name}, which no perp report wrote there (or it "
                    "changed since): pass --overwrite to replace it, or give another --out."
                )
    for name, source in chosen:
        data = source.read_bytes()
        _replace(out / name, data)
        ledger[name] = hashlib.sha256(data).hexdigest()
    _replace(
        out / LEDGER, (json.dumps({"files": ledger}, indent=2, sort_keys=True) + "\n").encode()
    )
    return [name for name, _ in skipped]
