"""`covplan schema`: the JSON Schema of mission files, for an editor's YAML support."""

from __future__ import annotations

import typer

from covplan.cli._app import app, errors


@app.command("schema")
def schema_cmd() -> None:
    """Print the JSON Schema (draft-07) of mission files.

    Editors with YAML support (VS Code's YAML extension, anything on yaml-language-server)
    complete, document and check a mission against it: save it and name it on the mission's
    first line, `# yaml-language-server: $schema=mission.schema.json`.

    Example:  covplan schema > mission.schema.json
    """
    from covplan.mission.schema import shipped_text

    with errors():
        typer.echo(shipped_text(), nl=False)
