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
