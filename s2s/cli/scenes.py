"""``s2s scenes …``: generate, import and draw scene sets (artifacts of kind ``scenes``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from s2s.cli.common import JsonOpt, StageOptions, console, emit, stage_command, state
from s2s.cli.stages import run_stage
from s2s.core.registry import Version

app = typer.Typer(help="Generate, import and draw driving scenes.", no_args_is_help=True)


def _describe(v: Version) -> str:
    return (f"published {v.ref}: {v.metrics['scenes']} scenes, {v.metrics['vehicles']} vehicles, "
            f"{v.metrics['controlled']} to control (preview: {v.root / 'preview.png'})")


@app.command()
@stage_command(device=False)
def generate(
    ctx: typer.Context,
    set_name: Annotated[Optional[str], typer.Argument(help="train, mini-val or turning.")] = None,
    count: Annotated[Optional[int], typer.Option("--count", help="Scenes (default: the set's size).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Artifact name (default scenes-<set>).")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Generate a WOMD-like scene set procedurally."""
    run_stage(ctx, "scenes", {"set": set_name, "count": count, "name": name}, _describe, options=options)


@app.command("import")
@stage_command(seed=False, device=False)
def import_(
    ctx: typer.Context,
    paths: Annotated[list[Path], typer.Argument(help="GPUDrive scenario JSON files or folders.")],
    name: Annotated[Optional[str], typer.Option("--name", help="Artifact name.")] = None,
    ice_from: Annotated[Optional[float], typer.Option(
        "--ice-from", help="Default evaluation surface: ice from this scene time (s).")] = None,
    options: StageOptions = StageOptions(),
) -> None:
    """Import scenes from GPUDrive's scenario JSON (e.g. converted Waymo scenes)."""
    run_stage(ctx, "scenes-import", {"paths": tuple(str(p) for p in paths), "name": name, "ice_from_s": ice_from},
              _describe, options=options)


@app.command()
def show(
    ctx: typer.Context,
    ref: Annotated[str, typer.Argument(help="A scenes ref.")],
    out: Annotated[Optional[Path], typer.Option("--out", help="Write a PNG of the scenes here.")] = None,
    first: Annotated[int, typer.Option("--first", help="Index of the first scene drawn.")] = 0,
    json_flag: JsonOpt = False,
) -> None:
    """Summarise a scene set; with --out, draw up to 12 of its scenes."""
    from s2s.core.scenes.artifact import load_scene_artifact
    from s2s.core.scenes.render import render_scenes

    s = state(ctx, json_flag)
    version = s.registry().get(ref, kind="scenes")
    scenes = load_scene_artifact(version)
    if out is not None:
        render_scenes(scenes[first:first + 12], out, title=version.ref)
    kinds: dict[str, int] = {}
    for sc in scenes:
        kinds[sc.tags[0] if sc.tags else "untagged"] = kinds.get(sc.tags[0] if sc.tags else "untagged", 0) + 1
    summary = {"ref": version.ref, "scenes": len(scenes), "kinds": kinds, **version.metrics,
               "set": version.metadata.get("set"), "png": str(out) if out else None}
    emit(s, summary, lambda: console().print(
        f"{version.ref}: {len(scenes)} scenes ({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()))}), "
        f"{version.metrics.get('controlled')} vehicles to control" + (f"; drawn to {out}" if out else "")))
