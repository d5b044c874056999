"""This process's one SUMO simulation, and the guard around it.

libsumo runs SUMO inside the Python process, one simulation per process, with no handle to
tell two apart. ``SumoSlot`` is the one place that starts, reloads and closes it: it refuses
a second live env in the process, turns SUMO's C-level stderr into one sentence when a start
fails, and closes SUMO when its env closes. Nothing here imports the CLI.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
import weakref
from collections.abc import Iterator, Sequence
from pathlib import Path

from perp_cli.errors import SimulationError, UserError


def _import_libsumo():
    # libsumo prints a pyarrow-version warning on import; its libarrow is vendored under a
    # hashed soname, so it cannot clash with pyarrow's. Keep the CLI's stdout clean.
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo
    return libsumo


libsumo = _import_libsumo()
_native = getattr(libsumo, "_libsumo", None)


def native(domain: str, name: str):
    """libsumo's C entry point behind ``libsumo.<domain>.<name>`` (``vehicle_getSpeed``
    behind ``vehicle.getSpeed``): the same function, without the Python frame the SWIG
    wrapper adds to every call. An eval's sim step makes 47 such calls (the step, the ego's
    setSpeed, the collision count, 40 speeds, 4 arcs' CO2). Falls back to the wrapper where a
    libsumo build has no such symbol."""
    wrapped = getattr(getattr(libsumo, domain), name)
    return getattr(_native, f"{domain}_{name}", wrapped)


#: The slot's holder: at most one live simulation per process.
_holder: weakref.ref[SumoSlot] | None = None


class SumoSlot:
    """The process's simulation, claimed by one env until ``close()``.

    Creating a second slot while another is open raises ``UserError`` (libsumo would
    silently share one simulation between the two).
    """

    def __init__(self) -> None:
        global _holder
        other = _holder() if _holder is not None else None
        if other is not None and not other.closed:
            self.closed = True
            self.started = False
            raise UserError(
                "another RingEnv is still open in this process and libsumo runs one "
                "simulation per process: close() it first, or use "
                "perp_cli.sim.make_vec_env for parallel environments."
            )
        self.closed = False
        self.started = False
        _holder = weakref.ref(self)

    def start(self, command: Sequence[str], cache_dir: Path) -> None:
        """Start SUMO with ``command``, or reload the running one with its arguments.

        A failed start closes SUMO and raises ``SimulationError`` with SUMO's own reason.
        """
        with _captured_stderr() as captured:
            try:
                if self.started:
                    libsumo.load(list(command[1:]))
                else:
                    libsumo.start(list(command))
                    self.started = True
                failed = False
            except libsumo.TraCIException:
                failed = True
        if not failed:
            if captured.text:
                sys.stderr.write(captured.text)
            return
        self._stop()
        lines = (line.strip().removeprefix("Error: ") for line in captured.text.splitlines())
        detail = "; ".join(line.rstrip(".") for line in lines if line) or "SUMO gave no reason"
        raise SimulationError(
            f"SUMO could not start on the ring ({detail}): its cached files are in "
            f"{cache_dir}; delete them to rebuild."
        )

    def close(self) -> None:
        """Stop SUMO and free the process's slot; safe to call again."""
        global _holder
        if self.closed:
            return
        self.closed = True
        self._stop()
        if _holder is not None and _holder() is self:
            _holder = None

    def _stop(self) -> None:
        if self.started:
            self.started = False
            with contextlib.suppress(libsumo.TraCIException):
                libsumo.close()


class _Captured:
    text = ""


@contextlib.contextmanager
def _captured_stderr() -> Iterator[_Captured]:
    """SUMO writes its errors to the C-level stderr; catch them to name a start failure."""
    captured = _Captured()
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as sink:
            os.dup2(sink.fileno(), 2)
            try:
                yield captured
            finally:
                os.dup2(saved, 2)
                sink.seek(0)
                captured.text = sink.read().decode("utf-8", errors="replace")
    finally:
        os.close(saved)
