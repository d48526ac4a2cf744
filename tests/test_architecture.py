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
    """Only the stages themselves and the pipeline above them (its stage table) import a stage."""
    def rule(p: Path, m: str) -> bool:
        return m.startswith("s2s.core.stages") and not (is_under(p, "core/stages") or is_under(p, "core/pipeline"))
    assert offenders(rule, "core") == []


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


def test_dispatch_is_by_imported_tables_not_strings() -> None:
    """No module is found by name at run time: stages are dispatched from ``pipeline.stages.STAGES``, whose
    imports this test (and a rename) sees."""
    assert offenders(lambda p, m: m == "importlib" or m.startswith("importlib.")) == []
    from s2s.core.pipeline.stages import STAGES

    stage_modules = {p.stem for p in (PACKAGE / "core" / "stages").glob("*.py") if p.stem != "__init__"}
    assert {stage.run.__module__.rsplit(".", 1)[-1] for stage in STAGES.values()} == stage_modules


def test_artifact_file_names_are_written_in_one_place() -> None:
    """File names of artifacts live in ``s2s.core.artifacts``; a stage, a reader, a script or a bench that
    retypes one as a string literal would drift from it unnoticed (the tests spell them out on purpose: they
    check the documented names)."""
    from dataclasses import astuple

    from s2s.core import artifacts

    names = {name for files in (artifacts.DATASET, artifacts.DYNAMICS, artifacts.POLICY, artifacts.EVALUATION,
                                artifacts.DEPLOYMENT, artifacts.EFFICIENCY) for name in astuple(files)}
    names -= {"raw"}  # too common a word to police
    found = []
    for path in sorted(p for folder in ("s2s", "scripts", "bench") for p in (REPO / folder).rglob("*.py")):
        if path.name == "artifacts.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in names:
                found.append(f"{path.relative_to(REPO)}:{node.lineno} {node.value!r}")
    assert found == []
