"""Regenerate the tables and figures of docs/results.md from a registry (after `s2s reproduce`).

    python scripts/results.py --registry registry          # what `make reproduce PROFILE=default` filled

Runs `s2s report --table all --paper --out docs/results` on that registry and puts the report's tables,
with the paper's values under each, between the `generated` markers of docs/results.md; the text around
the markers (the discussion) is left as it is. Nothing in the tables is typed by hand.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "results.md"
OUT = REPO / "docs" / "results"
BEGIN, END = "<!-- generated: begin (scripts/results.py) -->", "<!-- generated: end -->"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--registry", default="registry", help="the registry `s2s reproduce` filled")
    args = parser.parse_args()
    command = [sys.executable, "-m", "s2s", "--registry", args.registry, "report", "--table", "all", "--paper",
               "--out", str(OUT)]
    subprocess.run(command, check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    report = (OUT / "report.md").read_text()
    body = report.split("\n", 3)[3]  # drop the report's own title and first line
    body = body.replace("](figures/", "](results/figures/")
    block = "\n".join([BEGIN, "", _provenance(args.registry), "", body.strip(), "", END])
    text = DOC.read_text()
    if BEGIN not in text or END not in text:
        sys.exit(f"{DOC}: the generated markers are missing")
    DOC.write_text(re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: block, text, flags=re.S))
    print(f"wrote the tables of {DOC.relative_to(REPO)} from {args.registry}")


def _provenance(registry: str) -> str:
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                            text=True).stdout.strip()
    import torch

    machine = f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}"
    return (f"Generated {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC by `python scripts/results.py "
            f"--registry {registry}` (`s2s report --table all --paper`) with the code at `{commit}`, on {machine}. "
            "Each artifact records the code version that made it (`s2s registry show REF`).")


if __name__ == "__main__":
    main()
