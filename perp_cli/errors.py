"""Errors a user can act on.

A ``UserError`` carries one sentence that says what is wrong and what to do; the CLI prints
it without a traceback and exits non-zero. Anything else that escapes is our bug and keeps
its traceback.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input or environment; ``str(exc)`` is the whole message."""

    exit_code = 2


class ArtifactError(UserError):
    """A missing, corrupted or invalid artifact in the store."""

    exit_code = 1


class ArtifactValueError(ArtifactError):
    """An artifact whose files match their hashes but hold what perp never writes: a config
    value of the wrong type or a missing key, an id outside perp's grammar, a file path out
    of its directory, weights that do not fit the config, a table without the columns or
    types it needs. The files are intact; it is the store given to perp that is wrong, as a
    bad ``--set`` is wrong, so it exits 2 like any other mistake in the user's input."""

    exit_code = 2


class SimulationError(UserError):
    """SUMO could not start or failed while running (bad network, missing netconvert, ...)."""

    exit_code = 1
