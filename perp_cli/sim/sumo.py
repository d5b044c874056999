"""The SUMO simulations of this process: libsumo's one, and TraCI's for any env beyond it.

libsumo runs SUMO inside the Python process, one simulation per process, with no handle to
tell two apart. ``SumoSlot`` is the one place that starts, reloads and closes it: it refuses
a second holder in the process, turns SUMO's C-level stderr into one sentence when a start
fails, and closes SUMO when its holder closes. ``Simulation`` is what an env holds: at its
first start it claims libsumo when the process's libsumo is free, and otherwise (or for
sumo-gui, which libsumo cannot show) starts a ``sumo`` process of its own and talks to it
over TraCI under a label of its own, so any number of envs run side by side in one process.
Both expose the same API (``libsumo`` and a ``traci.Connection`` share TraCI's domains), so
the env's code is one. Nothing here imports the CLI.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import os
import shutil
import subprocess
import sys
import tempfile
import weakref
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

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


def libsumo_is_free() -> bool:
    """Whether no open holder has this process's libsumo."""
    other = _holder() if _holder is not None else None
    return other is None or other.closed


def sumo_binary(gui: bool = False) -> str:
    """The ``sumo`` (or ``sumo-gui``) of the eclipse-sumo wheel, for a TraCI simulation."""
    name = "sumo-gui" if gui else "sumo"
    try:
        import sumolib

        binary = sumolib.checkBinary(name)
    except (ImportError, OSError, SystemExit):
        binary = name
    if Path(binary).is_file():
        return binary
    found = shutil.which(binary)
    if found:
        return found
    if gui:
        raise UserError(
            "render_mode='human' shows the ring in sumo-gui, which is not installed here: "
            "install a SUMO with its GUI (the eclipse-sumo wheel has one, or Debian's "
            "sumo package), or use render_mode='rgb_array' for frames without a window."
        )
    raise SimulationError(
        "sumo was not found (it ships with SUMO): install the eclipse-sumo package of the "
        "same release as libsumo, e.g. `pip install eclipse-sumo==1.28.0`."
    )


def check_display() -> None:
    """``UserError`` where sumo-gui could open no window (Linux with no X or Wayland)."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise UserError(
            "render_mode='human' opens sumo-gui, and this session has no display (DISPLAY "
            "is not set): run it on a desktop or under `xvfb-run`, or use "
            "render_mode='rgb_array' for frames without a window."
        )


#: sumo-gui's options for an env: run at once (TraCI drives the steps) and close at the end.
GUI_OPTIONS: tuple[str, ...] = ("--start", "true", "--quit-on-end", "true")
#: Seconds a TraCI start waits for SUMO to listen on its port (sumo-gui's start included).
TRACI_CONNECT_S = 30.0
_labels = itertools.count()


class Simulation:
    """One env's simulation: the process's libsumo while it is free, else SUMO over TraCI.

    Nothing starts before the first ``start``, so an env can be made while another runs
    (gymnasium's ``check_env`` makes one from the spec while the first is open). At that
    first start the backend is chosen: libsumo when no other holder has it (and ``gui`` is
    off); otherwise a ``sumo`` process of the eclipse-sumo wheel (``sumo-gui`` with ``gui``)
    on a free local port, connected under a TraCI label of its own. ``api`` is then the
    ``libsumo`` module or the ``traci.Connection``, which have the same domains
    (``api.vehicle.getSpeed``, ``api.simulationStep``), and ``errors`` what their calls
    raise. Same command, same SUMO: the two give the same numbers (a test holds it). The
    cost of TraCI is a socket round trip per call, several times libsumo's in-process call:
    ``python bench/traci_vs_libsumo.py`` prints both rates.
    """

    def __init__(self, gui: bool = False) -> None:
        self.gui = gui
        self.closed = False
        self.backend: str | None = None  # "libsumo" or "traci", from the first start on
        self.api: Any = None
        self.errors: tuple[type[BaseException], ...] = (libsumo.TraCIException,)
        self._slot: SumoSlot | None = None
        self._process: subprocess.Popen | None = None
        self._stderr: Any = None

    @property
    def started(self) -> bool:
        return self.api is not None

    def native(self, domain: str, name: str) -> Callable:
        """``api.<domain>.<name>``, without the SWIG wrapper's frame under libsumo."""
        if self.backend == "libsumo":
            return native(domain, name)
        return getattr(getattr(self.api, domain), name)

    def start(self, command: Sequence[str], cache_dir: Path) -> bool:
        """Start SUMO with ``command``, or reload the running one with its arguments; True
        when this call started it (the caller then looks up ``api``'s functions again)."""
        if self.closed:
            raise UserError("this simulation is closed: create a new env to simulate again.")
        if self.backend == "libsumo":
            assert self._slot is not None
            self._slot.start(command, cache_dir)
            return False
        if self.backend == "traci":
            self._reload_traci(command, cache_dir)
            return False
        if not self.gui and libsumo_is_free():
            slot = SumoSlot()
            try:
                slot.start(command, cache_dir)
            except BaseException:
                slot.close()  # a failed start must not keep libsumo from the next env
                raise
            self._slot, self.backend, self.api = slot, "libsumo", libsumo
            self.errors = (libsumo.TraCIException,)
            return True
        self._start_traci(command, cache_dir)
        return True

    def close(self) -> None:
        """Stop SUMO and free what it held (libsumo's slot, the TraCI process); idempotent."""
        if self.closed:
            return
        self.closed = True
        if self._slot is not None:
            self._slot.close()
            self._slot = None
        self._stop_traci()
        self.api = None

    # ---------------------------------------------------------------- TraCI

    def _start_traci(self, command: Sequence[str], cache_dir: Path) -> None:
        import sumolib
        import traci

        port = sumolib.miscutils.getFreeSocketPort()
        args = [sumo_binary(self.gui), *self._arguments(command), "--remote-port", str(port)]
        # SUMO's own stderr is kept for the sentence a failed start or load becomes.
        self._stderr = tempfile.TemporaryFile()
        self._process = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=self._stderr
        )
        wait = 0.05
        try:
            # traci prints a line per retry: SUMO needs a moment to open its port.
            with contextlib.redirect_stdout(io.StringIO()):
                connection = traci.connect(
                    port,
                    numRetries=int(TRACI_CONNECT_S / wait),
                    proc=self._process,
                    waitBetweenRetries=wait,
                    label=f"perp-{os.getpid()}-{next(_labels)}",
                )
        except (traci.TraCIException, traci.FatalTraCIError) as exc:
            self._fail(cache_dir, exc)
        self.backend, self.api = "traci", connection
        self.errors = (traci.TraCIException, traci.FatalTraCIError)

    def _reload_traci(self, command: Sequence[str], cache_dir: Path) -> None:
        try:
            self.api.load(self._arguments(command))
        except self.errors as exc:
            self._fail(cache_dir, exc)

    def _arguments(self, command: Sequence[str]) -> list[str]:
        return [*command[1:], *(GUI_OPTIONS if self.gui else ())]

    def _fail(self, cache_dir: Path, exc: BaseException) -> None:
        text = ""
        if self._stderr is not None:
            with contextlib.suppress(OSError):
                self._stop_traci(keep_stderr=True)
                self._stderr.seek(0)
                text = self._stderr.read().decode("utf-8", errors="replace")
                self._stderr.close()
        self._stderr = None
        self.backend, self.api = None, None
        lines = (line.strip().removeprefix("Error: ") for line in text.splitlines())
        detail = "; ".join(line.rstrip(".") for line in lines if line) or f"TraCI: {exc}"
        raise SimulationError(
            f"SUMO could not start on the ring ({detail}): its cached files are in "
            f"{cache_dir}; delete them to rebuild."
        ) from None

    def _stop_traci(self, keep_stderr: bool = False) -> None:
        connection = self.api if self.backend == "traci" else None
        process, self._process = self._process, None
        if connection is not None:
            with contextlib.suppress(Exception):
                connection.close(wait=False)
        if process is not None:
            try:
                process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if self._stderr is not None and not keep_stderr:
            self._stderr.close()
            self._stderr = None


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
