"""The ``gyrofree`` console script."""

from __future__ import annotations

import importlib

import typer

from toolkit import __version__
from toolkit.cli.common import set_debug

app = typer.Typer(
    name="gyrofree",
    help="Long-term motion capture with accelerometers and magnetometers: convert recordings to MCAP, "
    "estimate orientation without a gyroscope, evaluate it, and view it in Rerun.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# One module per command; each defines register(app).
COMMAND_MODULES = [
    "convert",
    "info",
    "export",
    "simulate",
    "process",
    "evaluate",
    "view",
    "doctor",
    "upgrade",
    "demo",
    "study",
]


def _version(value: bool) -> None:
    if value:
        print(f"gyrofree {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks instead of one-line errors."),
) -> None:
    """gyrofree command line."""
    set_debug(debug)


for _name in COMMAND_MODULES:
    importlib.import_module(f"toolkit.cli.{_name}").register(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
