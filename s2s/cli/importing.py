"""``s2s import …``: bring data made outside s2s into the registry (docs/byod.md)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Optional

import typer

from s2s.cli.common import StageOptions, stage_command
from s2s.cli.stages import run_stage
from s2s.core.errors import ConfigError

app = typer.Typer(help="Import data made outside s2s.", no_args_is_help=True)


@app.command("dataset")
@stage_command(seed=False, device=False)
def dataset(
    ctx: typer.Context,
    logs: Annotated[list[Path], typer.Argument(help="Vehicle logs: .csv, .parquet or .mcap (JSON messages).")],
    mapping: Annotated[Optional[Path], typer.Option(
        "--mapping", help="TOML: which column is what, pedals and steering, the car (the stage's config).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Dataset name.")] = None,
    topic: Annotated[Optional[str], typer.Option("--topic", help="An MCAP log's topic.")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Turn vehicle logs into a dynamics dataset with the schema `s2s collect` writes."""
    if mapping is not None and options.config is not None:
        raise ConfigError("--mapping is this command's config file: give it or --config, not both")
    options = dataclasses.replace(options, config=mapping or options.config)
    run_stage(ctx, "dataset-import", {"sources": tuple(str(p) for p in logs), "name": name, "topic": topic},
              _describe, options=options)


def _describe(version) -> str:
    m = version.metrics
    hours = ", ".join(f"{h:.2f} h {surface}" for surface, h in m.get("hours", {}).items() if h)
    return f"published {version.ref}: {m.get('samples')} samples, {m.get('episodes')} episodes ({hours})"
