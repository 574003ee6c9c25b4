"""The Typer application and its command groups; the command modules register themselves on them."""

from __future__ import annotations

import typer

app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="MyRMB: image quality via robotic manipulation behaviours.",
)
weights_app = typer.Typer(help="Pretrained weight files of the deep IQA methods.", no_args_is_help=True)
experiment_app = typer.Typer(help="The paper's experiments, reproduced on a build.", no_args_is_help=True)
board_app = typer.Typer(help="The leaderboard: render it, check it against its data.", no_args_is_help=True)
app.add_typer(weights_app, name="weights")
app.add_typer(experiment_app, name="experiment")
app.add_typer(board_app, name="leaderboard")


def version_report() -> str:
    """The toolkit, the formats it writes, and the libraries its bytes and scores depend on."""
    import platform

    from myrmb_data import __version__
    from myrmb_data.core.versions import library_versions
    from myrmb_data.sources.synthetic.world import WORLD_VERSION
    from myrmb_data.store import SCHEMA_VERSION

    lines = [
        f"myrmb {__version__} (dataset schema {SCHEMA_VERSION}, synthetic world {WORLD_VERSION})",
        f"python {platform.python_version()}",
    ]
    lines += [f"{name} {v or 'not installed'}" for name, v in library_versions().items()]
    return "\n".join(lines)


def _version(value: bool) -> None:
    if value:
        typer.echo(version_report())
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", is_eager=True, callback=_version, help="toolkit, schema and library versions"
    ),
) -> None:
    """MyRMB: image quality via robotic manipulation behaviours."""
