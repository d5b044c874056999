"""``python -m perp_cli.cli``: the ``perp`` command, for where the console script is not on PATH."""

import sys

from perp_cli.cli import app

if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
