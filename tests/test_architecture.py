"""The dependency rules of DEVELOPERS.md, checked on the source rather than trusted."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

PACKAGE = REPO / "s2s"


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
    return found


def modules(under: str = "") -> dict[Path, set[str]]:
    return {p: imports_of(p) for p in sorted((PACKAGE / under).rglob("*.py"))}


def offenders(rule, under: str = "") -> list[str]:
    return [f"{p.relative_to(REPO)} imports {m}" for p, mods in modules(under).items() for m in mods if rule(p, m)]


def is_under(path: Path, package: str) -> bool:
    return (PACKAGE / package) in path.parents


def test_core_never_imports_the_cli() -> None:
    assert offenders(lambda p, m: m.startswith("s2s.cli"), "core") == []


def test_concepts_never_import_stages() -> None:
    assert offenders(lambda p, m: m.startswith("s2s.core.stages") and not is_under(p, "core/stages"), "core") == []


def test_only_the_cli_runs_pipelines() -> None:
    """cli → pipeline → stages → concepts: a stage or a concept never reaches up to the pipeline."""
    rule = lambda p, m: m.startswith("s2s.core.pipeline") and not is_under(p, "core/pipeline")  # noqa: E731
    assert offenders(rule, "core") == []


def test_stages_never_import_each_other() -> None:
    def rule(p: Path, m: str) -> bool:
        return m.startswith("s2s.core.stages.") and m != f"s2s.core.stages.{p.stem}"
    assert offenders(rule, "core/stages") == []


def test_pybullet_only_in_sim_and_torchrl_only_in_rl() -> None:
    assert offenders(lambda p, m: m.split(".")[0] == "pybullet" and not is_under(p, "core/sim")) == []
    assert offenders(lambda p, m: m.split(".")[0] == "torchrl" and not is_under(p, "core/rl")) == []


def test_cli_starts_without_torch() -> None:
    code = "import sys, s2s.cli.app; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0, "importing the CLI pulled in torch"
