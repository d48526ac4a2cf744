"""Built tables as Markdown (with their sources and the commands that fill missing cells), CSV or LaTeX."""

from __future__ import annotations

import csv
import io

from s2s.core.report.build import MISSING, Built
from s2s.core.report.paper import PAPER

FORMATS = ("md", "csv", "latex")


def render(built: Built, fmt: str, paper: bool = False) -> str:
    """The table in ``fmt``; with ``paper`` (Markdown only), the paper's published values beneath it."""
    if fmt == "md":
        return markdown(built, paper)
    return {"csv": to_csv, "latex": latex}[fmt](built)


def markdown(built: Built, paper: bool = False) -> str:
    header = built.header
    lines = [f"### {built.table.key}: {built.table.title}", "", *_grid(header, built.cells), ""]
    used = [f"`{v.ref}`" for group in built.groups for v in group]
    lines.append("Sources: " + (", ".join(used) if used else "none yet") + ".")
    seeded = [f"{' / '.join(row.labels)} ({n})" for row, n in zip(built.table.rows, built.seeds) if n > 1]
    if seeded:
        lines += ["", "Over several training seeds (mean ± std across seeds): " + ", ".join(seeded) + "."]
    if built.missing:
        lines += ["", f"{MISSING} to fill:"] + [f"- {' / '.join(row.labels)}: `{row.fill}`" for row in built.missing]
    if paper and built.table.key in PAPER:
        label, values = PAPER[built.table.key]
        rows = [[*row.labels, *values.get(row.labels, (MISSING,) * len(built.table.columns))]
                for row in built.table.rows]
        lines += ["", f"Paper (`{label}`, BeamNG.tech + GPUDrive + WOMD):", "", *_grid(header, rows)]
    return "\n".join(lines) + "\n"


def _grid(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|",
            *("| " + " | ".join(row) + " |" for row in rows)]


def to_csv(built: Built) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([*built.header, "seeds", "source"])
    for row, group in zip(built.cells, built.groups):
        writer.writerow([*row, len(group), " ".join(v.ref for v in group)])
    return out.getvalue()


def latex(built: Built) -> str:
    columns = "l" * len(built.table.row_headers) + "c" * len(built.table.columns)
    escape = lambda text: text.replace("%", r"\%").replace("±", r"$\pm$").replace("&", r"\&")  # noqa: E731
    lines = [r"\begin{table}[t]", r"  \centering", r"  \small", f"  \\caption{{{escape(built.table.title)}}}",
             f"  \\begin{{tabular}}{{{columns}}}", r"    \hline",
             "    " + " & ".join(rf"\textbf{{{escape(h)}}}" for h in built.header) + r" \\", r"    \hline"]
    lines += ["    " + " & ".join(escape(c) for c in row) + r" \\" for row in built.cells]
    lines += [r"    \hline", r"  \end{tabular}", f"  \\label{{tab:{built.table.key}}}", r"\end{table}"]
    return "\n".join(lines) + "\n"
