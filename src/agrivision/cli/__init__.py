"""The ``agrivision`` command line: a thin front-end over the library.

Commands parse options, build a frame source and a runner from the library, and hand the
results to the one run writer (:class:`agrivision.io.runs.RunWriter`); no algorithm lives here.
A user mistake (an :class:`~agrivision.errors.AgrivisionError`) is printed as one line on stderr
with exit code 2, never as a traceback. Heavy imports are deferred into commands so
``agrivision --help`` stays fast. One module per command group.
"""

from __future__ import annotations

import sys

import typer

from agrivision.cli import (  # noqa: F401  (registers)
    batch,
    croplines,
    data,
    experiments,
    learn,
    mapping,
    rowfollow,
    sim,
    stalks,
)
from agrivision.cli.app import EXIT_INTERRUPTED, EXIT_USER_ERROR, app
from agrivision.errors import AgrivisionError


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except AgrivisionError as err:  # raised outside command dispatch (e.g. during parsing)
        typer.echo(f"agrivision: error: {' '.join(str(err).split())}", err=True)
        sys.exit(EXIT_USER_ERROR)
    except KeyboardInterrupt:  # outside command dispatch
        typer.echo("agrivision: interrupted", err=True)
        sys.exit(EXIT_INTERRUPTED)


if __name__ == "__main__":
    main()

__all__ = ["app", "main", "EXIT_USER_ERROR"]
