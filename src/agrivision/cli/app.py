"""The ``agrivision`` typer application, its command groups and the one rule for user errors.

Commands parse options, call library functions and print results; no algorithm lives here.
A user mistake (an :class:`~agrivision.errors.AgrivisionError`) is printed as one line on
stderr with exit code 2, never as a traceback. Heavy imports are deferred into commands so
``agrivision --help`` stays fast.
"""

from __future__ import annotations

from typing import Annotated, Any

import typer
from typer.core import TyperGroup

from agrivision import __version__
from agrivision.errors import AgrivisionError

#: Exit code for user mistakes (bad files, parameters), as for command-line usage errors.
EXIT_USER_ERROR = 2
#: Exit code after Ctrl-C (128 + SIGINT), as shells report it.
EXIT_INTERRUPTED = 130


#: What a path was expected to be, by the operating-system error that says it is not.
_EXPECTED = {
    FileNotFoundError: "expected an existing path (or a writable parent folder)",
    NotADirectoryError: "a part of the path is a file; expected folders",
    IsADirectoryError: "expected a file, got a folder",
    PermissionError: "expected a readable / writable path",
}


def os_error_message(err: OSError) -> str:
    """``PATH: what went wrong; what was expected`` of an operating-system error."""
    path = err.filename if err.filename is not None else "path"
    if err.filename2 is not None:
        path = f"{path} -> {err.filename2}"
    expected = next((text for kind, text in _EXPECTED.items() if isinstance(err, kind)),
                    "expected a path the operating system can read and write")
    return f"{path}: {err.strerror or type(err).__name__} ({expected})"


class _UserErrorsAsOneLine(TyperGroup):
    """Turn domain errors raised anywhere below into ``agrivision: error: ...`` and exit 2."""

    def invoke(self, ctx: Any) -> Any:
        from pydantic import ValidationError

        try:
            return super().invoke(ctx)
        except AgrivisionError as err:
            message = " ".join(str(err).split())  # one line, whatever the message holds
        except ValidationError as err:  # a parameter that a config model rejects
            problem = err.errors()[0]
            key = ".".join(str(part) for part in problem["loc"]) or err.title
            message = f"{key}: {problem['msg']} (got {problem.get('input')!r})"
        except OSError as err:  # the one place where file-system errors become a user's line
            message = os_error_message(err)
        except KeyboardInterrupt:  # run writers marked their folders incomplete on the way out
            typer.echo("agrivision: interrupted; the output folder is marked incomplete", err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        typer.echo(f"agrivision: error: {message}", err=True)
        raise typer.Exit(EXIT_USER_ERROR) from None


app = typer.Typer(
    cls=_UserErrorsAsOneLine,
    help="Perception for agricultural robots: crop rows, greenhouse maps, stalks, crop lines.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)
config_app = typer.Typer(help="Show and check configuration files.", no_args_is_help=True)
app.add_typer(config_app, name="config")
sim_app = typer.Typer(help="Simulate crop-row fields with exact ground truth.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")
rows_app = typer.Typer(help="Crop lines from NIR + depth (Halmetschlager et al.).", no_args_is_help=True)
app.add_typer(rows_app, name="rows")
experiment_app = typer.Typer(help="Reproduce the papers' tables; each writes DIR/metrics.json.",
                             no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"agrivision {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """agrivision: robot-supervised crop rows, NIR+depth crop lines, greenhouse maps, stalks."""


