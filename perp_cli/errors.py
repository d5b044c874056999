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


class SimulationError(UserError):
    """SUMO could not start or failed while running (bad network, missing netconvert, ...)."""

    exit_code = 1
