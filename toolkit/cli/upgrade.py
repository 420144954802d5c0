"""``gyrofree upgrade IN... -o OUT``: rewrite an archive (v1) in the current format (v2), every sample exact."""

from __future__ import annotations

from pathlib import Path

import typer

from toolkit.archive.upgrade import upgrade
from toolkit.cli.common import console, user_errors


def register(app: typer.Typer) -> None:
    @app.command("upgrade")
    @user_errors
    def upgrade_cmd(
        inputs: list[str] = typer.Argument(..., help="Archive file(s), a folder or a glob (one recording)."),
        output: Path = typer.Option(..., "-o", "--output", help="The upgraded archive (.mcap)."),
        force: bool = typer.Option(False, "--force", help="Replace an existing output."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing but errors."),
    ) -> None:
        """Rewrite an archive of an older format (v1) as archive v2; every sample is kept exactly."""
        path = upgrade(inputs, output, force=force)
        if not quiet:
            console.print(f"wrote {path} (archive v2)", markup=False)
