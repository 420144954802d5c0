"""The ``gyrofree`` command line (typer): one module per command, assembled in :mod:`toolkit.cli.main`."""
