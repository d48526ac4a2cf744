"""The linter CI runs: pyflakes' errors (unused imports and names, undefined names) and pycodestyle's
errors and warnings, at the project's 120-character lines (``[tool.ruff]`` in pyproject.toml)."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import REPO


def test_the_code_passes_the_linter() -> None:
    result = subprocess.run([sys.executable, "-m", "ruff", "check", "s2s", "tests", "scripts", "bench"], cwd=REPO,
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-1000:]


def test_every_script_and_bench_starts() -> None:
    """The linter cannot see an import that no longer exists; ``--help`` runs every script's imports."""
    for path in sorted([*(REPO / "scripts").glob("*.py"), *(REPO / "bench").glob("*.py")]):
        if 'if __name__ == "__main__":' not in path.read_text():
            continue  # a module the scripts share (scripts/probes.py), not a script
        result = subprocess.run([sys.executable, str(path), "--help"], cwd=REPO, capture_output=True, text=True)
        assert result.returncode == 0 and "usage:" in result.stdout, f"{path.name}: {result.stderr[-500:]}"
