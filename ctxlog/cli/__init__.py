"""The `ctxlog` command line: one module per command, each with a ``register(app)`` function."""

from __future__ import annotations

import sys


def main() -> None:
    """Entry point of the ``ctxlog`` script: Ctrl-C while the commands are still being imported
    exits with 130 like Ctrl-C during a command, without a traceback."""
    try:
        from .app import main as run
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        raise SystemExit(130) from None
    run()
