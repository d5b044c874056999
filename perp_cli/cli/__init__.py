"""The ``perp`` command line: Typer only, no science.

Each command resolves the config, opens the store (the user's, with the shipped store as a
read-only layer under it) and calls one stage in ``perp_cli.stages``. Stages (and torch,
libsumo, stable-baselines3 behind them) are imported inside the commands so that
``perp --help`` answers at once. A ``UserError`` becomes one sentence on stderr and a
non-zero exit; anything else is a bug and keeps its traceback.

``common`` holds the app, its callback, the options the commands share (``Common``,
``stage_command``) and the error handling. The commands live in modules that register on
``app`` as this package imports them: ``stage_commands`` (one command per stage),
``store_commands`` (``perp artifacts`` and ``perp config``), ``sweep_command`` (``perp
sweep``), ``replay_command`` and ``drive_command``.
"""

from __future__ import annotations

from perp_cli.cli import (  # noqa: F401  (each registers its commands on `app`)
    drive_command,
    replay_command,
    stage_commands,
    store_commands,
    sweep_command,
)
from perp_cli.cli.common import (
    Common,
    _user_errors,
    app,
    artifacts_app,
    config_app,
    config_default,
    stage_command,
)

__all__ = [
    "Common",
    "_user_errors",
    "app",
    "artifacts_app",
    "config_app",
    "config_default",
    "stage_command",
]
