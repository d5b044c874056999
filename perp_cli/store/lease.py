"""Build leases: which process is building an id now, across processes and hosts (§8.3).

A build takes the lease of its id before it starts and gives it back when it ends,
published or not. A lease is a small JSON file, ``<store>/.leases/<id>/<generation>.json``,
naming its holder (host, pid, a random token, when it began, the lease's length); the
highest generation is the lease. It is taken by ``os.link`` of a complete file onto the
next generation's name, which fails if that name exists: atomic on a local filesystem and
on NFS, so two takers never both win one generation, and no reader sees half a file. A
thread of the holder renews it (touches the file) every third of its length while the
build runs.

Another process that needs the id waits while the lease is live, then looks at the store
again (``ArtifactStore.build``): the artifact is there, so it is served, not built twice.
A lease is dead when its holder is a process of this host that has ended (taken over at
once), or when the waiter has seen it unrenewed for its whole length, on the waiter's own
monotonic clock (a holder on another host that died or stopped; no two hosts' clocks are
ever compared). A dead lease is taken over by taking the next generation; the new holder
removes the older ones. So a killed holder (SIGKILL, a lost node) never blocks anyone for
longer than its lease.

A holder that stalls for longer than its lease (SIGSTOP, a suspended machine) is taken
for dead: its renewer finds its file gone and says so, and its build, if it still
finishes, publishes the same id under the per-id lock (``Publisher.lock``) that stays
inside the lease. This module knows nothing of artifacts: ``Publisher`` uses it.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import os
import secrets
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

#: How long a lease lasts unrenewed, in seconds, unless ``PERP_LEASE_SECONDS`` says.
DEFAULT_SECONDS = 60.0
SECONDS_VARIABLE = "PERP_LEASE_SECONDS"


def lease_seconds(seconds: float | None = None) -> float:
    """``seconds``, else ``PERP_LEASE_SECONDS``, else ``DEFAULT_SECONDS``."""
    if seconds is None:
        raw = os.environ.get(SECONDS_VARIABLE, "")
        try:
            seconds = float(raw) if raw else DEFAULT_SECONDS
        except ValueError:
            seconds = DEFAULT_SECONDS
    return max(float(seconds), 0.1)


@dataclass(frozen=True)
class Holder:
    """Who holds a lease: a process of a host, since when, for how long unrenewed."""

    host: str
    pid: int
    token: str
    since_utc: str
    seconds: float

    def says(self) -> str:
        return f"{self.host} pid {self.pid} since {self.since_utc}"


class Leases:
    """The leases of one store, in ``directory``; see the module docstring."""

    def __init__(self, directory: Path, seconds: float | None = None) -> None:
        self.directory = directory
        self.seconds = lease_seconds(seconds)

    @contextlib.contextmanager
    def hold(
        self, artifact_id: str, on_wait: Callable[[Holder], None] | None = None
    ) -> Iterator[Holder]:
        """The lease of ``artifact_id`` from when it is free (``on_wait(holder)`` once if
        another holds it first) until the block ends, renewed meanwhile."""
        mine, path = self._acquire(artifact_id, on_wait)
        stop = threading.Event()
        renewer = threading.Thread(
            target=_renew, args=(path, mine, stop), name=f"lease {artifact_id}", daemon=True
        )
        renewer.start()
        try:
            yield mine
        finally:
            stop.set()
            renewer.join()
            state = _read(path)
            if state is not None and state[0].token == mine.token:
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()

    def watch(self) -> Watch:
        """An observer of these leases, for a caller that polls them (a sweep's scheduler)."""
        return Watch(self.directory)

    def _acquire(
        self, artifact_id: str, on_wait: Callable[[Holder], None] | None
    ) -> tuple[Holder, Path]:
        directory = self.directory / artifact_id
        mine = Holder(
            host=socket.gethostname(),
            pid=os.getpid(),
            token=secrets.token_hex(8),
            since_utc=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            seconds=self.seconds,
        )
        watch, told = Watch(self.directory), False
        while True:
            top, holder = watch.state(artifact_id)
            if holder is not None:
                if on_wait is not None and not told:
                    on_wait(holder)
                    told = True
                time.sleep(_poll(holder.seconds))
                continue
            directory.mkdir(parents=True, exist_ok=True)
            path = directory / _name(top + 1)
            if not _link(path, mine):
                continue  # another took this generation first
            generations = _generations(directory)
            if generations[-1] != top + 1:
                # Taken from a stale listing below a live lease: give it back, wait on that.
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
                continue
            for older in generations[:-1]:
                with contextlib.suppress(FileNotFoundError):
                    (directory / _name(older)).unlink()
            return mine, path


class Watch:
    """Which leases are live as one observer sees them over time: a lease unrenewed for its
    length since this observer first saw it so is dead, as is one whose holder, a process
    of this host, has ended."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self._seen: dict[tuple[str, int, str, int], float] = {}

    def state(self, artifact_id: str) -> tuple[int, Holder | None]:
        """The lease's highest generation (0: none) and its live holder (None: free)."""
        generations = _generations(self.directory / artifact_id)
        if not generations:
            return 0, None
        top = generations[-1]
        state = _read(self.directory / artifact_id / _name(top))
        if state is None:  # given back or taken over just now
            return top, None
        holder, mtime = state
        first_seen = self._seen.setdefault(
            (artifact_id, top, holder.token, mtime), time.monotonic()
        )
        if _ended(holder) or time.monotonic() - first_seen >= holder.seconds:
            return top, None
        return top, holder

    def holder(self, artifact_id: str) -> Holder | None:
        """The live holder of ``artifact_id``'s lease, if any."""
        return self.state(artifact_id)[1]


def _name(generation: int) -> str:
    return f"{generation:010d}.json"


def _generations(directory: Path) -> list[int]:
    try:
        names = os.listdir(directory)
    except FileNotFoundError:
        return []
    return sorted(int(n[:-5]) for n in names if n.endswith(".json") and n[:-5].isdigit())


def _read(path: Path) -> tuple[Holder, int] | None:
    """The holder in ``path`` and the file's mtime (what renewing changes); None if gone."""
    try:
        with path.open(encoding="utf-8") as handle:
            text = handle.read()
            mtime = os.fstat(handle.fileno()).st_mtime_ns
    except FileNotFoundError:
        return None
    try:
        return Holder(**json.loads(text)), mtime
    except (ValueError, TypeError):
        # Not a lease perp wrote: a holder of no host, so it expires unrenewed.
        return Holder("?", -1, text[:16], "?", lease_seconds()), mtime


def _link(path: Path, holder: Holder) -> bool:
    """Write ``holder`` beside ``path`` and link it onto ``path``: False if it exists."""
    scratch = path.with_name(f".{holder.token}.{path.name}")
    scratch.write_text(json.dumps(asdict(holder)) + "\n", encoding="utf-8")
    try:
        os.link(scratch, path)
        return True
    except FileExistsError:
        return False
    finally:
        scratch.unlink()


def _ended(holder: Holder) -> bool:
    """Whether ``holder`` is a process of this host that no longer runs (a zombie counts)."""
    if holder.host != socket.gethostname() or holder.pid <= 0:
        return False
    try:
        os.kill(holder.pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    try:  # killed but not yet reaped by its parent: no longer building
        return Path(f"/proc/{holder.pid}/stat").read_text().split(") ", 1)[1][:1] == "Z"
    except (OSError, IndexError):
        return False


def _poll(seconds: float) -> float:
    return min(1.0, max(0.05, seconds / 10))


def _renew(path: Path, mine: Holder, stop: threading.Event) -> None:
    while not stop.wait(mine.seconds / 3):
        try:
            os.utime(path)
        except FileNotFoundError:
            print(
                f"lease {path.parent.name}: taken over after {mine.seconds:g} s unrenewed; "
                "this build goes on, and whichever publishes last is served",
                file=sys.stderr,
                flush=True,
            )
            return
