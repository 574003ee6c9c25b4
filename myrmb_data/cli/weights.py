"""Commands for the pretrained weight files of the deep IQA methods."""

from __future__ import annotations

from pathlib import Path

import typer

from myrmb_data.cli import options as o
from myrmb_data.cli.app import weights_app


@weights_app.command("status")
def weights_status(weights_dir: Path = o.WeightsDirOpt) -> None:
    """Per method: the files it needs, their canonical names and checksums, and where they are looked for;
    then the shipped judges that label the default build."""
    from myrmb_data.iqa.registry import describe_methods, method_line
    from myrmb_data.judges import frozen

    for m in describe_methods(weights_dir):
        typer.echo(method_line(m))
        for w in m["weights"]:
            typer.echo(
                f"    {w['file']}  sha256 {w['sha256'] or '(none published)'}  {w['state']}  {w['path']}\n"
                f"      from {w['url']}"
            )
    judges = frozen.status()
    ok = sum(j["state"] == "ok" for j in judges)
    typer.echo(f"shipped judges (panel {frozen.PANEL_VERSION}, {frozen.PACKAGE}): {ok} of {len(judges)} ok")
    for j in judges:
        typer.echo(
            f"    {j['file']}  {j['task']}-level, seed {j['seed']}  sha256 {j['sha256']}  {j['state']}  "
            f"{j['path']}"
        )


@weights_app.command("import")
def weights_import(
    paths: list[Path] = typer.Argument(..., help="weight files downloaded elsewhere"),
    weights_dir: Path = typer.Option(None, "--weights-dir", help="install here instead of the caches"),
) -> None:
    """Verify weight files and install them under their canonical names where the methods look."""
    from myrmb_data.iqa.weights import import_files

    for src, dest in import_files(paths, weights_dir):
        typer.echo(f"installed {src} -> {dest}")
