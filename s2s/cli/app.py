"""The ``s2s`` entry point: global options, sub-commands, and one-line errors for user mistakes."""

from __future__ import annotations

from typing import Annotated, Optional

import typer
from typer.core import TyperGroup

import s2s
from s2s.cli import importing, logs, registry, scenes, stages, track
from s2s.cli.common import (
    DEFAULT_REGISTRY, AppState, ConfigOpt, DeviceOpt, PrintConfigOpt, SeedOpt, SetOpt, printable,
)
from s2s.core import heap
from s2s.core.errors import EXIT_INTERRUPTED, S2SError
from s2s.core.registry.store import PUBLISHED
from s2s.core.signals import settle, terminate_as_interrupt


class _Group(TyperGroup):
    """Turns an :class:`S2SError` from any sub-command into one stderr line and its exit code, and an
    interrupt that no stage turned into one into a line and exit code 130."""

    def invoke(self, ctx):  # type: ignore[no-untyped-def]
        try:
            return super().invoke(ctx)
        except S2SError as err:
            settle()
            typer.echo(printable(f"s2s: error: {err}"), err=True)
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt:
            settle()
            done = f" after publishing {', '.join(PUBLISHED)}" if PUBLISHED else "; nothing was published"
            typer.echo(f"s2s: interrupted{done}", err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None


app = typer.Typer(
    cls=_Group,
    help="Sim2Sim2Sim: distil vehicle dynamics, train PPO in a learned env, deploy, report.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(registry.app, name="registry")
app.add_typer(logs.app, name="logs")
app.add_typer(scenes.app, name="scenes")
app.add_typer(track.app, name="track")
app.add_typer(importing.app, name="import")
stages.register(app)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"s2s {s2s.__version__}")
        raise typer.Exit()


@app.callback()
def root(
    ctx: typer.Context,
    registry_path: Annotated[str, typer.Option(
        "--registry", envvar="S2S_REGISTRY", help="Registry folder (env S2S_REGISTRY).")] = DEFAULT_REGISTRY,
    json_flag: Annotated[bool, typer.Option("--json", help="Machine-readable JSON on stdout.")] = False,
    config: ConfigOpt = None,
    sets: SetOpt = None,
    print_config: PrintConfigOpt = False,
    seed: SeedOpt = None,
    device: DeviceOpt = None,
    heap_mode: Annotated[str, typer.Option(
        "--heap", envvar=heap.ENV_VAR,
        help="retain: large freed blocks stay in the heap for reuse (faster batched steps); system: glibc's "
             "defaults (env S2S_HEAP).")] = heap.DEFAULT,
    version: Annotated[Optional[bool], typer.Option(
        "--version", callback=_version, is_eager=True, help="Print the version and exit.")] = None,
) -> None:
    """Global options; each but ``--heap`` may also follow the stage command."""
    heap.configure(heap_mode)
    ctx.obj = AppState(registry_path=registry_path, json=json_flag, seed=seed, device=device, config=config,
                       sets=list(sets or []), print_config=print_config)


def main() -> None:
    terminate_as_interrupt()  # `kill PID` unwinds like Ctrl-C: staging folders removed, logs finished
    try:
        app()
    finally:
        settle()  # a signal during shutdown must not turn the exit code into 143
