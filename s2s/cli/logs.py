"""``s2s logs …``: inspect and recover the raw MCAP logs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from s2s.cli.common import JsonOpt, console, emit, state

app = typer.Typer(help="Inspect and recover raw MCAP logs.", no_args_is_help=True)


@app.command()
def info(ctx: typer.Context, path: Annotated[Path, typer.Argument(help="An .mcap file.")],
         json_flag: JsonOpt = False) -> None:
    """Message counts per topic and the time span (CRCs validated)."""
    from s2s.core.data.mcap_log import log_summary

    s = state(ctx, json_flag)
    summary = log_summary(path)
    emit(s, summary, lambda: [console().print(f"{topic}: {n} messages") for topic, n in summary["topics"].items()])


@app.command()
def recover(ctx: typer.Context, path: Annotated[Path, typer.Argument(help="A damaged or unfinished log.")],
            out: Annotated[Optional[Path], typer.Option("--out", help="Where to write the rebuilt log.")] = None,
            json_flag: JsonOpt = False) -> None:
    """Rebuild a finished MCAP file from what a damaged or `.partial` log still holds."""
    from s2s.core.data.mcap_log import recover_log

    s = state(ctx, json_flag)
    result = recover_log(path, out)
    emit(s, result, lambda: console().print(f"recovered {result['messages']} messages into {result['path']} "
                                            f"(scan stopped at: {result['stopped']})"))
