"""The ``gyrofree`` console script."""

from __future__ import annotations

import importlib
import sys

import typer

from toolkit import __version__
from toolkit.cli.common import set_debug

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
MODULE_OF = {**{m: m for m in COMMAND_MODULES}, "simulate-study": "study"}
"""The module that registers each top-level command."""


def _version(value: bool) -> None:
    if value:
        print(f"gyrofree {__version__}")
        raise typer.Exit()


def build_app(modules: list[str] = COMMAND_MODULES) -> typer.Typer:
    """The ``gyrofree`` command group with the commands of ``modules``."""
    app = typer.Typer(
        name="gyrofree",
        help="Long-term motion capture with accelerometers and magnetometers: convert recordings to MCAP, "
        "estimate orientation without a gyroscope, evaluate it, and view it in Rerun.",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )

    @app.callback()
    def _root(
        version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                     help="Print the version."),
        debug: bool = typer.Option(False, "--debug", help="Show tracebacks instead of one-line errors."),
    ) -> None:
        """gyrofree command line."""
        set_debug(debug)

    for name in modules:
        importlib.import_module(f"toolkit.cli.{name}").register(app)
    return app


def __getattr__(name: str) -> typer.Typer:
    """``app``, the group with every command, made on first use (``main`` makes only the one it runs)."""
    if name == "app":
        globals()["app"] = full = build_app()
        return full
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def main() -> None:
    """Run the command line.  Only the module of the command given is imported (``study run`` does not load
    the estimators, the converters and numba for nothing); without a known command, all of them."""
    command = next((a for a in sys.argv[1:] if not a.startswith("-")), None)
    module = MODULE_OF.get(command or "")
    build_app([module] if module else COMMAND_MODULES)()


if __name__ == "__main__":
    main()
