"""Where a result came from: the code version recorded with every artifact."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path
from typing import Any

import s2s


@functools.cache
def code_version() -> dict[str, Any]:
    """``{"package": "0.1.0", "git_sha": "…" | None, "git_dirty": bool | None}`` for the running s2s."""
    repo = Path(s2s.__file__).resolve().parent.parent
    sha = _git(repo, "rev-parse", "HEAD")
    dirty = None
    if sha is not None:
        status = _git(repo, "status", "--porcelain", "--untracked-files=no")
        dirty = bool(status) if status is not None else None
    return {"package": s2s.__version__, "git_sha": sha, "git_dirty": dirty}


def _git(repo: Path, *args: str) -> str | None:
    if not (repo / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None
