"""``s2s registry …``: list, inspect, publish, alias, verify and clean the artifact registry."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich import box
from rich.table import Column, Table
from rich.text import Text
from rich.tree import Tree

from s2s.cli.common import JsonOpt, console, emit, printable, state
from s2s.core.errors import IntegrityError
from s2s.core.registry import ARTIFACT_KINDS, Version, gc, reindex, verify

app = typer.Typer(help="Inspect and manage the artifact registry.", no_args_is_help=True)


@app.command("list")
def list_(
    ctx: typer.Context,
    kind: Annotated[Optional[str], typer.Option(
        "--kind", help=f"Only this kind ({', '.join(sorted(ARTIFACT_KINDS))}).")] = None,
    name: Annotated[Optional[str], typer.Option("--name", help="Only versions of this artifact.")] = None,
    json_flag: JsonOpt = False,
) -> None:
    """List versions, by name and version number."""
    s = state(ctx, json_flag)
    versions = s.registry().list(kind=kind, name=name)
    emit(s, [v.summary() for v in versions], lambda: _print_versions(versions))


@app.command()
def show(ctx: typer.Context, ref: Annotated[str, typer.Argument(help="name, name:v3, name:alias or name@sha256:…")],
         json_flag: JsonOpt = False) -> None:
    """Show one version: its files, config, parents and metrics."""
    s = state(ctx, json_flag)
    version = s.registry().get(ref, verify=False)
    emit(s, version.to_json(), lambda: _print_version(version))


@app.command()
def lineage(ctx: typer.Context, ref: Annotated[str, typer.Argument(help="The version to trace.")],
            json_flag: JsonOpt = False) -> None:
    """Ancestors (what it was made from) and descendants (what was made from it), as trees."""
    s = state(ctx, json_flag)
    tree = s.registry().lineage(ref)
    emit(s, tree, lambda: _print_lineage(tree))


@app.command()
def add(
    ctx: typer.Context,
    path: Annotated[Path, typer.Argument(help="A file or folder to publish (copied).")],
    kind: Annotated[str, typer.Option("--kind", help="Artifact kind.")],
    name: Annotated[str, typer.Option("--name", help="Artifact name.")],
    parent: Annotated[Optional[list[str]], typer.Option("--parent", help="Ref it was made from (repeatable).")] = None,
    json_flag: JsonOpt = False,
) -> None:
    """Publish a file or folder as a new version."""
    s = state(ctx, json_flag)
    version = s.registry().add(path, name=name, kind=kind, parents=parent or [])
    emit(s, version.summary(), lambda: console().print(f"published {version.ref} ({version.digest[:12]})"))


@app.command()
def alias(ctx: typer.Context, ref: Annotated[str, typer.Argument(help="The version to point at.")],
          alias: Annotated[str, typer.Argument(help="Alias name, e.g. best or paper.")],
          json_flag: JsonOpt = False) -> None:
    """Point NAME:ALIAS at a version (moving it if it pointed elsewhere)."""
    s = state(ctx, json_flag)
    version = s.registry().alias(ref, alias)
    emit(s, version.summary(), lambda: console().print(f"{version.name}:{alias} → {version.ref}"))


@app.command("verify")
def verify_(ctx: typer.Context,
            ref: Annotated[Optional[str], typer.Argument(help="One version (default: all).")] = None,
            repair: Annotated[bool, typer.Option("--repair", help="Rewrite missing or stale manifest and alias "
                                                 "files from the index.")] = False,
            json_flag: JsonOpt = False) -> None:
    """Re-hash stored files and check manifests; exit code 3 if anything is missing or corrupted."""
    s = state(ctx, json_flag)
    checked, problems = verify(s.registry(), ref, repair=repair)
    emit(s, {"checked": checked, "problems": problems}, lambda: _print_verify(checked, problems))
    if problems:
        raise typer.Exit(IntegrityError.exit_code)


@app.command("gc")
def gc_(
    ctx: typer.Context,
    yes: Annotated[bool, typer.Option("--yes", help="Really delete (default: only show what would go).")] = False,
    keep_last: Annotated[int, typer.Option("--keep-last", min=1, help="Versions kept per name, newest first.")] = 1,
    json_flag: JsonOpt = False,
) -> None:
    """Remove versions nothing needs and unreferenced files. Dry run unless --yes.

    Never removed: aliased versions, the newest KEEP_LAST of each name, and ancestors of anything kept.
    """
    s = state(ctx, json_flag)
    plan = gc(s.registry(), keep_last=keep_last, apply=yes)
    emit(s, plan.to_json(), lambda: _print_gc(plan.to_json()))


@app.command("rm")
def rm(ctx: typer.Context, ref: Annotated[str, typer.Argument(help="The version to remove.")],
       force: Annotated[bool, typer.Option("--force", help="Remove even if other versions list it as parent.")] = False,
       json_flag: JsonOpt = False) -> None:
    """Remove one version."""
    s = state(ctx, json_flag)
    version = s.registry().remove(ref, force=force)
    emit(s, version.summary(), lambda: console().print(f"removed {version.ref}"))


@app.command("reindex")
def reindex_(ctx: typer.Context, json_flag: JsonOpt = False) -> None:
    """Rebuild the index (registry.db) from the manifest files alone; exit code 3 if a manifest was skipped
    (malformed, misnamed, of an unknown kind, or missing its files: it is never served)."""
    s = state(ctx, json_flag)
    report = reindex(s.registry())
    emit(s, report.to_json(), lambda: _print_reindex(report.to_json()))
    if report.skipped:
        raise typer.Exit(IntegrityError.exit_code)


# --- human renderings --------------------------------------------------------------------------------


def _print_versions(versions: list[Version]) -> None:
    if not versions:
        console().print("no versions")
        return
    # Refs and digests are copied from here: never wrap them.
    table = Table(*(Column(h, no_wrap=True) for h in ("ref", "kind", "digest", "created (UTC)")), "aliases",
                  Column("size", no_wrap=True), box=box.SIMPLE_HEAD, pad_edge=False)
    for v in versions:
        table.add_row(v.ref, v.kind, v.digest[:8], v.created[:16].replace("T", " "), ", ".join(v.aliases),
                      _human_size(v.size))
    console().print(table)


def _print_version(v: Version) -> None:
    out = console()
    out.print(Text.assemble((v.ref, "bold"), f"  {v.kind}  sha256:{v.digest}"))
    out.print(f"created {v.created}  code {v.code.get('package')} {(v.code.get('git_sha') or '')[:12]}")
    if v.aliases:
        out.print(f"aliases: {', '.join(v.aliases)}")
    out.print(f"root: {v.root}")
    if v.parents:
        out.print(f"parents: {', '.join(p.partition('@')[0] + '@' + p.rpartition(':')[2][:12] for p in v.parents)}")
    for title, data in (("config", v.config), ("metrics", v.metrics), ("metadata", v.metadata)):
        if data:
            out.print(f"{title}: {_brief(data)}")
    table = Table("path", "size", "sha256")
    for f in v.files:
        table.add_row(Text(printable(f.path)), _human_size(f.size), f.sha256[:16])
    out.print(table)


def _brief(data: dict[str, Any]) -> str:
    """Top-level scalars in full, nested tables by name only (``--json`` shows everything)."""
    parts = [f"{k}={v}" if not isinstance(v, dict) else f"{k}={{…{len(v)} keys}}" for k, v in data.items()]
    return ", ".join(parts)


def _print_lineage(tree: dict[str, Any]) -> None:
    def grow(node: Tree, items: list[dict[str, Any]], key: str) -> None:
        for item in items:
            label = Text.assemble(item["ref"], *([" ", (item["kind"], "dim")] if item.get("kind") else []),
                                  *([(" (removed)", "red")] if item.get("removed") else []))
            grow(node.add(label), item.get(key, []), key)

    up = Tree(Text.assemble((tree["ref"], "bold"), " made from"))
    grow(up, tree["ancestors"], "parents")
    down = Tree(Text.assemble((tree["ref"], "bold"), " used by"))
    grow(down, tree["descendants"], "children")
    console().print(up)
    console().print(down)


def _print_verify(checked: int, problems: list[str]) -> None:
    for line in problems:
        console().print(Text.assemble(("✗", "red"), " ", printable(line)))
    console().print(f"{checked} versions checked, {len(problems)} problems")


def _print_gc(plan: dict[str, Any]) -> None:
    verb = "removed" if plan["applied"] else "would remove"
    for ref in plan["versions"]:
        console().print(f"{verb} version {ref}")
    console().print(f"{verb} {len(plan['versions'])} versions and {len(plan['files'])} unreferenced files "
                    f"({_human_size(plan['bytes'])})" + ("" if plan["applied"] else "; pass --yes to delete"))


def _print_reindex(report: dict[str, Any]) -> None:
    console().print(f"indexed {report['versions']} versions and {report['aliases']} aliases")
    for line in report["skipped"]:
        console().print(f"skipped {line}")
    for line in report["renumbered"]:
        console().print(f"renumbered {line}")


def _human_size(n: float) -> str:
    unit = "B"
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            break
        n /= 1024
    return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
